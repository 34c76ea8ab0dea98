"""``<prefix>_problem.json``: what a generated folder was generated for, and the hashes that tie it
to its files.

Pure text in, text out (no file I/O: :mod:`codegen.render` writes the folder, the loader in
firmware_sim reads it).  The document records

- ``robot_config``: the validated robot file (``robot``, ``mpc``, ``solver`` tables), which
  :func:`read_problem` turns back into an equal :class:`RobotConfig` (null for a folder rendered
  from a bare problem, without a robot file);
- ``problem``: the linear MPC problem of :class:`MpcProblem` (A, B, Q, QN, R, bounds, trim,
  horizon, ts, state and input names) in deviation variables about the trim;
- ``settings``: every ADMM setting the C was rendered with (ρ and the soft weight chosen offline
  included), and how ρ was chosen (``rho_note``);
- ``files``: the sha256 of every other generated file, ``data_sha256`` that of the data file;
- ``problem_sha256``: the sha256 of this document without that field (a changed byte in the
  problem file itself is found too).

Floats are written with ``repr`` (json's own), so every number reads back bit for bit.
"""
from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import asdict
from typing import Any

import numpy as np

from .condense import MpcProblem, build_problem
from .robot import ConfigError, RobotConfig, config_from_tables

FORMAT = "mpcgen-problem"
FORMAT_VERSION = 1
_ARRAYS = ("A", "B", "Q", "QN", "R", "x_min", "x_max", "u_min", "u_max", "x_trim", "u_trim")


def problem_name(prefix: str) -> str:
    return f"{prefix}_problem.json"


def sha256_text(text: str | bytes) -> str:
    return hashlib.sha256(text.encode() if isinstance(text, str) else text).hexdigest()


_NUMBER = r"-?\d[\d.eE+-]*"
_NUMBER_LIST = re.compile(rf"\[\n\s*({_NUMBER}(?:,\n\s*{_NUMBER})*)\n\s*\]")


def _dumps(doc: dict) -> str:
    """Deterministic JSON: sorted keys, two-space indent, each innermost list of numbers (a
    vector, a matrix row) on one line."""
    text = json.dumps(doc, indent=2, sort_keys=True, allow_nan=False)
    return _NUMBER_LIST.sub(lambda m: "[" + re.sub(r",\n\s*", ", ", m.group(1)) + "]", text) + "\n"


def problem_tables(prob: MpcProblem) -> dict[str, Any]:
    """The problem as JSON-ready tables (nested lists of Python floats: repr round-trips)."""
    out: dict[str, Any] = {"horizon": prob.horizon, "ts": prob.ts,
                           "state_names": list(prob.state_names), "input_names": list(prob.input_names)}
    for name in _ARRAYS:
        values = np.asarray(getattr(prob, name), dtype=np.float64)
        if not np.isfinite(values).all():
            raise ConfigError(f"problem.{name}: non-finite entries cannot be generated")
        out[name] = values.tolist()
    return out


def config_sections(config: RobotConfig) -> tuple[str, ...]:
    """The robot file's tables a problem file records: [estimator] only when it is not the default
    (absent = off), so that a folder generated without it is byte-identical to earlier ones."""
    from .robot import EstimatorFileSettings  # noqa: PLC0415
    extra = ("estimator",) if config.estimator != EstimatorFileSettings() else ()
    return ("robot", "mpc", "solver") + extra


def problem_document(*, prob: MpcProblem, settings: Any, rho_note: tuple[str, ...], config: RobotConfig | None,
                     generator: str, version: str, prefix: str, target: str, float_type: str,
                     robot_file: str, files: dict[str, str], data_file: str, offset_free: dict | None = None) -> str:
    """The problem file's text for a folder whose other files have the contents ``files``."""
    doc = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "generator": generator, "version": version,
        "prefix": prefix, "target": target, "float": float_type, "robot_file": robot_file,
        "robot_config": None if config is None else {name: asdict(getattr(config, name))
                                                     for name in config_sections(config)},
        "problem": problem_tables(prob),
        "settings": asdict(settings), "rho_note": list(rho_note),
        "files": {name: sha256_text(text) for name, text in sorted(files.items())},
        "data_sha256": sha256_text(files[data_file]),
        **({} if offset_free is None else {"offset_free": offset_free}),   # <prefix>_step's gains
    }
    return _dumps({**doc, "problem_sha256": sha256_text(_dumps(doc))})


def read_document(text: str, where: str) -> dict:
    """The parsed problem file, refused in one line (starting with ``where``) when it is not a
    problem file of this format or its own hash does not match."""
    try:
        doc = json.loads(text)
    except ValueError as err:
        raise ConfigError(f"{where}: not valid JSON: {err}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ConfigError(f"{where}: not an mpcgen problem file")
    if doc.get("format_version") != FORMAT_VERSION:
        raise ConfigError(f"{where}: problem file format {doc.get('format_version')!r}, this mpcgen reads "
                          f"{FORMAT_VERSION}: regenerate the folder")
    recorded = doc.pop("problem_sha256", None)
    if recorded != sha256_text(_dumps(doc)):
        raise ConfigError(f"{where}: changed since generation (its content does not match the problem_sha256 "
                          "it records): regenerate the folder")
    return doc


def _array(tables: dict, name: str, where: str) -> np.ndarray:
    value = tables.get(name)
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: problem.{name}: expected numbers, got {value!r}") from None
    if a.ndim == 0 or not np.isfinite(a).all():
        raise ConfigError(f"{where}: problem.{name}: expected finite numbers")
    return a


def problem_from_tables(tables: dict, where: str) -> MpcProblem:
    """The :class:`MpcProblem` of ``problem_tables`` (validated like a generated one)."""
    if not isinstance(tables, dict):
        raise ConfigError(f"{where}: problem: expected a table")
    a = {name: _array(tables, name, where) for name in _ARRAYS}
    horizon, ts = tables.get("horizon"), tables.get("ts")
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon <= 0:
        raise ConfigError(f"{where}: problem.horizon: expected a positive integer, got {horizon!r}")
    if isinstance(ts, bool) or not isinstance(ts, (int, float)) or not (math.isfinite(ts) and ts > 0):
        raise ConfigError(f"{where}: problem.ts: expected a positive number, got {ts!r}")
    names = {k: tables.get(k) for k in ("state_names", "input_names")}
    for key, n in (("state_names", a["A"].shape[0]), ("input_names", a["B"].shape[-1])):
        if not (isinstance(names[key], list) and len(names[key]) == n and all(isinstance(s, str) for s in names[key])):
            raise ConfigError(f"{where}: problem.{key}: expected {n} names")
    return build_problem(a["A"], a["B"], a["Q"], a["R"], QN=a["QN"], horizon=horizon, ts=float(ts),
                         x_min=a["x_min"], x_max=a["x_max"], u_min=a["u_min"], u_max=a["u_max"],
                         x_trim=a["x_trim"], u_trim=a["u_trim"], state_names=tuple(names["state_names"]),
                         input_names=tuple(names["input_names"]), where=f"{where}: problem: ",
                         model_field="A, B")


def config_from_document(doc: dict, where: str) -> RobotConfig | None:
    """The recorded robot file as a RobotConfig (validated like the file), None if there is none."""
    raw = doc.get("robot_config")
    return None if raw is None else config_from_tables(raw, f"{where}: robot_config")
