"""Figures of a Monte Carlo campaign (`mpcgen campaign`): RMS error histograms, percentile
envelopes of the attitude error over time, and pass/fail over the two most influential
parameters.  Input: the campaign.json document and the per-sample error series."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.ticker import NullFormatter

AXES = ("roll", "pitch", "yaw")
PASS_COLOUR, FAIL_COLOUR = "#2a9d4b", "#d62828"


def _jitter(values: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """A parameter with few distinct values (a choice) is spread a little so its points show."""
    distinct = np.unique(values[np.isfinite(values)])
    if distinct.size > 6:
        return values, None
    step = float(np.min(np.diff(distinct))) if distinct.size > 1 else 1.0
    rng = np.random.default_rng(0)                  # the same picture for the same campaign
    return values + rng.uniform(-0.15, 0.15, values.size) * step, distinct


def _pyplot():
    import matplotlib  # noqa: PLC0415
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    return plt


def rms_histograms(path: Path, doc: dict) -> None:
    """One histogram per axis of the samples' RMS error (log bins), passed and failed stacked."""
    plt = _pyplot()
    rows = doc["samples"]
    limits = doc["campaign"]["pass"]["rms_error_deg"]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), constrained_layout=True)
    for ax, name, limit in zip(axes, AXES, limits):
        vals = np.array([np.nan if r["metrics"]["rms_error_deg"][name] is None else r["metrics"]["rms_error_deg"][name]
                         for r in rows], dtype=float)
        ok = np.array([r["passed"] for r in rows])
        finite = np.isfinite(vals)
        lo = max(float(vals[finite].min()) if finite.any() else 1e-3, 1e-4)
        hi = max(float(vals[finite].max()) if finite.any() else 1.0, limit * 1.5)
        bins = np.geomspace(lo * 0.9, hi * 1.1, 40)
        ax.hist([vals[ok & finite], vals[~ok & finite]], bins=bins, stacked=True, color=[PASS_COLOUR, FAIL_COLOUR],
                label=[f"passed ({ok.sum()})", f"failed ({(~ok).sum()})"])
        ax.axvline(limit, color="k", ls="--", lw=1, label=f"threshold {limit:g} deg")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(f"{name} RMS error after 1 s (deg)")
        ax.set_title(name)
        missing = int(np.isnan(vals).sum())
        if missing:
            ax.text(0.02, 0.95, f"{missing} diverged before 1 s", transform=ax.transAxes, va="top", fontsize=8)
    axes[0].set_ylabel("samples")
    axes[2].legend(fontsize=8, loc="upper right")
    agg = doc["aggregate"]
    fig.suptitle(f"RMS tracking error of {agg['samples']} flights: pass rate {agg['pass_rate']:.3f} "
                 f"(95% CI {agg['pass_rate_ci95'][0]:.3f}-{agg['pass_rate_ci95'][1]:.3f})")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def error_envelopes(path: Path, doc: dict) -> None:
    """Per axis: percentiles over samples of the max |attitude error| in each time window."""
    plt = _pyplot()
    env = doc["aggregate"]["error_envelope_deg"]
    t = np.asarray(env["t_s"])
    saw = doc["campaign"]["saw"]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True, constrained_layout=True)
    for ax, name in zip(axes, AXES):
        e = {k: np.maximum(np.asarray(v), 1e-4) for k, v in env[name].items()}
        ax.fill_between(t, 1e-4, e["p50"], color="#1d3557", alpha=0.55, lw=0, label="0-50 %")
        ax.fill_between(t, e["p50"], e["p90"], color="#457b9d", alpha=0.5, lw=0, label="50-90 %")
        ax.fill_between(t, e["p90"], e["p99"], color="#a8dadc", alpha=0.7, lw=0, label="90-99 %")
        ax.plot(t, e["max"], color="k", lw=0.8, ls=":", label="max")
        ax.axvspan(saw["start_s"], saw["stop_s"], color="#f4a261", alpha=0.12, lw=0, label="saw acting")
        ax.set_yscale("log")
        top = float(max(e["max"].max(), 1.0))
        ax.set_ylim(max(float(e["p50"].min()) * 0.5, 1e-4), top * 1.5)
        ax.set_ylabel(f"|{name} error| (deg)")
        ax.grid(True, which="major", alpha=0.3)
    axes[0].legend(fontsize=8, ncol=5, loc="lower left", bbox_to_anchor=(0.0, 1.0), frameon=False)
    axes[-1].set_xlabel("time (s)")
    interval = doc["error_series"]["interval_s"]
    fig.suptitle(f"Attitude error envelope over {doc['aggregate']['samples']} flights "
                 f"(max |error| per {interval:g} s window; a diverged flight keeps its last error)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def pass_fail_scatter(path: Path, doc: dict) -> None:
    """Pass/fail of every sample over the two most influential parameters; a failed sample whose
    needed torque left the rotors' authority (physically_impossible) is marked apart."""
    plt = _pyplot()
    rows = doc["samples"]
    ranked = doc["aggregate"]["influence"]
    ok = np.array([r["passed"] for r in rows])
    fig, ax = plt.subplots(figsize=(7.5, 6), constrained_layout=True)
    if len(ranked) >= 2:
        px, py = ranked[0]["parameter"], ranked[1]["parameter"]
        x = np.array([r["params"][px] for r in rows], dtype=float)
        y = np.array([r["params"][py] for r in rows], dtype=float)
        ylabel = f"{py}  (influence {ranked[1]['influence']:.2f})"
        x, xticks = _jitter(x)
        y, yticks = _jitter(y)
        if xticks is not None:
            ax.set_xticks(xticks)
        if yticks is not None:
            ax.set_yticks(yticks)
    else:                   # fewer than two varied parameters: the first against the outcome
        px = ranked[0]["parameter"] if ranked else "index"
        x = np.array([r["params"][px] if ranked else r["index"] for r in rows], dtype=float)
        y = np.array([np.nan if r["rms_over_threshold"] is None else r["rms_over_threshold"] for r in rows])
        ylabel = "worst RMS error / threshold"
    ax.scatter(x[ok], y[ok], s=14, color=PASS_COLOUR, alpha=0.7, label=f"passed ({ok.sum()})")
    beyond = np.array([bool(r["physically_impossible"]) for r in rows]) & ~ok
    within = ~ok & ~beyond
    ax.scatter(x[within], y[within], s=22, color=FAIL_COLOUR, marker="x", alpha=0.85,
               label=f"failed within the rotors' authority ({within.sum()})")
    ax.scatter(x[beyond], y[beyond], s=22, color="0.35", marker="+", alpha=0.85,
               label=f"failed beyond the rotors' authority ({beyond.sum()})")
    ax.set_xlabel(f"{px}  (influence {ranked[0]['influence']:.2f})" if ranked else px)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.set_title("Pass/fail over the two most influential parameters\n(influence: share of the outcome's spread "
                 "explained alone)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(out: Path, doc: dict) -> list[str]:
    """Write the campaign's figures into ``out``; their file names, for campaign.md."""
    names = ["rms_histogram.png", "error_envelope.png", "pass_fail_scatter.png"]
    rms_histograms(out / names[0], doc)
    error_envelopes(out / names[1], doc)
    pass_fail_scatter(out / names[2], doc)
    return names
