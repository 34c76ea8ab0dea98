"""The generated C as C: strict warnings, no heap, prefixes that link together, byte-exact
regeneration, and a solver for other dimensions checked against OSQP."""
import filecmp
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from codegen.admm import AdmmSettings, build_admm_data
from codegen.condense import build_problem, condense
from codegen.render import GenerateOptions, generate, write_solver
from codegen.targets import get_target
from firmware_sim.sil.build import CompiledSolver
from firmware_sim.sil.loop import OsqpOracle
from codegen.tune import sample_instances

ROOT = Path(__file__).resolve().parent.parent
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
COMPILERS = [cc for cc in ("gcc", "clang") if shutil.which(cc)]


def _compile(cc, src, obj, include):
    subprocess.run([cc, *STRICT, "-I", str(include), "-c", str(src), "-o", str(obj)], check=True,
                   capture_output=True, text=True)


@pytest.mark.parametrize("cc", COMPILERS)
@pytest.mark.parametrize("which", ["generated", "generated_float"])
def test_compiles_warning_free_and_without_heap(request, cc, which, tmp_path):
    g = request.getfixturevalue(which)
    for name in ("mpc_solver.c", "mpc_data.c"):
        obj = tmp_path / (name + ".o")
        _compile(cc, g.out_dir / name, obj, g.out_dir)
        symbols = subprocess.run(["nm", str(obj)], check=True, capture_output=True, text=True).stdout
        undefined = {line.split()[-1] for line in symbols.splitlines() if " U " in line}
        assert not undefined & {"malloc", "calloc", "realloc", "free", "printf", "fprintf"}, undefined
        # nothing but the solver's own data and compiler-emitted memory moves
        assert undefined <= {f"mpc_{a}" for a in _data_names(g)} | {"memcpy", "memmove", "memset"}, undefined


def _data_names(g):
    header = (g.out_dir / "mpc_data.h").read_text()
    return re.findall(r"^extern const mpc_float mpc_(\w+)\[", header, flags=re.M)


def test_data_is_const_and_structure_not_zeros(generated):
    header = (generated.out_dir / "mpc_data.h").read_text()
    assert all("const" in line for line in header.splitlines() if line.startswith("extern"))
    data = (generated.out_dir / "mpc_data.c").read_text()
    # no dense P, K^-1 or Gamma: the largest array is the per-level Riccati gains
    assert "Gamma" not in data and "Kinv" not in data


def test_two_prefixes_link_into_one_program(config, tmp_path):
    a = generate(config, tmp_path / "a", GenerateOptions(prefix="roll"))
    b = generate(config.replace("mpc", horizon=10), tmp_path / "b", GenerateOptions(prefix="yawctl", float_type="float"))
    main = tmp_path / "main.c"
    main.write_text("""
#include <stdio.h>
#include "roll_solver.h"
#include "yawctl_solver.h"
int main(void) {
    roll_float xa[ROLL_NX] = {0.1, 0, 0, 0, 0, 0}, ra[ROLL_NXH] = {0}, ua[ROLL_NU];
    yawctl_float xb[YAWCTL_NX] = {0.1f, 0, 0, 0, 0, 0}, rb[YAWCTL_NXH] = {0}, ub[YAWCTL_NU];
    roll_info ia; yawctl_info ib;
    int sa = roll_solve(xa, ra, ua, &ia);
    int sb = yawctl_solve(xb, rb, ub, &ib);
    printf("%d %d %d %d %.6f %.6f\\n", sa, sb, ROLL_H, YAWCTL_H, ua[0], (double)ub[0]);
    return sa == ROLL_SOLVED && sb == YAWCTL_SOLVED ? 0 : 1;
}
""")
    exe = tmp_path / "both"
    srcs = [main, a.out_dir / "roll_solver.c", a.out_dir / "roll_data.c", b.out_dir / "yawctl_solver.c", b.out_dir / "yawctl_data.c"]
    subprocess.run(["gcc", *STRICT, "-I", str(a.out_dir), "-I", str(b.out_dir), *map(str, srcs), "-o", str(exe)],
                   check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    sa, sb, ha, hb, ua, ub = out.stdout.split()
    assert (ha, hb) == ("20", "10")
    # a roll of +0.1 rad asks for a negative roll torque: rotors 3, 4 up, 1, 2 down
    assert float(ua) < 38.97 and float(ub) < 38.97


def test_regeneration_reproduces_committed_output_byte_for_byte(config, tmp_path):
    committed = ROOT / "generated_c" / "pruning_robot"
    out = tmp_path / "pruning_robot"
    generate(config, out)
    files = sorted(p.name for p in committed.iterdir())
    assert files == sorted(p.name for p in out.iterdir())
    match, mismatch, errors = filecmp.cmpfiles(committed, out, files, shallow=False)
    assert not mismatch and not errors, f"regenerate with `make regenerate`: {mismatch}"
    for name in files:
        text = (out / name).read_text()
        assert str(tmp_path) not in text and str(ROOT) not in text   # no absolute paths


def test_other_dimensions_double_integrator(tmp_path):
    """2 states, 1 input: a different size everywhere, checked against OSQP."""
    ts = 0.1
    A = np.array([[1.0, ts], [0.0, 1.0]])
    B = np.array([[0.5 * ts ** 2], [ts]])
    prob = build_problem(A, B, np.diag([10.0, 1.0]), np.array([[0.1]]), horizon=15, ts=ts,
                         x_min=[-1.0, -0.5], x_max=[1.0, 0.5], u_min=[-0.3], u_max=[0.3])
    settings = AdmmSettings(rho_input=0.1, rho_state=1.0, eps_abs=1e-7, eps_rel=1e-7, max_iter=5000, soft_weight=1e4)
    data = build_admm_data(prob, settings)
    g = write_solver(tmp_path / "di", data, get_target("host"), True, "di", ("fixed for the test",),
                     robot_name="double_integrator", source_name="test")
    for name in ("di_solver.c", "di_data.c"):
        _compile("gcc", g.out_dir / name, tmp_path / (name + ".o"), g.out_dir)
    solver = CompiledSolver(g.out_dir)
    assert (solver.nx, solver.nu, solver.horizon) == (2, 1, 15)
    oracle = OsqpOracle(condense(prob), eps=1e-10)
    active = 0
    for inst in sample_instances(prob, 20, seed=4):
        x0 = inst.x0 * 1.8                       # within 90 % of the bounds: bounds bite
        solver.reset()
        _, info = solver.solve(x0, inst.ref)
        U_star, status, y = oracle.solve(x0, inst.ref)
        assert status == "solved" and info.status_name == "solved"
        active += np.abs(y).max() > 1e-6
        assert np.abs(solver.input_sequence() - U_star).max() < 1e-4
    assert active >= 5
