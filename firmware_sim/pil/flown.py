"""The solver a PIL run flies and its host reference: the folder generated for (or given to) the
board, cross-built and measured, and its float64 twin (same problem, same settings)."""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path


@contextmanager
def flown_solver(config, target, float_type, build_dir, solver, say, host_cap: bool = False):
    """Yields (build, size report, flown LoadedSolver, host float64 CompiledSolver, build folder):
    the solver generated for ``target`` into ``build_dir``/solver (or the loaded ``solver``)
    cross-built, and its float64 twin (same problem and settings; ``host_cap``: with the robot
    file's host iteration cap instead of the board's, i.e. the converged float64 controller the
    SIL flies).  Cleans up on exit."""
    import shutil  # noqa: PLC0415
    import tempfile  # noqa: PLC0415

    from codegen.robot import ConfigError  # noqa: PLC0415

    from firmware_sim.pil.cross import build_firmware, cross_build, size_report  # noqa: PLC0415
    from firmware_sim.solver import load, obtain  # noqa: PLC0415
    scratch, loaded = None, []
    if build_dir is None:
        scratch = Path(tempfile.mkdtemp(prefix="mpcgen-pil-"))
        build_dir = scratch
    try:
        if solver is None:
            say(f"generating and cross-compiling for {target.name}")
            build, _ = cross_build(config, target.name, build_dir, float_type)
            flown = load(build.solver_dir)
            loaded.append(flown)
        else:
            say(f"cross-compiling {solver.folder} for {target.name}")
            flown = solver
            build = build_firmware(solver.folder, Path(build_dir) / "build", target_name=target.name)
        size = size_report(build)
        if build.layout.double and not host_cap:
            host64 = flown.solver
        else:
            say("generating the float64 twin of the solver (same problem and settings) for the reference")
            # the flown controller in double: polished as the board's (same soft weight) and, with
            # the board's cap, spending it as the board does (its passes priced alike)
            pol = flown.settings.get("polish")
            pricing = ((pol["pass_cost"], pol["reserve"], pol["work_unit"]) if pol and pol.get("pass_cost")
                       and not host_cap else None)
            twin = obtain(same_settings(config, flown.settings, keep_cap=host_cap), "double", tag="pil",
                          polish=pol is not None, polish_pricing=pricing)
            loaded.append(twin)
            if not same_problem(twin.problem, flown.problem):
                raise ConfigError(f"{flown.folder}: its recorded robot file no longer gives its problem "
                                  "(another mpcgen version?): regenerate the folder")
            host64 = twin.solver
        yield build, size, flown, host64, Path(build_dir)
    finally:
        for item in loaded:
            item.close()
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


def same_settings(config, settings: dict, keep_cap: bool = False):
    """The robot config with rho fixed to what the target's generation chose (``settings``: the
    folder's recorded ones) and the target's iteration cap (derived from its budget), so the
    float64 twin has exactly the target's settings, untuned (``keep_cap``: the config's own cap)."""
    if not keep_cap:
        config = config.replace("solver", max_iter=int(settings["max_iter"]))
    if config.solver.rho != "auto":
        return config
    return config.replace("solver", rho=[settings["rho_input"], settings["rho_state"]])


def same_problem(a, b) -> bool:
    """Every array and number of two MpcProblems equal, bit for bit."""
    import dataclasses  # noqa: PLC0415

    import numpy as np  # noqa: PLC0415
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) if isinstance(getattr(a, f.name), np.ndarray)
               else getattr(a, f.name) == getattr(b, f.name) for f in dataclasses.fields(a))


def check_flies_on(solver, target) -> None:
    """One line when a loaded folder cannot run on ``target`` as it is."""
    from codegen.robot import ConfigError  # noqa: PLC0415

    from firmware_sim.pil.cross import PREFIX  # noqa: PLC0415
    doc = solver.extra["document"]
    if solver.config is None:
        raise ConfigError(f"--solver {solver.folder}: records no robot file (rendered from a bare problem): "
                          "no closed loop to take the test states from")
    if doc["prefix"] != PREFIX:
        raise ConfigError(f"--solver {solver.folder}: prefix {doc['prefix']}; the PIL firmware calls {PREFIX}_solve: "
                          f"generate with --prefix {PREFIX}")
    if doc["float"] == "double" and target.float == "float":
        from codegen.targets import TARGETS  # noqa: PLC0415
        others = [t.name for t in TARGETS.values() if t.float == "double" and t.qemu_machine]
        raise ConfigError(f"--solver {solver.folder}: a double solver, and {target.name}'s FPU is single precision "
                          f"(double would run in software): generate it with --float float"
                          + (f", or use --target {' or '.join(others)}" if others else ""))
