"""One TOML-validation helper for every input file (robot file, campaign file, …).

Every problem becomes a :class:`ConfigError` whose ``str`` is one line naming the file, the
field and the reason; the CLI prints it as ``mpcgen: error: …`` and exits 2.  The pieces:

- :func:`read_toml` — a path → a dict, or ``<file>: <what> not found`` / ``not valid TOML``;
- :func:`schema_version` — the optional top-level ``schema = N`` (absent: 1), refusing a file
  newer than the reader;
- :func:`retire` — one table of :class:`Retired` keys: in a file written for an older schema a
  retired key is renamed (optionally converted) or dropped, with a one-line notice;
- :func:`check_names` — unknown tables/keys, with "did you mean";
- :func:`read_table` — a table against ``{key: Field(kind, check, default)}``: unknown keys,
  missing required keys, types (:func:`coerce`), finite numbers, ranges, defaults;
- typed getters (:func:`get_str`, :func:`get_int`, :func:`get_float`, :func:`get_floats`) and
  range checks (:func:`positive`, :func:`nonneg`, :func:`interval`, :func:`ordered`,
  :func:`open_interval`, :func:`at_least`) that return a reason or None.

Only the standard library: reading a file must not wait for numpy.
"""
from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """Invalid input file or setting; ``str(err)`` is a one-line message for users."""


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()    # Field.default of a key the file must give


# --------------------------------------------------------------------------- files

def read_toml(path: str | Path, shown: str | None = None, what: str = "file") -> dict:
    """The parsed file; ``shown`` names it in messages (default: the path as given)."""
    p = Path(path)
    shown = str(path) if shown is None else shown
    if not p.is_file():
        raise ConfigError(f"{shown}: {what} not found")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{shown}: not valid TOML: {err}") from None


def schema_version(raw: Mapping, current: int, source: str, key: str = "schema") -> int:
    """The file's top-level ``schema`` (1 when absent: every file written before versions were
    introduced); a ConfigError when it is not a whole number in 1 … ``current``."""
    if key not in raw:
        return 1
    v = raw[key]
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ConfigError(f"{source}: {key}: expected a whole number >= 1, got {v!r}")
    if v > current:
        raise ConfigError(f"{source}: {key}: file written for schema {v}, this mpcgen reads schema {current} "
                          "and older; upgrade mpcgen")
    return v


@dataclass(frozen=True)
class Retired:
    """A key retired from a table: files written for a schema older than ``since`` may still
    use it.  ``replacement`` is the key of the same table it maps to (None: the key is dropped),
    ``convert`` turns the old value into the replacement's (None: taken as it is), ``reason`` ends
    the notice."""
    table: str
    key: str
    since: int
    replacement: str | None
    reason: str
    convert: Callable[[Any], Any] | None = None


def retire(raw: dict, retired: Iterable[Retired], version: int, source: str,
           notify: Callable[[str], None]) -> dict:
    """A copy of ``raw`` (tables of keys) with the retired keys of a ``version`` file renamed or
    dropped, one ``notify`` line each.  A file of a newer schema is left alone: there the old
    key is unknown (or has its new meaning)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in raw.items()}
    for r in retired:
        table = out.get(r.table)
        if version >= r.since or not isinstance(table, dict) or r.key not in table:
            continue
        value = table.pop(r.key)
        where = f"{source}: {r.table}.{r.key}"
        if r.replacement is None:
            notify(f"{where}: retired in schema {r.since}, ignored: {r.reason}")
            continue
        if r.replacement in table:
            raise ConfigError(f"{where}: retired in schema {r.since} for {r.table}.{r.replacement}, "
                              f"which the file also sets; keep only {r.table}.{r.replacement}")
        table[r.replacement] = r.convert(value) if r.convert else value
        notify(f"{where}: retired in schema {r.since}, read as {r.table}.{r.replacement}: {r.reason}")
    return out


# --------------------------------------------------------------------------- names

def suggestion(name: str, options: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest option, or ""."""
    close = difflib.get_close_matches(name, list(options), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def check_names(names: Iterable[str], known: Iterable[str], describe: Callable[[str], str]) -> None:
    """A ConfigError ``describe(name) + suggestion`` for the first name not in ``known``;
    ``describe`` says what it is, e.g. ``lambda k: f"{src}: robot.{k}: unknown key"``."""
    known = list(known)
    for name in names:
        if name not in known:
            raise ConfigError(describe(name) + suggestion(name, known))


# --------------------------------------------------------------------------- values

def is_number(v: Any) -> bool:
    """An int or float (not a bool) that is finite."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def get_str(where: str, v: Any, nonempty: bool = False) -> str:
    if not isinstance(v, str):
        raise ConfigError(f"{where}: expected a string, got {type(v).__name__}")
    if nonempty and not v:
        raise ConfigError(f"{where}: expected a non-empty string")
    return v


def get_int(where: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{where}: expected an integer, got {v!r}")
    return v


def get_float(where: str, v: Any) -> float:
    if not is_number(v):
        raise ConfigError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def get_floats(where: str, v: Any, n: int | None = None) -> tuple[float, ...]:
    """A list of ``n`` finite numbers (``n=None``: a non-empty list of any length)."""
    ok = isinstance(v, (list, tuple)) and (len(v) == n if n is not None else len(v) > 0)
    if not ok or not all(is_number(x) for x in v):
        count = f"{n}" if n is not None else "one or more"
        raise ConfigError(f"{where}: expected a list of {count} finite numbers, got {v!r}")
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class WordOr:
    """A kind: the string ``word`` or a value of ``kind`` (e.g. "dare" or 6 numbers)."""
    word: str
    kind: Any


def coerce(where: str, kind: Any, value: Any) -> Any:
    """``value`` as ``kind``: "str", "bool", "int", "float", ("floats", n) or :class:`WordOr`."""
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if kind == "str":
        return get_str(where, value)
    if kind == "int":
        return get_int(where, value)
    if kind == "float":
        return get_float(where, value)
    if isinstance(kind, tuple) and kind[0] == "floats":
        return get_floats(where, value, kind[1])
    if isinstance(kind, WordOr):
        if value == kind.word:
            return value
        if isinstance(value, str):
            raise ConfigError(f"{where}: expected \"{kind.word}\" or {_describe(kind.kind)}, got {value!r}")
        return coerce(where, kind.kind, value)
    raise AssertionError(f"unknown kind {kind!r}")


def _describe(kind: Any) -> str:
    if isinstance(kind, tuple):
        return f"a list of {kind[1]} numbers"
    return {"bool": "true or false", "int": "an integer", "float": "a finite number", "str": "a string"}[kind]


def _values(v: Any) -> list:
    return list(v) if isinstance(v, (list, tuple)) else [v]


def positive(v: Any) -> str | None:
    return None if all(x > 0 for x in _values(v)) else "must be positive"


def nonneg(v: Any) -> str | None:
    return None if all(x >= 0 for x in _values(v)) else "must be non-negative"


def interval(v: Any) -> str | None:
    """A [low, high] pair with low < high."""
    return None if v[0] < v[1] else f"lower bound {v[0]} is not below upper bound {v[1]}"


def ordered(v: Any) -> str | None:
    """A [low, high] pair with low <= high (a range that may be a single value)."""
    return None if v[0] <= v[1] else f"low {v[0]:g} is above high {v[1]:g}"


def open_interval(lo: float, hi: float) -> Callable[[Any], str | None]:
    return lambda v: None if all(lo < x < hi for x in _values(v)) else f"must lie in ({lo:g}, {hi:g})"


def at_least(lowest: float, strict: bool = False) -> Callable[[Any], str | None]:
    """Every value >= ``lowest`` (> with ``strict``); the reason names the first offender."""
    def check(v: Any) -> str | None:
        bad = [x for x in _values(v) if x < lowest or (strict and x == lowest)]
        return f"every value must be {'>' if strict else '>='} {lowest:g}, got {bad[0]:g}" if bad else None
    return check


# --------------------------------------------------------------------------- tables

@dataclass(frozen=True)
class Field:
    """One key of a table: its kind (see :func:`coerce`), a range check returning a reason or
    None (not applied to the word of a :class:`WordOr`), and a default (REQUIRED: must be given).
    ``doc`` says what the default means (README's schema table)."""
    kind: Any
    check: Callable[[Any], str | None] | None = None
    default: Any = REQUIRED
    doc: str = ""


def read_table(table: Any, fields: Mapping[str, Field], where: Callable[[str], str], label: str) -> dict[str, Any]:
    """Validate one table: every key known (suggestions), every required key present, each value
    of its kind and in range; absent optional keys take their defaults.  ``where(key)`` is the
    message prefix of a key (e.g. ``bad.toml: robot.mass``), ``label`` the table's
    (``bad.toml: [robot]``, for "must be a table")."""
    if not isinstance(table, dict):
        raise ConfigError(f"{label} must be a table")
    check_names(table, fields, lambda k: f"{where(k)}: unknown key")
    out = {}
    for key, f in fields.items():
        if key not in table:
            if f.default is REQUIRED:
                raise ConfigError(f"{where(key)}: missing")
            out[key] = f.default
            continue
        value = coerce(where(key), f.kind, table[key])
        if f.check is not None and not isinstance(value, str):
            reason = f.check(value)
            if reason:
                raise ConfigError(f"{where(key)}: {reason}")
        out[key] = value
    return out
