"""Atomic output: the one place that decides how mpcgen writes a folder.

Every command that writes an output folder (``generate``, ``report``, ``campaign``, ``bench``)
uses these, so a failure never leaves a half-written folder:

- :func:`check_out_dir` refuses, in one line, an ``--out`` that cannot be a writable folder;
- :func:`write_files` writes a set of files into a folder all-or-nothing (temporary names, then
  renames);
- :func:`staged_folder` yields a fresh partial folder beside ``out`` that is moved into place
  only when the ``with`` block ends normally, and removed otherwise.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .robot import ConfigError


def check_out_dir(out_dir: str | Path, flag: str = "--out") -> None:
    """A ConfigError unless ``out_dir`` is (or can be created as) a writable folder.  Probes the
    nearest existing ancestor by creating and removing a temporary folder in it: permission bits
    do not stop root, but a path below a regular file, /proc or a read-only mount still fail."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"{flag} {out_dir}: exists and is not a folder")
    probe = out_dir
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(f"{flag} {out_dir}: output folder not writable: {probe} is a file, not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".mpcgen-probe-", dir=probe))
    except OSError as err:
        raise ConfigError(f"{flag} {out_dir}: output folder not writable: cannot create a folder in {probe}: "
                          f"{err.strerror}") from None


def write_files(out_dir: str | Path, files: dict[str, str | bytes], flag: str = "--out") -> None:
    """Write every file (name relative to ``out_dir`` → text or bytes) to a temporary name first,
    then rename them all into place: a failure (disk full, file size limit, I/O error) leaves the
    folder as it was, and removes what this call created."""
    out_dir = Path(out_dir)
    created: list[Path] = []
    temps: list[tuple[Path, str]] = []
    try:
        for name in files:
            parent = (out_dir / name).parent
            missing = [d for d in (parent, *parent.parents) if not d.exists()]
            for d in reversed(missing):
                d.mkdir()
                created.append(d)
        for name, content in files.items():
            dest = out_dir / name
            fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", dir=dest.parent)
            temps.append((dest, tmp))
            if isinstance(content, bytes):
                with os.fdopen(fd, "wb") as fh:
                    fh.write(content)
            else:
                with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
                    fh.write(content)
            os.chmod(tmp, 0o644)
    except OSError as err:
        for _, tmp in temps:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        for d in reversed(created):
            with contextlib.suppress(OSError):
                d.rmdir()
        raise ConfigError(f"{flag} {out_dir}: output folder not writable: {err.strerror}") from None
    for dest, tmp in temps:
        os.replace(tmp, dest)


def write_text_atomically(path: str | Path, text: str, flag: str = "--out") -> None:
    """One file replaced all-or-nothing (a reader sees the old or the new content, never part)."""
    path = Path(path)
    write_files(path.parent, {path.name: text}, flag)


@contextlib.contextmanager
def staged_folder(out: str | Path, flag: str = "--out", replace_whole: bool = False,
                  stale: tuple[str, ...] = ()) -> Iterator[Path]:
    """Yield a fresh partial folder beside ``out``; when the block ends normally its files are moved
    into ``out`` (``replace_whole``: ``out`` is replaced as a whole; otherwise only the files written
    are replaced, and files matching the ``stale`` globs that this run did not write are removed).
    On an exception the partial folder is removed and ``out`` is untouched."""
    out = Path(out)
    check_out_dir(out, flag)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        partial = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.partial-"))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(partial, 0o777 & ~umask)          # mkdtemp's 0700 would become the output's mode
    except OSError as err:
        raise ConfigError(f"{flag} {out}: cannot write: {err.strerror}") from None
    try:
        yield partial
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    _publish(partial, out, replace_whole, stale)


def _publish(partial: Path, out: Path, replace_whole: bool, stale: tuple[str, ...]) -> None:
    if not out.exists():
        os.rename(partial, out)
        return
    if replace_whole:
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
        os.replace(partial, out)
        shutil.rmtree(old, ignore_errors=True)
        return
    for pattern in stale:
        for old in out.glob(pattern):
            if old.is_file() and not (partial / old.relative_to(out)).exists():
                old.unlink()
    for src in sorted(partial.rglob("*")):
        if src.is_file():
            dst = out / src.relative_to(partial)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
    shutil.rmtree(partial, ignore_errors=True)
