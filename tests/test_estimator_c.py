"""<prefix>_step in the generated C (issue 11) against its numpy twin (codegen.offset_step.StepTwin),
and the guarantees it shares with <prefix>_solve."""
import json
import subprocess

import numpy as np
import pytest

from codegen.admm import INVALID_INPUT, SOLVED
from codegen.estimator import robot_offset_free_data
from codegen.offset_step import StepTwin, settings_from_file
from codegen.render import GenerateOptions, generate
from firmware_sim.sil.build import CompiledSolver

# In N over a flight.  The ADMM iterates agree to 1e-10 (tests/test_c_solver.py); a polished answer
# is the exact optimum of an ill-conditioned equality-constrained LQ problem (the terminal weight
# over the input weight is ~1e8), computed by the C's LDL' and numpy's LU in other orders: both
# meet the polish's check (1e-9 of the bound range, 8e-8 N), measured 2.7e-8 N apart, and the
# estimator carries that difference along the flight.
TOL = 1e-6


def _enabled(config, **changes):
    return config.replace("estimator", **{"enabled": True, "feedforward": True, "delay_steps": 1, **changes})


@pytest.fixture(scope="module", params=[(1, True, "nominal"), (0, False, "nominal"), (0, True, 2)],
                ids=["delay1-ff", "delay0-noff", "band0to2-ff"])
def pair(request, config, tmp_path_factory):
    delay, ff, most = request.param
    cfg = _enabled(config, delay_steps=delay, feedforward=ff, max_delay_steps=most)
    g = generate(cfg, tmp_path_factory.mktemp("est") / "mpc")
    off = robot_offset_free_data(cfg, g.data.prob, settings_from_file(cfg.estimator))
    return cfg, g, CompiledSolver(g.out_dir), off


def _true_delay(off) -> int:
    """The plant's measurement delay in these flights: the nominal one, or, for a band, one inside
    it that is not the nominal (the one <prefix>_step must identify)."""
    return off.delays[len(off.delays) // 2]


def _flight(prob, off, steps=300, seed=3):
    """A linear flight whose disturbance goes from within the rotors' authority to beyond it on yaw
    (the box least squares), with reference steps that saturate the rotors (the ADMM path)."""
    rng = np.random.default_rng(seed)
    H, nx = prob.horizon, prob.nx
    for t in range(steps):
        d = np.array([0.4, 3.0, 0.2]) if t < 200 else np.array([0.4, 3.0, 2.0 * off.d_limit[2] / 4.0])   # twice the yaw authority
        r = np.zeros(nx)
        r[:3] = [0.1 * np.sign(np.sin(t / 40.0)), 0.05 * np.sin(t / 25.0), 0.3 if 100 <= t < 150 else 0.0]
        ref = np.tile(prob.x_trim + r, (H, 1)) + np.linspace(0, 1e-3, H)[:, None]
        yield t, d, ref, rng.normal(0.0, 2e-3, nx)


def test_step_matches_the_numpy_twin_over_a_flight(pair):
    cfg, g, c, off = pair
    prob = g.data.prob
    twin = StepTwin(off, g.data)
    x = prob.x_trim.copy()
    worst, worst_bls, iterated, outside = 0.0, 0.0, 0, 0
    # Beyond the authority the input target is the box least squares on bls_H, whose condition
    # (the tiny N-regularisation of "closest torque, then least norm") amplifies the rounding
    # differences of the C's LDL' and numpy's LU: from the first such step on, the promise is
    # eps * cond(bls_H) on the command scale (and the estimator carries it on).
    tol_bls = 64 * np.finfo(float).eps * np.linalg.cond(off.target_ls.H) * np.abs(prob.u_max).max()
    late = 0 if len(off.delays) == 1 else _true_delay(off)    # a band: measured late, to identify
    xs = [x] * (late + 1)
    for t, d, ref, noise in _flight(prob, off):
        y = xs[-1 - late] + noise
        u, info = c.step(y, ref)
        res = twin.step(y, ref)
        assert c.delay_estimate() == twin.estimator.delay, t
        if outside == 0:
            assert info.status == res.status and info.iterations == res.iterations, t
        assert np.all(u >= prob.u_min + prob.u_trim) and np.all(u <= prob.u_max + prob.u_trim)
        x0c, utc, dc = c.last_qp()
        x0t, utt, dt = twin.last_qp
        tau = -dt
        outside += not np.all(np.abs(off.min_norm @ tau - np.clip(off.min_norm @ tau, off.u_min, off.u_max)) == 0)
        err = max(np.abs(u - res.u).max(), np.abs(c.input_sequence() - res.U).max(),
                  np.abs(c.disturbance() - twin.disturbance).max(), np.abs(x0c - x0t).max(), np.abs(utc - utt).max(),
                  np.abs(dc - dt).max())
        if outside:
            worst_bls = max(worst_bls, err)
        else:
            worst = max(worst, err)
        iterated += info.iterations
        xs.append(prob.A @ (xs[-1] - prob.x_trim) + prob.B @ (u - prob.u_trim) + off.Ed @ d + prob.x_trim)
    assert c.delay_estimate() == (_true_delay(off) if late else off.delay)
    assert worst < TOL
    assert worst_bls < tol_bls, (worst_bls, tol_bls)
    assert iterated > 0, "the flight never ran ADMM: the v-QP's constrained path is untested"
    assert outside > 0, "the flight never needed the box least squares"


def test_constant_disturbance_leaves_no_offset(pair):
    """Offset-free: a constant torque within the authority, the true delay the nominal one (or, for
    a band, one the controller must identify), gives zero steady-state error on the linear model
    (the estimator's promise), with the delay identified."""
    cfg, g, c, off = pair
    prob = g.data.prob
    c.estimator_reset()
    c.reset()
    d = np.array([0.3, 4.0, 0.5])
    ref_dev = np.zeros(prob.nx)
    ref_dev[:3] = [0.02, -0.03, 0.05]
    ref = np.tile(prob.x_trim + ref_dev, (prob.horizon, 1))
    late = _true_delay(off)
    xs = [prob.x_trim.copy()] * (late + 1)
    for _ in range(2000):
        u, info = c.step(xs[-1 - late], ref)
        xs.append(prob.A @ (xs[-1] - prob.x_trim) + prob.B @ (u - prob.u_trim) + off.Ed @ d + prob.x_trim)
    assert np.abs(xs[-1] - (prob.x_trim + ref_dev)).max() < 1e-6
    assert np.abs(c.disturbance() - d).max() < 1e-6
    assert c.delay_estimate() == late


def test_invalid_measurement_safe_command_estimate_kept(pair):
    cfg, g, c, off = pair
    prob = g.data.prob
    c.estimator_reset()
    c.reset()
    twin = StepTwin(off, g.data)
    ref = np.tile(prob.x_trim, (prob.horizon, 1))
    x = prob.x_trim.copy()
    x[1] = 0.05
    d = np.array([0.0, 2.0, 0.0])
    for t in range(60):
        y = x.copy()
        if t in (20, 21):
            y[t - 19] = np.nan if t == 20 else np.inf
        bad_ref = ref.copy()
        if t == 30:
            bad_ref[3, 2] = 1e300
        before = c.disturbance()
        u, info = c.step(y, bad_ref)
        res = twin.step(y, bad_ref)
        if t in (20, 21, 30):
            assert info.status == INVALID_INPUT
            assert np.array_equal(u, g.data.safe_u)
            assert np.array_equal(c.disturbance(), before)       # predicted only: d+ = d
        assert np.all(np.isfinite(c.disturbance()))
        assert np.abs(u - res.u).max() < TOL and np.abs(c.disturbance() - twin.disturbance).max() < TOL
        x = prob.A @ (x - prob.x_trim) + prob.B @ (u - prob.u_trim) + off.Ed @ d + prob.x_trim
    assert info.status == SOLVED


def test_plain_solve_of_an_estimator_folder_is_todays_solve(pair, solver, prob):
    """<prefix>_solve stays the pure QP: bit for bit the solver generated without [estimator]."""
    cfg, g, c, off = pair
    c.reset()
    solver.reset()
    x = 0.45 * prob.x_max
    ref = np.tile(prob.x_trim, (prob.horizon, 1))
    for _ in range(8):
        u1, i1 = c.solve(x + prob.x_trim, ref)
        u0, i0 = solver.solve(x + prob.x_trim, ref)
        assert np.array_equal(u1, u0) and i1 == i0
        assert np.array_equal(c.input_sequence(), solver.input_sequence())
        x = prob.A @ x + prob.B @ (u0 - prob.u_trim)


def test_gains_recorded_and_rendered(pair):
    """The problem file records the offline gains; the C's L is the DARE gain of the estimator."""
    cfg, g, c, off = pair
    doc = json.loads((g.out_dir / "mpc_problem.json").read_text())
    assert np.array_equal(np.array(doc["offset_free"]["L"]), off.L)
    assert doc["robot_config"]["estimator"]["enabled"] is True
    assert doc["offset_free"]["observer_pole_radius"] < 1.0
    assert "#define MPC_DELAY %d" % off.delay in (g.out_dir / "mpc_config.h").read_text()


def test_float_step_builds_strict_and_without_libc(config, tmp_path):
    g = generate(_enabled(config), tmp_path / "mpc", GenerateOptions(float_type="float"))
    obj = tmp_path / "s.o"
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
                    "-c", str(g.out_dir / "mpc_solver.c"), "-o", str(obj)], check=True)
    undefined = subprocess.run(["nm", "-u", str(obj)], check=True, capture_output=True, text=True).stdout.split()
    assert not [s for s in undefined if s not in ("U",) and not s.startswith("mpc_")
                and s not in ("memcpy", "memmove", "memset")], undefined
    c = CompiledSolver(g.out_dir)
    prob = g.data.prob
    u, info = c.step(prob.x_trim, np.tile(prob.x_trim, (prob.horizon, 1)))
    assert info.status == SOLVED and np.all(np.isfinite(u))


def test_float32_input_targets_are_the_float64_ones(config, tmp_path):
    """The float32 step's input targets, beyond the rotors' authority too (the box least squares),
    are the float64 twin's targets for the same reference and the float32 build's own estimate,
    to 1e-3 N (a tenth of the command bar; float32's rounding on the range form is ~1e-4 N here).
    The normal equations of T'WT + eps I met a non-positive pivot in float32 and fell back to the
    hover target: 0.0759 N off on the M4F from step 28 of tracking."""
    from codegen.estimator import input_targets  # noqa: PLC0415
    cfg = _enabled(config)
    g = generate(cfg, tmp_path / "mpc", GenerateOptions(float_type="float"))
    off = robot_offset_free_data(cfg, g.data.prob, settings_from_file(cfg.estimator))
    c = CompiledSolver(g.out_dir)
    prob = g.data.prob
    x = prob.x_trim.copy()
    worst, outside = 0.0, 0
    for t, d, ref, noise in _flight(prob, off, steps=260):
        u, _ = c.step(x + noise, ref)
        _, ut, dc = c.last_qp()
        expect = input_targets(off, ref - prob.x_trim, np.asarray(dc, dtype=float))
        tau = off.torque_ls @ np.zeros(prob.nx) - dc
        outside += bool(np.any(off.min_norm @ tau < off.u_min) or np.any(off.min_norm @ tau > off.u_max))
        worst = max(worst, float(np.abs(np.asarray(ut).reshape(expect.shape) - expect).max()))
        x = prob.A @ (x - prob.x_trim) + prob.B @ (u - prob.u_trim) + off.Ed @ d + prob.x_trim
    assert outside >= 20          # the flight's last 60 steps hold twice the yaw authority
    assert worst <= 1e-3, worst


def test_sil_flies_step_and_its_osqp_check_solves_the_qp_the_c_solved(pair):
    """On the nonlinear plant under the saw: the cross-check is the v-QP with the C's x0, targets and
    d (an oracle on the plain QP would differ by the targets, newtons), and d_hat tracks the torque."""
    from firmware_sim.sil.loop import metrics, run_closed_loop
    from firmware_sim.sil.scenarios import scenario
    cfg, g, c, off = pair
    prob = g.data.prob
    traj = run_closed_loop(c, prob, cfg.robot, scenario("cutting_z"), seconds=3.5)
    m = metrics(traj, prob)
    assert m["osqp_compared_steps"] == m["steps"] == 350
    assert m["osqp_max_abs_diff"] < 1e-3          # the double solver's eps 1e-7 on forces of O(10 N)
    t = np.asarray(traj.t)
    late = (t >= 2.5 - 1e-9) & (t < 3.5 - 1e-9)    # the saw acts from 2 s: four whole 4 Hz periods
    true_d, d_hat = np.asarray(traj.disturbance)[late].mean(axis=0), np.asarray(traj.d_hat)[late].mean(axis=0)
    assert abs(true_d[1]) > 1.0                    # the saw's steady pitch torque
    assert abs(d_hat[1] - true_d[1]) < 0.1 * abs(true_d[1])
