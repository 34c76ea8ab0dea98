"""The report's disturbance-estimate figure: per scenario, the estimate d̂ of ``<prefix>_step``
beside the true external torque on the plant, three body axes (issue 11).

d̂ is the observer's lumped disturbance: the torque that, added to the nominal model, explains the
measured attitude.  Besides the external torque it absorbs everything the linear hover model lacks
(inertia errors, the gyroscopic and Coriolis terms, the Euler-rate coupling of eq 4, rotor lag), so
d̂ differs from the external torque by that mismatch even where the estimator works; the right
column shows the difference.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .figures import DESIRED, TORQUES, _plt, _save, sample_disturbance


def disturbance_estimate(run, path: Path) -> Path:
    """One PNG for one flown run: per body axis, the true external torque (the scenario's
    definition on a 2.5 ms grid, dashed black) and the estimate d̂ after each step (a step
    line: it holds until the next measurement), and below them d̂ minus the true torque at the
    control steps.  A run that diverged is marked where it stopped."""
    plt = _plt()
    traj, scen = run.traj, run.scenario
    t = np.asarray(traj.t, dtype=float)
    d_hat = np.asarray(traj.d_hat, dtype=float).reshape(-1, 3)
    true_at_steps = np.asarray(traj.disturbance, dtype=float).reshape(-1, 3)
    grid, tau = sample_disturbance(scen)
    fig, ax = plt.subplots(3, 2, figsize=(13, 8), sharex=True, gridspec_kw={"width_ratios": (2.2, 1)})
    for i, label in enumerate(TORQUES):
        a, e = ax[i, 0], ax[i, 1]
        a.plot(grid, tau[:, i], label="true external torque (scenario)", zorder=5, **DESIRED)
        a.step(t, d_hat[:, i], where="post", color="tab:blue", linewidth=1.1, label="estimate d̂ (generated C)")
        a.set_ylabel(f"{label} (N·m)")
        a.grid(alpha=0.3)
        e.step(t, d_hat[:, i] - true_at_steps[:, i], where="post", color="tab:red", linewidth=1.0)
        e.axhline(0.0, color="0.45", linewidth=0.8)
        e.set_ylabel("d̂ − true (N·m)")
        e.grid(alpha=0.3)
        if traj.diverged and len(t):
            stop = t[-1] + traj.ts
            for target in (a, e):
                target.axvline(stop, color="tab:red", linestyle=":", linewidth=1.5,
                               label=f"diverged (t = {stop:.2f} s)" if target is a and i == 0 else None)
    ax[0, 0].legend(fontsize=8, loc="upper right")
    ax[-1, 0].set_xlabel("time (s)")
    ax[-1, 1].set_xlabel("time (s)")
    fig.suptitle(f"{scen.name}: disturbance estimate d̂ vs the true external torque, body frame")
    fig.tight_layout()
    return _save(fig, path)
