"""The ADMM solve of codegen.admm on a batch of QPs at once: the one numpy implementation.

:class:`codegen.admm.AdmmReference` (the twin of the generated C, iteration for iteration) is
the batch of one; the generator's ρ tuning runs hundreds of QPs — and several ρ candidates —
through the same code in one call, so that numpy's per-call overhead is paid once per stage for
the whole batch and generation stays linear in H.

A sample b uses the factor tables of row ``base[b] + level[b]`` (its ρ candidate's ladder and
its current level), the same settings otherwise.  Every step is the scalar twin's with a batch
axis; a sample that stopped is frozen (its arrays keep their values while the others iterate).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .lq_batch import gamma_times_b, gamma_transpose_b, mtv, mv
from .polish import polish

SOLVED, MAX_ITER = 0, 1


@dataclass(frozen=True)
class Tables:
    """Per-ρ tables stacked over (candidate, level): a sample's row is base + level."""
    K: np.ndarray          # (T, H, nu, nx)
    Ginv: np.ndarray       # (T, H, nu, nu)
    rho_u: np.ndarray      # (T, nu)
    rho_x: np.ndarray      # (T, nx)
    rho_u_inv: np.ndarray
    rho_x_inv: np.ndarray
    soft_step: np.ndarray  # (T, nx)


def tables_of(datas) -> Tables:
    """Stack the ladders of several AdmmData (same problem and soft weight) into one table."""
    return Tables(K=np.concatenate([np.stack([f.K for f in d.admm]) for d in datas]),
                  Ginv=np.concatenate([np.stack([f.Ginv for f in d.admm]) for d in datas]),
                  rho_u=np.concatenate([d.rho_u for d in datas]), rho_x=np.concatenate([d.rho_x for d in datas]),
                  rho_u_inv=np.concatenate([d.rho_u_inv for d in datas]),
                  rho_x_inv=np.concatenate([d.rho_x_inv for d in datas]),
                  soft_step=np.concatenate([d.soft_step for d in datas]))


def riccati_solve_b(Ktab, Ginvtab, row, A, B, g, h):
    """K U = g + Γᵀh (K the factorised LQ Hessian, x_0 = 0) for every sample with its factor row of
    the gain tables Ktab (T, H, nu, nx), Ginvtab (T, H, nu, nu): (U, ΓU).  g: (b, H, nu) input-row
    terms, h: (b, H, nx) state-row terms for x_1 … x_H."""
    nb, H, nu = g.shape
    d = np.empty_like(g)
    s = h[:, H - 1].copy()
    for k in range(H - 1, -1, -1):
        t = g[:, k] + s @ B
        d[:, k] = mv(Ginvtab[row, k], t)
        if k > 0:
            s = h[:, k - 1] + s @ A - mtv(Ktab[row, k], t)
    return forward_b(Ktab, row, A, B, d, h.shape)


def forward_b(Ktab, row, A, B, d, state_shape):
    """u_k = d_k − K_k x_k, x_{k+1} = A x_k + B u_k from x_0 = 0 (row None: Ktab is (H, nu, nx))."""
    U = np.empty_like(d)
    X = np.empty(state_shape)
    x = np.zeros((d.shape[0], A.shape[0]))
    for k in range(d.shape[1]):
        Kk = Ktab[k] if row is None else Ktab[row, k]
        U[:, k] = d[:, k] - (x @ Kk.T if row is None else mv(Kk, x))
        x = x @ A.T + U[:, k] @ B.T
        X[:, k] = x
    return U, X


def exact_solve_b(fac, A, B, h):
    """The unconstrained optimum U = −P⁻¹Γᵀc (zero input term, h = −c) of every sample, in the
    closed-loop form the C uses: backward d_k = LbT_kᵀ s, s ← h_{k−1} + Acl_kᵀ s (half the work of
    the general backward pass); forward u_k = d_k − K_k x_k, x ← A x + B u."""
    nb, H, nx = h.shape
    d = np.empty((nb, H, B.shape[1]))
    s = h[:, H - 1].copy()
    for k in range(H - 1, -1, -1):
        d[:, k] = s @ fac.LbT[k]
        if k > 0:
            s = h[:, k - 1] + s @ fac.Acl[k]
    return forward_b(fac.K, None, A, B, d, h.shape)


def qp_terms_b(data, x0, ref, aff=None):
    """The deviation QP of each sample: (free response Φx0 (+ the affine terms), c = W (free − ref),
    lo_x, hi_x), from x0 (b, nx), ref (b, H, nx) and the offset-free QP's aff (b, H, nx) or None."""
    p = data.prob
    W = stage_weights(data)
    free = np.empty(ref.shape)
    x = x0
    for k in range(p.horizon):
        x = x @ p.A.T
        if aff is not None:
            x = x + aff[:, k]
        free[:, k] = x
    return free, np.einsum("kij,bkj->bki", W, free - ref), p.x_min - free, p.x_max - free


def stage_weights(data):
    """W_k = 2M (k < H), 2L (k = H), stacked (H, nx, nx)."""
    return np.array([data.stage2] * (data.prob.horizon - 1) + [data.terminal2])


def shift_warm_start_b(x, y_u, y_x):
    """The next step's warm start, per sample (as the C): primal and dual shifted by one stage,
    the last primal stage repeated, the last dual stage zero."""
    x = np.concatenate([x[:, 1:], x[:, -1:]], axis=1)
    y_u = np.concatenate([y_u[:, 1:], np.zeros_like(y_u[:, :1])], axis=1)
    y_x = np.concatenate([y_x[:, 1:], np.zeros_like(y_x[:, :1])], axis=1)
    return x, y_u, y_x


def adapt_level_b(level, levels, prim, prim_scale, dual, dual_scale):
    """OSQP's ρ rule, ρ_new = ρ·sqrt((prim/prim_scale)/(dual/dual_scale)), on a ladder with a
    factor 10 between levels, per sample: one level up per factor 100 of the squared ratio (rounded
    at 10), without sqrt or log (the C does exactly this)."""
    num, den = prim * dual_scale, dual * prim_scale
    out = level.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    for _ in range(levels):
        up = (den > 0) & (r2 > 10.0) & (out < levels - 1)
        r2 = np.where(up, r2 / 100.0, r2)
        out = np.where(up, out + 1, out)
    for _ in range(levels):
        dn = (den > 0) & (r2 < 0.1) & (out > 0)
        r2 = np.where(dn, r2 * 100.0, r2)
        out = np.where(dn, out - 1, out)
    return np.where(den > 0, out, np.where(num > 0, levels - 1, level))


@dataclass
class BatchOutcome:
    x: np.ndarray; Gx: np.ndarray; y_u: np.ndarray; y_x: np.ndarray     # noqa: E702
    level: np.ndarray; status: np.ndarray; iterations: np.ndarray         # noqa: E702
    prim: np.ndarray; dual: np.ndarray; accepted: np.ndarray              # noqa: E702  accepted: shortcut
    dual_evaluations: np.ndarray; polish_attempts: np.ndarray             # noqa: E702
    polish_passes: np.ndarray                                             # noqa: E702


def solve_batch(data, T: Tables, base, c, lo_u, hi_u, lo_x, hi_x, x, y_u, y_x, level, warm,
                on_iteration: Callable[[np.ndarray], None] | None = None) -> BatchOutcome:
    """One solve of every sample (the scalar twin's codegen.admm.AdmmReference.solve, from the
    shifted warm start on): shortcut, warm polish, ADMM with the lazy dual residual and the ρ
    ladder, the polish at eq (33) and at the cap.  ``data``: an AdmmData of the problem (its exact
    factor, weights and settings); ``warm`` (b,) bool; bounds broadcast to (b, H, ·)."""
    p, s = data.prob, data.settings
    A, B, H, nu, nx = p.A, p.B, p.horizon, p.nu, p.nx
    nb = c.shape[0]
    lo_u, hi_u = np.broadcast_to(lo_u, (nb, H, nu)), np.broadcast_to(hi_u, (nb, H, nu))
    W = stage_weights(data)
    level = np.where(warm, level, s.rho_levels // 2)
    status = np.full(nb, MAX_ITER)
    iterations = np.zeros(nb, dtype=int)
    prim, dual = np.zeros(nb), np.zeros(nb)
    dual_ev, attempts = np.zeros(nb, dtype=int), np.zeros(nb, dtype=int)
    accepted = np.zeros(nb, dtype=bool)
    x, y_u, y_x, level, c = x.copy(), y_u.copy(), y_x.copy(), level.copy(), np.asarray(c)
    lo_u, hi_u = np.ascontiguousarray(lo_u), np.ascontiguousarray(hi_u)
    Gx = gamma_times_b(A, B, x)
    if s.unconstrained_shortcut:
        U, X = exact_solve_b(data.exact, A, B, -c)
        inside = lambda a, lo, hi: ((a >= lo) & (a <= hi)).reshape(nb, -1).all(axis=1)   # noqa: E731
        accepted = inside(U, lo_u, hi_u) & inside(X, lo_x, hi_x)
        m3 = accepted[:, None, None]
        x, Gx = np.where(m3, U, x), np.where(m3, X, Gx)
        y_u, y_x = np.where(m3, 0.0, y_u), np.where(m3, 0.0, y_x)
        status[accepted] = SOLVED
    run = ~accepted
    q = gamma_transpose_b(A, B, c)
    q_norm = np.abs(q).reshape(nb, -1).max(axis=1)
    z_u = np.clip(x, lo_u, hi_u)
    z_x = np.clip(Gx, lo_x, hi_x)
    # the polished answers and multipliers (taken where `polished`)
    pol_U, pol_X = x.copy(), Gx.copy()
    pol_yu, pol_yx, pol_prim, pol_dual = np.zeros_like(y_u), np.zeros_like(y_x), np.zeros(nb), np.zeros(nb)
    polished = np.zeros(nb, dtype=bool)
    tail = data.exact if s.polish is not None else None
    # the budget in iterations (the C's ws.work): one per iteration, pass_cost per polish pass; the
    # iterations stop at `stop`, which keeps the reserve for the attempt at the cap
    kappa = s.polish.pass_cost if s.polish is not None else 0
    unit = s.polish.work_unit if s.polish is not None else 1
    stop = s.max_iter * unit - (s.polish.reserve if s.polish is not None else 0)
    work, passes = np.zeros(nb, dtype=int), np.zeros(nb, dtype=int)
    tried = np.full(nb, -1)

    def try_polish(sel, limit, warm=False):
        """Polish the samples ``sel`` (indices) within ``limit``; the successful ones stop.
        ``warm``: from the shifted warm start, before any iteration."""
        lim = np.broadcast_to(limit, work.shape)       # per sample: ``limit`` is a scalar or (b,)
        if kappa:
            sel = sel[work[sel] + kappa <= lim[sel]]      # an attempt needs at least one pass
            if sel.size == 0:
                return
        attempts[sel] += 1
        allow = (lim[sel] - work[sel]) // kappa if kappa else None
        r = polish(A, B, W, data.input2, c[sel], lo_u[sel], hi_u[sel], lo_x[sel], hi_x[sel], s.soft_weight,
                   z_u[sel], z_x[sel], y_u[sel], y_x[sel], s.polish, q_norm[sel], warm=warm, tail=tail, allow=allow)
        passes[sel] += r.passes
        work[sel] += kappa * r.passes
        good = sel[r.ok]
        pol_U[good], pol_X[good] = r.U[r.ok], r.X[r.ok]
        pol_yu[good], pol_yx[good] = r.y_u[r.ok], r.y_x[r.ok]
        pol_prim[good], pol_dual[good] = r.prim[r.ok], r.dual[r.ok]
        polished[good] = True
        run[good] = False
    if s.polish is not None:
        sel = np.flatnonzero(run & warm)
        if sel.size:
            try_polish(sel, stop // 2, warm=True)   # the warm start's active set, on half the iterations' budget
            tried[sel] = 0
    next_polish = np.zeros(nb, dtype=int)
    last = work >= stop
    run &= ~last
    a = s.alpha
    for it in range(1, s.max_iter + 1):
        idx = np.flatnonzero(run)          # only the samples still iterating do work
        if idx.size == 0:
            break
        row = base[idx] + level[idx]
        rho_u, rho_x = T.rho_u[row][:, None, :], T.rho_x[row][:, None, :]
        xi, Gxi, zu, zx, yu, yx, ci = x[idx], Gx[idx], z_u[idx], z_x[idx], y_u[idx], y_x[idx], c[idx]
        lo_ui, hi_ui, lo_xi, hi_xi = lo_u[idx], hi_u[idx], lo_x[idx], hi_x[idx]
        g = s.sigma * xi + rho_u * zu - yu
        h = rho_x * zx - yx - ci
        xt, Gxt = riccati_solve_b(T.K, T.Ginv, row, A, B, g, h)
        xi = a * xt + (1 - a) * xi
        Gxi = a * Gxt + (1 - a) * Gxi
        v_u = a * xt + (1 - a) * zu
        v_x = a * Gxt + (1 - a) * zx
        z_un = np.clip(v_u + yu * T.rho_u_inv[row][:, None, :], lo_ui, hi_ui)
        t = v_x + yx * T.rho_x_inv[row][:, None, :]
        step = T.soft_step[row][:, None, :]
        z_xn = np.where(t > hi_xi, np.maximum(hi_xi, t - step), np.where(t < lo_xi, np.minimum(lo_xi, t + step), t))
        y_u[idx] = yu + rho_u * (v_u - z_un)
        y_x[idx] = yx + rho_x * (v_x - z_xn)
        x[idx], Gx[idx], z_u[idx], z_x[idx] = xi, Gxi, z_un, z_xn
        iterations[idx] = it
        work[idx] += unit
        lst = work[idx] >= stop if s.polish is not None else np.full(idx.size, it == s.max_iter)
        last[idx] = lst
        ni = idx.size
        flat = lambda a_: np.abs(a_).reshape(ni, -1).max(axis=1)   # noqa: E731
        pr = np.maximum(flat(xi - z_un), flat(Gxi - z_xn))
        ps = np.maximum.reduce([flat(xi), flat(Gxi), flat(z_un), flat(z_xn)])
        prim[idx] = pr
        if on_iteration is not None:
            on_iteration(x)
        check = (it % s.check_interval == 0) | lst
        if check.any():
            prim_ok = (pr <= s.eps_abs + s.eps_rel * ps) & check
            adapt = it % s.adapt_interval == 0
            need = prim_ok | (adapt & check) | lst
            if need.any():
                sub = idx[need]
                du, ds = dual_residual_b(data, W, x[sub], Gx[sub], y_u[sub], y_x[sub], q[sub], q_norm[sub])
                dual[sub] = du
                dual_ev[sub] += 1
                conv = prim_ok[need] & (du <= s.eps_abs + s.eps_rel * ds)
                if s.polish is None:
                    status[sub[conv]] = SOLVED
                    run[sub[conv]] = False
                else:
                    sel = sub[conv & (it >= next_polish[sub]) & ~last[sub]]   # the last iteration: the cap's attempt
                    if sel.size:
                        try_polish(sel, work + (stop - work) // 2)   # half of what is left
                        failed = sel[~polished[sel]]
                        next_polish[failed] = it + s.adapt_interval
                        tried[failed] = it
                if adapt and s.polish is not None:
                    # also at every rho step: the active set is often right long before eq (33)
                    # holds (measured: median 34 -> 25 iterations over the full state bounds)
                    sel = sub[run[sub] & (it >= next_polish[sub]) & ~last[sub]]
                    if sel.size:
                        try_polish(sel, work + (stop - work) // 2)   # half of what is left
                        failed = sel[~polished[sel]]
                        next_polish[failed] = it + s.adapt_interval
                        tried[failed] = it
                if adapt:
                    move = run[sub]
                    level[sub[move]] = adapt_level_b(level[sub[move]], s.rho_levels, pr[need][move], ps[need][move],
                                                     du[move], ds[move])
        run[idx[lst]] = False               # the budget's last iteration ran
    if s.polish is not None:
        # at the cap: one last attempt on what is left of the budget (its reserve at least), unless
        # the final iterate was just tried
        sel = np.flatnonzero(~polished & ~accepted & last & (tried != iterations))
        if sel.size:
            try_polish(sel, s.max_iter * unit)
        m3 = polished[:, None, None]
        x, Gx = np.where(m3, pol_U, x), np.where(m3, pol_X, Gx)
        y_u, y_x = np.where(m3, pol_yu, y_u), np.where(m3, pol_yx, y_x)
        prim, dual = np.where(polished, pol_prim, prim), np.where(polished, pol_dual, dual)
        status[polished] = SOLVED
    return BatchOutcome(x=x, Gx=Gx, y_u=y_u, y_x=y_x, level=level, status=status, iterations=iterations,
                        prim=prim, dual=dual, accepted=accepted, dual_evaluations=dual_ev, polish_attempts=attempts,
                        polish_passes=passes)


def dual_residual_b(data, W, x, Gx, y_u, y_x, q, q_norm):
    """Eq (33), dual part, per sample: ‖Px + q + Cᵀy‖∞ and its scale max(‖Px‖, ‖Cᵀy‖, ‖q‖)."""
    p = data.prob
    Px = x @ data.input2.T + gamma_transpose_b(p.A, p.B, np.einsum("kij,bkj->bki", W, Gx))
    Cty = y_u + gamma_transpose_b(p.A, p.B, y_x)
    nb = x.shape[0]
    flat = lambda a_: np.abs(a_).reshape(nb, -1).max(axis=1)   # noqa: E731
    return flat(Px + q + Cty), np.maximum.reduce([flat(Px), flat(Cty), q_norm])
