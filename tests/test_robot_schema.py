"""Robot files keep working: the schema version, optional keys with defaults, retired keys.

tests/robots/pruning_robot_schema1.toml is the shipped robot file as it was when the schema got
its version (schema 1, no `schema` key); tests/robots/pruning_robot_e39e907.toml is the first
release's file (before eps_abs_float32 / eps_rel_float32 existed).  Both must keep loading."""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from codegen import robot as robot_module
from codegen.cli import main
from codegen.robot import SCHEMA_VERSION, ConfigError, load_robot
from codegen.tomlcheck import REQUIRED, Retired

HERE = Path(__file__).parent
SCHEMA1 = HERE / "robots" / "pruning_robot_schema1.toml"
FIRST_RELEASE = HERE / "robots" / "pruning_robot_e39e907.toml"
README = HERE.parent / "README.md"


def _write(tmp_path: Path, text: str, name: str = "robot.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _without_section(text: str, section: str) -> str:
    return re.sub(rf"^\[{section}\]\n(?:(?!\[).*\n?)*", "", text, flags=re.M)


def test_schema1_file_generates_unchanged(tmp_path, capsys):
    """Today's file, byte for byte, still generates; it reads as the current schema's defaults
    would not change it (every key it sets is read as written)."""
    out = tmp_path / "solver"
    assert main(["generate", "--robot", str(SCHEMA1), "--float", "float", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""                       # no notice: nothing in it is retired
    assert (out / "mpc_data.c").stat().st_size > 0 and (out / "mpc_solver.c").is_file()
    config = load_robot(SCHEMA1)
    assert config.solver.eps_abs == 1e-7 and config.mpc.horizon == 20 and config.robot.mass == 15.97


def test_first_release_file_loads_with_documented_defaults():
    """The first release's file has no float32 tolerances: they take their documented defaults,
    everything it sets is read as written."""
    config = load_robot(FIRST_RELEASE)
    fields = robot_module._SCHEMA["solver"]
    assert config.solver.eps_abs_float32 == fields["eps_abs_float32"].default
    assert config.solver.eps_rel_float32 == fields["eps_rel_float32"].default
    assert (config.solver.eps_abs, config.solver.eps_rel) == (1e-6, 1e-7)
    assert config.robot == load_robot(SCHEMA1).robot


def test_explicit_schema_version_reads_the_same(tmp_path):
    text = SCHEMA1.read_text()
    same = load_robot(_write(tmp_path, f"schema = {SCHEMA_VERSION}\n" + text))
    assert same == load_robot(SCHEMA1)


@pytest.mark.parametrize("value, fragment", [
    (str(SCHEMA_VERSION + 1), f"schema: file written for schema {SCHEMA_VERSION + 1}, this mpcgen reads schema "
                              f"{SCHEMA_VERSION} and older; upgrade mpcgen"),
    ("0", "schema: expected a whole number >= 1, got 0"),
    ('"1"', "schema: expected a whole number >= 1, got '1'"),
    ("true", "schema: expected a whole number >= 1, got True"),
])
def test_bad_schema_version_is_one_line(tmp_path, capsys, value, fragment):
    path = _write(tmp_path, f"schema = {value}\n" + SCHEMA1.read_text())
    assert main(["generate", "--robot", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0] == f"mpcgen: error: {path}: {fragment}"
    assert not (tmp_path / "out").exists()


def test_misspelt_schema_key_is_suggested(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown section \[shema\] \(did you mean 'schema'\?\)"):
        load_robot(_write(tmp_path, "shema = 1\n" + SCHEMA1.read_text()))


def test_optional_keys_take_their_defaults(tmp_path):
    """[solver] may be left out entirely and mpc.terminal_weight too: every optional field then has
    its schema default; a required one is still reported missing."""
    text = _without_section(SCHEMA1.read_text(), "solver")
    text = re.sub(r"^terminal_weight = .*\n", "", text, flags=re.M)
    config = load_robot(_write(tmp_path, text))
    for name, f in robot_module._SCHEMA["solver"].items():
        assert getattr(config.solver, name) == f.default, name
    assert config.mpc.terminal_weight == "dare"
    with pytest.raises(ConfigError, match=r"robot.toml: robot.mass: missing"):
        load_robot(_write(tmp_path, re.sub(r"^mass = .*\n", "", SCHEMA1.read_text(), flags=re.M)))
    with pytest.raises(ConfigError, match=r"robot.toml: missing section \[mpc\]"):
        load_robot(_write(tmp_path, _without_section(SCHEMA1.read_text(), "mpc")))


def test_readme_lists_every_optional_key_with_its_default():
    """The README's schema table and the schema cannot drift apart."""
    text = README.read_text()
    section = text[text.index("### Robot file schema"):]
    section = section[:section.index("\n#", 1)]
    for table, fields in robot_module._SCHEMA.items():
        for name, f in fields.items():
            if f.default is REQUIRED:
                continue
            if isinstance(f.default, bool):
                default = "true" if f.default else "false"
            else:
                default = f.default if isinstance(f.default, str) else f"{f.default:g}"
            assert re.search(rf"`{table}\.{name}`\s*\|\s*`{re.escape(str(default))}`", section), (table, name)
    assert f"current schema: {SCHEMA_VERSION}" in section


# --------------------------------------------------------------------------- retired keys

@pytest.fixture
def schema2(monkeypatch):
    """A future schema 2, as a later change would write it: schema 1's (hypothetical)
    solver.iteration_cap, in hundreds, became solver.max_iter (a rename with a conversion), and
    solver.sigma changed meaning (a schema-1 value is dropped, the default used)."""
    monkeypatch.setattr(robot_module, "SCHEMA_VERSION", 2)
    monkeypatch.setattr(robot_module, "RETIRED", (
        Retired("solver", "iteration_cap", 2, "max_iter", "renamed", convert=lambda v: 100 * v),
        Retired("solver", "sigma", 2, None, "the generator fits it"),
    ))


def _schema1_with_iteration_cap(horizon: str = "20") -> str:
    text = SCHEMA1.read_text().replace("max_iter = 2000", "iteration_cap = 30")
    return text.replace("horizon = 20 ", f"horizon = {horizon} ")


def test_retired_keys_in_an_old_file_are_mapped_with_one_notice_each(schema2, tmp_path, capsys):
    path = _write(tmp_path, _schema1_with_iteration_cap())
    config = load_robot(path)
    assert config.solver.max_iter == 3000                         # converted
    assert config.solver.sigma == robot_module._SCHEMA["solver"]["sigma"].default
    err = capsys.readouterr().err.splitlines()
    assert err == [
        f"mpcgen: notice: {path}: solver.iteration_cap: retired in schema 2, read as solver.max_iter: renamed",
        f"mpcgen: notice: {path}: solver.sigma: retired in schema 2, ignored: the generator fits it",
    ]
    assert config.notices == tuple(line.removeprefix("mpcgen: notice: ") for line in err)
    # replace() rebuilds from today's fields: no mapping applied twice, no notice
    assert config.replace("mpc", horizon=10).solver.max_iter == 3000
    assert capsys.readouterr().err == ""
    assert load_robot(path, notify=None).notices == config.notices and capsys.readouterr().err == ""


def test_retired_key_in_a_new_file_is_read_with_the_new_schema(schema2, tmp_path, capsys):
    """In a schema-2 file the old name is unknown and the key of new meaning is read as written."""
    with pytest.raises(ConfigError, match=r"solver.iteration_cap: unknown key"):
        load_robot(_write(tmp_path, "schema = 2\n" + _schema1_with_iteration_cap()))
    config = load_robot(_write(tmp_path, "schema = 2\n" + SCHEMA1.read_text().replace("sigma = 1e-6", "sigma = 3e-6")))
    assert config.solver.sigma == 3e-6 and capsys.readouterr().err == ""


def test_retired_key_and_its_replacement_together_is_refused(schema2, tmp_path):
    text = _schema1_with_iteration_cap().replace("[solver]\n", "[solver]\nmax_iter = 100\n")
    with pytest.raises(ConfigError, match=r"solver.iteration_cap: retired in schema 2 for solver.max_iter, "
                                          r"which the file also sets"):
        load_robot(_write(tmp_path, text))


def test_notice_reaches_the_cli_user_once(schema2, tmp_path, capsys):
    """Through `mpcgen generate`: one notice line per retired key on stderr, nothing else there."""
    text = _schema1_with_iteration_cap("3").replace('rho = "auto"', "rho = [0.1, 30.0]")
    text = re.sub(r"^sigma = .*\n", "", text, flags=re.M)      # only iteration_cap retired here
    path = _write(tmp_path, text)
    assert main(["generate", "--robot", str(path), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [f"mpcgen: notice: {path}: solver.iteration_cap: retired in schema 2, read as solver.max_iter: "
                   "renamed"]
    assert "#define MPC_MAX_ITER 3000" in (tmp_path / "out" / "mpc_config.h").read_text()


def test_config_dataclass_fields_match_the_schema():
    """Every schema key lands in a dataclass field of the same name (a key added to one but not
    the other would be dropped or crash)."""
    for section, cls in robot_module._CLASSES.items():
        assert set(robot_module._SCHEMA[section]) == {f.name for f in dataclasses.fields(cls)}, section
