"""Writing a report into its (staged) folder: the figures, trajectories.npz, report.json and
report.md.  The folder is a codegen.output.staged_folder, so a failure leaves --out untouched."""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

from codegen.output import write_files

from .flights import Measured
from .markdown import render_markdown
from .spec import EARLY_S, OSQP_TOLERANCE_N, FlownRun, acceptance_checks, is_disturbed, is_varied, paper_claims


def write_report(folder: Path, m: Measured, command: str) -> dict:
    """Figures first (their list and time go into the document), then the claims, run times and
    acceptance checks, then report.json and report.md.  Returns the document."""
    doc = m.doc
    t0 = time.perf_counter()
    doc["figures"] = figure_set(folder / "figures", m)
    figures_s = time.perf_counter() - t0
    trajectories = folder / "trajectories.npz"
    save_trajectories(trajectories, m.runs)
    doc["paper_claims"] = paper_claims(doc["scenarios"])
    c = m.clocks
    doc["run"] = {"command": command, "wall_s": time.perf_counter() - c["start"],
                  "cpu_s": time.process_time() - c["cpu_start"], "build_s": m.build_s,
                  "flights_s": {r.name: r.wall_s for r in m.runs}, "figures_s": figures_s,
                  "cpu_count": os.cpu_count(), "loadavg_start": list(c["load_start"]),
                  "loadavg_end": list(os.getloadavg())}
    doc["acceptance"] = acceptance_checks(doc["scenarios"], doc["run"])
    write_files(folder, {"report.json": json.dumps(_finite(doc), indent=2) + "\n",
                         "report.md": render_markdown(doc)})
    return doc


def save_trajectories(path: Path, runs: list[FlownRun]) -> None:
    import numpy as np  # noqa: PLC0415
    arrays = {}
    for r in runs:
        for k, v in r.traj.arrays().items():
            arrays[f"{r.name}/{k}"] = v
        arrays[f"{r.name}/status"] = np.asarray(r.traj.status, dtype=str)
    np.savez_compressed(path, **arrays)




def figure_set(fig_dir: Path, m: Measured) -> list[dict]:
    """Every figure the runs support, written into ``fig_dir``; returns their list for the document."""
    runs, by_name, selected, nominals, traced, robot, lat = (m.runs, m.by_name, m.selected, m.nominals, m.traced,
                                                             m.robot, m.lateral)
    from firmware_sim.report import figures  # noqa: PLC0415
    fig_dir.mkdir()
    names = [s.name for s in selected]
    main = {n: by_name[n] for n in names}
    done: list[dict] = []

    def add(topic: str, title: str, path: Path):
        done.append({"topic": topic, "title": title, "file": f"figures/{path.name}"})

    flat = {n: r for n, r in main.items() if not is_varied(r.scenario) and not r.traj.diverged}
    if not flat:
        flat = {n: r for n, r in main.items() if not r.traj.diverged} or main
    add("attitude", "Attitude tracking", figures.attitude(flat, fig_dir / "attitude.png"))
    add("body_rates", "Body angular velocities", figures.body_rates(flat, fig_dir / "body_rates.png"))
    disturbed = {n: r for n, r in main.items() if is_disturbed(r.scenario)}
    if disturbed:
        add("disturbances", "Disturbance torques",
            figures.disturbances(disturbed, fig_dir / "disturbances.png", names))
    add("rotor_forces", "Rotor forces", figures.rotor_forces(main, robot, fig_dir / "rotor_forces.png"))
    add("cost_iterates", "Cost of every ADMM iterate", figures.cost_iterates(by_name[traced], fig_dir / "cost_iterates.png"))
    add("solve_time", "Solve time per step", figures.solve_time(main, fig_dir / "solve_time.png"))
    add("iterations", "Iterations per step", figures.iterations(main, fig_dir / "iterations.png", EARLY_S))
    checked = {n: r for n, r in main.items() if r.cross_check}
    add("osqp_difference", "Generated C vs OSQP",
        figures.osqp_difference(checked, fig_dir / "osqp_difference.png", names, OSQP_TOLERANCE_N))
    for n, nom in nominals.items():
        add("plant_variation", f"Nominal vs varied plant: {n}",
            figures.plant_variation(by_name[n], by_name[nom], fig_dir / f"plant_variation_{n}.png"))
    if m.doc["solver"].get("estimator"):
        from firmware_sim.report.estimate_figure import disturbance_estimate  # noqa: PLC0415
        for n, r in main.items():
            add("disturbance_estimate", f"Disturbance estimate: {n}",
                disturbance_estimate(r, fig_dir / f"disturbance_estimate_{n}.png"))
    authority = lat["yaw_authority_nm"] if lat else 0.0
    for n, r in main.items():
        if r.traj.diverged:
            add("diverged", f"Diverged: {n}", figures.diverged(r, robot, authority, fig_dir / f"diverged_{n}.png"))
    return done




def _finite(v):
    """JSON has no NaN or infinity: they become null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v
