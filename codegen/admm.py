"""The ADMM solver (paper eqs 11–14, Algorithm 1, stopping rule eq 33) — numpy reference.

This is, step for step, what the generated C does; the C in double matches it to 1e-10,
iteration for iteration.  Here: the settings, the offline factorisation (the const data) and
:class:`AdmmReference`, the stateful twin of one solver; the iteration itself is
:func:`codegen.admm_batch.solve_batch` (the twin is its batch of one, the ρ tuning runs it on
hundreds of QPs at once), the polish :mod:`codegen.polish`.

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
0 iterations (residuals reported as 0: no stopping test runs).  With a zero input term that
solve needs only the closed-loop matrices A − BK_k and BG_k⁻¹ in its backward pass
(codegen.admm_batch.exact_solve_b), half the work of the general one.

The stopping test (eq 33) follows the C's cost structure: the primal residual ‖Cx − z‖∞ and its
scale come with the iteration (the C forms them in the forward pass that updates x, z, y); the
dual residual ‖Px + q + Cᵀy‖∞ costs two adjoint passes and is formed only when the primal test
passes, at a ρ adaptation and at the iteration cap.  The z-update multiplies by precomputed 1/ρ.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .condense import MpcProblem
from .admm_batch import qp_terms_b, shift_warm_start_b, solve_batch, tables_of
from .polish import PolishSettings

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
    polish: PolishSettings | None = None  # checked exact solve on the guessed active set (codegen.polish);
    #                                   with it, `solved` means that check passed (None: eq 33 ends the solve)

    def __post_init__(self):
        if isinstance(self.polish, dict):          # read back from a context / problem file
            object.__setattr__(self, "polish", PolishSettings(**self.polish))


@dataclass(frozen=True)
class RiccatiFactor:
    """Gains of the backward Riccati recursion for one (stage, input) weighting.

    K[k] (nu×nx) and Ginv[k] = (R' + BᵀS_{k+1}B)⁻¹ (nu×nu) for k = 0 … H−1; for a solve with a
    zero input term (the exact unconstrained optimum) also the closed loop Acl[k] = A − B K[k]
    (nx×nx) and LbT[k] = B Ginv[k] (nx×nu), so that d_k = LbT[k]ᵀ s and s ← h + Acl[k]ᵀ s.
    V[k] = AᵀS_{k+2}Acl[k+1] (0 at k = H−1) is x_{k+1}'s cost-to-go from the stages above, so that
    S_{k+1} = stage + V[k]: where the polish's LQ problem is the unconstrained one from a stage on
    (its free tail, codegen/polish.py), those stages take this factor and the stage below starts
    from V.
    """
    K: np.ndarray
    Ginv: np.ndarray
    Acl: np.ndarray
    LbT: np.ndarray
    V: np.ndarray | None = None


def riccati_factor(A: np.ndarray, B: np.ndarray, stage: np.ndarray, terminal: np.ndarray,
                   input_weight: np.ndarray, horizon: int) -> RiccatiFactor:
    """Factorise the LQ Hessian with weights stage (x_1 … x_{H−1}), terminal (x_H), input."""
    nx, nu = B.shape
    K = np.zeros((horizon, nu, nx))
    Ginv = np.zeros((horizon, nu, nu))
    Acl = np.zeros((horizon, nx, nx))
    LbT = np.zeros((horizon, nx, nu))
    V = np.zeros((horizon, nx, nx))
    S = terminal
    for k in range(horizon - 1, -1, -1):
        G = input_weight + B.T @ S @ B
        G = 0.5 * (G + G.T)
        Gi = np.linalg.inv(G)
        Ginv[k] = 0.5 * (Gi + Gi.T)
        K[k] = Ginv[k] @ (B.T @ S @ A)
        Acl[k] = A - B @ K[k]
        LbT[k] = B @ Ginv[k]
        Vk = A.T @ S @ Acl[k]
        Vk = 0.5 * (Vk + Vk.T)
        if k > 0:
            V[k - 1] = Vk
        S = stage + Vk
    return RiccatiFactor(K=K, Ginv=Ginv, Acl=Acl, LbT=LbT, V=V)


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
    rho_u_inv: np.ndarray     # 1/ρ_u (the z-update multiplies: no division per iteration)
    rho_x_inv: np.ndarray     # 1/ρ_x
    soft_step: np.ndarray     # w/ρ_x, the prox step of the soft state rows, per level (levels×nx)
    admm: list[RiccatiFactor]  # per level: factor of K = P + σI + Cᵀ diag(ρ) C
    exact: RiccatiFactor      # factor of P (the unconstrained optimum)
    safe_u: np.ndarray        # command (absolute) returned on invalid input


def input_rho_scale(prob: MpcProblem) -> np.ndarray:
    """Per-input factor of ρ on the input rows: each input's curvature in the cost (its entry of
    P's first-stage diagonal, 2(N + Σ_k (A^k B)ᵀ Q_k A^k B)) over the mean.  A weakly acting
    input (the boosters' differential barely rolls the robot) gets a proportionally small ρ, as
    OSQP's equilibration would give it; measured: 17 % fewer worst-case iterations and half the
    error on the check distribution (README, "How rho is chosen")."""
    d = np.zeros(prob.nu)
    M = prob.B
    for k in range(prob.horizon):
        Qk = prob.QN if k == prob.horizon - 1 else prob.Q
        d += np.einsum("ij,ik,kj->j", M, Qk, M)
        M = prob.A @ M
    p = 2.0 * (np.diag(prob.R) + d)
    return p / p.mean()


def rho_ladder(settings: AdmmSettings) -> np.ndarray:
    """Factors of the base ρ with a precomputed factorisation each: 10^(i − levels//2)."""
    return 10.0 ** (np.arange(settings.rho_levels) - settings.rho_levels // 2)


def build_admm_data(prob: MpcProblem, settings: AdmmSettings) -> AdmmData:
    nx, nu, H = prob.nx, prob.nu, prob.horizon
    factors = rho_ladder(settings)
    scale = input_rho_scale(prob)
    rho_u = np.array([settings.rho_input * f * scale for f in factors])
    rho_x = np.array([np.full(nx, settings.rho_state * f) for f in factors])
    stage2, terminal2, input2 = 2.0 * prob.Q, 2.0 * prob.QN, 2.0 * prob.R
    admm = [riccati_factor(prob.A, prob.B, stage2 + np.diag(rx), terminal2 + np.diag(rx),
                           input2 + np.diag(settings.sigma + ru), H) for ru, rx in zip(rho_u, rho_x)]
    exact = riccati_factor(prob.A, prob.B, stage2, terminal2, input2, H)
    return AdmmData(prob=prob, settings=settings, stage2=stage2, terminal2=terminal2, input2=input2,
                    rho_u=rho_u, rho_x=rho_x, rho_u_inv=1.0 / rho_u, rho_x_inv=1.0 / rho_x,
                    soft_step=settings.soft_weight / rho_x, admm=admm, exact=exact, safe_u=prob.u_trim.copy())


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
    polish_passes: int = 0      # checked exact solves run (each priced as polish.pass_cost iterations)


class AdmmReference:
    """Stateful numpy twin of the generated solver (same warm start, same steps)."""

    def __init__(self, data: AdmmData):
        self.data = data
        p = data.prob
        self.ut = np.zeros((p.horizon, p.nu))    # input targets of the last solve (offset-free QP)
        self.reset()
        self._weights = [data.stage2] * (p.horizon - 1) + [data.terminal2]
        self._tables = tables_of([data])

    def reset(self) -> None:
        p = self.data.prob
        self.x = np.zeros((p.horizon, p.nu))
        self.y_u = np.zeros((p.horizon, p.nu))
        self.y_x = np.zeros((p.horizon, p.nx))
        self.level = self.data.settings.rho_levels // 2
        self.warm = False
        self.dual_evaluations = 0       # dual residuals formed since the reset (cost accounting)
        self.polish_attempts = 0        # checked exact solves tried since the reset

    # -- cost ---------------------------------------------------------------------------
    def _objective_of(self, U: np.ndarray, X: np.ndarray, ref: np.ndarray) -> float:
        """Eq (9) of the inputs U whose predicted states (deviation, free response included)
        are X: Σ ½uᵀ(2N)u + ½eᵀW_k e, e = x_k − r_k."""
        d = self.data
        J = 0.0
        for k in range(U.shape[0]):
            J += 0.5 * float(U[k] @ (d.input2 @ U[k]))
            e = X[k] - ref[k]
            J += 0.5 * float(e @ (self._weights[k] @ e))
        return J

    def objective(self, x0: np.ndarray, ref: np.ndarray, U: np.ndarray, aff: np.ndarray | None = None) -> float:
        """Eq (9): Σ (x_p − r_p)ᵀM(x_p − r_p) + terminal L + Σ u_pᵀ N u_p (deviation U; ``aff``:
        the affine term per stage of the offset-free QP)."""
        p = self.data.prob
        X = np.empty((p.horizon, p.nx))
        x = x0
        for k in range(p.horizon):
            x = p.A @ x + p.B @ U[k]
            if aff is not None:
                x = x + aff[k]
            X[k] = x
        return self._objective_of(U, X, ref)

    # -- the solve ------------------------------------------------------------------------
    def solve(self, x0_abs: np.ndarray, ref_abs: np.ndarray, trace: bool = False,
              offset: tuple[np.ndarray, np.ndarray] | None = None) -> SolveResult:
        """One MPC solve for the measured state and the reference r_1 … r_H (absolute).

        ``offset = (u_target, aff)`` (H×nu, H×nx) solves the offset-free QP of ``<prefix>_step`` in
        v = u − u_target: dynamics x_{k+1} = A x_k + B v_k + aff_k (aff_k = B u_target,k + Ed d),
        input bounds u_min − u_target,k … u_max − u_target,k, cost ‖v‖_N + ‖x − r‖_M; the warm start
        is shifted in u and re-expressed in v.  None: the plain QP (u_target = 0, aff = 0)."""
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
        ut_prev = self.ut
        self.ut = np.zeros((H, p.nu)) if offset is None else np.asarray(offset[0], dtype=float).reshape(H, p.nu)
        aff = None if offset is None else np.asarray(offset[1], dtype=float).reshape(H, p.nx)
        one = lambda a: np.asarray(a, dtype=float)[None]   # noqa: E731 -- the batch of one
        free, c, lo_x, hi_x = (t[0] for t in qp_terms_b(d, one(x0), one(ref), None if aff is None else one(aff)))
        lo_u, hi_u = (p.u_min, p.u_max) if offset is None else (p.u_min - self.ut, p.u_max - self.ut)

        result_trace: list[float] = []
        if self.warm:
            x, y_u, y_x = shift_warm_start_b(one(self.x), one(self.y_u), one(self.y_x))
            self.x, self.y_u, self.y_x = x[0], y_u[0], y_x[0]
            self.x = self.x + (np.vstack([ut_prev[1:], ut_prev[-1:]]) - self.ut)

        def on_iteration(xb):
            result_trace.append(self.objective(x0, ref, np.clip(xb[0], lo_u, hi_u), aff))
        out = solve_batch(d, self._tables, np.zeros(1, dtype=int), one(c),
                          one(np.broadcast_to(lo_u, (H, p.nu))), one(np.broadcast_to(hi_u, (H, p.nu))),
                          one(lo_x), one(hi_x), one(self.x), one(self.y_u), one(self.y_x),
                          np.array([self.level]), np.array([self.warm]), on_iteration if trace else None)
        self.x, self.y_u, self.y_x, self.level = out.x[0], out.y_u[0], out.y_x[0], int(out.level[0])
        self.dual_evaluations += int(out.dual_evaluations[0])
        self.polish_attempts += int(out.polish_attempts[0])
        status, iterations, passes = int(out.status[0]), int(out.iterations[0]), int(out.polish_passes[0])
        prim, dual, accepted = float(out.prim[0]), float(out.dual[0]), bool(out.accepted[0])
        Gx_exact = out.Gx[0]
        self.warm = True
        U = np.clip(self.x, lo_u, hi_u)

        def numerical_error() -> SolveResult:
            # as the C: a non-finite iterate, cost or residual (an overflow that clamping would
            # hide as a saturated command) gives the safe command and clears the warm start
            self.reset()
            return SolveResult(u=d.safe_u.copy(), U=np.tile(d.safe_u, (H, 1)), status=NUMERICAL_ERROR,
                               iterations=iterations, prim_res=0.0, dual_res=0.0, objective=0.0, polish_passes=passes)
        if not np.all(np.isfinite(self.x)):
            return numerical_error()
        U_abs = U + p.u_trim if offset is None else np.clip((U + self.ut) + p.u_trim, p.u_min + p.u_trim,
                                                             p.u_max + p.u_trim)
        with np.errstate(over="ignore", invalid="ignore"):
            cost = self._objective_of(U, Gx_exact + free, ref) if accepted else self.objective(x0, ref, U, aff)
        if not (np.isfinite(cost) and np.isfinite(prim) and np.isfinite(dual)):
            return numerical_error()
        return SolveResult(u=U_abs[0].copy(), U=U_abs, status=status, iterations=iterations,
                           prim_res=float(prim), dual_res=float(dual), objective=cost, cost_trace=result_trace,
                           polish_passes=passes)
