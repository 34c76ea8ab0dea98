"""campaign.md: the campaign's summary for a person (pass rate, what varied, failures, percentiles,
influence, worst cases, how to replay one flight, figures)."""
from __future__ import annotations

from pathlib import Path

from firmware_sim.campaign.aggregate import METRIC_FIELDS, _field_name
from firmware_sim.campaign.spec import parse_campaign


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def campaign_markdown(doc: dict, figures: list[str]) -> str:
    agg, run = doc["aggregate"], doc["run"]
    lo, hi = agg["pass_rate_ci95"]
    spec = parse_campaign(doc["campaign"])
    lines = [
        f"# Monte Carlo campaign: {agg['samples']} flights of the nominal controller",
        "",
        f"Robot `{doc['controller']['robot']}`, generated C `{doc['controller']['float']}` "
        f"(sources sha256 `{doc['controller']['sources_sha256'][:16]}`), seed {doc['seed']}, "
        f"{doc['flight']['seconds']:g} s flights of `{doc['flight']['scenario']}` + saw.",
        (f"The last run flew {run['flown']} of them on {run['workers']} worker(s) ({run['scheduler']}) in "
         f"{run['flights_s']:.1f} s ({run['samples_per_s']:.2f} samples/s)" if run["flown"] else
         "The last run flew none of them")
        + (f"; {run['from_log']} came from the sample log ({doc['samples_log']}) of an earlier run." if run["from_log"]
           else "."),
        "",
        f"**Pass rate {agg['pass_rate']:.3f}** ({agg['passed']}/{agg['samples']}), "
        f"95 % CI [{lo:.3f}, {hi:.3f}] (Wilson); {agg['diverged']} flights diverged.",
        "",
        "A flight passes when its RMS attitude error after the first second is at most "
        + "/".join(f"{v:g}" for v in spec.rms_error_deg) + " deg (roll/pitch/yaw), no command leaves the actuator "
        f"bounds by more than {spec.input_bound_violation_n:g} N, and every step is solved within "
        + ("the iteration cap" if spec.max_iterations is None else f"{spec.max_iterations} iterations")
        + f" ({doc['controller']['max_iter']}).",
        "",
    ]
    lines += _physics_section(agg) + _delay_section(agg)
    lines += [
        "## What varied",
        "",
        "| parameter | drawn |",
        "| --- | --- |",
    ]
    lines += [f"| {name} | {d.describe()} |" for name, d in spec.draws]
    lines += ["", "## Failures", ""]
    if agg["failure_counts"]:
        lines += ["| check | failed samples |", "| --- | --- |"]
        lines += [f"| {k} | {v} |" for k, v in agg["failure_counts"].items()]
    else:
        lines.append("None.")
    lines += ["", "## Percentiles over samples", "", "| metric | p50 | p90 | p95 | p99 | max |",
              "| --- | --- | --- | --- | --- | --- |"]
    for field in METRIC_FIELDS:
        p = agg["percentiles"][field[0]] if field[1] is None else agg["percentiles"][field[0]][field[1]]
        lines.append(f"| {_field_name(field)} | " + " | ".join(_fmt(p.get(k)) for k in
                                                               ("p50", "p90", "p95", "p99", "max")) + " |")
    lines += ["", "## Most influential parameters", "",
              "Influence = share of the spread of the samples' outcome (rank of the worst RMS error over its "
              "threshold) explained by the parameter alone: the correlation ratio over equal-count bins, "
              "less what an unrelated parameter scores. Spearman's rho gives the sign of a monotonic effect.", "",
              "| parameter | influence | Spearman rho |", "| --- | --- | --- |"]
    lines += [f"| {e['parameter']} | {e['influence']:.3f} | {e['spearman_rho']:+.3f} |" for e in agg["influence"][:8]]
    lines += ["", "## Worst cases", "", "| metric | worst samples (index: value) |", "| --- | --- |"]
    for name, cases in agg["worst"].items():
        lines.append(f"| {name} | " + ", ".join(f"{c['index']}: {_fmt(c['value'])}" for c in cases) + " |")
    worst_idx = agg["worst"]["rms_error_deg.yaw"][0]["index"] if agg["worst"] else 0
    lines += ["", "Replay one flight (with the OSQP cross-check and solve times):", "",
              f"    mpcgen simulate --campaign campaign.json --sample {worst_idx} --json sample_{worst_idx}.json", ""]
    if figures:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figures] + [""]
    return "\n".join(lines)


def _physics_section(agg: dict) -> list[str]:
    o = agg["outcomes"]
    rows = [("failed within authority (controller failure)", o["failed_within_authority"]),
            ("failed beyond authority (physically impossible)", o["failed_beyond_authority"]),
            ("passed", o["passed"])]
    lines = ["## What physics allows", "",
             "For every sample, the rotor torque its reference and disturbances needed at each control step "
             "(J ω̇ + ω × Jω − τ_ext on the drawn plant's inertia, the reference's own motion, the pulse and the "
             "saw's r × F) is tested against the torques the drawn plant's rotors can give while hovering, all three "
             f"axes at once (the authority polytope). A sample whose need lay outside for {o['beyond_authority_s']:g} s "
             "or more in total asked for torque no controller could give (`physically_impossible`); a failed sample "
             "that did not is the controller's failure. Leaving the authority briefly need not fail a flight (the "
             "pass criteria are RMS errors), so some such samples pass.", "",
             "| outcome | samples | rate | 95 % CI |", "| --- | --- | --- | --- |"]
    lines += [f"| {name} | {c['count']} | {c['rate']:.3f} | [{c['ci95'][0]:.3f}, {c['ci95'][1]:.3f}] |"
              for name, c in rows]
    lines += ["", f"**Controller failure rate {agg['controller_failure_rate']:.3f}** (failed within authority, over "
              f"all {o['samples']} samples)."
              + (f" {o['passed_beyond_authority']} samples passed although their need left the authority for "
                 f"{o['beyond_authority_s']:g} s or more." if o["passed_beyond_authority"] else ""), ""]
    return lines


def _delay_section(agg: dict) -> list[str]:
    by = agg["pass_rate_by_delay"]
    lines = ["## Pass rate per drawn measurement delay", "",
             "The controller is generated once with the robot file's nominal delay; the plant's true delay is drawn "
             "per sample.", "",
             "| delay (steps) | samples | passed | pass rate | 95 % CI | controller failures |",
             "| --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {d} | {v['samples']} | {v['passed']} | {v['pass_rate']:.3f} | "
              f"[{v['pass_rate_ci95'][0]:.3f}, {v['pass_rate_ci95'][1]:.3f}] | "
              f"{v['controller_failures']} ({v['controller_failure_rate']:.3f}) |" for d, v in by.items()]
    return lines + [""]
