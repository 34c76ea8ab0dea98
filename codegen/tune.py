"""Offline choices made at generation time: ρ (per row group) and the soft-penalty weight.

Exact optima and multipliers come from DAQP (a dual active-set solver: exact on the active set
it ends on), set up once per generation.

The choice runs the ADMM on sampled QPs (deterministic seed, so generation stays
byte-reproducible): random states of the `mpcgen check` distribution solved cold, and flights
from hover to references drawn with the next seed, solved warm step after step; the candidate with the fewest
iterations in the worst case wins (a flight computer's period has to hold the worst step).
For speed it uses :func:`admm_dense`, the same iteration written with the dense condensed
matrices (K⁻¹, Γ, P); a test checks it against the Riccati reference.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .admm import AdmmSettings, adapt_level, input_rho_scale, rho_ladder
from .condense import CondensedQP, MpcProblem


@dataclass(frozen=True)
class QpInstance:
    x0: np.ndarray       # deviation state
    ref: np.ndarray      # deviation reference, H×nx


def sample_instances(prob: MpcProblem, count: int, seed: int, state_range: float = 0.5) -> list[QpInstance]:
    """The `mpcgen check` distribution: states uniform within ``state_range`` × the state bounds
    (default 50 %, `mpcgen check --state-range`); a set-point
    reference constant over the horizon, its first half of the states (the angles, for the
    attitude model) uniform within 25 % of their bounds and the rest (rates) zero.  On the
    pruning robot nearly every such QP has active bounds (the yaw authority is small), so the
    samples test the constrained solver, not only the unconstrained shortcut."""
    rng = np.random.default_rng(seed)
    out = []
    half = prob.nx // 2
    for _ in range(count):
        x0 = rng.uniform(state_range * prob.x_min, state_range * prob.x_max)
        r = np.zeros(prob.nx)
        r[:half] = rng.uniform(0.25 * prob.x_min[:half], 0.25 * prob.x_max[:half])
        out.append(QpInstance(x0=x0, ref=np.tile(r, (prob.horizon, 1))))
    return out


def ladder_inverses(qp: CondensedQP, settings: AdmmSettings) -> list[np.ndarray]:
    """K⁻¹ for every ρ level (dense; offline use only)."""
    prob = qp.prob
    out = []
    scale = input_rho_scale(prob)
    for f in rho_ladder(settings):
        rho = row_rho(prob, settings, f, scale)
        out.append(np.linalg.inv(qp.P + settings.sigma * np.eye(prob.n) + qp.C.T @ (rho[:, None] * qp.C)))
    return out


def row_rho(prob: MpcProblem, settings: AdmmSettings, factor: float, scale: np.ndarray | None = None) -> np.ndarray:
    """ρ of every constraint row at one ladder level, as build_admm_data lays it out (``scale``:
    :func:`input_rho_scale`, computed when not given)."""
    scale = input_rho_scale(prob) if scale is None else scale
    return np.concatenate([np.tile(settings.rho_input * factor * scale, prob.horizon),
                           np.full(prob.nx * prob.horizon, settings.rho_state * factor)])


def admm_dense(qp: CondensedQP, settings: AdmmSettings, q: np.ndarray, l: np.ndarray, u: np.ndarray,
               Kinvs: list[np.ndarray] | None = None, x: np.ndarray | None = None,
               y: np.ndarray | None = None, level: int | None = None, stats: dict | None = None):
    """ADMM (the algorithm of :mod:`codegen.admm`, ρ ladder and lazy dual residual included) with
    dense matrices, from (x, y, level) or cold.  Returns (x, iterations, converged, y, level);
    ``stats["dual_evaluations"]`` (if given) counts the dual residuals formed."""
    prob = qp.prob
    n = prob.n
    C, P = qp.C, qp.P
    Kinvs = ladder_inverses(qp, settings) if Kinvs is None else Kinvs
    scale = input_rho_scale(prob)
    rhos = [row_rho(prob, settings, f, scale) for f in rho_ladder(settings)]      # once per call, not per iteration
    rho_invs = [1.0 / r for r in rhos]
    level = settings.rho_levels // 2 if level is None else level
    a, w = settings.alpha, settings.soft_weight
    x = np.zeros(n) if x is None else x
    z = np.clip(C @ x, l, u)
    y = np.zeros(C.shape[0]) if y is None else y
    soft = np.arange(z.size) >= n
    q_norm = np.abs(q).max()
    for it in range(1, settings.max_iter + 1):
        rho, rho_inv = rhos[level], rho_invs[level]
        xt = Kinvs[level] @ (settings.sigma * x - q + C.T @ (rho * z - y))
        Cxt = C @ xt
        x = a * xt + (1 - a) * x
        v = a * Cxt + (1 - a) * z
        t = v + y * rho_inv
        step = w * rho_inv
        zs = np.where(t > u, np.maximum(u, t - step), np.where(t < l, np.minimum(l, t + step), t))
        zn = np.where(soft, zs, np.clip(t, l, u))
        y = y + rho * (v - zn)
        z = zn
        if it % settings.check_interval == 0 or it == settings.max_iter:
            Cx = C @ x
            prim = np.abs(Cx - z).max()
            pscale = max(np.abs(Cx).max(), np.abs(z).max())
            prim_ok = prim <= settings.eps_abs + settings.eps_rel * pscale
            adapt = it % settings.adapt_interval == 0
            if prim_ok or adapt or it == settings.max_iter:
                Px, Cty = P @ x, C.T @ y
                dual = np.abs(Px + q + Cty).max()
                dscale = max(np.abs(Px).max(), np.abs(Cty).max(), q_norm)
                if stats is not None:
                    stats["dual_evaluations"] = stats.get("dual_evaluations", 0) + 1
                if prim_ok and dual <= settings.eps_abs + settings.eps_rel * dscale:
                    return x, it, True, y, level
                if adapt:
                    level = adapt_level(level, settings.rho_levels, prim, pscale, dual, dscale)
    return x, settings.max_iter, False, y, level


RHO_INPUT_GRID = (3e-2, 1e-1, 3e-1)
RHO_STATE_GRID = (10.0, 30.0, 100.0, 300.0)
ACCURACY_TARGET = 5e-3   # N: worst ‖U − U*‖∞ a ρ choice may give on the tuning QPs (half the 1e-2 N goal)
FLIGHT_STEPS = 5         # steps of each flight from hover in the tuning set


@dataclass(frozen=True)
class RhoChoice:
    rho_input: float
    rho_state: float
    max_iterations: int
    mean_iterations: float
    samples: int
    note: tuple[str, ...]


class ExactQp:
    """The exact optimum of the hard condensed QP and its multipliers (offline), by DAQP's dual
    active-set method: it ends on an active set whose KKT system it solves, so the answer is
    exact to rounding (stationarity ~1e-12 here), where OSQP needs thousands of iterations at
    eps 1e-10 on this ill-conditioned QP (0.1 s per QP at H = 20, 14 s at H = 100).  One
    workspace is set up with P and Γ and re-used (warm active set) for every q, l, u.

    ``__call__`` returns (U, y) with y the multipliers of the rows of C = [I; Γ] (OSQP's sign:
    y > 0 on an active upper bound), or None when the hard QP is infeasible."""

    def __init__(self, qp: CondensedQP):
        import daqp  # noqa: PLC0415 -- offline only
        from ctypes import c_int  # noqa: PLC0415
        self.n = qp.prob.n
        q, l, u = qp.vectors(np.zeros(qp.prob.nx), np.zeros((qp.prob.horizon, qp.prob.nx)))
        self.model = daqp.Model()
        flag, _ = self.model.setup(np.ascontiguousarray(qp.P), q, np.ascontiguousarray(qp.C[self.n:]),
                                   u.copy(), l.copy(), np.zeros(l.size, dtype=c_int))
        if flag < 0:
            raise RuntimeError(f"DAQP setup failed (exit flag {flag})")

    def __call__(self, q, l, u):
        self.model.update(f=np.ascontiguousarray(q), bupper=np.ascontiguousarray(u),
                          blower=np.ascontiguousarray(l))
        x, _, flag, info = self.model.solve()
        if flag != 1:
            return None
        return np.asarray(x, dtype=float), np.asarray(info["lam"], dtype=float)


def _is_active(qp: CondensedQP, Pinv: np.ndarray, q, l, u) -> bool:
    CU = qp.C @ (-Pinv @ q)
    return not (np.all(CU >= l) and np.all(CU <= u))


def shift(prob: MpcProblem, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The next step's warm start: primal and dual shifted by one stage (as the C does)."""
    nu, n = prob.nu, prob.n
    xs = np.concatenate([x[nu:], x[-nu:]])
    yu = np.concatenate([y[nu:n], np.zeros(nu)])
    yx = np.concatenate([y[n + prob.nx:], np.zeros(prob.nx)])
    return xs, np.concatenate([yu, yx])


def tuning_set(qp: CondensedQP, samples: int, seed: int):
    """The QPs ρ is chosen on, as sequences [(q, l, u, U*, active)] solved warm in order (a
    sequence of one is a cold solve):

    - ``samples`` QPs with an active bound from :func:`sample_instances` (the `mpcgen check`
      distribution: states within 50 % of their bounds), each solved cold;
    - flights: ``samples // 2`` references of that distribution drawn with ``seed + 1`` flown from hover, five
      steps of the linear model driven by the exact optimum's first input, solved warm in order
      (as the flight computer does; steps whose unconstrained optimum is feasible take the exact
      shortcut).  These are the constrained steps a set-point change or take-off gives; without
      them the choice may fit only the random states and take several times longer on them
      (measured on the paper's closed loop, README "How rho is chosen")."""
    prob = qp.prob
    Pinv = np.linalg.inv(qp.P)
    exact = ExactQp(qp)
    seqs = []
    for inst in sample_instances(prob, 4 * samples, seed):
        q, l, u = qp.vectors(inst.x0, inst.ref)
        if _is_active(qp, Pinv, q, l, u):
            sol = exact(q, l, u)
            if sol is not None:
                seqs.append([(q, l, u, sol[0], True)])
        if len(seqs) == samples:
            break
    for inst in sample_instances(prob, samples // 2, seed + 1):
        x, seq = np.zeros(prob.nx), []
        for _ in range(FLIGHT_STEPS):
            q, l, u = qp.vectors(x, inst.ref)
            active = _is_active(qp, Pinv, q, l, u)
            sol = exact(q, l, u) if active else (-Pinv @ q, None)   # inactive: the unconstrained optimum is exact
            if sol is None:
                break
            U = sol[0]
            seq.append((q, l, u, U, active))
            x = prob.A @ x + prob.B @ U[:prob.nu]
        if any(active for *_, active in seq):
            seqs.append(seq)
    return seqs


def _evaluate(qp: CondensedQP, settings: AdmmSettings, seqs, budget: int):
    """Iterations of every active QP of ``seqs`` (warm along each sequence) and the worst error;
    None as soon as one QP needs more than ``budget`` iterations (it cannot win)."""
    prob = qp.prob
    s = replace(settings, max_iter=min(settings.max_iter, budget))
    Kinvs = ladder_inverses(qp, s)
    its, err = [], 0.0
    for seq in seqs:
        x, y, level = np.zeros(prob.n), np.zeros(prob.m), None
        for k, (q, l, u, U_star, active) in enumerate(seq):
            if k:
                x, y = shift(prob, x, y)
            if not active:
                x, y = U_star, np.zeros(prob.m)
                continue
            x, it, ok, y, level = admm_dense(qp, s, q, l, u, Kinvs, x, y, level)
            if not ok:
                return None
            its.append(it)
            err = max(err, float(np.abs(x - U_star).max()))
    return its, err


def choose_rho(qp: CondensedQP, base: AdmmSettings, samples: int = 12, seed: int = 2,
               accuracy: float = ACCURACY_TARGET) -> RhoChoice:
    """Grid search over the base (ρ_input, ρ_state) of the ladder: among the candidates whose
    answers stay within ``accuracy`` of the exact optimum on every QP of :func:`tuning_set`,
    the one with the fewest iterations in the worst case (the number the flight computer's
    period has to hold), then the fewest on average.  (Steps whose unconstrained optimum is
    feasible take the exact shortcut and do not count.)  A candidate is dropped as soon as one
    QP needs more iterations than the best worst case so far."""
    seqs = tuning_set(qp, samples, seed)
    active_count = sum(a for seq in seqs for *_, a in seq)
    if not active_count:
        return RhoChoice(base.rho_input, base.rho_state, 0, 0.0, 0,
                         ("no sampled QP had an active bound: rho left at its default",))
    best = None        # (inaccurate, worst, mean, err, ru, rx)
    for ru in RHO_INPUT_GRID:
        for rx in RHO_STATE_GRID:
            budget = base.max_iter if best is None or best[0] else best[1]
            out = _evaluate(qp, replace(base, rho_input=ru, rho_state=rx), seqs, budget)
            if out is None:
                continue
            its, err = out
            cand = (err > accuracy, max(its), float(np.mean(its)), err, ru, rx)
            if best is None or cand[:3] < best[:3]:
                best = cand
    if best is None:          # nothing converged within the cap
        return RhoChoice(base.rho_input, base.rho_state, base.max_iter, float(base.max_iter), active_count,
                         ("no candidate converged on every tuning QP within the cap: rho left at its default",))
    inaccurate, worst, mean, err, ru, rx = best
    cold = sum(len(seq) == 1 for seq in seqs)
    note = (f"chosen at generation by a grid search ({len(RHO_INPUT_GRID)}x{len(RHO_STATE_GRID)} base values,",
            f"ladder x10^(-{base.rho_levels // 2}..{base.rho_levels // 2}), adapted every {base.adapt_interval} iterations)",
            f"for the fewest iterations in the worst case, then on average, over {active_count} QPs with an",
            f"active bound: {cold} cold from the check distribution and {active_count - cold} warm steps of",
            f"{len(seqs) - cold} flights from hover to its references (seed {seed}, eps_abs {base.eps_abs:g},",
            f"eps_rel {base.eps_rel:g}): worst {worst} iterations, mean {mean:.1f}, worst error {err:.1e} N",
            ("against the exact optimum (no candidate met the target " if inaccurate
             else "against the exact optimum (target ") + f"{accuracy:g} N)."
            if np.isfinite(accuracy) else
            "at eq (33) alone (no accuracy target: with the polish a solve is accepted only after its KKT check).")
    return RhoChoice(ru, rx, int(worst), mean, active_count, note)


SOFT_WEIGHT_MARGIN = 10.0      # w over the largest sampled state multiplier
SOFT_WEIGHT_SAMPLES = 100
SOFT_WEIGHT_SEED = 4           # disjoint from the rho tuning's (2, 3) and `mpcgen check`'s (0, 33)
SOFT_WEIGHT_FLOOR = 1e3        # w never below this (the soft rows stay stiff for tiny multipliers)


@dataclass(frozen=True)
class SoftWeightChoice:
    weight: float
    largest_multiplier: float      # over the check distribution (0.5 x the bounds)
    covered: float                 # fraction of feasible full-range states whose multipliers are below w
    tail: float                    # the largest multiplier over the full-range states
    note: tuple[str, ...]


def _state_multipliers(qp: CondensedQP, exact: "ExactQp", samples: int, seed: int, state_range: float) -> list[float]:
    n = qp.prob.n
    out = []
    for inst in sample_instances(qp.prob, samples, seed, state_range=state_range):
        sol = exact(*qp.vectors(inst.x0, inst.ref))
        if sol is not None:
            out.append(float(np.abs(sol[1][n:]).max()))
    return out


def choose_soft_weight(qp: CondensedQP, samples: int = SOFT_WEIGHT_SAMPLES, seed: int = SOFT_WEIGHT_SEED,
                       margin: float = SOFT_WEIGHT_MARGIN, full_range: bool = True) -> SoftWeightChoice:
    """The exact-penalty weight w of the soft state rows.  With w above the ∞-norm of the state
    multipliers of the hard QP's optimum, the soft QP has the hard QP's solution (exact ℓ1
    penalty).  No finite w does this for every feasible state: the multipliers grow without
    bound as a state approaches the edge of feasibility (measured on the pruning robot at H = 20:
    median 2e2, 99th percentile 4e5, largest 5e7 over 469 feasible states within the full bounds).

    ``full_range`` (a polished solver): ``margin`` × the largest exact multiplier (DAQP's active
    set) over feasible states within the *full* bounds and within 0.5 × the bounds (disjoint
    seeds), so that a feasible state gets the hard answer unless it lies closer to the edge of
    feasibility than every sampled one.  A large w costs the polished solver little: its check
    accepts a state row as violated only with multiplier w, and its class corrections move rows
    whose multiplier exceeds w there in one pass.
    Otherwise (eq (33) ends the solve, float32): ADMM on a QP whose state rows cannot be met needs
    on the order of w / (ρ · violation) iterations for its multipliers to reach w, so w is
    ``margin`` × the largest multiplier within 0.5 × the bounds only, and the fraction of
    full-range states it covers is recorded.  At least SOFT_WEIGHT_FLOOR, rounded up to two digits."""
    exact = ExactQp(qp)
    inner = _state_multipliers(qp, exact, samples, seed, 0.5)
    full = _state_multipliers(qp, exact, samples, seed + 1, 1.0)
    largest = max(inner, default=0.0)
    tail = max(full, default=0.0)
    w = max(SOFT_WEIGHT_FLOOR, margin * (max(largest, tail) if full_range else largest))
    step = 10.0 ** np.floor(np.log10(w) - 1)
    w = float(np.ceil(w / step) * step)
    covered = float(np.mean([m < w for m in full])) if full else 1.0
    if full_range:
        note = (f"soft state-bound weight {w:g}: max({SOFT_WEIGHT_FLOOR:g}, {margin:g}x the largest state multiplier of",
                f"the hard QP's exact optimum (DAQP): {tail:.3g} over {len(full)} feasible states within the full bounds",
                f"(seed {seed + 1}), {largest:.3g} over {len(inner)} within 0.5x the bounds (seed {seed})).  A feasible state",
                "closer to the edge of feasibility than every sampled one may need more and gets the soft answer.")
    else:
        note = (f"soft state-bound weight {w:g}: max({SOFT_WEIGHT_FLOOR:g}, {margin:g}x the largest state multiplier, "
                f"{largest:.3g}, of",
                f"the hard QP's exact optimum (DAQP) over {len(inner)} feasible states within 0.5x the bounds, seed {seed}).",
                f"Over {len(full)} feasible states within the full bounds (seed {seed + 1}) it covers {100 * covered:.0f} %:",
                f"the rest (multipliers up to {tail:.3g}, near the edge of feasibility) get a soft answer",
                "that trades a small state-bound violation for input effort.")
    return SoftWeightChoice(w, largest, covered, tail, note)
