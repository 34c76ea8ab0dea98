"""The polish's multipliers on a fixed active set, float32's tools (the twin of
templates/mpc_polish_check.c.j2; see :mod:`codegen.polish`'s docstring): X = ΓU by a compensated
recursion, and, where the host's float32 has the passes, S measured on the active rows and Newton
steps on their multipliers (the CG otherwise)."""
from __future__ import annotations

import numpy as np


def _two_sum(s, c, t):
    """s + t = r + e exactly (Knuth's TwoSum, no branch); returns (r, c + e)."""
    r = s + t
    bb = r - s
    return r, c + ((s - (r - bb)) + (t - bb))


def forced_response(A, B, U):
    """X = ΓU (x_0 = 0) by the recursion x+ = A x + B u with every row's sum compensated (TwoSum,
    the state carried as a high and a low part) and each entry rounded once at the end: as
    accurate as the products A x, B u (exact where an entry is 1), not a few ulps of X off as the
    plain recursion.  The C's polish_forced: the same terms in the same order (A's columns, then
    B's; an exactly zero entry adds an exact zero, which the C skips)."""
    nb, H, nu = U.shape
    nx = A.shape[0]
    hi, lo = np.zeros((nb, nx)), np.zeros((nb, nx))
    X = np.empty((nb, H, nx))
    for k in range(H):
        s, c = np.zeros((nb, nx)), np.zeros((nb, nx))
        for j in range(nx):
            s, c = _two_sum(s, c, A[:, j] * hi[:, j, None])
            c = c + A[:, j] * lo[:, j, None]
        for j in range(nu):
            s, c = _two_sum(s, c, B[:, j] * U[:, k, j, None])
        hi = s + c
        lo = (s - hi) + c
        X[:, k] = hi
    return X


def _seqsum(a):
    """Σ over all but the batch axis, sequentially in row order (the C's loop; numpy's pairwise
    sum would round differently)."""
    flat = a.reshape(a.shape[0], -1)
    return np.cumsum(flat, axis=1)[:, -1] if flat.shape[1] else np.zeros(a.shape[0])


class Schur:
    """-S measured on one QP's active rows (the C's pc.sm, pc.g0, pc.ai, pc.col): a probe solve
    per column at dl = tau e_j, then the Newton steps dl += (-S)^-1 (X - b)."""

    def __init__(self, rows, g0, tau):
        self.ai, self.g0, self.tau, self.col = rows, g0, tau, 0
        self.S = np.zeros((rows.size, rows.size))
        self.L = None

    def column(self, g, dl, lam, l0) -> int:
        """Column col from the probe's X - b ``g``; the next probe in dl, lam (one QP's views):
        phase 3, or after the last the factor and the Newton step from the base: 4 (0: a breakdown,
        dl = 0)."""
        gf, dlf, lf, l0f = g.reshape(-1), dl.reshape(-1), lam.reshape(-1), l0.reshape(-1)
        r = self.ai[self.col]
        self.S[:, self.col] = (self.g0 - gf[self.ai]) / self.tau
        dlf[r], lf[r] = 0.0, l0f[r]
        self.col += 1
        if self.col < self.ai.size:
            q = self.ai[self.col]
            dlf[q], lf[q] = self.tau, l0f[q] + self.tau
            return 3
        Ss = np.tril(0.5 * (self.S + self.S.T)) + np.tril(0.5 * (self.S + self.S.T), -1).T
        if not np.isfinite(Ss).all():
            return 0
        try:
            self.L = np.linalg.cholesky(Ss)
        except np.linalg.LinAlgError:
            return 0
        self.newton(self.g0, dl, lam, l0)
        return 4

    def newton(self, gv, dl, lam, l0) -> None:
        """dl += (-S)^-1 gv on the active rows, lam = l0 + dl."""
        v = np.linalg.solve(self.L.T, np.linalg.solve(self.L, gv))
        dlf, lf, l0f = dl.reshape(-1), lam.reshape(-1), l0.reshape(-1)
        dlf[self.ai] += v
        lf[self.ai] = l0f[self.ai] + dlf[self.ai]


def newton_or_cg(A, B, U, g, b_x, step, todo, act, lam, lam_solved, s, p_, smax, phase, acc, base, u0, l0, dl, schur,
                  p_dir, tau, rr, pr) -> None:
    """The multipliers after a failed pass with unchanged classes, with the passes to measure S (the
    C's polish_cg_step): the first such pass is the base (U -> u0, its multipliers l0, X recomputed
    by forced_response); S measured where at most passes - POLISH_PASSES rows are active and their
    probes and a Newton iterate fit in the passes left, then Newton steps; else CG steps on dl.
    Arrays as in :func:`codegen.polish.polish` (j indexes the pass's QPs ``todo``, q the batch),
    changed in place; ``smax``: the most rows whose S is measured."""
    left = s.passes - p_ - 1
    for j in np.flatnonzero(step):
        q = todo[j]
        gq, aq = g[j], act[j]
        if not base[q]:
            u0[q], l0[q], dl[q], base[q] = U[j], lam_solved[j], 0.0, True
            if not acc[q]:              # its residual as the later ones are measured
                gq = np.where(aq, forced_response(A, B, U[j][None])[0] - b_x[j], 0.0)
            acc[q] = True
            rows = np.flatnonzero(aq.reshape(-1))
            if 0 < rows.size <= smax and rows.size < left:
                t_ = max(1.0, float(np.abs(l0[q].reshape(-1)[rows]).max()))
                schur[q] = Schur(rows, gq.reshape(-1)[rows].copy(), t_)
                dl[q].reshape(-1)[rows[0]] = t_
                lam[q] = np.where(aq, l0[q] + dl[q], lam[q])
                phase[q] = 3
                continue
        if phase[q] >= 3:               # a Newton iterate failed: refine
            schur[q].newton(gq.reshape(-1)[schur[q].ai], dl[q], lam[q], l0[q])
            phase[q] = 4
            continue
        gg = float(_seqsum((gq * gq)[None])[0])
        cont = phase[q] != 0 and rr[q] > 0.0 and gg <= rr[q]
        beta = gg / rr[q] if cont else 0.0
        p_new = gq + beta * p_dir[q]
        pmax = float(np.abs(p_new).max())
        lam[q] = np.where(aq, l0[q] + dl[q], lam[q])              # the multipliers this pass solved with
        p_dir[q], rr[q], pr[q] = p_new, gg, float(_seqsum((p_new * gq)[None])[0])
        if not pmax > 0.0:              # g = 0: the failure is not the multipliers'
            phase[q] = 0
            continue
        tau[q] = max(1.0, float(np.abs(np.where(aq, lam[q], 0.0)).max())) / pmax
        dl[q] = np.where(aq, dl[q] + tau[q] * p_new, dl[q])
        lam[q] = np.where(aq, l0[q] + dl[q], lam[q])
        phase[q] = 1
