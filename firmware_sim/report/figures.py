"""The report's figures, in the spirit of the paper's Figures 3–11 (one PNG per topic).

Every function takes flown runs (objects with ``.scenario`` — a firmware_sim.scenarios.Scenario —
and ``.traj`` — a firmware_sim.sil.Trajectory) and writes one PNG.  Desired values are dashed
black, bounds dash-dotted grey; every axis says its unit.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from codegen.model import euler_rate_matrix, rotor_torque_map
from codegen.robot import RobotParams

ANGLES = ("roll φ", "pitch θ", "yaw ψ")
BODY_RATES = ("ω_x (roll axis)", "ω_y (pitch axis)", "ω_z (yaw axis)")
TORQUES = ("τ_x (roll axis)", "τ_y (pitch axis)", "τ_z (yaw axis)")
DESIRED = dict(color="black", linestyle="--", linewidth=1.2)
BOUND = dict(color="0.45", linestyle="-.", linewidth=1.0)
DPI = 110
_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink",
           "tab:olive", "tab:cyan", "tab:gray")


def _plt():
    import matplotlib  # noqa: PLC0415
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    return plt


def colour(names: Sequence[str], name: str) -> str:
    return _COLORS[list(names).index(name) % len(_COLORS)]


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)
    return path


def _arrays(run):
    a = run.traj.arrays()
    return a["t"], a


def _body_rates(x: np.ndarray) -> np.ndarray:
    """ω = W(η) η̇ per row of the MPC state (rad/s)."""
    return np.array([euler_rate_matrix(row[:3]) @ row[3:] for row in x]) if len(x) else np.zeros((0, 3))


def sample_disturbance(scen, dt: float = 0.0025) -> tuple[np.ndarray, np.ndarray]:
    """(t, body torque N m) of the scenario's disturbance on a grid over its whole duration
    (the disturbances do not depend on the state)."""
    grid = np.arange(0.0, scen.seconds, dt)
    zero = np.zeros(12)
    tau = np.array([scen.disturbance(t, zero)[0] for t in grid]) if grid.size else np.zeros((0, 3))
    return grid, tau


def _error_limits(t: np.ndarray, err: np.ndarray, after_s: float = 1.0) -> tuple[float, float] | None:
    """y-limits that show the error after the start-up transient (which would flatten it)."""
    late = err[t >= after_s]
    late = late[np.isfinite(late)]
    if late.size == 0:
        return None
    lo, hi = float(late.min()), float(late.max())
    pad = max(0.1 * (hi - lo), 1e-3)
    return lo - pad, hi + pad


def attitude(runs: Mapping[str, object], path: Path) -> Path:
    """Roll, pitch, yaw actual vs desired (left) and the tracking error (right), every run."""
    plt = _plt()
    names = list(runs)
    fig, ax = plt.subplots(3, 2, figsize=(12, 8.5), sharex=True)
    first = next(iter(runs.values()))
    t0, a0 = _arrays(first)
    widths = np.linspace(2.6, 1.0, len(runs)) if len(runs) > 1 else [1.4]   # the first drawn is the widest
    for i, label in enumerate(ANGLES):
        ax[i, 0].plot(t0, np.rad2deg(a0["ref"][:, i]), label="desired, eq (34)", zorder=5, **DESIRED)
        lims = []
        for (name, run), w in zip(runs.items(), widths):
            t, a = _arrays(run)
            err = np.rad2deg(a["x"][:, i] - a["ref"][:, i])
            ax[i, 0].plot(t, np.rad2deg(a["x"][:, i]), color=colour(names, name), linewidth=w, label=name)
            ax[i, 1].plot(t, err, color=colour(names, name), linewidth=w, label=name)
            lims.append(_error_limits(t, err))
        lims = [v for v in lims if v is not None]
        if lims:
            ax[i, 1].set_ylim(min(v[0] for v in lims), max(v[1] for v in lims))
        ax[i, 0].set_ylabel(f"{label} (deg)")
        ax[i, 1].set_ylabel(f"{label} error (deg)")
        ax[i, 1].axhline(0.0, color="0.7", linewidth=0.8)
        for a in ax[i]:
            a.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8, loc="upper right", ncol=2)
    ax[0, 1].legend(fontsize=8, loc="upper right", ncol=2)
    for a in ax[-1]:
        a.set_xlabel("time (s)")
    ax[0, 0].set_title("attitude: actual (solid) vs desired (dashed)")
    ax[0, 1].set_title("error: actual − desired (y range: t ≥ 1 s, the metrics window)")
    fig.suptitle("Attitude tracking through the generated C solver (paper Figs 3–5)")
    fig.tight_layout()
    return _save(fig, path)


def body_rates(runs: Mapping[str, object], path: Path) -> Path:
    """Body angular velocities ω = W(η) η̇, with the desired ones from the reference (Fig 6)."""
    plt = _plt()
    names = list(runs)
    fig, ax = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    t0, a0 = _arrays(next(iter(runs.values())))
    desired = np.rad2deg(_body_rates(a0["ref"]))
    rates = {name: np.rad2deg(_body_rates(_arrays(run)[1]["x"])) for name, run in runs.items()}
    widths = np.linspace(2.6, 1.0, len(runs)) if len(runs) > 1 else [1.4]
    for i, label in enumerate(BODY_RATES):
        ax[i].plot(t0, desired[:, i], label="desired (from eq 34)", zorder=5, **DESIRED)
        for (name, run), w in zip(runs.items(), widths):
            t, a = _arrays(run)
            ax[i].plot(t, rates[name][:, i], color=colour(names, name), linewidth=w, label=name)
        ax[i].set_ylabel(f"{label} (deg/s)")
        ax[i].grid(alpha=0.3)
    ax[0].legend(fontsize=8, loc="upper right", ncol=3)
    ax[-1].set_xlabel("time (s)")
    fig.suptitle("Body angular velocities (paper Fig 6)")
    fig.tight_layout()
    return _save(fig, path)


def disturbances(runs: Mapping[str, object], path: Path, names: Sequence[str]) -> Path:
    """The body-frame disturbance torques each scenario applies to the plant (Fig 7).

    Drawn from the scenario's definition on a 2.5 ms grid over its whole duration (they do not
    depend on the state); a run that diverged is marked where it stopped."""
    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    for name, run in runs.items():
        scen = run.scenario
        grid, tau = sample_disturbance(scen)
        for i in range(3):
            ax[i].plot(grid, tau[:, i], color=colour(names, name), linewidth=1.0, label=name)
        if run.traj.diverged:
            stop = run.traj.t[-1] + run.traj.ts
            for i in range(3):
                ax[i].axvline(stop, color=colour(names, name), linestyle=":", linewidth=1.5,
                              label=f"{name} diverged (t = {stop:.2f} s)" if i == 0 else None)
    for i, label in enumerate(TORQUES):
        ax[i].set_ylabel(f"{label} (N·m)")
        ax[i].grid(alpha=0.3)
    ax[0].legend(fontsize=8, loc="upper right")
    ax[-1].set_xlabel("time (s)")
    fig.suptitle("Disturbance torques on the plant, body frame: pulses and the saw's r × F (paper Fig 7)")
    fig.tight_layout()
    return _save(fig, path)


def rotor_forces(runs: Mapping[str, object], robot: RobotParams, path: Path) -> Path:
    """Commanded rotor forces with their bounds, one row per run."""
    plt = _plt()
    n = len(runs)
    fig, ax = plt.subplots(n, 2, figsize=(12, 1.9 * n + 1.2), sharex=True, squeeze=False)
    lift_colours = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    for row, (name, run) in enumerate(runs.items()):
        t, a = _arrays(run)
        u = a["u"]
        for j in range(4):
            ax[row, 0].plot(t, u[:, j], color=lift_colours[j], linewidth=0.9, label=f"f{j + 1}")
        for j, c in ((4, "tab:purple"), (5, "tab:brown")):
            ax[row, 1].plot(t, u[:, j], color=c, linewidth=0.9, label=f"f{j + 1}")
        for b in robot.lift_force:
            ax[row, 0].axhline(b, **BOUND)
        ax[row, 0].axhline(robot.hover_lift, color="0.6", linestyle=":", linewidth=1.0)
        for b in robot.booster_force:
            ax[row, 1].axhline(b, **BOUND)
        ax[row, 0].set_ylabel(f"{name}\nlift (N)")
        ax[row, 1].set_ylabel("booster (N)")
        for a in ax[row]:
            a.grid(alpha=0.3)
    ax[0, 0].plot([], [], label="bounds", **BOUND)
    ax[0, 0].plot([], [], color="0.6", linestyle=":", label=f"hover {robot.hover_lift:.2f} N")
    ax[0, 1].plot([], [], label="bounds", **BOUND)
    ax[0, 0].legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=6, frameon=False)
    ax[0, 1].legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, frameon=False)
    ax[0, 0].set_title("lift rotors f1–f4", pad=18)
    ax[0, 1].set_title("boosters f5, f6 (f5 = f6 unless a roll torque is needed)", pad=18)
    for a in ax[-1]:
        a.set_xlabel("time (s)")
    fig.suptitle("Rotor forces commanded by the generated C solver, with their bounds")
    fig.tight_layout(rect=(0, 0, 1, 0.985))
    return _save(fig, path)


def cost_iterates(run, path: Path) -> Path:
    """Paper Fig 8: the eq (9) cost of every ADMM iterate, one column per control step.

    Steps solved by the exact unconstrained path (0 ADMM iterations) have no iterates; their
    cost is marked with a separate symbol.  Bottom right: each ADMM step's convergence."""
    plt = _plt()
    t, a = _arrays(run)
    its, obj = a["iterations"], a["objective"]
    traces = run.traj.cost_trace
    admm = [k for k in range(len(t)) if its[k] > 0]
    exact = [k for k in range(len(t)) if its[k] == 0]
    fig = plt.figure(figsize=(12, 8.5))
    top = fig.add_subplot(2, 1, 1)
    zoom = fig.add_subplot(2, 2, 3)
    conv = fig.add_subplot(2, 2, 4)
    zoom_end = max(0.6, (t[admm[-1]] + 0.05) if admm and t[admm[-1]] < 1.0 else 0.6)
    for axis, end in ((top, None), (zoom, zoom_end)):
        sel_a = [k for k in admm if end is None or t[k] <= end]
        sel_e = [k for k in exact if end is None or t[k] <= end]
        xs = np.concatenate([np.full(len(traces[k]), t[k]) for k in sel_a]) if sel_a else np.zeros(0)
        ys = np.concatenate([traces[k] for k in sel_a]) if sel_a else np.zeros(0)
        axis.plot(xs, ys, "x", color="tab:blue", markersize=5, label="cost of an ADMM iterate (column = one step)")
        axis.plot(t[sel_e], obj[sel_e], ".", color="tab:orange", markersize=3,
                  label="step solved by the exact unconstrained path (0 iterations)")
        axis.axvline(0.5, color="0.4", linestyle=":", linewidth=1.2, label="0.5 s (paper: converged by then)")
        axis.set_yscale("log")
        axis.set_ylabel("eq (9) cost J (weighted sum, –)")
        axis.set_xlabel("time (s)")
        axis.grid(alpha=0.3, which="major")
        if end is not None:
            axis.set_xlim(-0.01, end)
    top.legend(fontsize=8, loc="upper right")
    top.set_title(f"{run.scenario.name.removesuffix('_traced')} (traced run): {len(admm)} steps ran ADMM, "
                  f"{len(exact)} took the exact path")
    zoom.set_title(f"first {zoom_end:.2f} s")
    for k in admm[:12]:
        tr = traces[k]
        if len(tr) < 2:
            continue
        gap = np.abs(tr[:-1] - tr[-1]) / max(abs(tr[-1]), 1e-12)
        keep = gap > 0
        conv.plot(np.arange(1, len(tr))[keep], gap[keep], marker="x", markersize=3, linewidth=0.9,
                  label=f"t = {t[k]:.2f} s ({len(tr)} it.)")
    conv.set_yscale("log")
    conv.set_xlabel("ADMM iteration within the step")
    conv.set_ylabel("|cost − final cost| / final cost (–)")
    conv.set_title("convergence inside each ADMM step")
    conv.grid(alpha=0.3, which="major")
    if admm:
        conv.legend(fontsize=7, loc="upper right")
    fig.suptitle("Cost value of every ADMM iterate at every step (paper Fig 8)")
    fig.tight_layout()
    return _save(fig, path)


def _grid(plt, n: int, height: float = 2.4):
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    fig, ax = plt.subplots(rows, cols, figsize=(12, height * rows + 1.0), sharex=True, squeeze=False)
    for extra in list(ax.flat)[n:]:
        extra.set_visible(False)
    return fig, list(ax.flat)


def solve_time(runs: Mapping[str, object], path: Path) -> Path:
    """Solve time of every step (µs), exact-path and ADMM steps told apart (Fig 9)."""
    plt = _plt()
    fig, axes = _grid(plt, len(runs))
    for axis, (name, run) in zip(axes, runs.items()):
        t, a = _arrays(run)
        st, its = a["solver_call_us"], a["iterations"]
        e = its == 0
        axis.plot(t[e], st[e], ".", color="0.55", markersize=2.5, label="exact path (0 it.)")
        axis.plot(t[~e], st[~e], "x", color="tab:blue", markersize=4, label="ADMM")
        axis.axhline(np.median(st), color="tab:red", linestyle="--", linewidth=1.0,
                     label=f"median {np.median(st):.1f} µs")
        axis.set_yscale("log")
        axis.set_title(name, fontsize=10)
        axis.set_ylabel("solve time (µs)")
        axis.grid(alpha=0.3, which="major")
        axis.legend(fontsize=7, loc="upper right")
    for axis in axes[-2:]:
        axis.set_xlabel("time (s)")
        axis.xaxis.set_tick_params(labelbottom=True)
    fig.suptitle("Solve time per step: the generated C on the host, timed around the cffi call "
                 "(machine shared with other jobs) — paper Fig 9")
    fig.tight_layout()
    return _save(fig, path)


def iterations(runs: Mapping[str, object], path: Path, early_s: float = 0.5) -> Path:
    """ADMM iterations per step with the paper's 40 (first steps) and 8 (steady state) (Fig 10)."""
    plt = _plt()
    fig, axes = _grid(plt, len(runs))
    for axis, (name, run) in zip(axes, runs.items()):
        t, a = _arrays(run)
        its = a["iterations"]
        e = its == 0
        axis.plot(t[e], its[e], "|", color="0.55", markersize=5, label="exact path (0 it.)")
        axis.plot(t[~e], its[~e], "o", color="tab:blue", markersize=3, label="ADMM iterations")
        axis.axhline(40, color="tab:red", linestyle="--", linewidth=1.0, label="paper: ≤ 40 at start")
        axis.axhline(8, color="tab:green", linestyle="--", linewidth=1.0, label="paper: < 8 steady")
        axis.axvline(early_s, color="0.4", linestyle=":", linewidth=1.0)
        axis.set_ylim(-3, max(45, its.max() * 1.08 if its.size else 45))
        axis.set_title(name, fontsize=10)
        axis.set_ylabel("iterations (–)")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7, loc="upper right")
    for axis in axes[-2:]:
        axis.set_xlabel("time (s)")
        axis.xaxis.set_tick_params(labelbottom=True)
    fig.suptitle(f"ADMM iterations per step (paper Fig 10); dotted line at {early_s} s")
    fig.tight_layout()
    return _save(fig, path)


def osqp_difference(runs: Mapping[str, object], path: Path, names: Sequence[str], tolerance: float) -> Path:
    """Per step max |U_C − U_OSQP| (N) over the whole input sequence, every compared step."""
    plt = _plt()
    fig, axis = plt.subplots(1, 1, figsize=(11, 4.2))
    for name, run in runs.items():
        t, a = _arrays(run)
        d = a["osqp_diff"]
        ok = np.isfinite(d)
        axis.plot(t[ok], np.maximum(d[ok], 1e-16), ".", markersize=2.5, color=colour(names, name), label=name)
    axis.axhline(tolerance, color="tab:red", linestyle="--", linewidth=1.0, label=f"acceptance {tolerance:g} N")
    axis.set_yscale("log")
    axis.set_ylim(top=max(1.0, tolerance * 100))
    axis.set_xlabel("time (s)")
    axis.set_ylabel("max |U_C − U_OSQP| (N)")
    axis.grid(alpha=0.3, which="major")
    axis.legend(fontsize=8, loc="upper right", ncol=4)
    axis.set_title("Cross-check: generated C vs OSQP (eps 1e-9, polished) on every step's QP "
                   "(steps OSQP finds infeasible are left out)")
    fig.tight_layout()
    return _save(fig, path)


def plant_variation(run, nominal, path: Path) -> Path:
    """Paper Fig 11: the nominal robot vs the varied plant, same controller."""
    plt = _plt()
    fig, ax = plt.subplots(3, 2, figsize=(12, 8.5), sharex=True)
    tn, an = _arrays(nominal)
    tv, av = _arrays(run)
    for i, label in enumerate(ANGLES):
        ax[i, 0].plot(tn, np.rad2deg(an["ref"][:, i]), label="desired", zorder=5, **DESIRED)
        ax[i, 0].plot(tn, np.rad2deg(an["x"][:, i]), color="tab:blue", linewidth=1.3, label=f"nominal ({nominal.scenario.name})")
        ax[i, 0].plot(tv, np.rad2deg(av["x"][:, i]), color="tab:red", linewidth=1.3, label=run.scenario.name)
        ax[i, 1].plot(tn, np.rad2deg(an["x"][:, i] - an["ref"][:, i]), color="tab:blue", linewidth=1.1, label="nominal")
        ax[i, 1].plot(tv, np.rad2deg(av["x"][:, i] - av["ref"][:, i]), color="tab:red", linewidth=1.1,
                      label=run.scenario.name)
        ax[i, 1].axhline(0.0, color="0.7", linewidth=0.8)
        ax[i, 0].set_ylabel(f"{label} (deg)")
        ax[i, 1].set_ylabel(f"{label} error (deg)")
        for a in ax[i]:
            a.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8, loc="upper right")
    ax[0, 1].legend(fontsize=8, loc="upper right")
    for a in ax[-1]:
        a.set_xlabel("time (s)")
    v = run.scenario.plant
    fig.suptitle(f"Nominal vs plant inertia ×{'/'.join(f'{s:g}' for s in v.inertia_scale)} "
                 "(controller keeps the nominal model) — paper Fig 11")
    fig.tight_layout()
    return _save(fig, path)


def diverged(run, robot: RobotParams, yaw_authority: float, path: Path) -> Path:
    """A run that left the envelope: attitude, the yaw torque asked for vs available, rotors."""
    plt = _plt()
    t, a = _arrays(run)
    scen = run.scenario
    fig, ax = plt.subplots(3, 1, figsize=(11, 9), sharex=True)
    for i, (label, c) in enumerate(zip(ANGLES, ("tab:blue", "tab:orange", "tab:green"))):
        ax[0].plot(t, np.rad2deg(a["x"][:, i]), color=c, linewidth=1.3, label=f"{label}")
        ax[0].plot(t, np.rad2deg(a["ref"][:, i]), color=c, linestyle="--", linewidth=1.0, label=f"{label} desired")
    ax[0].set_ylabel("angle (deg)")
    ax[0].legend(fontsize=8, loc="upper left", ncol=3)
    ax[0].set_title(f"{scen.name}: diverged at t = {t[-1] + run.traj.ts:.2f} s")
    rotor_yaw = a["u"] @ rotor_torque_map(robot)[2]
    ax[1].plot(t, a["disturbance"][:, 2], color="tab:red", linewidth=1.2, label="disturbance yaw torque (r × F)_z")
    ax[1].plot(t, rotor_yaw, color="tab:blue", linewidth=1.2, label="rotors' yaw torque (km/kf)(−f1+f2−f3+f4)")
    ax[1].axhspan(-yaw_authority, yaw_authority, color="tab:blue", alpha=0.15,
                  label=f"rotor yaw authority at hover ±{yaw_authority:.2f} N·m")
    ax[1].set_ylabel("yaw torque (N·m)")
    ax[1].legend(fontsize=8, loc="upper left")
    for j, c in enumerate(("tab:blue", "tab:orange", "tab:green", "tab:red")):
        ax[2].plot(t, a["u"][:, j], color=c, linewidth=0.9, label=f"f{j + 1}")
    for b in robot.lift_force:
        ax[2].axhline(b, **BOUND)
    ax[2].plot([], [], label="bounds", **BOUND)
    ax[2].set_ylabel("lift rotor force (N)")
    ax[2].legend(fontsize=8, loc="upper left", ncol=5)
    ax[2].set_xlabel("time (s)")
    for axis in ax:
        axis.grid(alpha=0.3)
    fig.suptitle("Beyond the yaw authority: the saw's torque vs what the rotors can give")
    fig.tight_layout()
    return _save(fig, path)
