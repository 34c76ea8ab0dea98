"""The MPC problem (eq 9–10) and its condensed QP in OSQP form (eqs 15–25).

Pure numpy: no I/O.  :class:`MpcProblem` is dimension-generic (any nx, nu, horizon);
:func:`problem_from_config` builds the robot's attitude problem from a robot file.

Condensing: X = Φ x0 + Γ U with Φ = [A; A²; …; A^H], Γᵢⱼ = A^{i−j} B (block lower
triangular).  The QP is  min ½ UᵀPU + qᵀU  s.t.  l ≤ C U ≤ u  with C = [I; Γ],
P = 2(ΓᵀQ̄Γ + N̄), q = 2ΓᵀQ̄(Φx0 − R), state bounds shifted by Φx0.  The paper's
eqs (29)–(32) invert the non-square Tₚ; we use the rows of Γ instead.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from .model import discretise_zoh, linearise_hover
from .robot import ConfigError, RobotConfig


@dataclass(frozen=True)
class MpcProblem:
    """Discrete linear MPC in deviation variables about (x_trim, u_trim)."""
    A: np.ndarray            # nx×nx discrete dynamics
    B: np.ndarray            # nx×nu
    Q: np.ndarray            # stage weight M on x_1 … x_{H−1}
    QN: np.ndarray           # terminal weight L on x_H
    R: np.ndarray            # input weight N on u_0 … u_{H−1}
    x_min: np.ndarray        # state bounds (deviation)
    x_max: np.ndarray
    u_min: np.ndarray        # input bounds (deviation)
    u_max: np.ndarray
    horizon: int
    ts: float
    x_trim: np.ndarray
    u_trim: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]

    @property
    def nx(self) -> int:
        return self.A.shape[0]

    @property
    def nu(self) -> int:
        return self.B.shape[1]

    @property
    def n(self) -> int:
        """Number of QP variables (the stacked input sequence)."""
        return self.nu * self.horizon

    @property
    def m(self) -> int:
        """Number of QP constraint rows: input rows, then predicted-state rows."""
        return (self.nu + self.nx) * self.horizon


def unsteerable_mode(A: np.ndarray, B: np.ndarray) -> tuple[complex, np.ndarray] | None:
    """PBH test: the first eigenvalue |λ| ≥ 1 of the discrete A with rank [A − λI, B] < nx, and
    its left eigenvector w (wᵀA = λwᵀ, wᵀB = 0: the mode no input reaches); None when (A, B)
    is stabilisable."""
    nx = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1.0 - 1e-12:
            M = np.hstack([A - lam * np.eye(nx), B])
            if np.linalg.matrix_rank(M, tol=1e-9) < nx:
                w = np.linalg.svd(M.conj().T)[2][-1].conj()
                return complex(lam), w
    return None


def is_stabilisable(A: np.ndarray, B: np.ndarray) -> bool:
    """PBH test: rank [A − λI, B] = nx for every eigenvalue |λ| ≥ 1 of the discrete A."""
    return unsteerable_mode(A, B) is None


def terminal_weight_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Terminal L from the discrete algebraic Riccati equation (infinite-horizon cost-to-go)."""
    S = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return 0.5 * (S + S.T)


def check_weights(Q: np.ndarray, QN: np.ndarray, R: np.ndarray, where: str = "") -> None:
    """M, L positive semidefinite and N positive definite, else a ConfigError naming the field."""
    for name, W, strict in (("stage_weight", Q, False), ("terminal_weight", QN, False), ("input_weight", R, True)):
        if not np.allclose(W, W.T):
            raise ConfigError(f"{where}mpc.{name}: not symmetric")
        low = float(np.linalg.eigvalsh(W).min())
        if strict and low <= 0:
            raise ConfigError(f"{where}mpc.{name}: input weight N must be positive definite (smallest eigenvalue {low:g})")
        if not strict and low < -1e-12 * max(1.0, float(np.abs(W).max())):
            raise ConfigError(f"{where}mpc.{name}: must be positive semidefinite (smallest eigenvalue {low:g})")


def build_problem(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, *, horizon: int, ts: float,
                  x_min: np.ndarray, x_max: np.ndarray, u_min: np.ndarray, u_max: np.ndarray,
                  QN: np.ndarray | None = None, x_trim: np.ndarray | None = None,
                  u_trim: np.ndarray | None = None, state_names: tuple[str, ...] | None = None,
                  input_names: tuple[str, ...] | None = None, where: str = "",
                  model_field: str = "model", model_hint: str = "") -> MpcProblem:
    """Validate and assemble an :class:`MpcProblem`; ``QN=None`` takes the DARE terminal weight.
    Errors start with ``where``; ``model_field`` and ``model_hint`` name what (A, B) came from."""
    A, B, Q, R = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (A, B, Q, R))
    nx, nu = B.shape
    if A.shape != (nx, nx) or Q.shape != (nx, nx) or R.shape != (nu, nu):
        raise ConfigError(f"{where}inconsistent dimensions: A {A.shape}, B {B.shape}, Q {Q.shape}, R {R.shape}")
    names = state_names or tuple(f"x{i}" for i in range(nx))
    mode = unsteerable_mode(A, B)
    if mode is not None:
        lam, w = mode
        along = ", ".join(names[i] for i in np.flatnonzero(np.abs(w) > 0.1 * np.abs(w).max()))
        lam_text = f"{lam.real:.4g}" if abs(lam.imag) < 1e-12 else f"{lam:.4g}"
        raise ConfigError(f"{where}{model_field}: (A, B) is not stabilisable: no input reaches the mode along "
                          f"{along} (eigenvalue {lam_text}, not inside the unit circle){model_hint}")
    check_weights(Q, Q if QN is None else QN, R, where)
    if QN is None:
        QN = terminal_weight_dare(A, B, Q, R)
    vec = lambda v, k: np.asarray(v, dtype=float).reshape(k)  # noqa: E731
    x_min, x_max, u_min, u_max = vec(x_min, nx), vec(x_max, nx), vec(u_min, nu), vec(u_max, nu)
    inputs = input_names or tuple(f"u{i}" for i in range(nu))
    for name, lo, hi, labels in (("state", x_min, x_max, names), ("input", u_min, u_max, inputs)):
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            i = int(bad[0])
            raise ConfigError(f"{where}{name} bound of {labels[i]}: lower bound {lo[i]:g} above upper bound {hi[i]:g}")
    if not (np.all(u_min <= 0) and np.all(u_max >= 0)):
        raise ConfigError(f"{where}input bounds: the trim input lies outside them")
    return MpcProblem(
        A=A, B=B, Q=Q, QN=np.asarray(QN, dtype=float), R=R, x_min=x_min, x_max=x_max,
        u_min=u_min, u_max=u_max, horizon=int(horizon), ts=float(ts),
        x_trim=np.zeros(nx) if x_trim is None else vec(x_trim, nx),
        u_trim=np.zeros(nu) if u_trim is None else vec(u_trim, nu),
        state_names=state_names or tuple(f"x{i}" for i in range(nx)),
        input_names=input_names or tuple(f"u{i}" for i in range(nu)))


def problem_from_config(config: RobotConfig) -> MpcProblem:
    """The robot's attitude MPC: hover linearisation, ZOH at Ts, bounds and weights from the file."""
    p, mpc = config.robot, config.mpc
    where = f"{config.source}: "
    lin = linearise_hover(p)
    Ad, Bd = discretise_zoh(lin.A, lin.B, mpc.ts)
    Q = np.diag(mpc.stage_weight)
    R = np.diag(mpc.input_weight)
    QN = None if mpc.terminal_weight == "dare" else np.diag(mpc.terminal_weight)
    x_bound = np.deg2rad(np.concatenate([mpc.angle_bound_deg, mpc.rate_bound_deg]))
    lo = np.array([p.lift_force[0]] * 4 + [p.booster_force[0]] * 2)
    hi = np.array([p.lift_force[1]] * 4 + [p.booster_force[1]] * 2)
    return build_problem(Ad, Bd, Q, R, QN=QN, horizon=mpc.horizon, ts=mpc.ts,
                         x_min=-x_bound, x_max=x_bound, u_min=lo - lin.u_trim, u_max=hi - lin.u_trim,
                         x_trim=lin.x_trim, u_trim=lin.u_trim,
                         state_names=lin.state_names, input_names=lin.input_names, where=where,
                         model_field="robot",
                         model_hint="; the rotor torque map comes from robot.kf, robot.km, robot.inertia, "
                                    "robot.arm_length, robot.booster_arm")


# --------------------------------------------------------------------------- condensing

def prediction_matrices(prob: MpcProblem) -> tuple[np.ndarray, np.ndarray]:
    """Φ (nx·H × nx) and Γ (nx·H × nu·H) with X = Φ x0 + Γ U (eqs 15–18)."""
    nx, nu, H = prob.nx, prob.nu, prob.horizon
    powers = [np.eye(nx)]
    for _ in range(H):
        powers.append(prob.A @ powers[-1])
    Phi = np.vstack(powers[1:])
    Gamma = np.zeros((nx * H, nu * H))
    for i in range(H):
        for j in range(i + 1):
            Gamma[i * nx:(i + 1) * nx, j * nu:(j + 1) * nu] = powers[i - j] @ prob.B
    return Phi, Gamma


def stacked_weights(prob: MpcProblem) -> tuple[np.ndarray, np.ndarray]:
    """Q̄ = blkdiag(M, …, M, L) over x_1 … x_H and N̄ = blkdiag(N, …, N)."""
    H = prob.horizon
    Qbar = scipy.linalg.block_diag(*([prob.Q] * (H - 1) + [prob.QN]))
    Rbar = scipy.linalg.block_diag(*([prob.R] * H))
    return Qbar, Rbar


@dataclass(frozen=True)
class CondensedQP:
    """The condensed QP's fixed matrices; :meth:`vectors` gives q, l, u for a measurement."""
    prob: MpcProblem
    Phi: np.ndarray
    Gamma: np.ndarray
    Qbar: np.ndarray
    P: np.ndarray
    C: np.ndarray

    def vectors(self, x0: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, l, u for the deviation state x0 and the deviation reference r_1 … r_H (H×nx)."""
        prob = self.prob
        free = self.Phi @ x0
        q = 2.0 * self.Gamma.T @ (self.Qbar @ (free - np.asarray(ref).reshape(-1)))
        H = prob.horizon
        l = np.concatenate([np.tile(prob.u_min, H), np.tile(prob.x_min, H) - free])
        u = np.concatenate([np.tile(prob.u_max, H), np.tile(prob.x_max, H) - free])
        return q, l, u

    def cost_constant(self, x0: np.ndarray, ref: np.ndarray) -> float:
        """The part of eq (9) that does not depend on U: J = ½UᵀPU + qᵀU + constant."""
        e = self.Phi @ x0 - np.asarray(ref).reshape(-1)
        return float(e @ self.Qbar @ e)


def condense(prob: MpcProblem) -> CondensedQP:
    Phi, Gamma = prediction_matrices(prob)
    Qbar, Rbar = stacked_weights(prob)
    P = 2.0 * (Gamma.T @ Qbar @ Gamma + Rbar)
    P = 0.5 * (P + P.T)
    C = np.vstack([np.eye(prob.n), Gamma])
    return CondensedQP(prob=prob, Phi=Phi, Gamma=Gamma, Qbar=Qbar, P=P, C=C)


def sparse_qp(prob: MpcProblem, x0: np.ndarray, ref: np.ndarray):
    """The same MPC with the states as variables and the dynamics as equalities.

    Variables [u_0 … u_{H−1}, x_1 … x_H]; returns (P, q, A, l, u) as scipy sparse / numpy,
    for an independent check of the condensing with OSQP.
    """
    nx, nu, H = prob.nx, prob.nu, prob.horizon
    Qbar, Rbar = stacked_weights(prob)
    r = np.asarray(ref).reshape(-1)
    P = sp.block_diag([2.0 * Rbar, 2.0 * Qbar], format="csc")
    q = np.concatenate([np.zeros(nu * H), -2.0 * Qbar @ r])
    # x_{k+1} − A x_k − B u_k = 0 (x_0 given)
    Bu = sp.kron(sp.eye(H), prob.B)
    Ax = sp.eye(nx * H) - sp.kron(sp.eye(H, k=-1), prob.A)
    Aeq = sp.hstack([-Bu, Ax])
    beq = np.concatenate([prob.A @ x0, np.zeros(nx * (H - 1))])
    Aineq = sp.eye(nu * H + nx * H)
    lo = np.concatenate([np.tile(prob.u_min, H), np.tile(prob.x_min, H)])
    hi = np.concatenate([np.tile(prob.u_max, H), np.tile(prob.x_max, H)])
    A = sp.vstack([Aeq, Aineq], format="csc")
    return P, q, A, np.concatenate([beq, lo]), np.concatenate([beq, hi])
