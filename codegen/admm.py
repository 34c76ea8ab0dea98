"""The ADMM solver (paper eqs 11–14, Algorithm 1, stopping rule eq 33) — numpy reference.

This is, step for step, what the generated C does; the C in double matches it to 1e-10,
iteration for iteration.  It is also the tool the generator uses offline to choose ρ.

QP (OSQP form, see :mod:`codegen.condense`):  min ½UᵀPU + qᵀU  s.t.  l ≤ C U ≤ u,
C = [I; Γ].  One ADMM iteration (OSQP's, with a diagonal ρ per constraint row):

    x̃ = K⁻¹ (σx − q + Cᵀ(ρz − y)),   K = P + σI + Cᵀ diag(ρ) C          (eq 12)
    x ← α x̃ + (1−α) x
    v = α C x̃ + (1−α) z + y/ρ;  z ← prox(v);  y ← y + ρ(α C x̃ + (1−α) z_old − z)  (eqs 13–14)

The linear system is never formed: K is the Hessian of an LQ problem with stage weights
2M + diag(ρ_x), 2L + diag(ρ_x) and input weight 2N + (σ + ρ_u) I, so K x̃ = b is solved by
a Riccati recursion whose gains are precomputed offline in float64 (a block factorisation of
K); its forward pass also yields Γ x̃, the state rows of C x̃, for free.  Γᵀ is never applied
except in the (periodic) dual-residual test.

Input rows are hard (projection on the actuator bounds).  State rows are soft: z is the
proximal point of w·dist(·, [l, u]), an exact ℓ1 penalty — with w above the largest state
multiplier, a feasible QP gives the hard-constrained answer, and every state is admissible.

Before ADMM, the exact unconstrained optimum (one Riccati solve with σ = ρ = 0) is tried; if
it satisfies every bound it *is* the QP's solution (all multipliers zero) and is returned with
0 iterations.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .condense import MpcProblem

# Status codes, shared with the generated C (mpc_solver.h).
SOLVED = 0
MAX_ITER = 1
INVALID_INPUT = 2
NUMERICAL_ERROR = 3
STATUS_NAMES = {SOLVED: "solved", MAX_ITER: "max_iter", INVALID_INPUT: "invalid_input",
                NUMERICAL_ERROR: "numerical_error"}


@dataclass(frozen=True)
class AdmmSettings:
    rho_input: float
    rho_state: float
    sigma: float = 1e-6
    alpha: float = 1.6
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 500
    check_interval: int = 1
    soft_weight: float = 1e4          # w of the ℓ1 state penalty, per unit of violation
    input_limit: float = 1e6          # |x0|, |ref| above this are rejected as invalid input
    unconstrained_shortcut: bool = True
    rho_levels: int = 5               # ladder of factored ρ: base × 10^(i − levels//2)
    adapt_interval: int = 25          # ρ adaptation (OSQP's rule, nearest ladder level) every … iterations


def adapt_level(level: int, levels: int, prim: float, prim_scale: float, dual: float, dual_scale: float) -> int:
    """OSQP's ρ rule, ρ_new = ρ·sqrt((prim/prim_scale)/(dual/dual_scale)), on a ladder with a
    factor 10 between levels: move one level up per factor 100 of the squared ratio (rounded at
    10), without sqrt or log (the C does exactly this)."""
    num = prim * dual_scale
    den = dual * prim_scale
    shift = 0
    if den <= 0.0:
        return levels - 1 if num > 0.0 else level
    r2 = num / den
    while r2 > 10.0 and level + shift < levels - 1:
        r2 /= 100.0
        shift += 1
    while r2 < 0.1 and level + shift > 0:
        r2 *= 100.0
        shift -= 1
    return level + shift


@dataclass(frozen=True)
class RiccatiFactor:
    """Gains of the backward Riccati recursion for one (stage, input) weighting.

    K[k] (nu×nx) and Ginv[k] = (R' + BᵀS_{k+1}B)⁻¹ (nu×nu) for k = 0 … H−1.
    """
    K: np.ndarray
    Ginv: np.ndarray


def riccati_factor(A: np.ndarray, B: np.ndarray, stage: np.ndarray, terminal: np.ndarray,
                   input_weight: np.ndarray, horizon: int) -> RiccatiFactor:
    """Factorise the LQ Hessian with weights stage (x_1 … x_{H−1}), terminal (x_H), input."""
    nx, nu = B.shape
    K = np.zeros((horizon, nu, nx))
    Ginv = np.zeros((horizon, nu, nu))
    S = terminal
    for k in range(horizon - 1, -1, -1):
        G = input_weight + B.T @ S @ B
        G = 0.5 * (G + G.T)
        Gi = np.linalg.inv(G)
        Ginv[k] = 0.5 * (Gi + Gi.T)
        K[k] = Ginv[k] @ (B.T @ S @ A)
        S = stage + A.T @ S @ (A - B @ K[k])
        S = 0.5 * (S + S.T)
    return RiccatiFactor(K=K, Ginv=Ginv)


def riccati_solve(fac: RiccatiFactor, A: np.ndarray, B: np.ndarray, g: np.ndarray,
                  h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve K U = g + Γᵀh (K the factorised LQ Hessian) and return (U, ΓU), both H×(·).

    g: H×nu input-row terms, h: H×nx state-row terms for x_1 … x_H.  x_0 = 0.
    """
    H = g.shape[0]
    d = np.empty_like(g)
    s = h[H - 1].copy()
    for k in range(H - 1, -1, -1):
        t = g[k] + B.T @ s
        d[k] = fac.Ginv[k] @ t
        if k > 0:
            s = h[k - 1] + A.T @ s - fac.K[k].T @ t
    U = np.empty_like(g)
    X = np.empty_like(h)
    x = np.zeros(A.shape[0])
    for k in range(H):
        U[k] = d[k] - fac.K[k] @ x
        x = A @ x + B @ U[k]
        X[k] = x
    return U, X


def gamma_transpose(A: np.ndarray, B: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Γᵀ v for v = (v_1 … v_H) over the predicted states, by the adjoint recursion."""
    H = v.shape[0]
    out = np.empty((H, B.shape[1]))
    lam = v[H - 1].copy()
    for k in range(H - 1, -1, -1):
        out[k] = B.T @ lam
        if k > 0:
            lam = v[k - 1] + A.T @ lam
    return out


def gamma_times(A: np.ndarray, B: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Γ U: predicted state deviations from the free response (x_0 = 0)."""
    X = np.empty((U.shape[0], A.shape[0]))
    x = np.zeros(A.shape[0])
    for k in range(U.shape[0]):
        x = A @ x + B @ U[k]
        X[k] = x
    return X


@dataclass(frozen=True)
class AdmmData:
    """Everything the generated solver needs, in float64 (the renderer casts)."""
    prob: MpcProblem
    settings: AdmmSettings
    stage2: np.ndarray        # 2M
    terminal2: np.ndarray     # 2L
    input2: np.ndarray        # 2N
    rho_u: np.ndarray         # ρ of the input rows, per ladder level (levels×nu)
    rho_x: np.ndarray         # ρ of the state rows, per ladder level (levels×nx)
    admm: list[RiccatiFactor]  # per level: factor of K = P + σI + Cᵀ diag(ρ) C
    exact: RiccatiFactor      # factor of P (the unconstrained optimum)
    safe_u: np.ndarray        # command (absolute) returned on invalid input


def rho_ladder(settings: AdmmSettings) -> np.ndarray:
    """Factors of the base ρ with a precomputed factorisation each: 10^(i − levels//2)."""
    return 10.0 ** (np.arange(settings.rho_levels) - settings.rho_levels // 2)


def build_admm_data(prob: MpcProblem, settings: AdmmSettings) -> AdmmData:
    nx, nu, H = prob.nx, prob.nu, prob.horizon
    factors = rho_ladder(settings)
    rho_u = np.array([np.full(nu, settings.rho_input * f) for f in factors])
    rho_x = np.array([np.full(nx, settings.rho_state * f) for f in factors])
    stage2, terminal2, input2 = 2.0 * prob.Q, 2.0 * prob.QN, 2.0 * prob.R
    admm = [riccati_factor(prob.A, prob.B, stage2 + np.diag(rx), terminal2 + np.diag(rx),
                           input2 + np.diag(settings.sigma + ru), H) for ru, rx in zip(rho_u, rho_x)]
    exact = riccati_factor(prob.A, prob.B, stage2, terminal2, input2, H)
    return AdmmData(prob=prob, settings=settings, stage2=stage2, terminal2=terminal2, input2=input2,
                    rho_u=rho_u, rho_x=rho_x, admm=admm, exact=exact, safe_u=prob.u_trim.copy())


@dataclass
class SolveResult:
    u: np.ndarray               # first command, absolute (nu)
    U: np.ndarray               # whole input sequence, absolute (H×nu)
    status: int
    iterations: int
    prim_res: float
    dual_res: float
    objective: float            # eq (9) cost of the returned sequence
    cost_trace: list[float] = field(default_factory=list)   # eq (9) cost of every iterate
    iterates: list[np.ndarray] = field(default_factory=list)  # x after every iteration (debug)


class AdmmReference:
    """Stateful numpy twin of the generated solver (same warm start, same steps)."""

    def __init__(self, data: AdmmData):
        self.data = data
        p = data.prob
        self.reset()
        self._weights = [data.stage2] * (p.horizon - 1) + [data.terminal2]

    def reset(self) -> None:
        p = self.data.prob
        self.x = np.zeros((p.horizon, p.nu))
        self.y_u = np.zeros((p.horizon, p.nu))
        self.y_x = np.zeros((p.horizon, p.nx))
        self.level = self.data.settings.rho_levels // 2
        self.warm = False

    # -- one home per equation ------------------------------------------------------------
    def _prox_state(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Proximal step of w·dist(·, [lo, hi]) with parameter ρ_x (soft state rows)."""
        step = self.data.settings.soft_weight / self.data.rho_x[self.level]
        return np.where(v > hi, np.maximum(hi, v - step), np.where(v < lo, np.minimum(lo, v + step), v))

    def _residuals(self, x, Gx, z_u, z_x, y_u, y_x, c):
        """Eq (33): primal ‖Cx − z‖∞ and dual ‖Px + q + Cᵀy‖∞ with their relative scales."""
        d, p = self.data, self.data.prob
        prim = max(np.abs(x - z_u).max(), np.abs(Gx - z_x).max())
        prim_scale = max(np.abs(x).max(), np.abs(Gx).max(), np.abs(z_u).max(), np.abs(z_x).max())
        W = np.array(self._weights)
        Px = x @ d.input2.T + gamma_transpose(p.A, p.B, np.einsum("kij,kj->ki", W, Gx))
        q = gamma_transpose(p.A, p.B, c)
        Cty = y_u + gamma_transpose(p.A, p.B, y_x)
        dual = np.abs(Px + q + Cty).max()
        dual_scale = max(np.abs(Px).max(), np.abs(Cty).max(), np.abs(q).max())
        return prim, prim_scale, dual, dual_scale

    def objective(self, x0: np.ndarray, ref: np.ndarray, U: np.ndarray) -> float:
        """Eq (9): Σ (x_p − r_p)ᵀM(x_p − r_p) + terminal L + Σ u_pᵀ N u_p (deviation U)."""
        p = self.data.prob
        x = x0.copy()
        J = 0.0
        for k in range(p.horizon):
            J += U[k] @ p.R @ U[k]
            x = p.A @ x + p.B @ U[k]
            e = x - ref[k]
            J += e @ (p.QN if k == p.horizon - 1 else p.Q) @ e
        return float(J)

    def _shift_warm_start(self) -> None:
        self.x = np.vstack([self.x[1:], self.x[-1:]])
        self.y_u = np.vstack([self.y_u[1:], np.zeros((1, self.y_u.shape[1]))])
        self.y_x = np.vstack([self.y_x[1:], np.zeros((1, self.y_x.shape[1]))])

    # -- the solve ------------------------------------------------------------------------
    def solve(self, x0_abs: np.ndarray, ref_abs: np.ndarray, trace: bool = False) -> SolveResult:
        """One MPC solve for the measured state and the reference r_1 … r_H (absolute)."""
        d, p, s = self.data, self.data.prob, self.data.settings
        A, B, H = p.A, p.B, p.horizon
        x0_abs = np.asarray(x0_abs, dtype=float).reshape(p.nx)
        ref_abs = np.asarray(ref_abs, dtype=float).reshape(H, p.nx)
        if not (np.all(np.isfinite(x0_abs)) and np.all(np.isfinite(ref_abs))
                and np.abs(x0_abs).max() <= s.input_limit and np.abs(ref_abs).max() <= s.input_limit):
            return SolveResult(u=d.safe_u.copy(), U=np.tile(d.safe_u, (H, 1)), status=INVALID_INPUT,
                               iterations=0, prim_res=0.0, dual_res=0.0, objective=0.0)
        x0 = x0_abs - p.x_trim
        ref = ref_abs - p.x_trim
        free = np.empty((H, p.nx))
        xf = x0
        for k in range(H):
            xf = A @ xf
            free[k] = xf
        W = np.array(self._weights)
        c = np.einsum("kij,kj->ki", W, free - ref)      # 2 Q̄ (Φx0 − R), per stage
        lo_x, hi_x = p.x_min - free, p.x_max - free     # state rows, shifted by Φx0
        lo_u, hi_u = p.u_min, p.u_max

        result_trace: list[float] = []
        if self.warm:
            self._shift_warm_start()
        else:
            self.level = s.rho_levels // 2
        iterations = 0
        status = MAX_ITER
        prim = dual = 0.0
        accepted = False
        if s.unconstrained_shortcut:
            U, X = riccati_solve(d.exact, A, B, np.zeros((H, p.nu)), -c)
            if np.all(U >= lo_u) and np.all(U <= hi_u) and np.all(X >= lo_x) and np.all(X <= hi_x):
                self.x, Gx = U, X
                self.y_u[:] = 0.0
                self.y_x[:] = 0.0
                prim, _, dual, _ = self._residuals(U, X, U, X, self.y_u, self.y_x, c)
                status, accepted = SOLVED, True
        if not accepted:
            x = self.x
            Gx = gamma_times(A, B, x)
            z_u = np.clip(x, lo_u, hi_u)
            z_x = np.clip(Gx, lo_x, hi_x)
            y_u, y_x = self.y_u, self.y_x
            a = s.alpha
            for it in range(1, s.max_iter + 1):
                rho_u, rho_x = d.rho_u[self.level], d.rho_x[self.level]
                g = s.sigma * x + rho_u * z_u - y_u
                h = rho_x * z_x - y_x - c
                xt, Gxt = riccati_solve(d.admm[self.level], A, B, g, h)
                x = a * xt + (1 - a) * x
                Gx = a * Gxt + (1 - a) * Gx
                v_u = a * xt + (1 - a) * z_u
                v_x = a * Gxt + (1 - a) * z_x
                z_u_new = np.clip(v_u + y_u / rho_u, lo_u, hi_u)
                z_x_new = self._prox_state(v_x + y_x / rho_x, lo_x, hi_x)
                y_u = y_u + rho_u * (v_u - z_u_new)
                y_x = y_x + rho_x * (v_x - z_x_new)
                z_u, z_x = z_u_new, z_x_new
                iterations = it
                if trace:
                    result_trace.append(self.objective(x0, ref, np.clip(x, lo_u, hi_u)))
                if it % s.check_interval == 0 or it == s.max_iter:
                    prim, pscale, dual, dscale = self._residuals(x, Gx, z_u, z_x, y_u, y_x, c)
                    if prim <= s.eps_abs + s.eps_rel * pscale and dual <= s.eps_abs + s.eps_rel * dscale:
                        status = SOLVED
                        break
                    if it % s.adapt_interval == 0:
                        self.level = adapt_level(self.level, s.rho_levels, prim, pscale, dual, dscale)
            self.x, self.y_u, self.y_x = x, y_u, y_x
        self.warm = True
        U = np.clip(self.x, lo_u, hi_u)
        if not np.all(np.isfinite(U)):
            self.reset()
            return SolveResult(u=d.safe_u.copy(), U=np.tile(d.safe_u, (H, 1)), status=NUMERICAL_ERROR,
                               iterations=iterations, prim_res=0.0, dual_res=0.0, objective=0.0)
        U_abs = U + p.u_trim
        return SolveResult(u=U_abs[0].copy(), U=U_abs, status=status, iterations=iterations,
                           prim_res=float(prim), dual_res=float(dual),
                           objective=self.objective(x0, ref, U), cost_trace=result_trace)
