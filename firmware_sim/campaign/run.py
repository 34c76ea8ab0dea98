"""Monte Carlo robustness campaigns on Dask: the run, from the sample log to the output folder.

Thousands of closed-loop flights of the nominal generated C under randomised plants, sensors and
disturbances (ranges and pass thresholds: firmware_sim/campaign/campaign.toml), on a Dask
``LocalCluster`` or on any running scheduler.

- The client gets the nominal C through firmware_sim.solver and scatters its sources to every
  worker; each worker process compiles them once (cffi, cached by content hash) and reuses that
  module for all its samples.  The solver's workspace is static, so a worker process runs one
  flight at a time, and every flight starts from ``<prefix>_reset()``.
- Sample i of seed S is a pure function of (S, i) (firmware_sim.campaign.draws), so results do not
  depend on which worker ran what, and ``mpcgen simulate --campaign OUT/campaign.json --sample I``
  replays one flight alone, through the same plant.
- Each finished sample is appended to OUT/samples.jsonl and fsync'd as it arrives
  (firmware_sim.campaign.store): a killed client, a lost worker or a lost scheduler loses no
  finished sample, and the same command resumes.  campaign.json, campaign.md, the figures and
  error_series.npz are written at the end from the log, through codegen.output.
- Per-sample rows carry the names of ``mpcgen simulate``'s JSON, deterministic fields only (no
  wall-clock times).  The per-step OSQP cross-check is skipped in campaigns: at eps 1e-9 with
  polishing it costs 3-15 times the flight itself and says nothing about robustness; the replay of
  one sample runs it.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from codegen.cli import write_json
from codegen.output import staged_folder

from firmware_sim.campaign.aggregate import aggregate
from firmware_sim.campaign.cluster import Progress, connect, run_samples
from firmware_sim.campaign.draws import Plan
from firmware_sim.campaign.sample import CampaignError, NominalController, compiled_solver
from firmware_sim.campaign.store import LOG_NAME, SampleLog

# What must match for a folder's log to be resumed or extended (the number of samples need not).
CONTROLLER_IDENTITY = ("robot", "float", "prefix", "horizon", "ts", "max_iter", "sources_sha256")


def identity(plan: Plan, controller: NominalController) -> dict:
    return {"seed": plan.seed, "controller": {k: controller.record[k] for k in CONTROLLER_IDENTITY},
            "campaign": plan.spec.record, "flight": plan.record()}


def run_campaign(out: Path, samples: int, plan: Plan, controller: NominalController, scheduler: str = "local",
                 workers: int | None = None, progress: bool = True) -> dict:
    """Fly samples 0..samples-1 that ``out``'s log lacks, then write the outputs; the campaign.json
    document.  ConfigError (one line) for a folder that holds another campaign; CampaignError when
    the cluster fails (the finished samples stay in the log)."""
    out = Path(out)
    log = SampleLog.open(out, identity(plan, controller))
    try:
        todo = log.missing(samples)
        before = samples - len(todo)
        passed_before = sum(bool(log.rows[i]["row"]["passed"]) for i in range(samples) if i in log.rows)
        started = time.perf_counter()
        flights_s, workers_n, where = 0.0, 0, "local" if scheduler == "local" else scheduler
        if todo:
            client, cluster, workers_n = connect(scheduler, workers)
            try:
                if cluster is not None:
                    compiled_solver(controller)  # compile once here: the local workers find it in the build cache
                resumed = f"; {before} already in {out / LOG_NAME}" if before else ""
                print(f"campaign: {samples} flights of {plan.seconds:g} s on {workers_n} worker(s) "
                      f"({'LocalCluster' if cluster is not None else scheduler}), seed {plan.seed}{resumed}",
                      file=sys.stderr)
                bar = Progress(samples, before, passed_before, enabled=progress)
                t0 = time.perf_counter()
                try:
                    run_samples(client, controller, plan, todo, on_result=lambda res, _: log.append(res),
                                progress=bar)
                except CampaignError as err:
                    raise CampaignError(f"{err}; the {len(log.rows)} finished samples are kept in "
                                        f"{out / LOG_NAME}: rerun the same command to resume") from None
                finally:
                    bar.close()
                flights_s = time.perf_counter() - t0
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
        rows, series = log.results(samples)
    finally:
        log.close()
    doc = {
        "generator": "mpcgen campaign",
        "seed": plan.seed,
        "aggregate": aggregate(rows, plan.spec, series),
        "campaign": plan.spec.record,
        "flight": plan.record(),
        "controller": controller.record,
        "run": {"scheduler": where, "workers": workers_n,
                "threads_per_worker": 1 if scheduler == "local" and todo else None,
                "flown": len(todo), "from_log": before, "flights_s": flights_s,
                "samples_per_s": len(todo) / flights_s if flights_s > 0 else None,
                "total_s": time.perf_counter() - started},
        "samples_log": LOG_NAME,
        "error_series": {"file": "error_series.npz", "interval_s": plan.spec.series_interval_s,
                         "what": "max |attitude error| (deg) per window, roll/pitch/yaw; a diverged flight "
                                 "keeps its last error"},
        "samples": rows,
    }
    write_outputs(out, doc, series)
    return doc


def write_outputs(out: Path, doc: dict, series: np.ndarray) -> list[str]:
    """campaign.json, campaign.md, the figures and error_series.npz, staged and then moved into
    ``out`` together (the sample log beside them is left as it is)."""
    from firmware_sim.campaign.figures import write_figures  # noqa: PLC0415
    from firmware_sim.campaign.markdown import campaign_markdown  # noqa: PLC0415
    with staged_folder(out) as tmp:
        np.savez_compressed(tmp / "error_series.npz", index=np.array([r["index"] for r in doc["samples"]]),
                            t_s=np.array(doc["aggregate"]["error_envelope_deg"]["t_s"]), error_deg=series)
        figures = write_figures(tmp, doc)
        write_json(tmp / "campaign.json", doc)
        (tmp / "campaign.md").write_text(campaign_markdown(doc, figures), encoding="utf-8")
    return figures


def summary_line(doc: dict, out: Path) -> str:
    agg, run = doc["aggregate"], doc["run"]
    lo, hi = agg["pass_rate_ci95"]
    flown = (f"flew {run['flown']} in {run['flights_s']:.1f} s ({run['samples_per_s']:.2f} samples/s) on "
             f"{run['workers']} worker(s)" if run["flown"] else "flew none")
    kept = f", {run['from_log']} from the log" if run["from_log"] else ""
    delays = ", ".join(f"delay {d}: {v['pass_rate']:.3f}" for d, v in agg["pass_rate_by_delay"].items())
    return (f"campaign: {agg['samples']} flights ({flown}{kept}): pass rate {agg['pass_rate']:.3f} "
            f"({agg['passed']}/{agg['samples']}, 95% CI {lo:.3f}-{hi:.3f}; {delays}), {agg['diverged']} diverged; "
            f"controller failure rate {agg['controller_failure_rate']:.3f} (failed within the rotors' authority); "
            f"wrote {out}/campaign.json, campaign.md and figures")
