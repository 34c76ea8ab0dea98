"""The one way every command gets a solver: a generated folder, compiled and paired with its problem.

``load(folder)`` compiles a generated folder with cffi and returns it with the problem it was
generated for; ``obtain(...)`` generates into a scratch folder first (when no ``--solver DIR`` is
given) and loads that.  Commands call :func:`from_args`.

SKELETON (integration step of issue 12): ``load`` re-derives nothing yet; the self-describing
``<prefix>_problem.json`` and its hash check replace ``_problem_from_generated`` below.
"""
from __future__ import annotations

import argparse
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from codegen.condense import MpcProblem
from codegen.robot import RobotConfig

from firmware_sim.sil.build import CompiledSolver


@dataclass
class LoadedSolver:
    """A compiled generated folder and what it was generated for."""
    solver: CompiledSolver          # the generated C through cffi
    problem: MpcProblem             # the linear MPC problem (deviation variables about the trim)
    config: RobotConfig             # the robot file's content the folder was generated from
    settings: dict                  # the solver settings recorded at generation
    folder: Path                    # the generated folder
    scratch: Path | None = None     # set when obtain() generated into a scratch folder
    extra: dict = field(default_factory=dict)

    def close(self) -> None:
        """Remove the scratch folder, if this solver was generated into one."""
        if self.scratch is not None:
            shutil.rmtree(self.scratch, ignore_errors=True)
            self.scratch = None

    def __enter__(self) -> "LoadedSolver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def obtain(config: RobotConfig, float_type: str | None = None, tag: str = "sil", **options) -> LoadedSolver:
    """Generate the solver for ``config`` into a scratch folder (GenerateOptions ``options``:
    target, prefix, …), compile and load it.  The caller closes it (or uses ``with``)."""
    from codegen.cli import scratch_dir  # noqa: PLC0415
    from codegen.render import GenerateOptions, generate  # noqa: PLC0415
    out = scratch_dir(tag)
    try:
        g = generate(config, out / "solver", GenerateOptions(float_type=float_type, **options))
        solver = CompiledSolver(g.out_dir)
        return LoadedSolver(solver=solver, problem=g.data.prob, config=config,
                            settings=dict(solver.context["settings"]), folder=Path(g.out_dir), scratch=out)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise


def add_solver_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--solver", metavar="DIR",
                   help="fly this generated folder (e.g. generated_c/pruning_robot) instead of generating one")


def from_args(args: argparse.Namespace, float_type: str | None = None, tag: str = "sil", **options) -> LoadedSolver:
    """``--solver DIR`` loaded, or the robot file (with --robot/--horizon/--ts) generated and loaded."""
    folder = getattr(args, "solver", None)
    if folder:
        return load(folder)
    from codegen.cli import config_from_args  # noqa: PLC0415
    return obtain(config_from_args(args), float_type, tag, **options)


def load(folder: str | Path) -> LoadedSolver:
    """Compile the generated ``folder`` and pair it with its problem (refused in one line when its
    files do not match the hashes its problem file records)."""
    raise NotImplementedError("firmware_sim.solver.load: <prefix>_problem.json is not written yet (issue 12)")
