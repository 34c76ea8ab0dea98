"""The polish's multiplier refinement (codegen/polish.py, templates/mpc_polish_check.c.j2):
conjugate gradients on the active rows' multipliers, on X recomputed by a compensated recursion.
Oracles: OSQP at eps 1e-12 (its own polishing) on the hard condensed QP, and ΓU in exact rational arithmetic."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from codegen.condense import condense
from dataclasses import replace

from codegen.polish import POLISH_PASSES, POLISH_SCHUR_PASSES, forced_response, polish
from codegen.render import GenerateOptions, build, generate
from codegen.robot import load_robot
from codegen.tune import sample_instances
from firmware_sim.sil.build import CompiledSolver
from test_polish import _osqp_exact, _pieces

HEAVY = Path(__file__).parent / "robots" / "heavy_saw.toml"


@pytest.fixture(scope="module")
def heavy10():
    return load_robot(HEAVY).replace("mpc", horizon=10)


def test_forced_response_is_rounded_once(prob):
    """X = ΓU by the compensated recursion is X to within one ulp where the products A x, B u are
    exact (the model's sparsity, A's off-diagonal entries a power of two, B on a 2^-50 grid,
    integer inputs; oracle: the recursion in exact rational arithmetic), on a horizon of 200,
    where the plain recursion x+ = A x + B u drifts by tens of ulps: a TwoSum that lost its error
    term, or a low part not carried to the next stage, would be caught."""
    from fractions import Fraction
    rng = np.random.default_rng(5)
    H, nx, nu = 200, prob.nx, prob.nu
    A = np.where((prob.A != 0) & (prob.A != 1), 2.0 ** -7, prob.A)
    B = np.round(prob.B * 2.0 ** 50) / 2.0 ** 50          # B u exact (43 + 6 bits); the sums are not
    U = rng.integers(-50, 51, size=(2, H, nu)).astype(float)
    exact = np.empty((2, H, nx))
    plain = np.empty((2, H, nx))
    for b in range(2):
        x, xp = [Fraction(0)] * nx, np.zeros(nx)
        for k in range(H):
            x = [sum((Fraction(A[i, j]) * x[j] for j in range(nx)), Fraction(0))
                 + sum((Fraction(B[i, j]) * Fraction(U[b, k, j]) for j in range(nu)), Fraction(0)) for i in range(nx)]
            xp = A @ xp + B @ U[b, k]
            exact[b, k], plain[b, k] = [float(v) for v in x], xp
    ulp = np.spacing(np.abs(exact))
    assert (np.abs(forced_response(A, B, U) - exact) <= ulp).all()
    assert (np.abs(plain - exact) / ulp).max() > 10.0


def test_cg_refines_multipliers_the_al_step_leaves(heavy10):
    """heavy_saw H = 10 with float32's polish constants (ρ_p = 3e-4 of the largest weight), in
    the float64 twin: five roll-rate rows active at stages 5-9, whose Schur complement has an
    eigenvalue near 1e-6.  From the right classes and multipliers 10 % off, the augmented-Lagrangian
    step alone does not pass the check in 16 passes (measured before the CG: the answer 5e-3 N off);
    the CG within POLISH_PASSES passes it, the answer within the float32 bar's half (5e-3 N).  With
    the host's passes (S measured, Newton steps: X(λ) is affine, so in float64 the measured S is
    exact and one Newton step from the base lands on the optimum): the base, five probes and the
    Newton iterate, 7 passes, the answer OSQP's to 1e-8 N.  A wrong column of S (sign, scale, the
    symmetrisation) or a correction solve that is not the homogeneous problem's would need more
    Newton steps or miss the optimum."""
    prob, data, *_ = build(heavy10, GenerateOptions(float_type="float"))
    s = data.settings.polish
    qp = condense(prob)
    H, nu, nx, n = prob.horizon, prob.nu, prob.nx, prob.n
    inst = sample_instances(prob, 2, 0)[1]
    q, lo, hi = qp.vectors(inst.x0, inst.ref)
    U_ref, y = _osqp_exact(qp, q, lo, hi)
    assert int((np.abs(y[n:]) > 1e-6).sum()) == 5
    z = np.clip(qp.C @ U_ref, lo, hi)
    W, c, lo_u, hi_u, lo_x, hi_x = _pieces(data, inst)
    b1 = lambda a: a[None]   # noqa: E731 -- a batch of one
    assert s.cg and s.passes == POLISH_PASSES + POLISH_SCHUR_PASSES
    for settings, passes, tol in ((replace(s, passes=POLISH_PASSES), None, 5e-3), (s, 7, 1e-8)):
        r = polish(prob.A, prob.B, W, data.input2, b1(c), b1(lo_u), b1(hi_u), b1(lo_x), b1(hi_x),
                   data.settings.soft_weight, b1(z[:n].reshape(H, nu)), b1(z[n:].reshape(H, nx)),
                   b1(y[:n].reshape(H, nu)), b1(1.1 * y[n:].reshape(H, nx)), settings, float(np.abs(q).max()),
                   tail=data.exact)
        assert r.ok[0]
        assert passes is None or r.passes[0] == passes
        assert np.abs(r.U[0].ravel() - U_ref).max() <= tol


def test_float32_solves_what_used_to_cap(heavy10, tmp_path):
    """The generated float32 C on heavy_saw H = 10: samples that ran to the 2000-iteration cap
    before the CG (seed 0 #114, seed 33 #22: the polish never passed its check) are `solved`,
    each the hard QP's optimum within 5e-3 N."""
    _assert_float32_solves_exactly(heavy10, tmp_path, ((0, 114), (33, 22)))


def _assert_float32_solves_exactly(config, tmp_path, cases, tol=5e-3):
    """The generated float32 C calls each check sample (seed, index) `solved`, within ``tol`` N of
    the hard QP's optimum (OSQP)."""
    g = generate(config, tmp_path / "mpc", GenerateOptions(float_type="float"))
    c = CompiledSolver(g.out_dir)
    prob = g.data.prob
    qp = condense(prob)
    for seed, index in cases:
        inst = sample_instances(prob, index + 1, seed)[index]
        c.reset()
        _, info = c.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)
        exact = _osqp_exact(qp, *qp.vectors(inst.x0, inst.ref))
        assert info.status_name == "solved", (seed, index, info.iterations)
        U = c.input_sequence().ravel() - np.tile(prob.u_trim, prob.horizon)
        assert np.abs(U - exact[0]).max() <= tol, (seed, index)


@pytest.mark.parametrize("horizon, cases", [(10, ((0, 1), (33, 113))), (20, ((33, 113), (33, 175)))])
def test_float32_solves_the_last_capped_samples(horizon, cases, tmp_path):
    """The generated float32 C on heavy_saw: the last check samples that ran to the cap with the CG
    (issue 10: H = 10 seed 0 #1 and seed 33 #113, H = 20 seed 33 #113 and #175; on H = 10 #1 five
    active rate rows, S's eigenvalues 7.9e-4 and 5e-7..5e-6, the CG stalling at a mismatch of 1e-5
    on float32's noise) are `solved`, each the hard QP's optimum within the float32 bar's half
    (5e-3 N; measured 2e-4 N).  Would catch the CG's stall coming back (a correction solve that
    is not affine in dl, S measured wrong, the passes for the probes gone)."""
    _assert_float32_solves_exactly(load_robot(HEAVY).replace("mpc", horizon=horizon), tmp_path, cases)


def test_float32_fixed_input_sign_not_at_the_state_rows_scale(generated_float, solver_float):
    """Default robot, float32, states at the full bounds (seed 0, #27): one active state row whose
    multiplier is 8.8e3 and an input OSQP keeps 0.077 N above its bound.  The CG reaches that
    multiplier at once; a fixed input's sign tested at 25 FLT_EPSILON × 8.8e3 accepted the input at
    its bound, `solved` 7.7e-2 N off.  At the input multipliers' own scale the check refuses it: the
    answer is either not `solved` or the optimum within 5e-3 N."""
    c, prob = solver_float, generated_float.data.prob
    qp = condense(prob)
    inst = sample_instances(prob, 28, 0, state_range=1.0)[27]
    c.reset()
    _, info = c.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)
    exact = _osqp_exact(qp, *qp.vectors(inst.x0, inst.ref))
    assert exact is not None
    U = c.input_sequence().ravel() - np.tile(prob.u_trim, prob.horizon)
    assert info.status_name != "solved" or np.abs(U - exact[0]).max() <= 5e-3
