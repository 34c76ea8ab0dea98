"""``<prefix>_step`` (issue 11): what the generator renders for it, and its numpy twin.

:mod:`codegen.estimator` holds the design (disturbance model, Kalman gain, targets); this module
turns it into the generated C's data arrays and notes, and :class:`StepTwin` runs, step for step,
what ``templates/mpc_step.c.j2`` runs: the estimator update, the delay compensation with the
buffer of sent commands, the input targets, then the offset-free QP through
:meth:`codegen.admm.AdmmReference.solve` (``offset=``), the QP in v = u − u_target.
"""
from __future__ import annotations

import numpy as np

from .admm import INVALID_INPUT, AdmmData, AdmmReference, SolveResult
from .estimator import (DELAY_SCORE_WINDOW_S, Estimator, EstimatorSettings, OffsetFreeData,
                        input_targets, robot_offset_free_data)



def settings_from_file(e) -> EstimatorSettings:
    """The robot file's [estimator] (codegen.robot.EstimatorFileSettings, degrees) in SI units."""
    return EstimatorSettings(enabled=e.enabled, feedforward=e.feedforward, delay_steps=e.delay_steps,
                             max_delay_steps=None if e.max_delay_steps == "nominal" else e.max_delay_steps,
                             angle_noise_std=np.deg2rad(e.angle_noise_deg), rate_noise_std=np.deg2rad(e.rate_noise_deg_s),
                             state_process_std=e.state_process_std, disturbance_accel_std=e.disturbance_accel_std)


def offset_for_config(config, prob) -> OffsetFreeData | None:
    """The offset-free data of a robot file whose [estimator] is enabled (None: off)."""
    if config is None or not config.estimator.enabled:
        return None
    return robot_offset_free_data(config, prob, settings_from_file(config.estimator))


def offset_arrays(off: OffsetFreeData, P: str) -> list[dict]:
    """The const arrays ``<prefix>_step`` adds to <prefix>_data.c (layout: y += M'x, see render.py)."""
    nx, nd, nu = off.nx, off.nd, off.B.shape[1]
    ls = off.target_ls
    spec = [
        ("est_L_T", off.L.T.ravel(), f"{P}_NX * ({P}_NX + {P}_ND)", nx + nd,
         "Kalman gain L' (current form, steady state from the DARE), row-major"),
        ("Ed_T", off.Ed.T.ravel(), f"{P}_ND * {P}_NX", nx, "Ed' row-major: disturbance torque -> state (ZOH)"),
        ("torque_ls_T", off.torque_ls.T.ravel(), f"{P}_NX * {P}_ND", nd,
         "(Ed'M Ed)^-1 Ed'M, transposed: torque a reference step needs"),
        ("min_norm_T", off.min_norm.T.ravel(), f"{P}_ND * {P}_NU", nu, "least N-norm rotor forces of a torque, transposed"),
        ("bls_H", ls.H.ravel(), f"{P}_NU * {P}_NU", nu, "H = T'WT + eps I (W = Ed'M Ed): box least squares, < ND free"),
        ("bls_WT", ls.WT.ravel(), f"{P}_ND * {P}_NU", nu, "W T: box least squares gradient"),
        ("bls_T", ls.T.ravel(), f"{P}_ND * {P}_NU", nu, "T: rotor torque map"),
        ("bls_Wi", ls.Wi.ravel(), f"{P}_ND * {P}_ND", nd, "eps W^-1: box least squares range form (>= ND free)"),
        ("d_limit", off.d_limit, f"{P}_ND", None, "box on the disturbance estimate, N m"),
        ("innov_weight", off.innov_weight.ravel(), f"{P}_NX * {P}_NX", nx,
         "S^-1, S = C P C' + V: innovation covariance (scores the delay hypotheses), row-major"),
    ]
    return [dict(name=n, values=np.asarray(v, dtype=float), size_expr=e, row=r, doc=d) for n, v, e, r, d in spec]


def observer_poles(off: OffsetFreeData) -> np.ndarray:
    """Eigenvalues of the estimate's error dynamics (I − L C) A_a (current form)."""
    nz = off.Aa.shape[0]
    Ca = np.hstack([np.eye(off.nx), np.zeros((off.nx, off.nd))])
    return np.linalg.eigvals((np.eye(nz) - off.L @ Ca) @ off.Aa)


def offset_note(off: OffsetFreeData, s: EstimatorSettings) -> tuple[str, ...]:
    rad = float(np.abs(observer_poles(off)).max())
    return (f"observer: steady-state Kalman gain (DARE); noise angle {np.rad2deg(s.angle_noise_std):g} deg, "
            f"rate {np.rad2deg(s.rate_noise_std):g} deg/s,",
            f"process {s.state_process_std:g} per state, disturbance walk {s.disturbance_accel_std:g} rad/s^2 x J; "
            f"slowest error pole |z| = {rad:.6f}",
            "d estimate clamped to +-" + ", ".join(f"{v:.4g}" for v in off.d_limit) + " N m (4x the rotors' authority)",
            delay_note(off))


def delay_note(off: OffsetFreeData) -> str:
    if len(off.delays) == 1:
        return f"measurement delay {off.delay} step(s), fixed"
    return (f"measurement delay identified in [{off.delays[0]}, {off.delays[-1]}] steps (one observer each, "
            f"innovation scores over {DELAY_SCORE_WINDOW_S:g} s, switch at {off.switch_margin:.4g} lower), "
            f"{off.delay} assumed at start")


def offset_document(off: OffsetFreeData, s: EstimatorSettings) -> dict:
    """What the problem file records about the generated ``<prefix>_step`` (gains computed offline)."""
    return {"nd": off.nd, "delay_steps": off.delay, "delay_band_steps": [off.delays[0], off.delays[-1]],
            "feedforward": off.feedforward,
            "L": off.L.tolist(), "Ed": off.Ed.tolist(), "d_limit": off.d_limit.tolist(),
            "observer_pole_radius": float(np.abs(observer_poles(off)).max()), "note": list(offset_note(off, s))}


class StepTwin:
    """Numpy twin of ``<prefix>_step`` (and ``_estimator_reset``, ``_disturbance``, ``_last_qp``)."""

    def __init__(self, off: OffsetFreeData, admm: AdmmData):
        self.off, self.admm = off, admm
        self.prob = admm.prob
        self.solver = AdmmReference(admm)
        self.last_x0 = np.zeros(self.prob.nx)
        self.last_dist = np.zeros(off.nd)
        self.estimator = Estimator(off, self.prob.nu)

    def estimator_reset(self) -> None:
        self.estimator.reset()

    @property
    def disturbance(self) -> np.ndarray:
        return self.estimator.disturbance

    @property
    def last_qp(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x0, u_target (H×nu), d) of the last solve, deviations (as ``<prefix>_last_qp``)."""
        return self.last_x0.copy(), self.solver.ut.copy(), self.last_dist.copy()

    def step(self, y_abs, ref_abs) -> SolveResult:
        o, p, nx = self.off, self.prob, self.off.nx
        H = p.horizon
        y = np.asarray(y_abs, dtype=float).reshape(nx)
        ref = np.asarray(ref_abs, dtype=float).reshape(H, nx)
        limit = self.admm.settings.input_limit
        valid = bool(np.all(np.abs(y) <= limit) and np.all(np.abs(ref) <= limit))   # False for NaN
        if not valid:
            safe = self.admm.safe_u
            if self.estimator.started:
                self.estimator.skip_correction()
                self.estimator.commit(safe - p.u_trim)
            return SolveResult(u=safe.copy(), U=np.tile(safe, (H, 1)), status=INVALID_INPUT, iterations=0,
                               prim_res=0.0, dual_res=0.0, objective=0.0)
        x, d = self.estimator.correct(y - p.x_trim)
        ut = input_targets(o, ref - p.x_trim, d)
        aff = ut @ p.B.T + o.Ed @ d
        res = self.solver.solve(x + p.x_trim, ref, offset=(ut, aff))
        if res.status != INVALID_INPUT:
            self.last_x0, self.last_dist = (x + p.x_trim) - p.x_trim, d
        self.estimator.commit(res.u - p.u_trim)
        return res
