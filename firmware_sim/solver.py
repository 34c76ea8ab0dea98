"""The one way every command gets a solver: a generated folder, compiled and paired with its problem.

``load(folder)`` checks a generated folder against the hashes its ``<prefix>_problem.json``
records, rebuilds the problem and the robot config from that file (no regeneration, no robot file)
and compiles the folder with cffi; ``obtain(...)`` generates into a scratch folder first (when no
``--solver DIR`` is given) and loads that.  Commands call :func:`from_args`.
"""
from __future__ import annotations

import argparse
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from codegen.condense import MpcProblem
from codegen.problem_file import config_from_document, problem_from_tables, read_document, sha256_text
from codegen.robot import ConfigError, RobotConfig

from firmware_sim.sil.build import BuildError, CompiledSolver


@dataclass
class LoadedSolver:
    """A compiled generated folder and what it was generated for."""
    solver: CompiledSolver          # the generated C through cffi
    problem: MpcProblem             # the linear MPC problem (deviation variables about the trim)
    config: RobotConfig | None      # the robot file's content the folder was generated from (None: a bare problem)
    settings: dict                  # the solver settings recorded at generation
    folder: Path                    # the generated folder
    scratch: Path | None = None     # set when obtain() generated into a scratch folder
    extra: dict = field(default_factory=dict)   # "document": the parsed <prefix>_problem.json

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
        loaded = load(g.out_dir)
        loaded.config, loaded.scratch = config, out     # equal to the recorded one; keeps its source name
        return loaded
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise


def add_solver_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--solver", metavar="DIR",
                   help="fly this generated folder (e.g. generated_c/pruning_robot) instead of generating one")


# What a generated folder fixes: asking for any of these together with --solver would need a regeneration.
_REGENERATING_FLAGS = (("robot", "--robot"), ("horizon", "--horizon"), ("ts", "--ts"))


def from_args(args: argparse.Namespace, float_type: str | None = None, tag: str = "sil", **options) -> LoadedSolver:
    """``--solver DIR`` loaded, or the robot file (with --robot/--horizon/--ts) generated and loaded.
    With ``--solver``, a robot option, a ``float_type`` or a GenerateOptions value (target, prefix)
    the folder was not generated with is refused in one line: flying it would need a regeneration."""
    folder = getattr(args, "solver", None)
    if folder:
        for attr, flag in _REGENERATING_FLAGS:
            if getattr(args, attr, None) is not None:
                raise ConfigError(f"--solver {folder} flies the folder as generated: {flag} would need a "
                                  f"regeneration (drop {flag}, or drop --solver to generate)")
        doc, _ = read_problem_file(Path(folder))
        wanted = {"float": float_type, **{k: v for k, v in options.items() if k in ("target", "prefix")}}
        for key, value in wanted.items():
            if value is not None and value != doc[key]:
                flag = "--float" if key == "float" else f"--{key}"
                raise ConfigError(f"--solver {folder}: generated with {key} {doc[key]}; {flag} {value} would "
                                  f"need a regeneration (drop {flag}, or drop --solver to generate)")
        return load(folder)
    from codegen.cli import config_from_args  # noqa: PLC0415
    return obtain(config_from_args(args), float_type, tag, **options)


def load(folder: str | Path) -> LoadedSolver:
    """Compile the generated ``folder`` and pair it with its problem: refused in one line
    (BuildError naming the file) when a file differs from the hash its problem file records, is
    missing, or the problem file itself was changed.  ``config`` is None for a folder rendered from
    a bare problem (codegen.render.write_solver without a robot file)."""
    folder = Path(folder)
    doc, where = read_problem_file(folder)
    try:
        prob = problem_from_tables(doc.get("problem"), where)
        config = config_from_document(doc, where)
    except ConfigError as err:
        raise BuildError(str(err)) from None
    solver = CompiledSolver(folder)
    if (solver.prefix, solver.nx, solver.nu, solver.horizon) != (doc["prefix"], prob.nx, prob.nu, prob.horizon):
        raise BuildError(f"{where}: describes prefix {doc['prefix']}, {prob.nx} states, {prob.nu} inputs, "
                         f"H={prob.horizon}, the compiled solver has {solver.prefix}, {solver.nx}, {solver.nu}, "
                         f"H={solver.horizon}")
    return LoadedSolver(solver=solver, problem=prob, config=config, settings=dict(doc["settings"]),
                        folder=folder, extra={"document": doc})


def read_problem_file(folder: Path) -> tuple[dict, str]:
    """(problem document, its path as shown in messages) of a generated folder whose every file
    matches the sha256 the document records."""
    if not folder.is_dir():
        raise BuildError(f"{folder}: not a folder")
    found = sorted(folder.glob("*_problem.json"))
    if len(found) != 1:
        raise BuildError(f"{folder}: expected one generated solver (one *_problem.json), found {len(found)}"
                         + ("; a folder generated before the problem file existed: regenerate it" if not found else ""))
    path = found[0]
    try:
        doc = read_document(path.read_text(encoding="utf-8"), str(path))
    except (ConfigError, UnicodeDecodeError, OSError) as err:
        raise BuildError(str(err) if isinstance(err, ConfigError) else f"{path}: cannot read: {err}") from None
    files = doc.get("files")
    if not isinstance(files, dict) or not files:
        raise BuildError(f"{path}: records no file hashes")
    for name, digest in sorted(files.items()):
        target = folder / name
        if Path(name).name != name or not target.is_file():
            raise BuildError(f"{target}: missing (the problem file {path.name} records it)")
        if sha256_text(target.read_bytes()) != digest:
            raise BuildError(f"{target}: changed since generation (its sha256 differs from the one {path.name} "
                             "records): regenerate the folder")
    return doc, str(path)
