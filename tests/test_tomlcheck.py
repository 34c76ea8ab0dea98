"""codegen/tomlcheck.py (the TOML-validation helper of every input file) and codegen/progress.py.

The helper's messages are pinned here for what the campaign file needs too (ranges, lower
limits, choice lists, "cap" or a number), so switching campaign/run.py over is a mapping, not a
redesign (README "Robot file schema")."""
from __future__ import annotations

import io
import math
import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from codegen import progress
from codegen.tomlcheck import (ConfigError, Field, Retired, WordOr, at_least, check_names, coerce, get_floats,
                               get_str, interval, open_interval, ordered, positive, read_table, read_toml, retire,
                               schema_version)

FIELDS = {
    "seconds": Field("float", positive),
    "steps": Field("int", at_least(0), 3, "three"),
    "bounds": Field(("floats", 2), interval),
    "weight": Field(WordOr("dare", ("floats", 2)), positive, "dare"),
    "alpha": Field("float", open_interval(0.0, 2.0), 1.6),
}


def _read(table):
    return read_table(table, FIELDS, lambda k: f"f.toml: [flight] {k}", "f.toml: [flight]")


def test_read_table_types_ranges_and_defaults():
    assert _read({"seconds": 2, "bounds": [0, 1]}) == {"seconds": 2.0, "steps": 3, "bounds": (0.0, 1.0),
                                                       "weight": "dare", "alpha": 1.6}
    assert _read({"seconds": 2.5, "bounds": [0, 1], "weight": [1, 2], "steps": 0})["weight"] == (1.0, 2.0)


@pytest.mark.parametrize("table, message", [
    ({"secnds": 1.0, "bounds": [0, 1]}, "f.toml: [flight] secnds: unknown key (did you mean 'seconds'?)"),
    ({"bounds": [0, 1]}, "f.toml: [flight] seconds: missing"),
    ({"seconds": "2", "bounds": [0, 1]}, "f.toml: [flight] seconds: expected a finite number, got '2'"),
    ({"seconds": math.nan, "bounds": [0, 1]}, "f.toml: [flight] seconds: expected a finite number, got nan"),
    ({"seconds": True, "bounds": [0, 1]}, "f.toml: [flight] seconds: expected a finite number, got True"),
    ({"seconds": 0.0, "bounds": [0, 1]}, "f.toml: [flight] seconds: must be positive"),
    ({"seconds": 1.0, "bounds": [1, 0]}, "f.toml: [flight] bounds: lower bound 1.0 is not below upper bound 0.0"),
    ({"seconds": 1.0, "bounds": [0, 1, 2]}, "f.toml: [flight] bounds: expected a list of 2 finite numbers, got [0, 1, 2]"),
    ({"seconds": 1.0, "bounds": [0, 1], "steps": -1}, "f.toml: [flight] steps: every value must be >= 0, got -1"),
    ({"seconds": 1.0, "bounds": [0, 1], "steps": 1.5}, "f.toml: [flight] steps: expected an integer, got 1.5"),
    ({"seconds": 1.0, "bounds": [0, 1], "weight": "lqr"},
     "f.toml: [flight] weight: expected \"dare\" or a list of 2 numbers, got 'lqr'"),
    ({"seconds": 1.0, "bounds": [0, 1], "alpha": 2.0}, "f.toml: [flight] alpha: must lie in (0, 2)"),
    ("not a table", "f.toml: [flight] must be a table"),
])
def test_read_table_errors_are_one_line(table, message):
    with pytest.raises(ConfigError) as err:
        _read(table)
    assert str(err.value) == message and "\n" not in message


def test_getters_cover_the_campaign_kinds():
    """What campaign/run.py validates by hand: a non-empty choice list, a strict lower limit, a
    non-empty name, 3-vectors."""
    assert get_floats("w", [0, 1, 2]) == (0.0, 1.0, 2.0)
    with pytest.raises(ConfigError, match=r"^w: expected a list of one or more finite numbers, got \[\]$"):
        get_floats("w", [])
    assert at_least(0.0, strict=True)((0.0,)) == "every value must be > 0, got 0"
    assert at_least(-90.0)((-15.0, 15.0)) is None
    with pytest.raises(ConfigError, match="^w: expected a non-empty string$"):
        get_str("w", "", nonempty=True)
    assert coerce("w", ("floats", 3), [1, 2, 3]) == (1.0, 2.0, 3.0)
    assert ordered((2.0, 2.0)) is None and ordered((3.0, 2.0)) == "low 3 is above high 2"
    cap = WordOr("cap", "int")                          # [pass] max_iterations = "cap" or a number
    assert coerce("w", cap, "cap") == "cap" and coerce("w", cap, 40) == 40
    with pytest.raises(ConfigError, match="^w: expected \"cap\" or an integer, got 'lots'$"):
        coerce("w", cap, "lots")
    with pytest.raises(ConfigError, match="^w: expected an integer, got 2.5$"):
        coerce("w", cap, 2.5)


def test_check_names_suggests_or_lists():
    with pytest.raises(ConfigError, match=r"^c.toml: unknown table \[weather\]$"):
        check_names(["plant", "weather"], ["plant", "pass"], lambda k: f"c.toml: unknown table [{k}]")
    with pytest.raises(ConfigError, match=r"\(did you mean 'pass'\?\)$"):
        check_names(["pas"], ["plant", "pass"], lambda k: f"c.toml: unknown table [{k}]")


def test_read_toml_errors(tmp_path):
    with pytest.raises(ConfigError, match="^x.toml: campaign file not found$"):
        read_toml(tmp_path / "nope.toml", "x.toml", "campaign file")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = [1,\n")
    with pytest.raises(ConfigError, match=r"^.*bad.toml: not valid TOML: "):
        read_toml(bad)
    bad.write_bytes(b"\xff\xfe")
    with pytest.raises(ConfigError, match="not valid TOML"):
        read_toml(bad)


def test_schema_version_and_retire_are_generic():
    assert schema_version({}, 3, "f") == 1 and schema_version({"schema": 3}, 3, "f") == 3
    notes = []
    raw = {"flight": {"old": 2, "keep": 1}, "top": 5}
    out = retire(raw, [Retired("flight", "old", 2, "new", "renamed", convert=lambda v: v * 10)], 1, "f", notes.append)
    assert out == {"flight": {"new": 20, "keep": 1}, "top": 5} and raw["flight"] == {"old": 2, "keep": 1}
    assert notes == ["f: flight.old: retired in schema 2, read as flight.new: renamed"]
    assert retire(raw, [Retired("flight", "old", 2, "new", "renamed")], 2, "f", notes.append) == raw


# --------------------------------------------------------------------------- progress

def test_progress_is_silent_by_default(capsys):
    with progress.stage("work", total=3):
        for _ in range(3):
            progress.tick()
    progress.tick()                                     # outside any stage: harmless
    assert capsys.readouterr() == ("", "")


def test_progress_draws_bars_only_on_a_terminal():
    pipe = io.StringIO()
    with progress.on_terminal(pipe) as shown:           # StringIO is not a terminal
        with progress.stage("condense"):
            progress.tick()
    assert shown is False and pipe.getvalue() == ""
    term = io.StringIO()
    with progress.on_terminal(term, force=True) as shown:
        with progress.stage("tune", total=4):
            with progress.stage("inner"):
                time.sleep(0.6)                         # the timer redraws a stage that never ticks
            time.sleep(0.25)                            # past tqdm's minimum redraw interval
            progress.tick(3)
    assert shown is True
    text = term.getvalue()
    assert "mpcgen: tune:   0%" in text and "3/4" in text and "mpcgen: inner: 00:00" in text
    assert text.count("mpcgen: inner") >= 2, text
    with progress.stage("after"):                       # the previous (quiet) reporter is back
        pass
    assert term.getvalue() == text


def _generate_args(tmp_path: Path) -> list[str]:
    from codegen.robot import default_robot_path  # noqa: PLC0415
    robot = tmp_path / "fast.toml"
    robot.write_text(default_robot_path().read_text().replace('rho = "auto"', "rho = [0.1, 30.0]")
                     .replace("horizon = 20 ", "horizon = 3 "))
    return [sys.executable, "-m", "codegen.cli", "generate", "--robot", str(robot), "--out", str(tmp_path / "out")]


def test_generate_in_a_pipe_prints_no_progress(tmp_path):
    done = subprocess.run(_generate_args(tmp_path), capture_output=True, text=True)
    assert done.returncode == 0, done
    assert done.stderr == "" and done.stdout.startswith("mpcgen: wrote ")


def test_generate_on_a_terminal_shows_its_stages(tmp_path):
    """stderr on a pseudo-terminal: each stage's bar is drawn (and erased when it ends)."""
    leader, follower = pty.openpty()
    proc = subprocess.Popen(_generate_args(tmp_path), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=follower)
    os.close(follower)
    seen = b""
    while True:
        ready, _, _ = select.select([leader], [], [], 60)
        if not ready:
            break
        try:
            chunk = os.read(leader, 4096)
        except OSError:                                  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    proc.wait(timeout=120)
    os.close(leader)
    assert proc.returncode == 0
    for name in (b"mpcgen: condense", b"mpcgen: tune", b"mpcgen: factorise", b"mpcgen: render"):
        assert name in seen, (name, seen[:500])
