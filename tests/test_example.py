"""The generated <prefix>_example.c as an integrator first meets it: built strictly (C99 under gcc
and clang, the example as C++ against the C solver), run on the host, cross-built for the
Cortex-M4F; the command it prints is checked against the problem's bounds and against the same
solve through cffi.  Also what the generated headers promise: the bound macros, -ffast-math
refused, mpc.mk without -Werror."""
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from codegen.render import GenerateOptions, generate
from codegen.targets import get_target

WARN = ["-Wall", "-Wextra", "-Werror", "-pedantic"]
C99 = ["-std=c99", *WARN, "-O2"]
CXX = ["-x", "c++", "-std=c++11", *WARN, "-O2"]
LINE = re.compile(r"^status (-?\d+) iterations (\d+) u((?: \S+)+)$")


def _tool(name):
    """The tool's path; a missing one skips locally but fails in CI (.ci/run installs it)."""
    path = shutil.which(name)
    if path is None:
        if os.environ.get("CI"):
            pytest.fail(f"{name} not installed: CI installs it (.ci/run)")
        pytest.skip(f"{name} not installed")
    return path


def _run(cmd):
    done = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    assert done.returncode == 0, f"{' '.join(map(str, cmd))}\n{done.stdout}{done.stderr}"
    return done


def _objects(cc, folder, prefix, tmp_path, flags=C99):
    """The solver's two C files compiled as C (what an integrator links)."""
    objs = []
    for name in (f"{prefix}_solver.c", f"{prefix}_data.c"):
        obj = tmp_path / f"{cc.rsplit('/', 1)[-1]}_{name}.o"
        _run([cc, *flags, "-I", folder, "-c", folder / name, "-o", obj])
        objs.append(obj)
    return objs


def _printed_command(stdout, prob):
    """Parse the example's one line; check the status and that the command lies in the bounds."""
    lines = stdout.strip().splitlines()
    assert len(lines) == 1, stdout
    m = LINE.match(lines[0])
    assert m, lines[0]
    status, iterations = int(m.group(1)), int(m.group(2))
    u = np.array([float(v) for v in m.group(3).split()])
    assert status == 0 and iterations >= 0           # MPC_SOLVED on this easy state
    assert u.shape == (prob.nu,) and np.all(np.isfinite(u))
    lo, hi = prob.u_min + prob.u_trim, prob.u_max + prob.u_trim
    assert np.all(u >= lo) and np.all(u <= hi), (u, lo, hi)
    return u


def _example_state(prob):
    """The state the example solves for (its comment): trim, first state + 0.1 of its upper bound."""
    x0 = prob.x_trim.copy()
    x0[0] += 0.1 * prob.x_max[0]
    return x0, np.tile(prob.x_trim, (prob.horizon, 1))


@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_example_builds_strictly_and_prints_the_solvers_command(cc, generated, solver, prob, tmp_path):
    path = _tool(cc)
    folder = generated.out_dir
    exe = tmp_path / "example"
    _run([path, *C99, "-I", folder, folder / "mpc_example.c", *_objects(path, folder, "mpc", tmp_path), "-o", exe])
    u = _printed_command(_run([exe]).stdout, prob)
    # the very solve, through cffi: equal to the 9 printed digits
    solver.reset()
    x0, ref = _example_state(prob)
    u_c, info = solver.solve(x0, ref)
    assert info.status_name == "solved"
    assert np.allclose(u, u_c, rtol=2e-9, atol=1e-12)


def test_example_as_cxx_links_against_the_c_solver(generated_float, prob, tmp_path):
    """extern "C" in the headers: C++ code calls the C-compiled solver (float build)."""
    gxx, gcc = _tool("g++"), _tool("gcc")
    folder = generated_float.out_dir
    obj = tmp_path / "example_cxx.o"
    _run([gxx, *CXX, "-I", folder, "-c", folder / "mpc_example.c", "-o", obj])
    exe = tmp_path / "example_cxx"
    _run([gxx, obj, *_objects(gcc, folder, "mpc", tmp_path), "-o", exe])
    u = _printed_command(_run([exe]).stdout, prob)
    assert np.all(np.isfinite(u))


def test_example_with_another_prefix(config, prob, tmp_path):
    """The example is <prefix>_example.c and uses only that prefix's names."""
    g = generate(config, tmp_path / "att", GenerateOptions(prefix="att", float_type="float"))
    text = (g.out_dir / "att_example.c").read_text()
    assert not re.search(r"\bmpc_|\bMPC_", text)
    exe = tmp_path / "att_example"
    gcc = _tool("gcc")
    _run([gcc, *C99, "-I", g.out_dir, g.out_dir / "att_example.c", *_objects(gcc, g.out_dir, "att", tmp_path),
          "-o", exe])
    _printed_command(_run([exe]).stdout, prob)


def test_example_cross_compiles_and_links_for_the_m4f(config, prob, tmp_path):
    """arm-none-eabi-gcc with the target's flags, strict C99 (and the example as C++), linked
    against newlib with nosys.specs: every symbol resolves for the board."""
    cc, cxx = _tool("arm-none-eabi-gcc"), _tool("arm-none-eabi-g++")
    target = get_target("cortex-m4f")
    g = generate(config, tmp_path / "m4f", GenerateOptions(target="cortex-m4f"))
    folder = g.out_dir
    assert "typedef float mpc_float;" in (folder / "mpc_config.h").read_text()
    flags = [*C99, *target.cflags]
    objs = _objects(cc, folder, "mpc", tmp_path, flags)
    example_c = tmp_path / "example_m4f.o"
    _run([cc, *flags, "-I", folder, "-c", folder / "mpc_example.c", "-o", example_c])
    example_cxx = tmp_path / "example_m4f_cxx.o"
    _run([cxx, *CXX, *target.cflags, "-I", folder, "-c", folder / "mpc_example.c", "-o", example_cxx])
    for main_obj in (example_c, example_cxx):       # the C++ main needs no C++ runtime: gcc links it
        elf = tmp_path / (main_obj.stem + ".elf")
        _run([cc, *target.cflags, "--specs=nosys.specs", main_obj, *objs, "-o", elf])
        header = _run(["arm-none-eabi-readelf", "-h", "-A", elf]).stdout
        assert "ARM" in header and "Tag_ABI_VFP_args: VFP registers" in header   # hard-float ABI


def test_bound_macros_are_the_problems_bounds(generated, generated_float, prob):
    for g in (generated, generated_float):
        text = (g.out_dir / "mpc_config.h").read_text()
        for name, want in (("U_LO_ABS", prob.u_min + prob.u_trim), ("U_HI_ABS", prob.u_max + prob.u_trim),
                           ("U_TRIM", prob.u_trim)):
            m = re.search(rf"^#define MPC_{name} \{{([^}}]*)\}}$", text, flags=re.M)
            assert m, name
            got = np.array([float(v.strip().rstrip("f")) for v in m.group(1).split(",")])
            dtype = np.float64 if g.double else np.float32
            assert np.array_equal(got.astype(dtype), want.astype(dtype)), (name, got, want)


@pytest.mark.parametrize("flag", ["-ffast-math", "-ffinite-math-only"])
def test_solver_refuses_fast_math(generated, tmp_path, flag):
    for cc in ("gcc", "clang"):
        done = subprocess.run([_tool(cc), "-std=c99", "-O2", flag, "-I", str(generated.out_dir), "-c",
                               str(generated.out_dir / "mpc_solver.c"), "-o", str(tmp_path / "s.o")],
                              capture_output=True, text=True)
        assert done.returncode != 0 and "needs IEEE floating point" in done.stderr, done.stderr


def test_makefile_fragment_warns_without_werror(generated, tmp_path):
    """mpc.mk is the integrator's: warnings on, -Werror off; building with it works."""
    mk = (generated.out_dir / "mpc.mk").read_text()
    cflags = re.search(r"^MPC_CFLAGS := (.*)$", mk, flags=re.M).group(1).split()
    assert "-Werror" not in cflags and {"-std=c99", "-Wall", "-Wextra", "-pedantic"} <= set(cflags)
    (tmp_path / "Makefile").write_text(
        f"include {generated.out_dir}/mpc.mk\n"
        "example: $(MPC_EXAMPLE) $(MPC_SRCS)\n\t$(MPC_CC) $(MPC_CFLAGS) $(MPC_INC) $^ -o $@\n")
    _run(["make", "-s", "-C", tmp_path, "example"])
    assert _run([tmp_path / "example"]).stdout.startswith("status 0 ")
