"""Statistics over a campaign's samples: pass rate with its Wilson interval, the outcomes against
the rotors' authority (controller failure rate) and the pass rate per drawn delay, percentiles,
worst cases, the parameters' influence on the outcome and the error envelopes."""
from __future__ import annotations

import math

import numpy as np

from firmware_sim.campaign.spec import AXES, CampaignSpec

Z95 = 1.959963984540054           # two-sided 95 % normal quantile (Wilson interval)


def wilson_interval(passed: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default)."""
    if n <= 0:
        return 0.0, 1.0
    p = passed / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


METRIC_FIELDS = tuple([("rms_error_deg", ax) for ax in AXES] + [("max_error_deg", ax) for ax in AXES]
                      + [("iterations", k) for k in ("max", "median", "max_first_0_5s", "median_after_0_5s")]
                      + [("input_bound_violation", None)])
PERCENTILES = (50, 90, 95, 99)


def _metric(row: dict, field: tuple[str, str | None]) -> float | None:
    v = row["metrics"][field[0]]
    return v if field[1] is None else v[field[1]]


def _field_name(field) -> str:
    return field[0] if field[1] is None else f"{field[0]}.{field[1]}"


def influence(rows: list[dict], spec: CampaignSpec) -> list[dict]:
    """Rank the varied parameters by how much of the spread of the outcome each explains alone.

    Outcome: each sample's rank of its worst RMS error over threshold (diverged flights rank
    worst).  Influence: the first-order sensitivity index (correlation ratio eta^2) of that rank
    over equal-count bins of the parameter, minus its expected value for an unrelated parameter
    ((bins - 1) / (n - 1) of the unexplained part), so noise scores about 0.  Unlike a
    correlation it sees effects that are not monotonic (a sideways saw hurts in both directions);
    Spearman's rho is given beside it for the direction of monotonic effects."""
    from scipy.stats import rankdata, spearmanr  # noqa: PLC0415
    n = len(rows)
    if n < 4:
        return []
    score = np.array([math.inf if r["rms_over_threshold"] is None else r["rms_over_threshold"] for r in rows])
    outcome = rankdata(score)
    total = float(((outcome - outcome.mean()) ** 2).sum())
    if total == 0.0:
        return []
    bins = int(min(10, max(3, n // 20)))
    out = []
    for name, d in spec.draws:
        if not d.varies:
            continue
        values = np.array([r["params"][name] for r in rows], dtype=float)
        distinct = np.unique(values)
        if distinct.size < 2:
            continue
        if distinct.size <= bins:          # a discrete parameter: one group per value
            groups = np.searchsorted(distinct, values)
            k = distinct.size
        else:
            order = np.argsort(values, kind="stable")
            groups = np.empty(n, dtype=int)
            groups[order] = np.arange(n) * bins // n
            k = bins
        between = sum(float((groups == g).sum()) * (outcome[groups == g].mean() - outcome.mean()) ** 2
                      for g in range(k) if (groups == g).any())
        eta2 = between / total
        adjusted = eta2 - (k - 1) / (n - 1) * (1 - eta2)
        rho = float(spearmanr(values, outcome).statistic)
        out.append({"parameter": name, "influence": float(adjusted), "eta2": float(eta2), "bins": int(k),
                    "spearman_rho": rho})
    out.sort(key=lambda e: -e["influence"])
    return out


def envelopes(series: np.ndarray, interval_s: float) -> dict:
    """Percentiles over samples of each window's max |error|, per axis."""
    windows = series.shape[1]
    env: dict = {"t_s": [round((j + 0.5) * interval_s, 9) for j in range(windows)]}
    for a, ax in enumerate(AXES):
        v = series[:, :, a].astype(float)
        env[ax] = {f"p{q}": [float(x) for x in np.percentile(v, q, axis=0)] for q in PERCENTILES}
        env[ax]["max"] = [float(x) for x in v.max(axis=0)]
    return env


def _rate(count: int, n: int) -> dict:
    lo, hi = wilson_interval(count, n)
    return {"count": int(count), "rate": count / n if n else 0.0, "ci95": [lo, hi]}


def outcomes(rows: list[dict]) -> dict:
    """Every sample in one of three classes: passed, failed while the torque it needed stayed
    within the rotors' authority (the controller's failure), failed beyond it (physically
    impossible); counts, rates over all samples and Wilson intervals.  Also the samples that
    passed although their need left the authority that long (the pass criteria forgave it)."""
    n = len(rows)
    passed = sum(bool(r["passed"]) for r in rows)
    beyond = sum(bool(not r["passed"] and r["physically_impossible"]) for r in rows)
    return {"samples": n,
            "passed": _rate(passed, n),
            "failed_within_authority": _rate(n - passed - beyond, n),
            "failed_beyond_authority": _rate(beyond, n),
            "passed_beyond_authority": sum(bool(r["passed"] and r["physically_impossible"]) for r in rows)}


def pass_rate_by_delay(rows: list[dict]) -> dict:
    """{drawn delay (steps, as a string): samples, passed, pass rate and its Wilson interval, and
    the controller failures among them} for every delay the campaign drew."""
    out = {}
    for d in sorted({int(r["params"]["delay_steps"]) for r in rows}):
        group = [r for r in rows if int(r["params"]["delay_steps"]) == d]
        o = outcomes(group)
        out[str(d)] = {"samples": len(group), "passed": o["passed"]["count"], "pass_rate": o["passed"]["rate"],
                       "pass_rate_ci95": o["passed"]["ci95"],
                       "controller_failures": o["failed_within_authority"]["count"],
                       "controller_failure_rate": o["failed_within_authority"]["rate"]}
    return out


def aggregate(rows: list[dict], spec: CampaignSpec, series: np.ndarray, worst_count: int = 5) -> dict:
    n = len(rows)
    passed = sum(r["passed"] for r in rows)
    lo, hi = wilson_interval(passed, n)
    pct: dict = {}
    worst: dict = {}
    for field in METRIC_FIELDS:
        vals = [_metric(r, field) for r in rows]
        present = np.array([v for v in vals if v is not None], dtype=float)
        stats = {f"p{q}": float(np.percentile(present, q)) for q in PERCENTILES} if present.size else {}
        if present.size:
            stats["max"] = float(present.max())
        stats["missing"] = n - int(present.size)           # flights that diverged within the first second
        if field[1] is None:
            pct[field[0]] = stats
        else:
            pct.setdefault(field[0], {})[field[1]] = stats
        ranked = sorted(rows, key=lambda r: (-(math.inf if _metric(r, field) is None else _metric(r, field)),
                                             r["index"]))
        worst[_field_name(field)] = [{"index": r["index"], "value": _metric(r, field)} for r in ranked[:worst_count]]
    reasons: dict[str, int] = {}
    statuses: dict[str, int] = {}
    for r in rows:
        for f in r["failures"]:
            reasons[f] = reasons.get(f, 0) + 1
        for k, v in r["metrics"]["status_counts"].items():
            statuses[k] = statuses.get(k, 0) + v
    classes = outcomes(rows)
    return {
        "samples": n,
        "passed": int(passed),
        "pass_rate": passed / n if n else 0.0,
        "pass_rate_ci95": [lo, hi],
        "pass_rate_ci95_method": "Wilson score interval",
        "controller_failure_rate": classes["failed_within_authority"]["rate"],
        "controller_failure_rate_ci95": classes["failed_within_authority"]["ci95"],
        "outcomes": {**classes, "beyond_authority_s": spec.beyond_authority_s},
        "pass_rate_by_delay": pass_rate_by_delay(rows),
        "diverged": sum(bool(r["metrics"]["diverged"]) for r in rows),
        "failure_counts": dict(sorted(reasons.items())),
        "failed_indices": [r["index"] for r in rows if not r["passed"]],
        "status_counts": dict(sorted(statuses.items())),
        "percentiles": pct,
        "worst": worst,
        "influence": influence(rows, spec),
        "error_envelope_deg": envelopes(series, spec.series_interval_s) if len(series) else {},
    }
