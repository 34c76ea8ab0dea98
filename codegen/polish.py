"""Exact solve on a guessed active set, checked (the numpy twin of the C's polish step).

ADMM converges slowly to the last digits but finds the active set early.  The polish takes the
active set an iterate suggests (OSQP's rule: a row is active when its z sits on a bound by less
than its multiplier says), solves the QP with those rows as equalities *exactly*, and accepts the
answer only if it satisfies the KKT conditions of the QP: every inactive row within its bounds,
every active row's multiplier of the right sign (and, for a soft state row, at most the penalty
weight w), the free inputs stationary.  An accepted answer is the QP's optimum to rounding, so
`solved` means the optimality conditions were checked in the user's units (N on the inputs, rad
on the states), not that a residual fell below a tolerance whose meaning in N depends on the
problem.

The QP (deviation form, see :mod:`codegen.admm`): inputs U (H×nu) within per-stage bounds
[lo_u, hi_u], predicted states X = ΓU (x_0 = 0) with stage weights W_k and linear terms c_k, input
weight R = 2N, soft state rows: w·dist(X, [lo_x, hi_x]) (an exact ℓ1 penalty).

Row classes: inputs free (0) / fixed at the upper (+1) or lower (−1) bound; state rows inactive
(0), active at the upper (+1) / lower (−1) bound, or violated above (+2) / below (−2), where the
soft penalty's multiplier is ±w and the row is free.  The equality-constrained problem is an LQ
problem solved by one Riccati recursion factorised online (O(H)): a fixed input is eliminated
exactly at its stage (its row of the gain is zero, its feed-forward the bound); an active state
row gets an augmented-Lagrangian term λ(x − b) + ρ_p/2 (x − b)², whose multiplier estimate
λ + ρ_p (x − b) is refined pass by pass.  When a pass fails the check, the classes are corrected as
a primal-dual active-set method does (a free input outside its bounds is fixed there, a fixed
input with a multiplier of the wrong sign is freed, a state row's class follows its position and
multiplier) and the next pass re-solves, up to ``passes`` times.

When a pass fails with the classes unchanged, only the active rows' multipliers are wrong.  With
the classes fixed, λ → X(λ) − b is affine with a symmetric positive definite matrix S (the active
rows' Schur complement), and the augmented-Lagrangian update λ += ρ_p (X − b) is a gradient step of
size ρ_p on S λ = r: where S has a small eigenvalue σ it shrinks the error by 1/(1 + ρ_p σ) per
pass, nothing at float32's small ρ_p (measured, heavy_saw H = 10: a weak direction with σ ≈ 1e-6,
λ 0.7 off after 80 passes, the answer 4.6e-3 N off).  Those passes run conjugate gradients on
S λ = r instead, two solves a step: a probe at λ + τ p gives S p = (r − (X_probe − b)) / τ (a matvec,
not a candidate), the step's iterate is then solved and checked.  Its residual X − b is measured on
a forced response recomputed by a compensated recursion (:func:`forced_response`, rounded once):
the forward pass's own rounding (a few ulps of X, 2.6e-7 rad/s on that sample, above POLISH_TOL_X)
would otherwise be the noise CG converges to.  While an active row misses its bound in those
passes the classes stay (a CG iterate's multiplier signs are transient).  The first pass of an
attempt is unchanged.  Only where ρ_p is small (``PolishSettings.cg``: float32); double's ρ_p
makes the AL step converge in a pass or two.

The host's float32 goes further (``passes`` above POLISH_PASSES, render.py): its CG stalled at a
mismatch of 1e-5..3e-5 on heavy_saw samples that then ran to the cap.  Two causes, measured there:
(1) λ summed into the linear terms whose entries reach 1e6 (the stage weights times the deviations;
0.06 a float32 ulp) and the Riccati recursion's rounding made X(λ) off by 1-7 ulps in a way that
varies with λ (the U solved off by 150 ulps): the first failed pass with unchanged classes is the
base (U → u0 at the multipliers l0) and later solves are corrections, the LQ problem with the linear
term dl alone (c, bounds, ±w and ρ_p b all 0), U = u0 + dU: u0's error is then a constant the
multipliers absorb (the U error constant across the passes of an attempt, 8e-5 N); (2) S's
eigenvalues (7.9e-4 and 5e-7..5e-6 there: ρ_p bounds the large ones at 1/ρ_p) make the CG's steps
(≈ 1 / the small ones) amplify the remaining ulp-sized noise of X − b along the large ones by their
ratio (a simulation of this CG on that S: noise of 1e-8 already stalls it).  With at most
passes − POLISH_PASSES active rows, S is measured instead, one probe solve a column (dl = τ e_j),
symmetrised and LDL'-factorised, and the multipliers take Newton steps dl += (−S)^-1 (X − b), which
leave X − b at about the noise (the CG stays for more rows, on dl).

The recursion is the standard (not Joseph) form over each stage's free inputs.  Where every stage
from some k on has every input free and no active state row (the free tail), the problem there is
the unconstrained one, whose factor is the generator's data: those stages take its gains, and
the stage below starts from its cost-to-go V (:class:`codegen.admm.RiccatiFactor`).  The C also
restarts a re-solve at the highest stage whose classes or multipliers changed, which gives the
same bits as a full re-solve, so the twin need not.

Every function works on a batch of QPs at once (leading axis b): the generator's tuning solves
hundreds together; the twin of the C is the batch of one.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .lq_batch import gamma_transpose_b
from .polish_multipliers import Schur, _seqsum, forced_response, newton_or_cg

if TYPE_CHECKING:
    from .admm import RiccatiFactor


@dataclass(frozen=True)
class PolishSettings:
    passes: int            # equality-constrained solves per attempt (refinement + class corrections)
    rho: float             # ρ_p of the augmented Lagrangian on active state rows
    tol_u: float           # N: input bound violation accepted
    tol_x: float           # state units: state bound violation / active-row mismatch accepted
    tol_y: float           # relative: multiplier sign / stationarity tolerance, × the problem's scale
    pass_cost: int = 0     # a pass's price in work units (codegen/budget.py; 0: unpriced, the host)
    reserve: int = 0       # work units of the cap kept for the attempt at the cap (0 on the host)
    work_unit: int = 1     # work units per iteration: the budget is max_iter x work_unit
    tol_xr: float = 0.0    # relative: a state row's tolerance is at least this × its bound's magnitude
    cg: bool = False       # the multipliers by CG when a pass fails with the classes unchanged


POLISH_PASSES = 8           # checked exact solves per attempt (AL refinements and class corrections)
# the host's float32 (the multipliers' CG): passes beyond POLISH_PASSES, and the most active state
# rows whose S it measures (one probe solve a row, then Newton steps; module docstring).  Measured,
# check --samples 200 at 0.5 x the bounds: at most 7 active rows at H = 20; at the full bounds up to 20
POLISH_SCHUR_PASSES = 24
# ρ_p of the active state rows over the largest stage-weight entry, per float type (double: True).
# An active row's multiplier estimate λ + ρ_p (x − b) carries ρ_p times the rounding of x: in
# float32 (x to ~6e-8 of its size) a ρ_p far above the weights makes that noise the stationarity
# residual (measured, default robot: 0.7 at 100 w, 4e-4 at 0.1 w, 5e-5 at 0.01 w), so float32 takes
# ρ_p well below the weights and starts from the ADMM iterate's multipliers, which the passes refine
# (measured over 200 check samples: 0.01 w leaves answers 3e-3 N off and 1-10 % at the cap on
# rounding, 3e-4 w 2e-4 N and 0-1.5 %; lower does not change either).
POLISH_RHO_FACTOR = {True: 100.0, False: 3e-4}
_FLT_EPS = float(np.finfo(np.float32).eps)
# bound mismatch accepted, × the row's bound range: double 1e-9; float32 2.5 FLT_EPSILON (an active
# state row's mismatch moves the inputs by about its size over |B|: 1e-6 of the range let 3e-2 N through)
POLISH_TOL = {True: 1e-9, False: 2.5 * _FLT_EPS}
# ... and at least 2 ulps of the row's own size (× max(|lo|, |hi|) of the shifted bounds): X and the
# bound b are each resolved to half an ulp, so an exact answer can be that far off (measured,
# heavy_saw H = 10, float32: 2 ulps of |b| = 1.42 at the exact multipliers, where POLISH_TOL_X is
# 1.75 ulps); double: 2 DBL_EPSILON, below POLISH_TOL_X for any bound under 1e6
POLISH_TOL_XR = {True: 2.0 * float(np.finfo(np.float64).eps), False: 2.0 * _FLT_EPS}
# the multipliers' CG where ρ_p is small (float32); at double's ρ_p = 100 w the AL step already
# shrinks the error by 1/(1 + ρ_p σ) per pass, and the CG's probes would spend passes the class
# corrections need (measured, double, check --state-range 1.0 --samples 500: 29 capped with it, 24 without)
POLISH_CG = {True: False, False: True}
# multiplier sign / stationarity, × the problem's scale: double 1e-9; float32 25 FLT_EPSILON, the
# rounding of the adjoint recursion's terms with margin (measured: 1e-6 caps 5 % of the check samples
# on rounding, 1e-5 accepts a wrong active set 8e-3 N off)
POLISH_TOL_Y = {True: 1e-9, False: 25.0 * _FLT_EPS}


def polish_settings(prob, double: bool) -> PolishSettings:
    """The polish's constants from the problem and the float type: ρ_p a factor
    POLISH_RHO_FACTOR of the largest stage-weight entry (each augmented-Lagrangian pass shrinks an
    active state row's mismatch by about ρ_p over the row's stiffness, while the multiplier estimate
    stays above the float type's rounding), the bound tolerances a fraction of the widest input
    range (N) and of the narrowest state range (state units) at what the float type resolves."""
    w = max(float(np.abs(2.0 * prob.Q).max()), float(np.abs(2.0 * prob.QN).max()))
    tol = POLISH_TOL[double]
    return PolishSettings(passes=POLISH_PASSES, rho=POLISH_RHO_FACTOR[double] * w,
                          tol_u=tol * float(np.max(prob.u_max - prob.u_min)),
                          tol_x=tol * float(np.min(prob.x_max - prob.x_min)), tol_y=POLISH_TOL_Y[double],
                          tol_xr=POLISH_TOL_XR[double], cg=POLISH_CG[double])


def polish_arrays(data, P: str) -> list[dict]:
    """The const array the polish adds to <prefix>_data.c (none without a polish)."""
    if data.settings.polish is None:
        return []
    return [dict(name="V_tail", values=data.exact.V.ravel(), size_expr=f"{P}_H * {P}_NX * {P}_NX",
                 row=data.prob.nx, doc="polish free tail: A'S_{k+1}Acl_{k+1} of the exact factor per stage "
                                       "(X_k's unconstrained cost-to-go from the stages above; 0 at k = H-1)")]


@dataclass
class PolishResult:
    ok: np.ndarray         # (b,) bool
    U: np.ndarray          # (b, H, nu)
    X: np.ndarray          # (b, H, nx) = ΓU
    y_u: np.ndarray        # multipliers of the input rows (OSQP sign: > 0 at an upper bound)
    y_x: np.ndarray        # multipliers of the state rows
    prim: np.ndarray       # (b,) largest bound violation of the last pass (input N / state units)
    dual: np.ndarray       # (b,) largest stationarity residual on the free inputs
    passes: np.ndarray     # (b,) passes run


def classify(lo_u, hi_u, lo_x, hi_x, z_u, z_x, y_u, y_x):
    """Row classes from an ADMM iterate (OSQP's polishing rule; a soft state row whose z lies
    beyond its bound is violated: the prox put it there with multiplier ±w)."""
    iu = np.where(hi_u - z_u < y_u, 1, np.where(z_u - lo_u < -y_u, -1, 0))
    ix = np.where(z_x > hi_x, 2, np.where(z_x < lo_x, -2,
                  np.where(hi_x - z_x < y_x, 1, np.where(z_x - lo_x < -y_x, -1, 0))))
    return iu.astype(np.int8), ix.astype(np.int8)


def equality_solve(A, B, W, R, c, iu, ix, lam, lo_u, hi_u, lo_x, hi_x, w, rho, tail: RiccatiFactor | None = None):
    """The LQ problems with the classes as equalities, Riccati factorised for each active set
    (the standard form over each stage's free inputs, as the C's polish_solve; with ``tail`` the
    free tail's stages from the exact factor, as the C).  Returns (U, X)."""
    nb, H, nu = iu.shape
    nx = A.shape[0]
    act = np.abs(ix) == 1
    b_x = np.where(ix > 0, hi_x, lo_x)
    Wd = np.where(act, rho, 0.0)                                   # extra diagonal weight
    ct = c + np.where(ix == 2, w, 0.0) - np.where(ix == -2, w, 0.0) + np.where(act, lam - rho * b_x, 0.0)
    free_all = iu == 0
    b_all = np.where(iu > 0, hi_u, np.where(iu < 0, lo_u, 0.0))
    K = np.empty((nb, H, nu, nx))
    d = np.empty((nb, H, nu))
    eye_u, eye_x = np.eye(nu), np.eye(nx)
    BT, AT = B.T, A.T
    busy = (iu != 0).any(axis=2) | act.any(axis=2)
    in_tail = (np.cumsum(busy[:, ::-1], axis=1)[:, ::-1] == 0) if tail is not None else np.zeros((nb, H), dtype=bool)
    S = W[H - 1] + Wd[:, H - 1, :, None] * eye_x
    s = ct[:, H - 1].copy()
    for k in range(H - 1, -1, -1):
        SB = S @ B
        G = R + BT @ SB
        free = free_all[:, k]
        fixed = ~free
        b = b_all[:, k]
        Gm = G * (free[:, :, None] & free[:, None, :]) + fixed[:, :, None] * eye_u
        rhs = np.empty((nb, nu, nx + 1))
        rhs[:, :, :nx] = np.swapaxes(SB, 1, 2) @ A * free[:, :, None]
        rhs[:, :, nx] = np.where(free, -(s @ B + (G @ b[:, :, None])[:, :, 0]), b)
        sol = np.linalg.solve(Gm, rhs)
        Kk, dk = sol[:, :, :nx], sol[:, :, nx]
        tk = in_tail[:, k]
        if tk.any():
            Kk = np.where(tk[:, None, None], tail.K[k], Kk)
            dk = np.where(tk[:, None], -(s @ tail.LbT[k]), dk)
        K[:, k], d[:, k] = Kk, dk
        if k > 0:
            # the standard form: for the optimal gains the Joseph form's K'RK + Acl'S Acl is
            # A'SA - M'K (M = (B'SA)_F, a fixed row's gain is 0) and its linear term
            # A'(s + SBd) - K'(G d + g) with (G d + g)_F = 0; S exactly symmetric (lower mirrored)
            t = (SB @ dk[:, :, None])[:, :, 0] + s
            s_prev = s
            s = ct[:, k - 1] + t @ A
            M = rhs[:, :, :nx]
            S = W[k - 1] + Wd[:, k - 1, :, None] * eye_x + (AT @ S @ A) - np.swapaxes(M, 1, 2) @ Kk
            S = np.tril(S) + np.swapaxes(np.tril(S, -1), 1, 2)
            if tk.any():
                s = np.where(tk[:, None], ct[:, k - 1] + s_prev @ tail.Acl[k], s)
                S = np.where(tk[:, None, None], W[k - 1] + Wd[:, k - 1, :, None] * eye_x + tail.V[k - 1], S)
    U = np.empty((nb, H, nu))
    X = np.empty((nb, H, nx))
    x = np.zeros((nb, nx))
    for k in range(H):
        U[:, k] = d[:, k] - (K[:, k] @ x[:, :, None])[:, :, 0]
        x = x @ AT + U[:, k] @ BT
        X[:, k] = x
    return U, X


def _bmax(a):
    return np.abs(a).reshape(a.shape[0], -1).max(axis=1, initial=0.0)


def polish(A, B, W, R, c, lo_u, hi_u, lo_x, hi_x, w, z_u, z_x, y_u, y_x, settings: PolishSettings,
           q_norm, warm: bool = False, tail: RiccatiFactor | None = None, allow=None) -> PolishResult:
    """Classify from the iterates, then up to ``settings.passes`` checked equality solves; a QP
    whose check passed keeps that pass's answer (later passes do not touch it).  ``warm``: the
    iterates are the shifted warm start, whose last dual stage is zero (no information; its primal
    repeats the stage before): the last stage's inputs take the classes of the stage before.
    ``tail``: the free tail from the exact factor, as the C (None: every stage factorised).
    ``allow`` (b,): the passes each QP's budget can pay for (None: ``settings.passes``)."""
    s = settings
    nb = c.shape[0]
    iu, ix = classify(lo_u, hi_u, lo_x, hi_x, z_u, z_x, y_u, y_x)
    if warm and iu.shape[1] > 1:
        iu[:, -1] = iu[:, -2]
    lam = np.where(np.abs(ix) == 1, y_x, 0.0)
    q_norm = np.broadcast_to(np.asarray(q_norm, dtype=float), (nb,))
    allow = np.full(nb, s.passes) if allow is None else np.minimum(allow, s.passes)
    out = PolishResult(np.zeros(nb, dtype=bool), np.zeros(z_u.shape), np.zeros(z_x.shape), np.zeros(z_u.shape),
                       np.zeros(z_x.shape), np.zeros(nb), np.zeros(nb), np.zeros(nb, dtype=int))
    # conjugate gradients on the active rows' multipliers (module docstring), per QP: phase 0 none,
    # 1 the next solve is the probe, 2 the step's iterate; acc: X from forced_response from the
    # attempt's first failed pass with unchanged classes on
    phase, acc = np.zeros(nb, dtype=np.int8), np.zeros(nb, dtype=bool)
    p_dir, tau, rr, pr = np.zeros(z_x.shape), np.ones(nb), np.zeros(nb), np.zeros(nb)
    # with the passes to measure S (the host's float32, POLISH_SCHUR_PASSES): a failed pass with
    # unchanged classes is the base (u0 solved at l0), the later solves corrections dU(dl)
    ext = s.cg and s.passes > POLISH_PASSES
    base, u0, l0, dl = np.zeros(nb, dtype=bool), np.zeros(z_u.shape), np.zeros(z_x.shape), np.zeros(z_x.shape)
    schur: dict[int, Schur] = {}
    todo = np.flatnonzero(allow > 0)
    for p_ in range(s.passes):
        todo = todo[allow[todo] > p_]
        if todo.size == 0:
            break
        out.passes[todo] += 1   # a probe solve is priced as a pass too (the C counts it so)
        ct, cu, cx = c[todo], iu[todo], ix[todo]
        lo_ut, hi_ut, lo_xt, hi_xt = lo_u[todo], hi_u[todo], lo_x[todo], hi_x[todo]
        bt = base[todo]
        U, X = np.empty(z_u[todo].shape), np.empty(z_x[todo].shape)
        if not bt.all():
            f = ~bt
            U[f], X[f] = equality_solve(A, B, W, R, ct[f], cu[f], cx[f], lam[todo[f]], lo_ut[f], hi_ut[f], lo_xt[f],
                                        hi_xt[f], w, s.rho, tail)
        if bt.any():                       # corrections: the linear term dl alone, U = u0 + dU
            z = np.zeros_like
            dU, X[bt] = equality_solve(A, B, W, R, z(ct[bt]), cu[bt], cx[bt], dl[todo[bt]], z(lo_ut[bt]), z(hi_ut[bt]),
                                       z(lo_xt[bt]), z(hi_xt[bt]), 0.0, s.rho, tail)
            U[bt] = u0[todo[bt]] + dU      # X: forced_response below (a base is in the CG's passes)
        if acc[todo].any():
            X = np.where(acc[todo][:, None, None], forced_response(A, B, U), X)
        act = np.abs(cx) == 1
        b_x = np.where(cx > 0, hi_xt, lo_xt)
        g = np.where(act, X - b_x, 0.0)
        probe = (phase[todo] == 1) | (phase[todo] == 3)
        cgp = phase[todo] == 1
        if cgp.any():                      # S p = (r - g) / tau: the exact step along p, no check
            sel = todo[cgp]
            pq = (pr[sel] - _seqsum(p_dir[sel] * g[cgp])) / tau[sel]
            with np.errstate(divide="ignore", invalid="ignore"):
                alpha = np.where(pq > 0.0, rr[sel] / pq, 0.0)
            step_ = (alpha - tau[sel])[:, None, None] * p_dir[sel]
            if ext:
                dl[sel] = np.where(act[cgp], dl[sel] + step_, dl[sel])
                lam[sel] = np.where(act[cgp], l0[sel] + dl[sel], lam[sel])
            else:
                lam[sel] = np.where(act[cgp], lam[sel] + step_, lam[sel])
            phase[sel] = 2
        for j in np.flatnonzero(phase[todo] == 3):     # a column of S measured
            q = todo[j]
            phase[q] = schur[q].column(g[j], dl[q], lam[q], l0[q])
            if phase[q] == 0:              # a breakdown: the CG from the base, whose solve is repeated
                del schur[q]
        lam_new = np.where(act, lam[todo] + s.rho * g, np.where(cx == 2, w, np.where(cx == -2, -w, 0.0)))
        grad = U @ R.T + gamma_transpose_b(A, B, np.einsum("kij,bkj->bki", W, X) + ct + lam_new)
        yu = -grad
        # the scale of the tolerances: not the violated rows' ±w (a large w would loosen them)
        scale = np.maximum.reduce([q_norm[todo], _bmax(np.where(act, lam_new, 0.0)), _bmax(yu), np.ones(todo.size)])
        ty = (s.tol_y * scale)[:, None, None]
        # a fixed input's multiplier sign at the input multipliers' own scale: the active state rows'
        # lam (8.8e3 on a default-robot sample at the full state bounds) would pass a fixed input whose
        # multiplier has the wrong sign by 2e-2, an answer 7.7e-2 N off (float32, with the CG)
        ty_u = (s.tol_y * np.maximum.reduce([q_norm[todo], _bmax(yu), np.ones(todo.size)]))[:, None, None]
        free = cu == 0
        viol_u = np.where(free, np.maximum(U - hi_ut, lo_ut - U), 0.0)
        viol_x = np.where(cx == 0, np.maximum(X - hi_xt, lo_xt - X),
                          np.where(act, np.abs(X - b_x), np.where(cx == 2, hi_xt - X, X - lo_xt)))
        tx = np.maximum(s.tol_x, s.tol_xr * np.maximum(np.abs(lo_xt), np.abs(hi_xt)))
        prim_u = viol_u.reshape(todo.size, -1).max(axis=1)
        prim_x = viol_x.reshape(todo.size, -1).max(axis=1)
        stat = _bmax(np.where(free, yu, 0.0))
        bad_u = np.where(cu > 0, yu < -ty_u, np.where(cu < 0, yu > ty_u, False))
        bad_x = np.where(cx == 1, (lam_new < -ty) | (lam_new > w + ty),
                         np.where(cx == -1, (lam_new > ty) | (lam_new < -w - ty), False))
        finite = np.isfinite(U).reshape(todo.size, -1).all(axis=1) & np.isfinite(X).reshape(todo.size, -1).all(axis=1)
        ok = ((prim_u <= s.tol_u) & (viol_x <= tx).reshape(todo.size, -1).all(axis=1) & (stat <= ty[:, 0, 0])
              & ~bad_u.reshape(todo.size, -1).any(axis=1) & ~bad_x.reshape(todo.size, -1).any(axis=1) & finite & ~probe)
        chk = todo[~probe]
        out.ok[todo] = ok
        out.U[chk], out.X[chk] = U[~probe], X[~probe]
        out.y_u[chk], out.y_x[chk] = np.where(free, 0.0, yu)[~probe], lam_new[~probe]
        out.prim[chk], out.dual[chk] = np.maximum(prim_u, prim_x)[~probe], stat[~probe]
        # primal-dual active-set corrections for the next pass
        tu = s.tol_u
        cu = np.where(free & (U > hi_ut + tu), 1, np.where(free & (U < lo_ut - tu), -1, cu))
        cu = np.where(bad_u, 0, cu)
        nx_ = cx.copy()
        nx_ = np.where((cx == 0) & (X > hi_xt + tx), 1, nx_)
        nx_ = np.where((cx == 0) & (X < lo_xt - tx), -1, nx_)
        nx_ = np.where(bad_x & (cx * lam_new < -ty), 0, np.where(bad_x, 2 * cx, nx_))
        nx_ = np.where((cx == 2) & (X < hi_xt - tx), 1, nx_)
        nx_ = np.where((cx == -2) & (X > lo_xt + tx), -1, nx_)
        # in the CG passes the classes are judged at converged multipliers: while an active row
        # misses its bound, an iterate's multiplier signs and bound violations are transient
        hold = acc[todo] & (np.where(act, viol_x > tx, False)).reshape(todo.size, -1).any(axis=1)
        cu = np.where(hold[:, None, None], iu[todo], cu)
        nx_ = np.where(hold[:, None, None], cx, nx_)
        changed = ((cu != iu[todo]).reshape(todo.size, -1).any(axis=1)
                   | (nx_ != cx).reshape(todo.size, -1).any(axis=1))
        # a checked pass: an active row keeps its refined multiplier, one that was violated starts
        # at ±w, a new one at 0; the classes unchanged: the next CG step from the solved multipliers
        m = ~probe & ~ok
        lam_solved = lam[todo].copy()
        iu[todo[m]], ix[todo[m]] = cu[m], nx_[m]
        lam[todo[m]] = np.where(np.abs(nx_[m]) == 1, lam_new[m], 0.0)
        phase[todo[m & changed]] = 0
        base[todo[m & changed]] = False
        step = m & ~changed & s.cg
        if ext and step.any():
            smax = min(g.shape[1] * g.shape[2], s.passes - POLISH_PASSES)
            newton_or_cg(A, B, U, g, b_x, step, todo, act, lam, lam_solved, s, p_, smax, phase, acc, base, u0, l0, dl,
                         schur, p_dir, tau, rr, pr)
        elif step.any():
            sel, gs = todo[step], g[step]
            lam_s = lam[sel] - s.rho * gs                      # the solved multipliers (the check added rho g)
            gg = _seqsum(gs * gs)
            cont = (phase[sel] != 0) & (rr[sel] > 0.0) & (gg <= rr[sel])    # restart where the residual grew
            with np.errstate(divide="ignore", invalid="ignore"):
                beta = np.where(cont, gg / np.where(cont, rr[sel], 1.0), 0.0)
            p_new = gs + beta[:, None, None] * p_dir[sel]
            pmax = _bmax(p_new)
            go = pmax > 0.0                                    # g = 0: the failure is not the multipliers'
            t = np.maximum(1.0, _bmax(np.where(act[step], lam_s, 0.0))) / np.where(go, pmax, 1.0)
            p_dir[sel], rr[sel], pr[sel], tau[sel] = p_new, gg, _seqsum(p_new * gs), t
            lam[sel] = np.where(go[:, None, None] & act[step], lam_s + t[:, None, None] * p_new, lam[sel])
            phase[sel] = np.where(go, 1, 0)
            acc[sel] = True
        todo = todo[~ok]
    return out
