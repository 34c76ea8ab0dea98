"""Exact solve on a guessed active set, checked (the numpy twin of the C's polish step).

ADMM converges slowly to the last digits but finds the active set early.  The polish takes the
active set an iterate suggests (OSQP's rule: a row is active when its z sits on a bound by less
than its multiplier says), solves the QP with those rows as equalities *exactly*, and accepts the
answer only if it satisfies the KKT conditions of the QP: every inactive row within its bounds,
every active row's multiplier of the right sign (and, for a soft state row, at most the penalty
weight w).  An accepted answer is the QP's optimum to rounding, so `solved` means the
optimality conditions were checked in the user's units (N on the inputs, rad on the states),
not that a residual fell below a tolerance whose meaning in N depends on the problem.

The QP (deviation form, see :mod:`codegen.admm`): inputs U (H×nu) within per-stage bounds
[lo_u, hi_u], predicted states X = ΓU (x_0 = 0) with stage weights W_k and linear terms c_k, input
weight R = 2N, soft state rows: w·dist(X, [lo_x, hi_x]) (an exact ℓ1 penalty).

Row classes: inputs free / fixed at the upper (+1) or lower (−1) bound; state rows inactive (0),
active at the upper (+1) / lower (−1) bound, or violated above (+2) / below (−2), where the soft
penalty's multiplier is ±w and the row is free.  The equality-constrained problem is an LQ problem
solved by one Riccati recursion factorised online (O(H)): a fixed input is eliminated exactly at
its stage (its row of the gain is zero, its feed-forward the bound); an active state row gets an
augmented-Lagrangian term λ(x − b) + ρ_p/2 (x − b)², whose multiplier estimate λ + ρ_p (x − b) is
refined pass by pass.  When a pass fails the check, the classes are corrected as a primal-dual
active-set method does (a free input outside its bounds is fixed there, a fixed input with a
multiplier of the wrong sign is freed, a state row's class follows its position and multiplier)
and the next pass re-solves, up to ``passes`` times.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np



@dataclass(frozen=True)
class PolishSettings:
    passes: int            # equality-constrained solves per attempt (refinement + class corrections)
    rho: float             # ρ_p of the augmented Lagrangian on active state rows
    tol_u: float           # N: input bound violation accepted (and the free inputs' stationarity, scaled)
    tol_x: float           # rad (state units): state bound violation / active-row mismatch accepted
    tol_y: float           # relative: multiplier sign / stationarity tolerance, × the problem's scale


@dataclass
class PolishResult:
    ok: bool
    U: np.ndarray          # H×nu
    X: np.ndarray          # H×nx (ΓU)
    y_u: np.ndarray        # multipliers of the input rows (OSQP sign: > 0 at an upper bound)
    y_x: np.ndarray        # multipliers of the state rows
    passes: int
    prim: float            # largest bound violation of the last pass (input N / state units)
    dual: float            # largest stationarity residual on the free inputs


def classify(lo_u, hi_u, lo_x, hi_x, z_u, z_x, y_u, y_x):
    """Row classes from an ADMM iterate (OSQP's polishing rule; a soft state row whose z lies
    beyond its bound is violated: the prox put it there with multiplier ±w)."""
    iu = np.where(hi_u - z_u < y_u, 1, np.where(z_u - lo_u < -y_u, -1, 0))
    ix = np.where(z_x > hi_x, 2, np.where(z_x < lo_x, -2,
                  np.where(hi_x - z_x < y_x, 1, np.where(z_x - lo_x < -y_x, -1, 0))))
    return iu.astype(int), ix.astype(int)


def equality_solve(A, B, W, R, c, iu, ix, lam, lo_u, hi_u, lo_x, hi_x, w, rho):
    """The LQ problem with the classes as equalities: Riccati factorised for this active set.
    Returns (U, X)."""
    H, nu = iu.shape
    nx = A.shape[0]
    act = np.abs(ix) == 1
    b_x = np.where(ix > 0, hi_x, lo_x)
    Wd = np.where(act, rho, 0.0)                                   # extra diagonal weight
    ct = c + np.where(ix == 2, w, 0.0) - np.where(ix == -2, w, 0.0) + np.where(act, lam - rho * b_x, 0.0)
    K = np.empty((H, nu, nx))
    d = np.empty((H, nu))
    S = W[H - 1] + np.diag(Wd[H - 1])
    s = ct[H - 1].copy()
    for k in range(H - 1, -1, -1):
        SB = S @ B
        G = R + B.T @ SB
        free = iu[k] == 0
        b = np.where(iu[k] > 0, hi_u[k], np.where(iu[k] < 0, lo_u[k], 0.0))
        Gm = np.where(np.outer(free, free), G, 0.0) + np.diag((~free).astype(float))
        rhs_K = np.where(free[:, None], SB.T @ A, 0.0)
        rhs_d = np.where(free, -(B.T @ s + G @ b), b)
        K[k] = np.linalg.solve(Gm, rhs_K)
        d[k] = np.linalg.solve(Gm, rhs_d)
        if k > 0:
            Acl = A - B @ K[k]
            SBd = SB @ d[k]
            s = ct[k - 1] - K[k].T @ (R @ d[k]) + Acl.T @ (SBd + s)
            S = W[k - 1] + np.diag(Wd[k - 1]) + K[k].T @ R @ K[k] + Acl.T @ S @ Acl
            S = 0.5 * (S + S.T)
    U = np.empty((H, nu))
    X = np.empty((H, nx))
    x = np.zeros(nx)
    for k in range(H):
        U[k] = d[k] - K[k] @ x
        x = A @ x + B @ U[k]
        X[k] = x
    return U, X


def polish(A, B, W, R, c, lo_u, hi_u, lo_x, hi_x, w, z_u, z_x, y_u, y_x, settings: PolishSettings,
           q_norm: float) -> PolishResult:
    """Classify from the iterate, then up to ``settings.passes`` checked equality solves."""
    from .admm import gamma_transpose  # noqa: PLC0415 -- admm imports this module
    iu, ix = classify(lo_u, hi_u, lo_x, hi_x, z_u, z_x, y_u, y_x)
    lam = np.where(np.abs(ix) == 1, y_x, 0.0)
    s = settings
    res = None
    for p in range(1, s.passes + 1):
        U, X = equality_solve(A, B, W, R, c, iu, ix, lam, lo_u, hi_u, lo_x, hi_x, w, s.rho)
        b_x = np.where(ix > 0, hi_x, lo_x)
        lam_new = np.where(np.abs(ix) == 1, lam + s.rho * (X - b_x),
                           np.where(ix == 2, w, np.where(ix == -2, -w, 0.0)))
        WX = np.einsum("kij,kj->ki", W, X)
        grad = U @ R.T + gamma_transpose(A, B, WX + c + lam_new)
        yu = -grad
        # the scale of the tolerances: not the violated rows' ±w (a large w would loosen them)
        scale = max(q_norm, float(np.abs(np.where(np.abs(ix) == 1, lam_new, 0.0)).max(initial=0.0)),
                    float(np.abs(yu).max(initial=0.0)), 1.0)
        ty = s.tol_y * scale
        free = iu == 0
        # primal: free inputs within bounds, inactive states within, active ones on their bound,
        # violated ones beyond theirs
        viol_u = np.where(free, np.maximum(U - hi_u, lo_u - U), 0.0)
        viol_x = np.where(ix == 0, np.maximum(X - hi_x, lo_x - X),
                          np.where(np.abs(ix) == 1, np.abs(X - b_x),
                                   np.where(ix == 2, hi_x - X, X - lo_x)))
        prim_u = float(viol_u.max(initial=0.0))
        prim_x = float(viol_x.max(initial=0.0))
        stat = float(np.abs(np.where(free, yu, 0.0)).max(initial=0.0))
        # dual: signs (and |λ| ≤ w on the soft rows)
        bad_u = np.where(iu > 0, yu < -ty, np.where(iu < 0, yu > ty, False))
        bad_x = np.where(ix == 1, (lam_new < -ty) | (lam_new > w + ty),
                         np.where(ix == -1, (lam_new > ty) | (lam_new < -w - ty), False))
        ok = (prim_u <= s.tol_u and prim_x <= s.tol_x and stat <= ty
              and not bad_u.any() and not bad_x.any()
              and np.all(np.isfinite(U)) and np.all(np.isfinite(X)))
        res = PolishResult(bool(ok), U, X, np.where(free, 0.0, yu), lam_new, p, max(prim_u, prim_x), stat)
        if ok:
            return res
        # primal-dual active-set corrections for the next pass
        iu = np.where(free & (U > hi_u + s.tol_u), 1, np.where(free & (U < lo_u - s.tol_u), -1, iu))
        iu = np.where(bad_u, 0, iu)
        ix_new = ix.copy()
        ix_new = np.where((ix == 0) & (X > hi_x + s.tol_x), 1, ix_new)
        ix_new = np.where((ix == 0) & (X < lo_x - s.tol_x), -1, ix_new)
        ix_new = np.where((ix == 1) & (lam_new > w + ty), 2, ix_new)
        ix_new = np.where((ix == -1) & (lam_new < -w - ty), -2, ix_new)
        ix_new = np.where((np.abs(ix) == 1) & (ix * lam_new < -ty), 0, ix_new)
        ix_new = np.where((ix == 2) & (X < hi_x - s.tol_x), 1, ix_new)
        ix_new = np.where((ix == -2) & (X > lo_x + s.tol_x), -1, ix_new)
        # an active row keeps its refined multiplier, one that was violated starts at ±w, a new one at 0
        lam = np.where(np.abs(ix_new) == 1, lam_new, 0.0)
        ix = ix_new
    return res
