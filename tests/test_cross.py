"""Cross-compilation (`make cross`): the Cortex-M7 build end to end with its size report and
bound check, the call-graph stack analysis and the `nm -u` check on code built for the
purpose, and the one-line messages for a missing toolchain or a non-Cortex-M target."""
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from firmware_sim.pil import PilError
from firmware_sim.pil.cross import (ALLOWED_UNDEFINED, TOOLCHAIN_PACKAGES, check_toolchain, code_call_graph,
                                    main as cross_main, read_call_graph, undefined_symbols, worst_stack)

REPO = Path(__file__).resolve().parent.parent
M4F = ["-O2", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]


@pytest.fixture(scope="module")
def fast_robot(tmp_path_factory, generated):
    """The default robot file with rho fixed to what the host generation chose (no re-tuning)."""
    from codegen.robot import default_robot_path
    s = generated.data.settings
    path = tmp_path_factory.mktemp("robot") / "robot.toml"
    path.write_text(re.sub(r"(?m)^rho\s*=.*$", f"rho = [{s.rho_input!r}, {s.rho_state!r}]",
                           default_robot_path().read_text()))
    return path


def test_cortex_m7_cross_build_reports_and_enforces_bounds(fast_robot, tmp_path, capsys):
    out = tmp_path / "m7"
    rc = cross_main(["--robot", str(fast_robot), "--target", "cortex-m7", "--out", str(out),
                     "--json", str(tmp_path / "size.json"), "--max-stack", "64"])
    captured = capsys.readouterr()
    assert rc == 1
    assert re.search(r"cross: FAILED: stack \d+ B exceeds the bound 64 B", captured.err)
    assert "size report: libmpc.a for cortex-m7 (double)" in captured.out
    # the solver was compiled as the generated mpc.mk says (strict C99, target flags), and the
    # project's own build adds -Werror (mpc.mk leaves it to the integrator)
    assert re.search(r"arm-none-eabi-gcc -std=c99 -Wall -Wextra -pedantic .*-mcpu=cortex-m7 .*-Werror .*mpc_solver\.c",
                     captured.out)
    assert (out / "build" / "libmpc.a").exists() and (out / "build" / "pil_firmware.elf").exists()
    report = json.loads((tmp_path / "size.json").read_text())
    assert report["float"] == "double" and report["bounds"]["stack_bytes"] == 64
    # within the default bounds (double on the M7 still fits the M4F's budget)
    assert report["flash_bytes"] <= 128 * 1024 and report["ram_bytes"] <= 32 * 1024
    assert 64 < report["stack_bytes"] <= 1024
    assert set(report["undefined_symbols"]) <= set(ALLOWED_UNDEFINED)
    assert report["flash_bytes"] == sum(report["sections"][k] for k in ("text", "rodata", "data", "other"))
    chain = report["stack_chain"]
    assert chain[0]["function"] == "mpc_solve" and sum(c["frame_bytes"] for c in chain) == report["stack_bytes"]


def _compile(tmp_path: Path, name: str, source: str) -> Path:
    src = tmp_path / f"{name}.c"
    src.write_text(source)
    obj = tmp_path / f"{name}.o"
    subprocess.run(["arm-none-eabi-gcc", *M4F, "-std=c99", "-fstack-usage", "-fcallgraph-info=su", "-c", str(src),
                    "-o", str(obj)], check=True, cwd=tmp_path)
    return obj


def _frames(su: Path) -> dict[str, int]:
    """-fstack-usage's own record, read independently of the .ci parser."""
    out = {}
    for line in su.read_text().splitlines():
        where, size, _ = line.split("\t")
        out[where.rsplit(":", 1)[-1].split(".")[0]] = int(size)
    return out


CHAIN = """
static volatile float sink;
__attribute__((noinline)) static void leaf(int n) { volatile float b[40]; b[n] = 1.0f; sink = b[n / 2]; }
__attribute__((noinline)) static void small(int n) { volatile float b[4]; b[n] = 2.0f; sink = b[0]; }
__attribute__((noinline)) static void middle(int n) { volatile float b[10]; b[n] = 3.0f; leaf(n); sink = b[1]; }
void entry(int n) { volatile float b[2]; b[n] = 0.0f; middle(n); small(n); sink = b[0]; }
"""


def test_stack_analysis_follows_the_deepest_chain(tmp_path):
    _compile(tmp_path, "chain", CHAIN)
    graph = read_call_graph([tmp_path / "chain.ci"])
    depth, chain = worst_stack(graph, "entry", {})
    f = _frames(tmp_path / "chain.su")
    assert [name for name, _ in chain] == ["entry", "middle", "leaf"]
    assert depth == f["entry"] + f["middle"] + f["leaf"] > f["entry"] + f["small"]


def test_stack_analysis_refuses_recursion_and_unknown_callees(tmp_path):
    _compile(tmp_path, "rec", "int down(int n) { volatile int b[8]; b[0] = n; return n ? down(n - 1) + b[0] : 0; }\n"
                              "extern void elsewhere(void);\nvoid calls_out(void) { elsewhere(); }\n")
    graph = read_call_graph([tmp_path / "rec.ci"])
    with pytest.raises(PilError, match="recursion"):
        worst_stack(graph, "down", {})
    with pytest.raises(PilError, match="elsewhere: called by the solver but its code is not in the firmware"):
        worst_stack(graph, "calls_out", {})
    # library code is sized from the firmware's disassembly when gcc has no record of it
    assert worst_stack(graph, "calls_out", {"elsewhere": (40, set())})[0] == _frames(tmp_path / "rec.su")["calls_out"] + 40


def test_code_call_graph_reads_frames_and_calls_from_the_code(tmp_path):
    """The disassembly reader (used for memcpy, memset, libgcc) against gcc's own records."""
    _compile(tmp_path, "chain", CHAIN)
    elf = tmp_path / "chain.elf"
    subprocess.run(["arm-none-eabi-gcc", *M4F, "-nostdlib", "-Wl,-e,entry", str(tmp_path / "chain.o"), "-o", str(elf)],
                   check=True)
    code = code_call_graph(elf)
    for name, frame in _frames(tmp_path / "chain.su").items():
        assert code[name][0] == frame, name
    assert code["entry"][1] == {"middle", "small"} and code["middle"][1] == {"leaf"} and code["leaf"][1] == set()


def test_nm_check_catches_heap_libc_and_software_float(tmp_path):
    _compile(tmp_path, "bad", "#include <stdlib.h>\n#include <string.h>\ndouble scale;\n"
                              "float *make(int n, float s, char *buf) { float *p = malloc(n * sizeof *p);\n"
                              "  memset(buf, 0, (unsigned)n); p[0] = (float)(s / scale); return p; }\n")
    lib = tmp_path / "libbad.a"
    subprocess.run(["arm-none-eabi-ar", "rcs", str(lib), str(tmp_path / "bad.o")], check=True)
    undefined, forbidden = undefined_symbols(lib)
    assert "memset" in undefined and "memset" not in forbidden
    assert "malloc" in forbidden and any(s.startswith("__aeabi_d") for s in forbidden)


def test_missing_toolchain_is_one_line_naming_the_packages(tmp_path, monkeypatch):
    empty = tmp_path / "empty-bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    with pytest.raises(PilError) as err:
        check_toolchain()
    assert str(err.value) == f"arm-none-eabi-gcc not found: install the Debian packages {TOOLCHAIN_PACKAGES}"
    # the make target says the same, before anything else runs
    for tool in ("make", "sh"):
        os.symlink(shutil.which(tool, path=os.defpath + ":/usr/bin:/bin"), empty / tool)
    proc = subprocess.run(["make", "-s", "-f", str(REPO / "mk" / "cross.mk"), "cross", "STAMP=", "BIN=/nonexistent",
                           f"OUT={tmp_path}", "TARGET=cortex-m4f"], capture_output=True, text=True,
                          env={"PATH": str(empty)})
    assert proc.returncode != 0
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    assert lines == ["make: arm-none-eabi-gcc not found: install the Debian packages gcc-arm-none-eabi "
                     "libnewlib-arm-none-eabi"]


def test_host_is_not_a_cross_target(tmp_path, capsys):
    assert cross_main(["--target", "host", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "cross: error: --target host: not a Cortex-M target board (no QEMU machine in targets.toml)"
    assert not (tmp_path / "x").exists()


def test_make_cross_runs_the_cross_module_with_the_bounds(tmp_path):
    proc = subprocess.run(["make", "-n", "-s", "cross", f"OUT={tmp_path}", "TARGET=cortex-m7", "CROSS_MAX_STACK=900"],
                          capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert re.search(rf"-m firmware_sim\.pil\.cross --target cortex-m7 --out {re.escape(str(tmp_path))}/cross/cortex-m7 "
                     r"--max-flash 131072 --max-ram 32768 --max-stack 900", proc.stdout)
