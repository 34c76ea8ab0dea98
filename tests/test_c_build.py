"""The generated C as C: strict warnings, no heap, prefixes that link together, byte-exact
regeneration, and a solver for other dimensions checked against OSQP."""
import filecmp
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from codegen.admm import AdmmSettings, RiccatiFactor, build_admm_data, rho_ladder
from codegen.admm_batch import exact_solve_b, riccati_solve_b
from codegen.condense import build_problem, condense
from codegen.render import GenerateOptions, generate, write_solver
from codegen.tune import row_rho
from codegen.targets import get_target
from firmware_sim.sil.build import CompiledSolver
from firmware_sim.sil.loop import OsqpOracle
from codegen.tune import sample_instances

ROOT = Path(__file__).resolve().parent.parent
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
COMPILERS = ("gcc", "clang")


def _require(cc):
    """A missing compiler is a visible skip locally and a failure in CI (CI=true; .ci/run installs clang)."""
    if shutil.which(cc) is None:
        if os.environ.get("CI"):
            pytest.fail(f"{cc} not installed, but CI installs it (.ci/run)")
        pytest.skip(f"{cc} not installed")


def _compile(cc, src, obj, include):
    subprocess.run([cc, *STRICT, "-I", str(include), "-c", str(src), "-o", str(obj)], check=True,
                   capture_output=True, text=True)


@pytest.mark.parametrize("cc", COMPILERS)
@pytest.mark.parametrize("which", ["generated", "generated_float"])
def test_compiles_warning_free_and_without_heap(request, cc, which, tmp_path):
    _require(cc)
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


def _c_arrays(path):
    """Every `const mpc_float mpc_NAME[...] = {...};` of a generated data file, as float64 arrays."""
    text = path.read_text()
    found = re.findall(r"^const mpc_float mpc_(\w+)\[[^]]*\] = \{\n(.*?)\n\};", text, flags=re.M | re.S)
    return {name: np.array([float(v.rstrip("f")) for v in body.replace("\n", " ").split(",") if v.strip()])
            for name, body in found}


def test_data_is_const_and_carries_the_factorisation(generated, qp, prob, rng, tmp_path):
    """The data file's arrays land in read-only memory, hold exactly the storage the README states,
    and are a correct factorisation: Riccati solves run on the arrays parsed back from the C text
    equal dense solves of K = P + sigma I + C' diag(rho) C (every rho level) and of P (exact path).
    Catches a transposed or mis-ordered array, a lost level, a dense matrix stored instead, or a
    table moved out of flash."""
    folder, s = generated.out_dir, generated.data.settings
    obj = tmp_path / "data.o"
    _compile("gcc", folder / "mpc_data.c", obj, folder)
    table = subprocess.run(["nm", "-S", str(obj)], check=True, capture_output=True, text=True).stdout
    kinds = {line.split()[-1]: line.split()[2] for line in table.splitlines() if len(line.split()) == 4}
    arrays = _c_arrays(folder / "mpc_data.c")
    assert set(kinds) == {f"mpc_{n}" for n in arrays} == {f"mpc_{n}" for n in _data_names(generated)}
    assert set(kinds.values()) == {"R"}, kinds                       # .rodata: flash on an MCU
    nx, nu, H, L = prob.nx, prob.nu, prob.horizon, s.rho_levels
    # the storage formula of README ("The C API"): per rho level H (nu nx + nu^2) numbers, the exact
    # factor H (2 nu nx + nx^2), the model and weights 4 nx^2 + 2 nx nu + nu^2, and vectors
    stored = sum(a.size for a in arrays.values())
    # with [estimator]: the Kalman gain nx (nx + nd), Ed', the torque map nx nd, the target maps
    # (least-norm nd nu; the box least squares' W T and T nd nu each, H nu^2, eps W^-1 nd^2), the
    # estimate's box nd and the innovation weight S^-1 nx^2 that scores the delay band's observers
    # (README, "Offset-free")
    nd = 3 if "est_L_T" in arrays else 0
    estimator = (nx * (nx + nd) + 2 * nd * nx + 3 * nd * nu + nu * nu + nd + nd * nd + nx * nx) if nd else 0
    # with the polish: its free tail's cost-to-go H nx^2 (README, "The C API"); the ladder's G^-1
    # as its lower triangle, nu (nu + 1) / 2 per stage and level
    polish_tail = H * nx * nx if s.polish is not None else 0
    assert stored == (L * H * (nu * nx + nu * (nu + 1) // 2) + H * (2 * nu * nx + nx * nx) + 4 * nx * nx + 2 * nx * nu
                      + nu * nu + (3 + 3 * L) * nx + (6 + 2 * L) * nu) + estimator + polish_tail
    assert stored < prob.n * prob.n                                  # never a dense n x n matrix
    A, B = arrays["A"].reshape(nx, nx), arrays["B"].reshape(nx, nu)
    assert np.array_equal(A, prob.A) and np.array_equal(B, prob.B)
    assert np.array_equal(arrays["A_T"].reshape(nx, nx), A.T) and np.array_equal(arrays["B_T"].reshape(nu, nx), B.T)

    il = np.tril_indices(nu)

    def factor(prefix, level=0):
        k = arrays[f"K_{prefix}"].reshape(-1, H, nu, nx)[level]
        gi = None
        if prefix == "admm":       # unpack the lower triangle, mirrored
            low = np.zeros((H, nu, nu))
            low[:, il[0], il[1]] = arrays["Ginv_admm"].reshape(L, H, -1)[level]
            gi = low + np.swapaxes(np.tril(low, -1), 1, 2)
        acl = arrays["Acl_exact"].reshape(H, nx, nx) if prefix == "exact" else None
        lbt = arrays["LbT_exact"].reshape(H, nx, nu) if prefix == "exact" else None
        return RiccatiFactor(K=k, Ginv=gi, Acl=acl, LbT=lbt)

    g, h = rng.normal(size=(H, nu)), rng.normal(size=(H, nx))
    rhs = g.ravel() + qp.Gamma.T @ h.ravel()
    for level, f in enumerate(rho_ladder(s)):
        assert np.allclose(arrays["rho_x"].reshape(L, nx)[level], row_rho(prob, s, f)[prob.n:prob.n + nx], rtol=1e-15)
        rho = np.concatenate([np.tile(arrays["rho_u"].reshape(L, nu)[level], H), np.tile(arrays["rho_x"].reshape(L, nx)[level], H)])
        K = qp.P + s.sigma * np.eye(prob.n) + qp.C.T @ (rho[:, None] * qp.C)
        f_admm = factor("admm", level)
        U = riccati_solve_b(f_admm.K[None], f_admm.Ginv[None], np.zeros(1, dtype=int), A, B, g[None], h[None])[0][0]
        dense = np.linalg.solve(K, rhs)
        assert np.abs(U.ravel() - dense).max() < 1e-9 * np.abs(dense).max(), level
    U = exact_solve_b(factor("exact"), A, B, h[None])[0][0]
    dense = np.linalg.solve(qp.P, qp.Gamma.T @ h.ravel())
    assert np.abs(U.ravel() - dense).max() < 1e-9 * np.abs(dense).max()
    if s.polish is not None:
        # V_tail[k]: X_k's unconstrained cost-to-go from the stages above, by the textbook Riccati
        # recursion S = W + A'SA - A'SB (2N + B'SB)^-1 B'SA from the parsed weights
        W2, L2, R2 = (arrays[n].reshape(-1, nx if n != "input2" else nu) for n in ("stage2", "terminal2", "input2"))
        V = arrays["V_tail"].reshape(H, nx, nx)
        assert np.array_equal(V[H - 1], np.zeros((nx, nx))) and H > 1
        S = L2
        for k in range(H - 1, 0, -1):
            want = A.T @ S @ A - A.T @ S @ B @ np.linalg.solve(R2 + B.T @ S @ B, B.T @ S @ A)
            assert np.abs(V[k - 1] - want).max() < 1e-9 * np.abs(want).max(), k
            S = W2 + want


def test_null_arguments_are_invalid_input_and_never_written(solver, prob):
    """NULL x0, ref or u: MPC_INVALID_INPUT, no iteration, the safe sequence; NULL info is allowed."""
    ffi, lib = solver.ffi, solver.lib
    x0 = ffi.new("mpc_float[]", list(prob.x_trim))
    ref = ffi.new("mpc_float[]", list(np.tile(prob.x_trim, prob.horizon)))
    for which in range(3):
        u = ffi.new("mpc_float[]", [-1.0] * prob.nu)
        info = ffi.new("mpc_info *")
        args = [x0, ref, u]
        args[which] = ffi.NULL
        assert lib.mpc_solve(*args, info) == 2 and info.status == 2 and info.iterations == 0
        assert np.array_equal(solver.input_sequence(), np.tile(prob.u_trim, (prob.horizon, 1)))
        if which != 2:
            assert np.array_equal(list(u), prob.u_trim)
        assert lib.mpc_solve_trace(*args, ffi.NULL, ffi.NULL, 0) == 2        # and info NULL too
    u = ffi.new("mpc_float[]", prob.nu)
    assert lib.mpc_solve(x0, ref, u, ffi.NULL) == 0                        # NULL info: solves
    assert np.allclose(list(u), prob.u_trim, atol=1e-9)                     # at trim: the trim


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
