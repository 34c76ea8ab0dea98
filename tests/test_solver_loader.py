"""The self-describing folder and the one loader (issue 12).

- the problem file rebuilds exactly the problem, robot config and settings `generate` used
  (every array bit for bit), for the default robot and a float32 variant, and regenerating gives
  the same bytes;
- `load` refuses, in one line naming the file, a folder with one changed byte in any generated
  file, in the problem file itself, or with a file missing;
- `mpcgen simulate --solver DIR` flies the folder without generating (and says which), and
  refuses flags that would need a regeneration; `mpcgen pil --solver` explains a double folder on
  a single-precision FPU in one line.
Every folder is generated into tmp_path; one test checks the committed folder when it has a
problem file."""
import dataclasses
import filecmp
import json
from pathlib import Path

import numpy as np
import pytest

from codegen.cli import main
from codegen.render import GenerateOptions, generate
from firmware_sim.sil.build import BuildError
from firmware_sim.solver import load

ROOT = Path(__file__).resolve().parent.parent
COMMITTED = ROOT / "generated_c" / "pruning_robot"


def assert_same_problem(built, loaded):
    for f in dataclasses.fields(built):
        a, b = getattr(built, f.name), getattr(loaded, f.name)
        if isinstance(a, np.ndarray):
            assert b.dtype == np.float64 and a.shape == b.shape, f.name
            assert np.array_equal(a, b), f.name                 # bit for bit, not approximately
        else:
            assert type(a) is type(b) and a == b, f.name


def test_loaded_problem_is_the_generated_one(config, generated):
    loaded = load(generated.out_dir)
    assert_same_problem(generated.data.prob, loaded.problem)
    assert loaded.config == config
    assert loaded.settings == dataclasses.asdict(generated.data.settings)
    assert loaded.solver.context["settings"] == loaded.settings       # the C was rendered with these
    assert loaded.scratch is None and loaded.folder == generated.out_dir


def test_float32_folder_with_other_horizon_and_prefix(config, tmp_path):
    cfg = config.replace("mpc", horizon=7).replace("solver", rho=[0.1, 30.0])
    g = generate(cfg, tmp_path / "f32", GenerateOptions(float_type="float", prefix="att"))
    loaded = load(g.out_dir)
    assert_same_problem(g.data.prob, loaded.problem)
    assert loaded.config == cfg and loaded.problem.horizon == 7 and loaded.solver.prefix == "att"
    assert loaded.settings == dataclasses.asdict(g.data.settings) and not loaded.solver.double
    doc = json.loads((g.out_dir / "att_problem.json").read_text())
    assert set(doc["files"]) == {p.name for p in g.out_dir.iterdir()} - {"att_problem.json"}


def test_problem_file_is_deterministic(config, generated, tmp_path):
    again = generate(config, tmp_path / "again")
    names = sorted(p.name for p in generated.out_dir.iterdir())
    assert "mpc_problem.json" in names
    match, mismatch, errors = filecmp.cmpfiles(generated.out_dir, again.out_dir, names, shallow=False)
    assert not mismatch and not errors


def _flip_one_digit(path: Path) -> None:
    data = bytearray(path.read_bytes())
    i = next(k for k in range(len(data) // 2, len(data)) if chr(data[k]).isdigit())
    data[i] = ord("0") + (data[i] - ord("0") + 1) % 10
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("name", ["mpc_data.c", "mpc_solver.c", "mpc_config.h", "mpc_context.json", "mpc_problem.json"])
def test_one_changed_byte_is_refused_naming_the_file(generated, tmp_path, name):
    import shutil
    folder = tmp_path / "solver"
    shutil.copytree(generated.out_dir, folder)
    _flip_one_digit(folder / name)
    with pytest.raises(BuildError) as err:
        load(folder)
    text = str(err.value)
    assert "\n" not in text and str(folder / name) in text and "changed since generation" in text


def test_missing_file_and_old_folder_are_refused(generated, tmp_path):
    import shutil
    folder = tmp_path / "solver"
    shutil.copytree(generated.out_dir, folder)
    (folder / "mpc_data.h").unlink()
    with pytest.raises(BuildError, match=r"mpc_data\.h: missing"):
        load(folder)
    (folder / "mpc_problem.json").unlink()
    with pytest.raises(BuildError, match=r"no .*found 0|found 0"):
        load(folder)


def test_simulate_flies_the_folder_without_generating(generated, tmp_path, capsys, monkeypatch):
    import codegen.render
    monkeypatch.setattr(codegen.render, "generate", lambda *a, **k: pytest.fail("simulate --solver generated"))
    out = tmp_path / "F.json"
    assert main(["simulate", "--solver", str(generated.out_dir), "--seconds", "2", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"solver: {generated.out_dir} (" in printed
    m = json.loads(out.read_text())
    assert m["solver"]["folder"] == str(generated.out_dir) and m["steps"] == 200
    assert m["status_counts"] == {"solved": 200} and m["input_bound_violation"] == 0.0


def test_simulate_without_solver_generates_and_says_so(tmp_path, capsys):
    out = tmp_path / "F.json"
    assert main(["simulate", "--horizon", "8", "--seconds", "0.3", "--no-osqp", "--json", str(out)]) == 0
    assert "solver: generated for this run into a scratch folder (prefix mpc, double, H=8" in capsys.readouterr().out
    assert json.loads(out.read_text())["solver"]["folder"] is None


def test_simulate_refuses_a_changed_folder_in_one_line(generated, tmp_path, capsys):
    import shutil
    folder = tmp_path / "solver"
    shutil.copytree(generated.out_dir, folder)
    _flip_one_digit(folder / "mpc_data.c")
    assert main(["simulate", "--solver", str(folder), "--seconds", "2", "--json", str(tmp_path / "F.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mpcgen: error: ") and "mpc_data.c" in err
    assert not (tmp_path / "F.json").exists()


@pytest.mark.parametrize("extra, flag", [(["--horizon", "10"], "--horizon"), (["--ts", "0.02"], "--ts"),
                                         (["--robot", "x.toml"], "--robot"), (["--float", "float"], "--float")])
def test_solver_with_a_regenerating_flag_is_one_line(generated, tmp_path, capsys, extra, flag):
    argv = ["simulate", "--solver", str(generated.out_dir), *extra, "--json", str(tmp_path / "F.json")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and flag in err and "regeneration" in err


def test_pil_explains_a_double_folder_on_a_single_precision_fpu(generated, tmp_path, capsys):
    from firmware_sim.pil.cross import check_toolchain
    from firmware_sim.pil.qemu import check_qemu
    check_toolchain()            # the one-line message comes after the toolchain checks
    check_qemu()
    assert main(["pil", "--solver", str(generated.out_dir), "--target", "cortex-m4f", "--samples", "2",
                 "--json", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "double solver" in err and "single precision" in err and "--float float" in err


def test_pil_flies_a_host_float_folder_on_the_m4f(generated_float, tmp_path, capsys, monkeypatch):
    """The host folder's own C, cross-built with the board's compiler and flags, on QEMU: the same
    commands bit for bit as that folder compiled on the host, and within the PIL tolerance of the
    float64 twin."""
    import codegen.render
    real = codegen.render.generate

    def only_the_twin(config, out_dir, options=codegen.render.GenerateOptions()):
        # the flown folder is not regenerated: only the float64 twin and the PIL's iteration-cap
        # build (the same data with tolerances 0, checked by its hash) are generated
        assert (options.float_type == "double" and options.target == "host") or config.solver.eps_abs < 1e-200
        return real(config, out_dir, options)

    monkeypatch.setattr(codegen.render, "generate", only_the_twin)
    out = tmp_path / "pil.json"
    assert main(["pil", "--solver", str(generated_float.out_dir), "--samples", "4", "--json", str(out)]) == 0
    assert f"pil: flying {generated_float.out_dir} on cortex-m4f" in capsys.readouterr().out
    report = json.loads(out.read_text())
    assert report["passed"] and report["float"] == "float" and report["target"] == "cortex-m4f"
    assert report["solver"]["folder"] == str(generated_float.out_dir)
    assert report["same_precision"]["identical_commands"] and report["status_mismatches_off_cap"] == 0


def test_committed_folder_is_described_by_its_problem_file(config):
    from codegen.condense import problem_from_config
    loaded = load(COMMITTED)
    assert_same_problem(problem_from_config(config), loaded.problem)
    assert loaded.config == config
