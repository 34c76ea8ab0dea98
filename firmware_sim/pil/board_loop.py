"""`mpcgen pil --mode flight`: the board flies the plant.  Each step the host's nonlinear plant
(firmware_sim.sil, the SIL's closed loop unchanged) measures, the board's ``mpc_step`` computes the
command on QEMU, and the plant flies it: vectors.bin and results.bin are named pipes, so the
firmware of the other modes (pil_main.c, step vectors) runs the flight one step at a time.

The flight is compared with the same scenario flown in the SIL by the host build of the board's
folder (same C, same float type and cap: the board's flight must be it bit for bit, command by
command) and by the host float64 controller (the robot file's host cap: the flight's attitude
errors side by side, and the commands, which part as soon as the two closed loops do)."""
from __future__ import annotations

import os
import select
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from firmware_sim.pil import PilError
from firmware_sim.pil.protocol import HEADER, INSTRUCTIONS_PER_TICK, MODE_STEP, result_dtype, solve_vectors
from firmware_sim.pil.qemu import EXIT_MEANINGS, check_qemu, qemu_command
from firmware_sim.sil.build import SolveInfo


class BoardController:
    """``mpc_step`` on the board, with the CompiledSolver methods the SIL's closed loop calls
    (run_closed_loop with cross_check=False).  A context manager: QEMU runs while it is open."""

    def __init__(self, build, steps: int, host, timeout_s: float = 60.0):
        self.build, self.steps, self.timeout_s = build, steps, timeout_s
        lay = build.layout
        self.horizon, self.nx, self.nu, self.nd = lay.horizon, lay.nx, lay.nu, lay.nd
        self.has_step, self.delay_steps, self.Ed = True, host.delay_steps, host.Ed
        self._rdt = result_dtype(lay.nu, lay.double, lay.nd)
        self._reset_next, self._d = True, np.zeros(lay.nd)
        self.records: list[np.ndarray] = []

    def __enter__(self) -> "BoardController":
        check_qemu()
        self._work = Path(tempfile.mkdtemp(prefix="mpcgen-pil-flight-"))
        for name in ("vectors.bin", "results.bin"):
            os.mkfifo(self._work / name)
        # read-write opens of a FIFO never block (Linux): neither side waits for the other to open
        self._out = os.open(self._work / "vectors.bin", os.O_RDWR)
        self._in = os.open(self._work / "results.bin", os.O_RDWR)
        self._console = open(self._work / "console.txt", "w+")
        self._proc = subprocess.Popen(qemu_command(Path(self.build.elf).resolve(), self.build.machine),
                                      cwd=self._work, stdout=self._console, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL)
        try:
            header = solve_vectors(self.build.layout, np.zeros((self.steps, self.nx)),
                                   np.zeros((self.steps, self.horizon, self.nx)), np.zeros(self.steps, bool),
                                   mode=MODE_STEP)[:HEADER.itemsize]
            os.write(self._out, header)
            self._overhead = int(np.frombuffer(self._read(HEADER.itemsize), HEADER)[0]["overhead_ticks"])
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._proc.poll() is None and len(self.records) == self.steps:
            try:
                self._proc.wait(timeout=self.timeout_s)
            except subprocess.TimeoutExpired:
                pass
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        for fd in (self._out, self._in):
            os.close(fd)
        self._console.close()
        for name in ("vectors.bin", "results.bin", "console.txt"):
            (self._work / name).unlink(missing_ok=True)
        self._work.rmdir()

    def _failure(self) -> PilError:
        self._console.flush()
        self._console.seek(0)
        lines = [ln for ln in self._console.read().splitlines() if ln.strip()]
        code = self._proc.poll()
        why = f"exit status {code} ({EXIT_MEANINGS.get(code, 'QEMU failed')})" if code is not None else "no answer"
        return PilError(f"QEMU {self.build.machine}: {why} during the flight: {lines[-1] if lines else 'no output'}")

    def _read(self, n: int) -> bytes:
        data, deadline = b"", time.monotonic() + self.timeout_s
        while len(data) < n:
            ready, _, _ = select.select([self._in], [], [], 0.2)
            if ready:
                data += os.read(self._in, n - len(data))
            elif self._proc.poll() is not None or time.monotonic() > deadline:
                raise self._failure()
        return data

    # -- what run_closed_loop calls ---------------------------------------------------------
    def reset(self) -> None:
        self._reset_next = True

    def estimator_reset(self) -> None:
        self._reset_next = True

    def step(self, y, ref, trace: bool = False):
        if trace:
            raise PilError("the board's flight records no cost trace")
        if len(self.records) == self.steps:
            raise PilError(f"the board was started for {self.steps} steps")
        vec = solve_vectors(self.build.layout, np.asarray(y)[None], np.asarray(ref)[None],
                            np.array([self._reset_next]), mode=MODE_STEP)[HEADER.itemsize:]
        self._reset_next = False
        os.write(self._out, vec)
        r = np.frombuffer(self._read(self._rdt.itemsize), self._rdt)[0]
        self.records.append(r)
        self._d = r["d"].astype(float)
        info = SolveInfo(int(r["status"]), int(r["iterations"]), float("nan"), float("nan"), float(r["objective"]))
        return r["u"].astype(float), info

    def disturbance(self) -> np.ndarray:
        return self._d.copy()

    def instructions(self) -> np.ndarray:
        ticks = np.array([(int(r["ticks_hi"]) << 32) + int(r["ticks_lo"]) for r in self.records]) - self._overhead
        return ticks * INSTRUCTIONS_PER_TICK


def fly_on_board(build, config, prob, host, scenario_name: str, steps: int | None = None):
    """(Trajectory, BoardController) of ``scenario_name`` flown with the board in the loop."""
    from firmware_sim.sil.loop import run_closed_loop  # noqa: PLC0415
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    scen = scenario(scenario_name)
    n = int(round(scen.seconds / prob.ts)) if steps is None else steps
    with BoardController(build, n, host) as board:
        traj = run_closed_loop(board, prob, config.robot, scen, cross_check=False, seconds=n * prob.ts)
    return traj, board


SCENARIOS = ("tracking", "cutting_z")


def _flight_summary(board_traj, board, same_traj, host_traj, prob, tolerance: float) -> dict:
    """One scenario: the board's flight against the host's same-precision and float64 flights."""
    from firmware_sim.sil.loop import metrics  # noqa: PLC0415
    ub, us, uh = (np.array(t.u) for t in (board_traj, same_traj, host_traj))
    n = min(len(ub), len(uh))
    diff = np.abs(ub[:n] - uh[:n]).max(axis=1)
    over = np.flatnonzero(diff > tolerance)
    rec = board.records
    stack = np.array([int(r["stack_bytes"]) for r in rec])
    wraps = np.array([int(r["wraps"]) for r in rec])
    ins = board.instructions()
    its = np.array([int(r["iterations"]) for r in rec])

    def flown(t) -> dict:
        m = metrics(t, prob)
        return {k: m[k] for k in ("steps", "diverged", "rms_error_deg", "max_error_deg", "input_bound_violation",
                                  "status_counts")}
    return {
        "steps": int(len(ub)),
        "board": flown(board_traj),
        "host_same_precision": flown(same_traj),
        "host_float64": flown(host_traj),
        "identical_to_host_same_precision": bool(len(ub) == len(us) and np.array_equal(ub, us)),
        "estimates_identical_to_host_same_precision": bool(np.array_equal(np.array(board_traj.d_hat),
                                                                          np.array(same_traj.d_hat))),
        "max_abs_diff_vs_host64": float(diff.max()) if n else None,
        "steps_over_tolerance_vs_host64": int(over.size),
        "first_step_over_tolerance_vs_host64": int(over[0]) if over.size else None,
        "iterations": {"median": float(np.median(its)), "max": int(its.max())},
        "instructions": {"median": float(np.median(ins)), "max": float(ins.max())},
        "stack_measured_bytes": int(stack[wraps == 0].max()) if (wraps == 0).any() else None,
    }


def run_flight_experiment(config, target, samples: int | None, float_type: str | None, build_dir, tolerance: float,
                          bounds, say, solver=None, scenario: str | None = None) -> dict:
    """`mpcgen pil --mode flight` (runner.run_pil_experiment's arguments, the target resolved):
    each scenario (default tracking and cutting_z, whole flights; ``samples``: their first N
    steps) flown with the board in the loop, and in the SIL by the host builds."""
    from codegen.robot import ConfigError  # noqa: PLC0415

    from firmware_sim.pil.cross import violations  # noqa: PLC0415
    from firmware_sim.sil.loop import run_closed_loop  # noqa: PLC0415
    from firmware_sim.sil.scenarios import scenario as get_scenario  # noqa: PLC0415

    from .flown import flown_solver  # noqa: PLC0415
    from .runner import report_head  # noqa: PLC0415
    names = (scenario,) if scenario is not None else SCENARIOS
    for name in names:
        most = int(round(get_scenario(name).seconds / config.mpc.ts))
        if samples is not None and not 1 <= samples <= most:
            raise ConfigError(f"--samples {samples}: scenario {name} has {most} steps")
    flights = {}
    with flown_solver(config, target, float_type, build_dir, solver, say, host_cap=True) as (build, size, flown,
                                                                                            host64, _):
        if not build.layout.nd or not host64.has_step:
            raise ConfigError(f"{flown.folder}: generated without [estimator]: no mpc_step; use --mode solve")
        prob = flown.problem
        for name in names:
            steps = samples if samples is not None else int(round(get_scenario(name).seconds / prob.ts))
            say(f"flying {name} ({steps} steps) with mpc_step on QEMU {build.machine} in the loop")
            board_traj, board = fly_on_board(build, config, prob, host64, name, steps)
            say(f"flying {name} in the SIL with the host builds ({size.float_type}, float64)")
            kwargs = {"cross_check": False, "seconds": steps * prob.ts}
            same = run_closed_loop(flown.solver, prob, config.robot, get_scenario(name), **kwargs)
            host = run_closed_loop(host64, prob, config.robot, get_scenario(name), **kwargs)
            flights[name] = _flight_summary(board_traj, board, same, host, prob, tolerance)
    failures = violations(size, bounds, step=True)
    for name, f in flights.items():
        if not f["identical_to_host_same_precision"]:
            failures.append(f"{name}: the board's flight differs from the host {size.float_type} build's")
        if f["board"]["diverged"] or f["board"]["input_bound_violation"] > 0:
            failures.append(f"{name}: the board's flight diverged or commanded out of bounds")
        if f["steps_over_tolerance_vs_host64"]:
            failures.append(f"{name}: {f['steps_over_tolerance_vs_host64']} commands differ from the host float64 "
                            f"flight's by more than {tolerance:g} N (max {f['max_abs_diff_vs_host64']:.3g} N, "
                            f"from step {f['first_step_over_tolerance_vs_host64']})")
    runs = [{"scenario": n, "first_step": 0, "steps": f["steps"], "t0_s": 0.0} for n, f in flights.items()]
    return {
        **report_head(target, build, size, config, solver, flown, "flight", sum(r["steps"] for r in runs), runs,
                      scenario),
        "compared_with": "the same scenarios flown in the SIL by the host build of the board's folder (same C, "
                         "float type and cap: bit for bit) and by the host float64 controller (robot file's host "
                         "cap, same problem and rho)",
        "tolerance_n": tolerance,
        "passed": not failures,
        "failures": failures,
        "flights": flights,
        "max_iter": int(flown.settings["max_iter"]),
        "board_clock_hz": target.clock_hz,
        "flash_bytes": size.flash_bytes,
        "ram_bytes": size.ram_bytes,
        "stack_bytes": size.step_stack_bytes,
        "stack_measured_bytes": max((f["stack_measured_bytes"] or 0) for f in flights.values()),
        "bounds": {"flash_bytes": bounds.flash_bytes, "ram_bytes": bounds.ram_bytes, "stack_bytes": bounds.stack_bytes},
        "size_report": size.to_json(),
    }


def flight_summary_text(report: dict) -> str:
    """What `mpcgen pil --mode flight` prints."""
    lines = [f"pil {report['target']} ({report['float']} on QEMU {report['machine']}), mpc_step flying the plant: "
             f"{'PASSED' if report['passed'] else 'FAILED'}"]
    for name, f in report["flights"].items():
        b, h = f["board"]["rms_error_deg"], f["host_float64"]["rms_error_deg"]
        rms = ", ".join(f"{ax} {b[ax]:.3f}° ({h[ax]:.3f}°)" if b[ax] is not None and h[ax] is not None
                        else f"{ax} n/a" for ax in ("roll", "pitch", "yaw"))
        lines += [f"  {name:<10}{f['steps']} steps, RMS (t >= 1 s; host float64 in brackets) {rms}",
                  f"            {'bit-identical to' if f['identical_to_host_same_precision'] else 'DIFFERS from'} the "
                  f"host {report['float']} flight; max |u - u_host64| {f['max_abs_diff_vs_host64']:.2e} N; "
                  f"instructions median {f['instructions']['median']:.0f} max {f['instructions']['max']:.0f}"]
    lines.append(f"  memory    flash {report['flash_bytes']} B, RAM {report['ram_bytes']} B, stack {report['stack_bytes']} "
                 f"B (painted on the target: {report['stack_measured_bytes']} B)")
    return "\n".join(lines)
