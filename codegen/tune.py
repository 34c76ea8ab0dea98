"""Offline choices made at generation time: ρ (per row group) and the soft-penalty weight.

Exact optima and multipliers come from DAQP (a dual active-set solver: exact on the active set
it ends on), set up once per generation.

The choice runs the solver's own numpy twin (codegen.admm_batch: every candidate and every
sampled QP in one batch, so the cost is linear in H) on sampled QPs (deterministic seed, so
generation stays byte-reproducible): random states of the `mpcgen check` distribution solved
cold, and flights from hover to references drawn with the next seed, solved warm step after
step; the candidate with the fewest iterations in the worst case wins (a flight computer's period
has to hold the worst step).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .admm import AdmmData, AdmmSettings, build_admm_data, input_rho_scale
from .admm_batch import qp_terms_b, shift_warm_start_b, solve_batch, tables_of
from .condense import CondensedQP, MpcProblem
from .polish import polish_settings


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


def row_rho(prob: MpcProblem, settings: AdmmSettings, factor: float, scale: np.ndarray | None = None) -> np.ndarray:
    """ρ of every constraint row at one ladder level, as build_admm_data lays it out (``scale``:
    :func:`input_rho_scale`, computed when not given)."""
    scale = input_rho_scale(prob) if scale is None else scale
    return np.concatenate([np.tile(settings.rho_input * factor * scale, prob.horizon),
                           np.full(prob.nx * prob.horizon, settings.rho_state * factor)])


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


TUNING_CAP = 1000          # iterations: a candidate that needs more on a tuning QP cannot win


def tuning_set(prob: MpcProblem, samples: int, seed: int):
    """The QPs ρ is chosen on: (x0 (b, nx), ref (b, H, nx)) of ``4 × samples`` states of the
    `mpcgen check` distribution (seed ``seed``; solved cold: those whose unconstrained optimum is
    feasible take the exact shortcut and do not count), and ``samples // 2`` references of that
    distribution drawn with ``seed + 1``, flown from hover for FLIGHT_STEPS steps of the linear
    model (solved warm in order, as the flight computer does).  The flights are the constrained
    steps a set-point change or take-off gives; without them the choice may fit only the random
    states and take several times longer on them (README "How rho is chosen")."""
    cold = sample_instances(prob, 4 * samples, seed)
    flights = sample_instances(prob, samples // 2, seed + 1)
    stack = lambda insts, f: np.array([f(i) for i in insts])    # noqa: E731
    return ((stack(cold, lambda i: i.x0), stack(cold, lambda i: i.ref)),
            (np.zeros((len(flights), prob.nx)), stack(flights, lambda i: i.ref)))


def run_tuning_set(datas: list[AdmmData], prob: MpcProblem, seqs, cap: int):
    """Solve the tuning set with every candidate (one AdmmData each) in one batch: returns per
    candidate (iterations of the solves that iterated, a list; whether every solve ended solved;
    the input sequences of the cold solves and of the flights' steps, for the accuracy test)."""
    (cx0, cref), (fx0, fref) = seqs
    nc, ncold, nfl = len(datas), cx0.shape[0], fx0.shape[0]
    T = tables_of(datas)
    levels = datas[0].settings.rho_levels
    data = replace(datas[0], settings=replace(datas[0].settings, max_iter=cap))
    H, nu, nx = prob.horizon, prob.nu, prob.nx
    its = [[] for _ in range(nc)]
    ok = np.ones(nc, dtype=bool)
    answers = [[] for _ in range(nc)]
    base_of = lambda n: np.repeat(np.arange(nc) * levels, n)    # noqa: E731
    # cold QPs
    x0, ref = np.tile(cx0, (nc, 1)), np.tile(cref, (nc, 1, 1))
    _, c, lo_x, hi_x = qp_terms_b(data, x0, ref)
    b = x0.shape[0]
    out = solve_batch(data, T, base_of(ncold), c, prob.u_min, prob.u_max, lo_x, hi_x, np.zeros((b, H, nu)),
                      np.zeros((b, H, nu)), np.zeros((b, H, nx)), np.zeros(b, dtype=int), np.zeros(b, dtype=bool))
    for k in range(nc):
        sl = slice(k * ncold, (k + 1) * ncold)
        it = out.iterations[sl][~out.accepted[sl]]
        its[k] += list(it)
        ok[k] &= bool(np.all(out.status[sl] == 0))
        answers[k].append(np.clip(out.x[sl], prob.u_min, prob.u_max))
    # flights from hover, warm
    b = nc * nfl
    x = np.zeros((b, nx))
    ref = np.tile(fref, (nc, 1, 1))
    X, Yu, Yx = np.zeros((b, H, nu)), np.zeros((b, H, nu)), np.zeros((b, H, nx))
    level, warm = np.zeros(b, dtype=int), np.zeros(b, dtype=bool)
    for step in range(FLIGHT_STEPS):
        if step:
            X, Yu, Yx = shift_warm_start_b(X, Yu, Yx)
        _, c, lo_x, hi_x = qp_terms_b(data, x, ref)
        out = solve_batch(data, T, base_of(nfl), c, prob.u_min, prob.u_max, lo_x, hi_x, X, Yu, Yx, level, warm)
        X, Yu, Yx, level, warm = out.x, out.y_u, out.y_x, out.level, np.ones(b, dtype=bool)
        U = np.clip(out.x, prob.u_min, prob.u_max)
        for k in range(nc):
            sl = slice(k * nfl, (k + 1) * nfl)
            its[k] += list(out.iterations[sl][~out.accepted[sl]])
            ok[k] &= bool(np.all(out.status[sl] == 0))
            answers[k].append(U[sl])
        x = x @ prob.A.T + U[:, 0] @ prob.B.T
    return its, ok, [np.concatenate(a) for a in answers]


def tuning_batch_size(samples: int = 12) -> int:
    """The largest batch :func:`choose_rho` solves at once: a round's candidates × the cold QPs."""
    return max(len(RHO_INPUT_GRID), len(RHO_STATE_GRID)) * 4 * samples


def choose_rho(qp: CondensedQP, base: AdmmSettings, samples: int = 12, seed: int = 2,
               accuracy: float = ACCURACY_TARGET) -> RhoChoice:
    """Coordinate search over the base (ρ_input, ρ_state) of the ladder, every candidate run on
    the QPs of :func:`tuning_set` by the solver's own numpy twin (codegen.admm_batch, a round's
    candidates in one batch): first every ρ_input of RHO_INPUT_GRID at the middle ρ_state, then
    every ρ_state of RHO_STATE_GRID at the best ρ_input.  Among the candidates that end every QP
    solved within TUNING_CAP iterations (and, for a solver without the polish, within ``accuracy``
    N of the polished double answer), the one with the fewest iterations in the worst case (the
    number the flight computer's period has to hold), then the fewest on average.  Solves that
    take the exact unconstrained shortcut do not count."""
    prob = qp.prob
    seqs = tuning_set(prob, samples, seed)
    cap = min(base.max_iter, TUNING_CAP)
    exact = None
    if base.polish is None:      # eq (33) ends the solve: each candidate's error against the polished answer
        exact_settings = replace(base, polish=polish_settings(prob, True), eps_abs=1e-3, eps_rel=1e-3,
                                 rho_input=RHO_INPUT_GRID[len(RHO_INPUT_GRID) // 2],
                                 rho_state=RHO_STATE_GRID[(len(RHO_STATE_GRID) - 1) // 2])
        exact = run_tuning_set([build_admm_data(prob, exact_settings)], prob, seqs, TUNING_CAP)[2][0]
    scores: dict[tuple[float, float], tuple] = {}
    active_count = 0

    def evaluate(cands):
        nonlocal active_count
        cands = [cd for cd in cands if cd not in scores]
        if not cands:
            return
        datas = [build_admm_data(prob, replace(base, rho_input=ru, rho_state=rx)) for ru, rx in cands]
        its, ok, answers = run_tuning_set(datas, prob, seqs, cap)
        active_count = len(its[0])
        for k, (ru, rx) in enumerate(cands):
            err = 0.0 if exact is None else float(np.abs(answers[k] - exact).max())
            scores[(ru, rx)] = (not ok[k] or not its[k], err > accuracy, max(its[k], default=0),
                                float(np.mean(its[k])) if its[k] else 0.0, err, ru, rx)

    def best_of(cands):
        return min((scores[cd] for cd in cands), key=lambda sc: sc[:4])
    mid = RHO_STATE_GRID[(len(RHO_STATE_GRID) - 1) // 2]
    first = [(ru, mid) for ru in RHO_INPUT_GRID]
    evaluate(first)
    if not active_count:
        return RhoChoice(base.rho_input, base.rho_state, 0, 0.0, 0,
                         ("no sampled QP had an active bound: rho left at its default",))
    ru_best = best_of(first)[5]
    evaluate([(ru_best, rx) for rx in RHO_STATE_GRID])
    best = best_of(list(scores))
    if best[0]:          # nothing converged within the cap
        return RhoChoice(base.rho_input, base.rho_state, base.max_iter, float(base.max_iter), active_count,
                         ("no candidate solved every tuning QP within the cap: rho left at its default",))
    best = best[1:]
    inaccurate, worst, mean, err, ru, rx = best
    cold = int(seqs[0][0].shape[0])
    note = (f"chosen at generation by a coordinate search ({len(scores)} of {len(RHO_INPUT_GRID)}x{len(RHO_STATE_GRID)} base values,",
            f"ladder x10^(-{base.rho_levels // 2}..{base.rho_levels // 2}), adapted every {base.adapt_interval} iterations)",
            f"for the fewest iterations in the worst case, then on average, over {active_count} QPs with an",
            f"active bound, solved by the solver's own numpy twin: of {cold} cold states of the check",
            f"distribution (seed {seed}) and {FLIGHT_STEPS} warm steps of {seqs[1][0].shape[0]} flights from hover to",
            f"references drawn with seed {seed + 1} (eps_abs {base.eps_abs:g}, eps_rel {base.eps_rel:g}):",
            f"worst {worst} iterations, mean {mean:.1f}" + (
                ", every answer checked by the polish (accuracy does not depend on rho)." if base.polish is not None else
                (f", worst error {err:.1e} N against the polished double answer "
                 + ("(no candidate met the target " if inaccurate else "(target ") + f"{accuracy:g} N).")))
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


MULTIPLIER_CAP = 300        # iterations of the twin per sampled state; the rest go to DAQP
DAQP_MAX_HORIZON = 50       # up to here DAQP (dense, O(H^3) a QP: 0.9 ms at H = 20) is the faster
#                             oracle; above it the batched twin (O(H): 48 ms against 72 ms at H = 100)


def _state_multipliers(qp: CondensedQP, exact: "ExactQp", samples: int, seed: int, state_range: float) -> list[float]:
    """max |state multiplier| of the hard QP's optimum for every feasible sampled state.  The
    polished double twin (batch, linear in H) solves them with the state rows made hard (w huge):
    its checked answer carries the exact multipliers; a state it does not solve within
    MULTIPLIER_CAP iterations (near the edge of feasibility, or infeasible) goes to DAQP."""
    prob = qp.prob
    insts = sample_instances(prob, samples, seed, state_range=state_range)
    if prob.horizon <= DAQP_MAX_HORIZON:
        sols = [exact(*qp.vectors(i.x0, i.ref)) for i in insts]
        return [float(np.abs(sol[1][prob.n:]).max()) for sol in sols if sol is not None]
    settings = AdmmSettings(rho_input=0.1, rho_state=30.0, eps_abs=1e-3, eps_rel=1e-3, max_iter=MULTIPLIER_CAP,
                            soft_weight=1e12, polish=polish_settings(prob, True))
    data = build_admm_data(prob, settings)
    x0 = np.array([i.x0 for i in insts])
    ref = np.array([i.ref for i in insts])
    _, c, lo_x, hi_x = qp_terms_b(data, x0, ref)
    b, H = len(insts), prob.horizon
    out = solve_batch(data, tables_of([data]), np.zeros(b, dtype=int), c, prob.u_min, prob.u_max, lo_x, hi_x,
                      np.zeros((b, H, prob.nu)), np.zeros((b, H, prob.nu)), np.zeros((b, H, prob.nx)),
                      np.zeros(b, dtype=int), np.zeros(b, dtype=bool))
    mult = []
    for k, inst in enumerate(insts):
        if out.status[k] == 0:
            mult.append(float(np.abs(out.y_x[k]).max()))
        else:
            sol = exact(*qp.vectors(inst.x0, inst.ref))
            if sol is not None:
                mult.append(float(np.abs(sol[1][prob.n:]).max()))
    return mult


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
