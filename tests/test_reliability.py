"""Run-time guarantees of the generated solver (issue 6), in float32 and float64, through cffi.

- NaN, Inf or |value| > MPC_INPUT_LIMIT in x0 or ref: MPC_INVALID_INPUT, no iteration, exactly the
  safe command (hover trim), and the warm start untouched;
- the limit itself is accepted and nothing overflows; without the limit, float32 does overflow
  (the justification of the value) and the final check turns it into MPC_NUMERICAL_ERROR;
- max iterations: the iterate clamped to the actuator bounds, equal to the numpy twin's;
- states far outside the bounds: the soft (exact l1 penalty) QP, checked against DAQP, an
  active-set solver; a feasible state gives the hard-constrained answer;
- extreme references; and `mpcgen simulate --x0 30,0,0,0,0,0` recovers from 30 deg of roll.
Oracles: the robot file (bounds, hover), DAQP (soft and hard QPs), codegen.admm (max-iter iterate).
"""
from __future__ import annotations

import json
import re

import daqp
import numpy as np
import pytest

import codegen.render as render
from codegen.admm import INVALID_INPUT, MAX_ITER, NUMERICAL_ERROR, SOLVED, AdmmReference
from codegen.cli import main
from codegen.condense import condense, problem_from_config
from codegen.render import GenerateOptions, generate
from codegen.robot import default_robot_path, load_robot
from codegen.tune import sample_instances
from firmware_sim.sil.build import CompiledSolver

FLOAT_TYPES = ["double", "float"]


def shipped(request, float_type):
    """(Generated, CompiledSolver) of the shipped robot (session fixtures of conftest)."""
    if float_type == "double":
        return request.getfixturevalue("generated"), request.getfixturevalue("solver")
    return request.getfixturevalue("generated_float"), request.getfixturevalue("solver_float")


def same_rho(generated, **solver_changes):
    """The shipped robot with rho fixed to the values tuned for it (no tuning run: fast)."""
    s = generated.data.settings
    return load_robot().replace("solver", rho=(s.rho_input, s.rho_state), **solver_changes)


def data_array(folder, name: str) -> np.ndarray:
    """A const array of mpc_data.c, parsed from the C text."""
    text = (folder / "mpc_data.c").read_text()
    body = re.search(rf"mpc_{name}\[[^\]]*\] = \{{(.*?)\}};", text, flags=re.S).group(1)
    return np.array([float(v.rstrip("f")) for v in body.replace("\n", " ").split(",") if v.strip()])


def robot_bounds(config) -> tuple[np.ndarray, np.ndarray]:
    r = config.robot
    return (np.array([r.lift_force[0]] * 4 + [r.booster_force[0]] * 2),
            np.array([r.lift_force[1]] * 4 + [r.booster_force[1]] * 2))


def hover(config, dtype) -> np.ndarray:
    """m g / 4 on each lift rotor, nothing on the boosters: computed here, not by the generator."""
    r = config.robot
    return np.array([r.mass * r.gravity / 4.0] * 4 + [0.0, 0.0]).astype(dtype).astype(float)


def assert_safe_output(solver, config, u, info):
    """Finite, inside the robot file's actuator bounds, first stage of the sequence, bounded work."""
    lo, hi = robot_bounds(config)
    U = solver.input_sequence()
    assert np.all(np.isfinite(U)) and np.all(U >= lo) and np.all(U <= hi), U
    assert np.array_equal(u, U[0])
    assert 0 <= info.iterations <= solver.max_iter
    assert np.isfinite([info.prim_res, info.dual_res, info.objective]).all()


def limit_of(solver) -> float:
    return float(solver.context["settings"]["input_limit"])


# --------------------------------------------------------------------------- the generated data

@pytest.mark.parametrize("float_type", FLOAT_TYPES)
def test_bounds_safe_command_and_limit_in_the_generated_data(request, config, prob, float_type):
    g, solver = shipped(request, float_type)
    dtype = np.float64 if float_type == "double" else np.float32
    lo, hi = robot_bounds(config)
    as_compiled = lambda name: data_array(g.out_dir, name).astype(dtype).astype(float)  # noqa: E731
    assert np.array_equal(as_compiled("u_lo_abs"), lo) and np.array_equal(as_compiled("u_hi_abs"), hi)
    assert np.array_equal(as_compiled("safe_u"), hover(config, dtype))
    limit = {"double": 1e9, "float": 1e6}[float_type]
    assert limit_of(solver) == limit == render.input_limit(prob, float_type == "double")
    assert re.search(rf"#define MPC_INPUT_LIMIT {limit!r}", (g.out_dir / "mpc_config.h").read_text())


# --------------------------------------------------------------------------- invalid input

def bad_values(solver) -> list[float]:
    limit = limit_of(solver)
    eps = float(np.finfo(solver.dtype).eps)
    return [np.nan, np.inf, -np.inf, limit * (1 + 8 * eps), -limit * (1 + 8 * eps), 1e36, -3.0e38]


@pytest.mark.parametrize("float_type", FLOAT_TYPES)
def test_invalid_input_gives_the_safe_command_without_iterating(request, config, prob, float_type):
    _, solver = shipped(request, float_type)
    safe = hover(config, solver.dtype)
    H, nx = prob.horizon, prob.nx
    positions = [("x0", i) for i in range(nx)] + [("ref", i) for i in (0, nx + 4, H * nx // 2, H * nx - 1)]
    checked = 0
    for value in bad_values(solver):
        for where, i in positions:
            x0 = 0.3 * prob.x_max + prob.x_trim
            ref = np.tile(prob.x_trim, (H, 1)).ravel()
            (x0 if where == "x0" else ref)[i] = value
            u, info = solver.solve(x0, ref.reshape(H, nx))
            assert info.status == INVALID_INPUT, (value, where, i)
            assert info.iterations == 0
            assert np.array_equal(u, safe)
            assert np.array_equal(solver.input_sequence(), np.tile(safe, (H, 1)))
            assert (info.prim_res, info.dual_res, info.objective) == (0.0, 0.0, 0.0)
            checked += 1
    assert checked == len(bad_values(solver)) * len(positions)


@pytest.mark.parametrize("float_type", FLOAT_TYPES)
def test_invalid_input_leaves_the_warm_start_alone(request, prob, float_type):
    """solve(a), solve(b) and solve(a), solve(NaN), solve(b) give bit-identical answers."""
    _, solver = shipped(request, float_type)
    active = []
    for inst in sample_instances(prob, 40, seed=8):       # two QPs that need ADMM iterations
        solver.reset()
        if solver.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)[1].iterations > 0:
            active.append(inst)
    a, b = active[:2]
    runs = []
    for poison in (False, True):
        solver.reset()
        solver.solve(a.x0 + prob.x_trim, a.ref + prob.x_trim)
        if poison:
            _, info = solver.solve(np.full(prob.nx, np.nan), a.ref + prob.x_trim)
            assert info.status == INVALID_INPUT
        u, info = solver.solve(b.x0 + prob.x_trim, b.ref + prob.x_trim)
        runs.append((u, info.iterations, info.status, solver.input_sequence()))
    # (b may be solved by the polish of the warm start's active set, with 0 iterations: the warm
    # start still decides the answer's path, so it must be bit-identical)
    assert runs[1][1:3] == runs[0][1:3]
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][3], runs[1][3])


# --------------------------------------------------------------------------- the input limit

@pytest.mark.parametrize("float_type", FLOAT_TYPES)
def test_the_limit_itself_is_accepted_and_nothing_overflows(request, config, prob, float_type):
    _, solver = shipped(request, float_type)
    limit = limit_of(solver)
    rng = np.random.default_rng(5)
    H, nx = prob.horizon, prob.nx
    for k in range(16):
        x0 = limit * rng.choice([-1.0, 1.0], nx)
        ref = (np.zeros((H, nx)) if k % 4 == 0 else limit * rng.choice([-1.0, 1.0], (H, nx)) if k % 4 == 1
               else np.tile(x0, (H, 1)) if k % 4 == 2 else -np.tile(x0, (H, 1)))
        solver.reset()
        u, info = solver.solve(x0, ref)
        assert info.status in (SOLVED, MAX_ITER), (k, info)
        assert_safe_output(solver, config, u, info)


def test_float32_overflows_mid_solve_without_the_limit(tmp_path, monkeypatch, generated, config, prob):
    """Why MPC_INPUT_LIMIT is 1e6 in float: with the limit lifted, a float32 solve stays finite up
    to |x0| = 1e15 and overflows from 1e17 on (the cost of a stage error of 1e17 is ~1e42 >
    FLT_MAX); the final check then returns the safe command with MPC_NUMERICAL_ERROR instead of the
    saturated command that clamping an Inf would give.  The generator's bound (render.input_limit,
    uncapped) is below what was measured, so it is conservative, and the shipped 1e6 is 1e9 below."""
    monkeypatch.setattr(render, "input_limit", lambda prob, double, source="": 3.0e38)
    g = generate(same_rho(generated), tmp_path / "lifted", GenerateOptions(float_type="float"))
    solver = CompiledSolver(g.out_dir)
    monkeypatch.undo()
    H, nx = prob.horizon, prob.nx
    rng = np.random.default_rng(2)
    safe = hover(config, np.float32)
    for magnitude, overflows in ((1e6, False), (1e12, False), (1e15, False), (1e17, True), (1e20, True), (1e30, True)):
        for k in range(6):
            x0 = magnitude * rng.choice([-1.0, 1.0], nx)
            ref = np.zeros((H, nx)) if k % 2 else magnitude * rng.choice([-1.0, 1.0], (H, nx))
            solver.reset()
            u, info = solver.solve(x0, ref)
            if overflows:
                assert info.status == NUMERICAL_ERROR, (magnitude, info)
                assert np.array_equal(u, safe) and np.array_equal(solver.input_sequence(), np.tile(safe, (H, 1)))
            else:
                assert info.status in (SOLVED, MAX_ITER), (magnitude, info)
            assert_safe_output(solver, config, u, info)
    monkeypatch.setattr(render, "INPUT_LIMIT_CAP", {False: np.inf, True: np.inf})
    assert 1e6 * 1e3 <= render.input_limit(prob, double=False) <= 1e15


# --------------------------------------------------------------------------- max iterations

@pytest.mark.parametrize("float_type", FLOAT_TYPES)
def test_max_iter_returns_the_iterate_clamped_to_the_bounds(request, tmp_path, config, prob, float_type):
    generated, _ = shipped(request, "double")
    cap = 5
    g = generate(same_rho(generated, max_iter=cap), tmp_path / "cap", GenerateOptions(float_type=float_type))
    solver = CompiledSolver(g.out_dir)
    twin = AdmmReference(g.data)
    states = [inst for inst in sample_instances(prob, 6, seed=4)]
    lo, hi = prob.u_min, prob.u_max
    clamped_somewhere, capped = False, 0
    tol = 1e-10 if float_type == "double" else 5e-4   # measured: 3e-13 and 1.3e-4 N (float rounding)
    for k, inst in enumerate(states):
        x0 = inst.x0 * (1.0 if k % 2 else 3.0) + prob.x_trim       # half of them outside the bounds
        solver.reset()
        twin.reset()
        u, info = solver.solve(x0, inst.ref + prob.x_trim)
        res = twin.solve(x0, inst.ref + prob.x_trim)
        assert info.status == res.status and info.iterations == cap
        assert_safe_output(solver, config, u, info)
        if info.status == SOLVED:       # the polish at the cap passed its check: both exact to its
            # tolerance (double 1e-9 x the 160 N range; float32 2.5 FLT_EPSILON x it, 4.8e-5 N, and
            # float32's own rounding of the exact optimum: measured 9.4e-6 N against the double twin)
            assert np.abs(solver.input_sequence() - res.U).max() <= (1e-6 if float_type == "double" else 5e-4)
            continue
        assert info.status == MAX_ITER
        capped += 1
        raw = twin.x                                            # the unclamped last iterate
        clamped_somewhere |= bool(np.any(raw < lo - 1e-6) or np.any(raw > hi + 1e-6))
        diff = np.abs(solver.input_sequence() - (np.clip(raw, lo, hi) + prob.u_trim)).max()
        assert diff <= tol
    assert capped >= 2 and clamped_somewhere, "no iterate left the bounds: the clamping was not exercised"


# --------------------------------------------------------------------------- soft state bounds

class SoftQp:
    """The condensed QP with the state rows softened by the l1 penalty w * dist(., [l, u]), as
    slack variables s >= 0 (lo - s <= Gamma U <= hi + s, cost + w 1's), solved by DAQP."""

    def __init__(self, prob, w: float):
        self.qp, self.w = condense(prob), w
        n, m = prob.n, prob.nx * prob.horizon
        self.n, self.m = n, m
        self.H = np.zeros((n + m, n + m))
        self.H[:n, :n] = self.qp.P
        G, eye = self.qp.Gamma, np.eye(m)
        self.A = np.vstack([np.hstack([G, -eye]), np.hstack([G, eye])])

    def solve(self, x0_dev, ref_dev) -> np.ndarray:
        q, l, u = self.qp.vectors(x0_dev, ref_dev)
        n, m, big = self.n, self.m, 1e30
        f = np.concatenate([q, self.w * np.ones(m)])
        upper = np.concatenate([u[:n], np.full(m, big), u[n:], np.full(m, big)])
        lower = np.concatenate([l[:n], np.zeros(m), np.full(m, -big), l[n:]])
        x, _, flag, _ = daqp.solve(self.H, f, self.A, upper, lower, np.zeros(upper.size, dtype=np.int32))
        return x[:n].reshape(-1, self.qp.prob.nu) if flag == 1 else None   # None: DAQP gave up

    def hard(self, x0_dev, ref_dev):
        """(U, largest state multiplier) of the hard-constrained QP, or None if infeasible."""
        q, l, u = self.qp.vectors(x0_dev, ref_dev)
        x, _, flag, info = daqp.solve(self.qp.P, q, self.qp.Gamma, u, l, np.zeros(u.size, dtype=np.int32))
        if flag != 1:
            return None
        return x.reshape(-1, self.qp.prob.nu), float(np.abs(np.asarray(info["lam"])[self.n:]).max())


@pytest.fixture(scope="module")
def tight(request, tmp_path_factory):
    """The shipped robot's double solver with tolerances tight enough to compare to DAQP."""
    generated = request.getfixturevalue("generated")
    g = generate(same_rho(generated, eps_abs=1e-10, eps_rel=1e-11, max_iter=40000),
                 tmp_path_factory.mktemp("tight") / "mpc", GenerateOptions(float_type="double"))
    return g, CompiledSolver(g.out_dir), SoftQp(g.data.prob, g.data.settings.soft_weight)


def test_states_far_outside_the_bounds_solve_the_soft_qp(tight, config, prob):
    """Infeasible states: every answer safe; a `solved` one is the soft QP's optimum (DAQP on the
    slack formulation).  With the exact-penalty weight w fitted to the full state bounds (~1e6),
    ADMM needs on the order of w / (rho * violation) iterations for the multipliers of rows that
    cannot be met, so such a state may end at the cap (README, "Soft state bounds")."""
    g, solver, soft = tight
    rng = np.random.default_rng(11)
    ref = np.zeros((prob.horizon, prob.nx))
    compared = 0
    for scale in (1.2, 2.0, 5.0, 30.0):
        for _ in range(3):
            x0 = rng.uniform(-1, 1, prob.nx) * scale * prob.x_max
            x0[rng.integers(prob.nx)] = scale * prob.x_max[0] * rng.choice([-1, 1])   # surely outside
            solver.reset()
            u, info = solver.solve(x0 + prob.x_trim, ref + prob.x_trim)
            assert info.status in (SOLVED, MAX_ITER), (scale, info)
            assert_safe_output(solver, config, u, info)
            U_soft = soft.solve(x0, ref)
            if info.status == SOLVED and U_soft is not None:
                assert np.abs(solver.input_sequence() - prob.u_trim - U_soft).max() <= 1e-4
                compared += 1
    print(f"{compared} solved far-outside states compared with the soft optimum")


def test_feasible_states_get_the_hard_constrained_answer(tight, prob):
    """Exact penalty: where the hard QP is feasible and its state multipliers are below the
    generated weight w, the soft solver returns the hard answer; on the check distribution
    (within half the bounds, where w is chosen) every multiplier is below w.  States close to
    the feasibility boundary can need multipliers above w (measured: ~2 % of states uniform in the
    full bounds); there the solver trades a small state-bound violation for input effort."""
    g, solver, soft = tight
    w = g.data.settings.soft_weight
    rng = np.random.default_rng(3)
    ref = np.zeros((prob.horizon, prob.nx))
    compared = 0
    for k in range(30):
        x0 = rng.uniform(-1, 1, prob.nx) * prob.x_max * (0.5 if k < 10 else 1.0)
        hard = soft.hard(x0, ref)
        if k < 10:
            assert hard is not None and hard[1] < w, hard and hard[1]
        if hard is None or hard[1] >= w:
            continue
        solver.reset()
        _, info = solver.solve(x0 + prob.x_trim, ref + prob.x_trim)
        assert info.status == SOLVED
        assert np.abs(solver.input_sequence() - prob.u_trim - hard[0]).max() <= 1e-4
        compared += 1
    assert compared >= 20


@pytest.mark.parametrize("float_type", FLOAT_TYPES)
def test_shipped_solver_far_outside_the_bounds(request, tight, config, prob, float_type):
    """The shipped settings: every status solved or max-iter, safe outputs; in double a solved
    answer is within the project's 1e-2 N goal of the soft optimum."""
    _, solver = shipped(request, float_type)
    soft = tight[2]
    rng = np.random.default_rng(12)
    ref = np.zeros((prob.horizon, prob.nx))
    worst = {}
    for scale in (1.2, 3.0, 10.0, 100.0):
        for _ in range(4):
            x0 = rng.uniform(-1, 1, prob.nx) * scale * prob.x_max
            solver.reset()
            u, info = solver.solve(x0 + prob.x_trim, ref + prob.x_trim)
            assert info.status in (SOLVED, MAX_ITER), info
            assert_safe_output(solver, config, u, info)
            U_soft = soft.solve(x0, ref)
            if info.status == SOLVED and U_soft is not None:
                err = float(np.abs(solver.input_sequence() - prob.u_trim - U_soft).max())
                worst[scale] = max(worst.get(scale, 0.0), err)
    print(f"{float_type}: worst |U - U_soft| of solved answers per scale of the bounds: {worst}")
    if float_type == "double" and worst:
        assert max(worst.values()) <= 1e-2


# --------------------------------------------------------------------------- extreme references

@pytest.mark.parametrize("float_type", FLOAT_TYPES)
def test_extreme_references(request, config, prob, float_type):
    _, solver = shipped(request, float_type)
    limit = limit_of(solver)
    rng = np.random.default_rng(9)
    H, nx = prob.horizon, prob.nx
    for magnitude in (10.0, 1e3, 1e5, limit):
        for k in range(4):
            x0 = rng.uniform(-0.5, 0.5, nx) * prob.x_max + prob.x_trim
            ref = magnitude * (rng.uniform(-1, 1, (H, nx)) if k % 2 else np.tile(rng.choice([-1.0, 1.0], nx), (H, 1)))
            solver.reset()
            u, info = solver.solve(x0, ref)
            assert info.status in (SOLVED, MAX_ITER), (magnitude, info)
            assert_safe_output(solver, config, u, info)


# --------------------------------------------------------------------------- mpcgen simulate --x0

@pytest.mark.parametrize("float_type", FLOAT_TYPES)
def test_simulate_recovers_from_30_degrees_of_roll(request, tmp_path, capsys, config, float_type):
    """`mpcgen simulate --x0 30,0,0,0,0,0`: 30 deg is outside the 20 deg roll bound.  rho is
    fixed in a copy of the robot file to the values tuned for it (same solver, no tuning run)."""
    assert config.mpc.angle_bound_deg[0] < 30.0
    generated, _ = shipped(request, "double")
    s = generated.data.settings
    text = re.sub(r"^rho = .*$", f"rho = [{s.rho_input!r}, {s.rho_state!r}]", default_robot_path().read_text(),
                  count=1, flags=re.M)
    robot = tmp_path / "pruning_robot.toml"
    robot.write_text(text)
    report = tmp_path / "sim.json"
    assert main(["simulate", "--robot", str(robot), "--x0", "30,0,0,0,0,0", "--seconds", "5", "--no-osqp",
                 "--float", float_type, "--json", str(report)]) == 0
    print(capsys.readouterr().out.strip())
    m = json.loads(report.read_text())
    assert m["steps"] == 500 and not m["diverged"]
    assert set(m["status_counts"]) <= {"solved", "max_iter"}, m["status_counts"]
    assert sum(m["status_counts"].values()) == 500
    assert m["input_bound_violation"] == 0.0
    assert m["rms_error_deg"]["roll"] <= 1.0
    assert m["iterations"]["max"] <= config.solver.max_iter
