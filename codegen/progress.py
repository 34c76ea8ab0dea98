"""Progress of long generation stages, shown on a terminal only.

Library code marks its stages; whoever owns the terminal decides whether they are shown::

    from codegen import progress

    with progress.stage("tune rho", total=len(grid)):   # one bar per stage
        for candidate in grid:
            ...
            progress.tick()                             # one step of the innermost stage

By default nothing is shown (library callers and tests stay quiet, and the calls cost a
function call).  The CLI wraps a command in :func:`on_terminal`, which draws tqdm bars on
stderr only when stderr is a terminal: in a pipe, a log or CI nothing is printed.  Stages
nest (a bar per open stage); ``total=None`` shows the elapsed time, refreshed twice a second
even when the stage never ticks.  A bar disappears when its stage ends.
"""
from __future__ import annotations

import contextlib
import io
import os
import sys
import threading
from collections.abc import Iterator
from typing import IO


class _Quiet:
    def open(self, name: str, total: int | None) -> None:
        pass

    def tick(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


class _Bars:
    """tqdm bars on ``stream``, one per open stage, redrawn by a timer while any is open."""

    def __init__(self, stream: IO[str]):
        from tqdm import tqdm  # noqa: PLC0415 -- only when a terminal shows it
        self._tqdm, self._stream, self._bars = tqdm, stream, []
        self._lock, self._stop = threading.Lock(), threading.Event()
        self._timer: threading.Thread | None = None

    def open(self, name: str, total: int | None) -> None:
        with self._lock:
            width, height = _size(self._stream)   # a terminal that reports no size: 80 x 24
            bar = self._tqdm(desc=f"mpcgen: {name}", total=total, file=self._stream, leave=False,
                             position=len(self._bars), dynamic_ncols=width > 0, ncols=width or 80,
                             nrows=height or 24, mininterval=0.2,
                             bar_format=None if total is not None else "{desc}: {elapsed}")
            self._bars.append(bar)
        if self._timer is None:
            self._stop.clear()
            self._timer = threading.Thread(target=self._refresh, name="mpcgen-progress", daemon=True)
            self._timer.start()

    def tick(self, n: int) -> None:
        with self._lock:
            if self._bars:
                self._bars[-1].update(n)

    def close(self) -> None:
        with self._lock:
            self._bars.pop().close()
            last = not self._bars
        if last and self._timer is not None:
            self._stop.set()
            self._timer.join()
            self._timer = None

    def _refresh(self) -> None:
        while not self._stop.wait(0.5):
            with self._lock:
                for bar in self._bars:
                    bar.refresh()


def _size(stream: IO[str]) -> tuple[int, int]:
    try:
        size = os.get_terminal_size(stream.fileno())
        return size.columns, size.lines
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        return 0, 0


_reporter: _Quiet | _Bars = _Quiet()


@contextlib.contextmanager
def stage(name: str, total: int | None = None) -> Iterator[None]:
    """Mark a stage of work (``total`` steps, or unknown); :func:`tick` advances it."""
    reporter = _reporter
    reporter.open(name, total)
    try:
        yield
    finally:
        reporter.close()


def tick(n: int = 1) -> None:
    """``n`` more steps done in the innermost open stage (nothing when none is open or shown)."""
    _reporter.tick(n)


@contextlib.contextmanager
def on_terminal(stream: IO[str] | None = None, force: bool | None = None) -> Iterator[bool]:
    """Show stages as bars on ``stream`` (stderr) while the block runs, if it is a terminal
    (``force`` overrides the test).  Yields whether bars are shown."""
    global _reporter
    stream = sys.stderr if stream is None else stream
    show = force if force is not None else bool(getattr(stream, "isatty", lambda: False)())
    previous = _reporter
    _reporter = _Bars(stream) if show else _Quiet()
    try:
        yield show
    finally:
        _reporter = previous
