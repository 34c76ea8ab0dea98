"""The PNG of solve time against horizon (median and worst step per solver), as bytes."""
from __future__ import annotations

import io

from .spec import SOLVER_LABELS, SOLVER_NAMES

STYLES = {"generated_f64": ("C0", "o-"), "generated_f32": ("C0", "s--"), "osqp_python": ("C1", "^-"),
          "osqp_codegen": ("C3", "v-"), "osqp_codegen_first_step_rho": ("C3", "X--"), "daqp": ("C2", "D-"),
          "daqp_internal": ("C2", "d:")}


def time_vs_horizon_png(report: dict) -> bytes:
    import matplotlib  # noqa: PLC0415
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    horizons = sorted(int(h) for h in report["horizons"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, key, title in ((axes[0], "median_us", "median over the steps"), (axes[1], "max_us", "worst step")):
        for name in SOLVER_NAMES + ("daqp_internal",):
            src = "daqp" if name == "daqp_internal" else name
            ks = "internal_median_us" if name == "daqp_internal" else key
            if name == "daqp_internal" and key != "median_us":
                continue
            pts = [(h, report["horizons"][str(h)]["solvers"][src].get(ks)) for h in horizons
                   if src in report["horizons"][str(h)]["solvers"]]
            pts = [(h, v) for h, v in pts if v is not None]
            if not pts:
                continue
            color, style = STYLES[name]
            label = "DAQP internal solve time" if name == "daqp_internal" else SOLVER_LABELS[name]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], style, color=color, label=label)
        ax.set_yscale("log")
        ax.set_xlabel("horizon H (steps)")
        ax.set_title(f"solve time, {title}")
        ax.set_xticks(horizons)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("time per solve (µs)")
    axes[0].legend(fontsize=7, loc="upper left")
    m = report["machine"]
    fig.suptitle(f"{report['scenario']} closed loop, {report['steps']} steps per horizon — {m['cpu']}, "
                 f"{m['compiler'].split(' (')[0]} {m['cflags']}", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    plt.close(fig)
    return buf.getvalue()
