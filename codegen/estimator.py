"""Offset-free, delay-aware MPC (issue 11): disturbance model, observer gains, targets — numpy.

Pure numpy/scipy, no I/O.  The generator computes everything here offline; the generated
``<prefix>_step`` and its numpy twin (:class:`OffsetFreeTwin`) run the online part.

Disturbance model.  The rotors act on the attitude only through their torque, B = E·T with
E = [0; J⁻¹] (torque → Euler acceleration at hover) and T the 3×6 rotor torque map of eq (6).
A constant external torque d (N·m, body axes) enters the same way:

    x⁺ = A x + B u + E_d d,    d⁺ = d,          E_d = ZOH of E over Ts (so B = E_d T exactly)

Observer.  The augmented state z = [x; d] is estimated from the measured attitude and rates
(y = x + noise) by a steady-state Kalman filter in "current" form: with the a-priori covariance P
of the DARE,  L = P Cᵀ (C P Cᵀ + V)⁻¹,  ẑ = ẑ⁻ + L (y − C ẑ⁻),  ẑ⁻_next = A_a ẑ + B_a u_applied.
The observer is driven by the command actually applied (clamped to the rotor box), so saturation
cannot wind the estimate up; |d̂| is also kept inside the box ``d_limit`` (a few times the
rotors' own authority), so a corrupted measurement cannot push it to infinity.

Delay.  A measurement taken δ steps ago updates the estimate of that past time; the state the QP
starts from is that estimate predicted forward over δ with the commands already sent (a static
buffer of the last commands).  The flight computer's true δ is known only to lie in a band
[delay_steps, max_delay_steps]: one observer runs per δ of the band (the same gain; each is driven
by the command applied δ steps before its measurement), each scores its innovations ν by an
exponentially weighted mean of νᵀS⁻¹ν (S = C P Cᵀ + V, the innovation covariance of the DARE;
window ``DELAY_SCORE_WINDOW_S``), and the controller flies with the best-scoring δ, switching
only when another scores lower by more than ``switch_margin``: twice the score's standard deviation
under the noise model (for the right δ, νᵀS⁻¹ν is χ² with nx degrees of freedom; averaged over the
window its variance is 2 nx (1 − λ)/(1 + λ)).  So a switch needs evidence beyond the sensor noise:
a flight whose innovations are all below the noise model (no noise, or unmodelled dynamics that fit
every δ alike) keeps its δ.  A δ the controller does not expect costs a one-step timing error
on every moving reference (ṙ·Ts) and, with a fast loop and a rotor lag, stability; the
measurements themselves tell the δ (a command shows in them δ steps later), so the band's
observers identify it within a few steps.  The rotors' response lag shows as latency too: a band
wider than the measurement delay identifies the loop's effective latency.  A band of one δ is the
fixed nominal delay.

Targets and feedforward.  For a reference r_1 … r_H, stage k needs the torque
τ_k = argmin ‖E_d τ − (r_{k+1} − A r_k)‖_M (the model's one-step mismatch in the cost's own
metric), and the rotors must supply τ_k − d̂.  The input target is the least-N-norm rotor force
deviation giving that torque (exact zero steady-state error when it lies inside the rotor box),
otherwise the closest achievable torque within the box (a 6-variable bounded least squares).
The QP then penalises ‖u_k − u_target,k‖_N instead of ‖u_k‖_N, and its free response includes
the estimated disturbance.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg
from scipy.linalg import expm

from .condense import CondensedQP, MpcProblem


DELAY_SCORE_WINDOW_S = 0.5   # time constant of the innovation scores that identify the delay, s
DELAY_SWITCH_SIGMAS = 2.0    # another delay is flown once its score is lower by this many standard deviations


@dataclass(frozen=True)
class EstimatorSettings:
    """The robot file's [estimator] section (SI units: rad, rad/s, N m)."""
    enabled: bool = False             # disturbance observer + offset-free target
    feedforward: bool = False         # penalise the deviation from the reference's own inputs
    delay_steps: int = 0              # nominal measurement delay of the flight computer, steps
    max_delay_steps: int | None = None  # the longest possible delay: identified within [delay_steps, this]
    angle_noise_std: float = 1.745e-3  # measurement noise on the angles, rad (0.1 deg)
    rate_noise_std: float = 8.727e-3   # measurement noise on the rates, rad/s (0.5 deg/s)
    state_process_std: float = 1e-2    # model error per step on each state, (rad, rad/s)
    disturbance_accel_std: float = 0.1  # random walk of the disturbance per step, as the angular
                                        # acceleration it causes (rad/s^2): the same on every axis


@dataclass(frozen=True)
class OffsetFreeData:
    """Everything the online part needs, computed offline (float64)."""
    A: np.ndarray          # nx×nx   discrete dynamics
    B: np.ndarray          # nx×nu
    Ed: np.ndarray         # nx×nd   discrete disturbance input (ZOH of E)
    T: np.ndarray          # nd×nu   rotor torque map (eq 6): B = Ed·T
    Aa: np.ndarray         # (nx+nd)²  augmented dynamics
    Ba: np.ndarray         # (nx+nd)×nu
    L: np.ndarray          # (nx+nd)×nx  steady-state Kalman gain (current form)
    torque_ls: np.ndarray  # nd×nx   τ = torque_ls (r_{k+1} − A r_k): weighted least squares
    min_norm: np.ndarray   # nu×nd   least-N-norm u with T u = τ
    torque_weight: np.ndarray  # nd×nd  metric of the closest achievable torque (Ed' M Ed)
    d_limit: np.ndarray    # nd      box on the estimate, N m
    delay: int             # nominal delay (the one assumed until the measurements tell another)
    feedforward: bool
    u_min: np.ndarray      # rotor box (deviation from trim)
    u_max: np.ndarray
    delays: tuple[int, ...] = (0,)   # the band of delays one observer each runs for, nominal first
    innov_weight: np.ndarray | None = None  # nx×nx  S⁻¹, S = C P Cᵀ + V: innovation covariance
    forget: float = 0.0      # per-step weight of the innovation score's past (window DELAY_SCORE_WINDOW_S)
    switch_margin: float = 0.0  # score difference that switches the delay flown (DELAY_SWITCH_SIGMAS std)

    @property
    def nx(self) -> int:
        return self.A.shape[0]

    @cached_property
    def target_ls(self) -> "TargetLs":
        """The input target's box least squares data (:func:`target_ls`)."""
        return target_ls(self.T, self.torque_weight)

    @property
    def nd(self) -> int:
        return self.Ed.shape[1]


def disturbance_input(A_cont: np.ndarray, E_cont: np.ndarray, ts: float) -> np.ndarray:
    """ZOH discretisation of a constant input through E (the same exponential as B's)."""
    nx, nd = E_cont.shape
    aug = np.zeros((nx + nd, nx + nd))
    aug[:nx, :nx] = A_cont
    aug[:nx, nx:] = E_cont
    return expm(aug * ts)[:nx, nx:]


def kalman_gain(Aa: np.ndarray, Ca: np.ndarray, W: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state Kalman filter (current form): (L, P) with P the a-priori covariance from the
    DARE  P = Aa P Aaᵀ − Aa P Caᵀ (Ca P Caᵀ + V)⁻¹ Ca P Aaᵀ + W  and  L = P Caᵀ (Ca P Caᵀ + V)⁻¹."""
    P = scipy.linalg.solve_discrete_are(Aa.T, Ca.T, W, V)
    P = 0.5 * (P + P.T)
    S = Ca @ P @ Ca.T + V
    L = np.linalg.solve(S, Ca @ P).T        # P Caᵀ S⁻¹ (S symmetric)
    return L, P


def offset_free_data(prob: MpcProblem, A_cont: np.ndarray, E_cont: np.ndarray, torque_map: np.ndarray,
                     inertia: np.ndarray, settings: EstimatorSettings) -> OffsetFreeData:
    """The observer gain, the target maps and the estimate's box for ``prob``.

    The disturbance's random walk is stated as the angular acceleration it causes, the same on
    every axis (σ_d,i = σ_a·J_i): measured on the default robot, a walk scaled by each axis's torque
    authority instead makes the light roll axis (Jx = 0.46) estimate so fast that one step of
    unmodelled measurement delay destabilises it, while the acceleration scaling keeps roll, pitch
    and yaw robust to a delay 0 ↔ 1 mismatch (see tests/test_estimator.py)."""
    nx, nu = prob.nx, prob.nu
    Ed = disturbance_input(A_cont, E_cont, prob.ts)
    nd = Ed.shape[1]
    Aa = np.block([[prob.A, Ed], [np.zeros((nd, nx)), np.eye(nd)]])
    Ba = np.vstack([prob.B, np.zeros((nd, nu))])
    Ca = np.hstack([np.eye(nx), np.zeros((nx, nd))])
    n_ang = nx // 2
    V = np.diag([settings.angle_noise_std ** 2] * n_ang + [settings.rate_noise_std ** 2] * (nx - n_ang))
    # the rotors' own authority per axis: the largest torque the rotor box can give about it
    authority = np.abs(torque_map) @ np.maximum(np.abs(prob.u_min), np.abs(prob.u_max))
    d_std = settings.disturbance_accel_std * np.asarray(inertia, dtype=float)
    W = np.diag(np.concatenate([np.full(nx, settings.state_process_std ** 2), d_std ** 2]))
    L, P = kalman_gain(Aa, Ca, W, V)
    S = Ca @ P @ Ca.T + V
    innov_weight = np.linalg.inv(0.5 * (S + S.T))
    lo = int(settings.delay_steps)
    forget = float(np.exp(-prob.ts / DELAY_SCORE_WINDOW_S))
    hi = lo if settings.max_delay_steps is None else int(settings.max_delay_steps)
    Mw = prob.Q
    torque_weight = Ed.T @ Mw @ Ed
    torque_ls = np.linalg.solve(torque_weight, Ed.T @ Mw)
    Ninv = np.linalg.inv(prob.R)
    min_norm = Ninv @ torque_map.T @ np.linalg.inv(torque_map @ Ninv @ torque_map.T)
    # the estimate's box: 4x the authority (a larger disturbance cannot be held anyway, and the
    # estimate stays finite whatever it is fed)
    return OffsetFreeData(A=prob.A, B=prob.B, Ed=Ed, T=np.asarray(torque_map, dtype=float), Aa=Aa, Ba=Ba, L=L,
                          torque_ls=torque_ls, min_norm=min_norm, torque_weight=torque_weight,
                          d_limit=4.0 * authority, delay=lo,
                          feedforward=bool(settings.feedforward), u_min=prob.u_min, u_max=prob.u_max,
                          delays=tuple(range(lo, hi + 1)), innov_weight=0.5 * (innov_weight + innov_weight.T),
                          forget=forget, switch_margin=switch_margin(nx, forget))


def switch_margin(nx: int, forget: float) -> float:
    """DELAY_SWITCH_SIGMAS standard deviations of the innovation score under the noise model: the
    exponentially weighted mean (1 − λ) Σ λ^j χ²_nx has variance 2 nx (1 − λ)/(1 + λ)."""
    return float(DELAY_SWITCH_SIGMAS * np.sqrt(2.0 * nx * (1.0 - forget) / (1.0 + forget)))


BLS_REG = 1e-9   # the input target's least-norm tie-break, relative to trace(T'WT)/nu
BLS_TOL_EPS = 64    # its multiplier test: this many machine epsilons of the terms' size


def bls_tol(double: bool = True) -> float:
    """The box least squares' multiplier tolerance for the float type (the C's BLS_TOL)."""
    return BLS_TOL_EPS * float(np.finfo(np.float64 if double else np.float32).eps)


@dataclass(frozen=True)
class TargetLs:
    """The input target's box least squares  min ½‖T u − τ‖²_W + ½ε‖u‖²  s.t. lo ≤ u ≤ hi
    (ε = BLS_REG·trace(TᵀWT)/nu: the closest achievable torque, then the least-norm forces), in the
    two forms its working sets are solved in.  With a free set F of at least nd inputs, the range
    form: u_F = T_Fᵀ y with (T_F T_Fᵀ + εW⁻¹) y = r (nd×nd, conditioned like T's rows, not like
    TᵀWT + εI, whose ε-pivots float32 cannot resolve); with fewer, the nf×nf normal equations of
    H = TᵀWT + εI."""
    T: np.ndarray        # nd×nu
    WT: np.ndarray       # nd×nu   W T
    H: np.ndarray        # nu×nu   TᵀWT + εI
    Wi: np.ndarray       # nd×nd   ε W⁻¹
    eps: float


def target_ls(T: np.ndarray, W: np.ndarray, reg: float = BLS_REG) -> TargetLs:
    nu = T.shape[1]
    Hm = T.T @ W @ T
    eps = reg * float(np.trace(Hm)) / nu
    Wi = eps * np.linalg.inv(W)
    return TargetLs(T=T, WT=W @ T, H=Hm + eps * np.eye(nu), Wi=0.5 * (Wi + Wi.T), eps=eps)


def box_least_squares(ls: TargetLs, tau: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      max_iter: int = 50, tol: float | None = None) -> np.ndarray:
    """min ½‖T u − τ‖²_W + ½ε‖u‖² s.t. lo ≤ u ≤ hi: a primal active-set method (exact at
    termination, at most ``max_iter`` working-set changes; the C runs the same bounded loop and
    the same forms, see :class:`TargetLs`).  Always returns a point inside the box."""
    nd, n = ls.T.shape
    tol = bls_tol() if tol is None else tol
    u = np.clip(np.zeros(n), lo, hi)
    fixed = np.zeros(n, dtype=int)            # working set: +1 / -1 held at the upper / lower bound
    for _ in range(max_iter):
        F, X = np.flatnonzero(fixed == 0), np.flatnonzero(fixed)
        target = u.copy()
        if len(F):
            r = tau - ls.T[:, X] @ u[X]
            if len(F) >= nd:
                TF = ls.T[:, F]
                target[F] = TF.T @ np.linalg.solve(TF @ TF.T + ls.Wi, r)
            else:
                target[F] = np.linalg.solve(ls.H[np.ix_(F, F)], ls.WT[:, F].T @ r)
        step = target - u
        # longest feasible step towards the working set's optimum
        alpha, block, side = 1.0, -1, 0
        for i in F:
            if step[i] > 0 and u[i] + step[i] > hi[i]:
                a, s = (hi[i] - u[i]) / step[i], 1
            elif step[i] < 0 and u[i] + step[i] < lo[i]:
                a, s = (lo[i] - u[i]) / step[i], -1
            else:
                continue
            if a < alpha:
                alpha, block, side = a, i, s
        u = np.clip(u + alpha * step, lo, hi)
        if block >= 0:              # held exactly at the bound it met, on that side
            fixed[block] = side
            u[block] = hi[block] if side > 0 else lo[block]
            continue
        grad = ls.WT.T @ (ls.T @ u - tau) + ls.eps * u
        # a bound variable may leave when its multiplier has the wrong sign beyond the rounding
        # of its terms (tol: a few machine epsilons of the float type)
        scale = np.abs(ls.WT).T @ (np.abs(ls.T) @ np.abs(u) + np.abs(tau)) + ls.eps * np.abs(u)
        wrong = [-fixed[i] * grad[i] for i in X]
        if not len(X) or min(wrong) >= -tol * scale.max():
            return u
        fixed[X[int(np.argmin(wrong))]] = 0
    return u


def input_target(data: OffsetFreeData, tau: np.ndarray) -> np.ndarray:
    """Rotor force deviation for the rotor torque τ: least N-norm exact solution when it lies in
    the box, else the closest achievable torque (in the ``torque_weight`` metric) within the box,
    a tiny N-regularisation making it unique."""
    u = data.min_norm @ tau
    if np.all(u >= data.u_min) and np.all(u <= data.u_max):
        return u
    return box_least_squares(data.target_ls, np.asarray(tau, dtype=float), data.u_min, data.u_max)


def stage_torques(data: OffsetFreeData, ref_dev: np.ndarray) -> np.ndarray:
    """τ_k the reference itself needs, k = 0 … H−1 (H×nd); τ_0 repeats τ_1 (r_0 is not given)."""
    ref_dev = np.asarray(ref_dev, dtype=float)
    H = ref_dev.shape[0]
    tau = np.zeros((H, data.nd))
    for k in range(1, H):
        tau[k] = data.torque_ls @ (ref_dev[k] - data.A @ ref_dev[k - 1])
    tau[0] = tau[1] if H > 1 else 0.0
    return tau


def input_targets(data: OffsetFreeData, ref_dev: np.ndarray, d_hat: np.ndarray) -> np.ndarray:
    """The rotor force deviations the QP's input weight is centred on (H×nu): the reference's
    own inputs with feedforward, else the steady state that cancels d̂ (both within the box)."""
    H = np.asarray(ref_dev).shape[0]
    if data.feedforward:
        tau = stage_torques(data, ref_dev) - d_hat
    else:
        tau = np.tile(-np.asarray(d_hat, dtype=float), (H, 1))
    return np.array([input_target(data, t) for t in tau])


def disturbance_free_response(qp: CondensedQP, Ed: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Stacked x_1 … x_H driven by the constant disturbance alone (x0 = 0, U = 0)."""
    prob = qp.prob
    c = Ed @ d
    out, x = [], np.zeros(prob.nx)
    for _ in range(prob.horizon):
        x = prob.A @ x + c
        out.append(x)
    return np.concatenate(out)


def offset_free_vectors(qp: CondensedQP, x0: np.ndarray, ref: np.ndarray, u_target: np.ndarray,
                        d_free: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, l, u of the QP with the disturbance's free response ``d_free`` (stacked, see
    :func:`disturbance_free_response`) and the input targets (H×nu), all deviations.  With
    d_free = 0 and u_target = 0 this is exactly :meth:`CondensedQP.vectors`."""
    prob = qp.prob
    H = prob.horizon
    free = qp.Phi @ x0 + d_free
    Rbar_ut = np.concatenate([prob.R @ ut for ut in np.asarray(u_target).reshape(H, prob.nu)])
    q = 2.0 * qp.Gamma.T @ (qp.Qbar @ (free - np.asarray(ref).reshape(-1))) - 2.0 * Rbar_ut
    l = np.concatenate([np.tile(prob.u_min, H), np.tile(prob.x_min, H) - free])
    u = np.concatenate([np.tile(prob.u_max, H), np.tile(prob.x_max, H) - free])
    return q, l, u


class Estimator:
    """The observers and command buffer of ``<prefix>_step`` (shared by both numpy twins): per
    delay δ of the band, the estimate ẑ of [x; d] at the time its measurement was taken and its
    innovation score; the commands of the last max(δ) steps, oldest first; the δ flown.
    Deviations from the trim."""

    def __init__(self, data: OffsetFreeData, nu: int):
        self.data, self.nu = data, nu
        self.reset()

    def reset(self) -> None:
        nz, nh = self.data.nx + self.data.nd, len(self.data.delays)
        self.z_prior, self.z_post = np.zeros((nh, nz)), np.zeros((nh, nz))
        self.score = np.zeros(nh)
        self.selected = 0                      # index into data.delays: the nominal delay
        self.sent = np.zeros((max(self.data.delays), self.nu))
        self.started = False

    @property
    def delay(self) -> int:
        """The delay flown now, steps."""
        return self.data.delays[self.selected]

    @property
    def disturbance(self) -> np.ndarray:
        return self.z_prior[self.selected, self.data.nx:].copy()

    def correct(self, y_dev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x̂ now, d̂): correct every delay's estimate of its measurement's time, fly the delay
        whose innovations score best, predict its estimate over that delay with the commands
        already sent."""
        o, nx = self.data, self.data.nx
        if not self.started:
            self.z_prior[:] = np.concatenate([y_dev, np.zeros(o.nd)])
            self.started = True
        for h in range(len(o.delays)):
            innov = y_dev - self.z_prior[h, :nx]
            if len(o.delays) > 1:
                self.score[h] = o.forget * self.score[h] + (1.0 - o.forget) * float(innov @ (o.innov_weight @ innov))
            z = self.z_prior[h] + o.L @ innov
            z[nx:] = np.clip(z[nx:], -o.d_limit, o.d_limit)
            self.z_post[h] = z
        best = int(np.argmin(self.score))
        if self.score[best] < self.score[self.selected] - o.switch_margin:
            self.selected = best
        d = self.z_post[self.selected, nx:].copy()
        x = self.z_post[self.selected, :nx].copy()
        delay = self.delay
        for s in self.sent[len(self.sent) - delay:] if delay else ():
            x = o.A @ x + o.B @ s + o.Ed @ d
        return x, d

    def skip_correction(self) -> None:
        """An invalid measurement: the estimates are only predicted (``commit`` follows)."""
        if self.started:
            self.z_post = self.z_prior.copy()

    def commit(self, u_dev: np.ndarray) -> None:
        """Record the command sent now; advance every delay's estimate one step with the command
        applied at its measurement's time (sent δ steps ago)."""
        o, nx = self.data, self.data.nx
        for h, delay in enumerate(o.delays):
            applied = self.sent[len(self.sent) - delay] if delay else u_dev
            d = self.z_post[h, nx:]
            self.z_prior[h] = np.concatenate([o.A @ self.z_post[h, :nx] + o.B @ applied + o.Ed @ d, d])
        if len(self.sent):
            self.sent = np.vstack([self.sent[1:], u_dev])


class OffsetFreeTwin:
    """The online part of ``<prefix>_step`` with any QP solver: estimator update, delay
    compensation, targets, then ``solve_qp(x0_dev, ref_dev, u_target, d_free) -> U (H×nu)``.
    Takes and returns absolute values (the C's own twin is codegen.offset_step.StepTwin)."""

    def __init__(self, data: OffsetFreeData, qp: CondensedQP, solve_qp):
        self.data, self.qp, self.solve_qp = data, qp, solve_qp
        self.estimator = Estimator(data, qp.prob.nu)

    def reset(self) -> None:
        self.estimator.reset()

    @property
    def disturbance(self) -> np.ndarray:
        return self.estimator.disturbance

    def step(self, y_abs: np.ndarray, ref_abs: np.ndarray) -> np.ndarray:
        prob = self.qp.prob
        x_hat, d_hat = self.estimator.correct(np.asarray(y_abs, dtype=float) - prob.x_trim)
        ref_dev = np.asarray(ref_abs, dtype=float).reshape(prob.horizon, prob.nx) - prob.x_trim
        u_target = input_targets(self.data, ref_dev, d_hat)
        d_free = disturbance_free_response(self.qp, self.data.Ed, d_hat)
        U = self.solve_qp(x_hat, ref_dev, u_target, d_free)
        u = np.clip(U[0], prob.u_min, prob.u_max)
        self.estimator.commit(u)
        return u + prob.u_trim


def robot_offset_free_data(config, prob: MpcProblem, settings: EstimatorSettings) -> OffsetFreeData:
    """:func:`offset_free_data` for the robot of ``config``: the torque disturbance enters like the
    rotors' torque, E = [0; J⁻¹] (B = E·T at hover)."""
    from .model import linearise_hover, rotor_torque_map  # noqa: PLC0415
    p = config.robot
    lin = linearise_hover(p)
    J = np.asarray(p.inertia, dtype=float)
    E = np.zeros((prob.nx, 3))
    E[3:, :] = np.diag(1.0 / J)
    return offset_free_data(prob, lin.A, E, rotor_torque_map(p), J, settings)
