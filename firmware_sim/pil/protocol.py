"""The files exchanged with the PIL firmware through semihosting (layout of pil_main.c).

``vectors.bin`` (host → target): a header and one record per solve, per ``mpc_step`` sample
(step mode: the measurement y in place of x0) or per counted loop;
``results.bin`` (target → host): a header and one result per record (step mode: with the
board's disturbance estimate after the step).  Little-endian, the
solver's float type; numpy structured dtypes mirror the C structs field for field.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

VECTOR_MAGIC = 0x56484950     # "PIHV"
RESULT_MAGIC = 0x52484950     # "PIHR"
VERSION = 2
MODE_SOLVE = 1
MODE_COUNT = 2
MODE_STEP = 3
FLAG_RESET = 1                # mpc_reset() before this solve (step mode: and mpc_estimator_reset())

# Instructions per SysTick tick: QEMU -icount shift=5 runs 2^5 ns per instruction, SysTick on
# the 25 MHz processor clock of the MPS2 boards ticks every 40 ns.
ICOUNT_SHIFT = 5
BOARD_CLOCK_HZ = 25_000_000
INSTRUCTIONS_PER_TICK = 1e9 / BOARD_CLOCK_HZ / 2 ** ICOUNT_SHIFT   # 1.25

HEADER = np.dtype([("magic", "<u4"), ("version", "<u4"), ("mode", "<u4"), ("count", "<u4"),
                   ("nx", "<u4"), ("nu", "<u4"), ("nxh", "<u4"), ("float_bytes", "<u4"),
                   ("record_bytes", "<u4"), ("overhead_ticks", "<u4")])
COUNT_VECTOR = np.dtype([("n", "<u4"), ("body", "<u4")])


def _float(double: bool) -> str:
    return "<f8" if double else "<f4"


def solve_vector_dtype(nx: int, nxh: int, double: bool) -> np.dtype:
    f = _float(double)
    return np.dtype([("flags", "<u4"), ("reserved", "<u4"), ("x0", f, (nx,)), ("ref", f, (nxh,))])


def result_dtype(nu: int, double: bool, nd: int = 0) -> np.dtype:
    """pil_result; with ``nd`` > 0 pil_step_result (the result, then the estimate d[nd])."""
    f = _float(double)
    fields = [("ticks_lo", "<u4"), ("ticks_hi", "<u4"), ("stack_bytes", "<u4"), ("status", "<i4"),
              ("iterations", "<i4"), ("wraps", "<u4"), ("passes", "<i4"), ("pad", "<u4"),
              ("u", f, (nu,)), ("objective", f)]
    return np.dtype(fields + ([("d", f, (nd,))] if nd else []))


@dataclass(frozen=True)
class Layout:
    """Sizes of the solver the firmware was built for."""
    nx: int
    nu: int
    horizon: int
    double: bool
    nd: int = 0               # disturbance estimates of mpc_step (0: generated without [estimator])

    @property
    def nxh(self) -> int:
        return self.nx * self.horizon

    @property
    def float_bytes(self) -> int:
        return 8 if self.double else 4


def _header(layout: Layout, mode: int, count: int, record: np.dtype) -> np.ndarray:
    h = np.zeros(1, HEADER)
    h[0] = (VECTOR_MAGIC, VERSION, mode, count, layout.nx, layout.nu, layout.nxh, layout.float_bytes,
            record.itemsize, 0)
    return h


def solve_vectors(layout: Layout, x0: np.ndarray, ref: np.ndarray, reset: np.ndarray, mode: int = MODE_SOLVE) -> bytes:
    """vectors.bin for solves of absolute states x0 (S×nx), references ref (S×H×nx) and
    per-solve reset flags (S, bool), run in this order; ``mode`` MODE_STEP: mpc_step samples
    of measurements x0 = y (same record layout)."""
    x0 = np.asarray(x0, dtype=float)
    count = x0.shape[0]
    rec = np.zeros(count, solve_vector_dtype(layout.nx, layout.nxh, layout.double))
    rec["flags"] = np.where(np.asarray(reset, dtype=bool), FLAG_RESET, 0)
    rec["x0"] = x0.reshape(count, layout.nx)
    rec["ref"] = np.asarray(ref, dtype=float).reshape(count, layout.nxh)
    return _header(layout, mode, count, rec.dtype).tobytes() + rec.tobytes()


def count_vectors(layout: Layout, loops: list[tuple[int, int]]) -> bytes:
    """vectors.bin for the counter check: (n, body) loops of (body + 2) instructions × n."""
    rec = np.zeros(len(loops), COUNT_VECTOR)
    for i, (n, body) in enumerate(loops):
        rec[i] = (n, body)
    return _header(layout, MODE_COUNT, len(loops), COUNT_VECTOR).tobytes() + rec.tobytes()


@dataclass(frozen=True)
class Results:
    """results.bin, decoded: one row per record."""
    records: np.ndarray          # result_dtype rows
    overhead_ticks: int          # ticks of an empty measurement (subtracted below)

    @property
    def ticks(self) -> np.ndarray:
        r = self.records
        return (r["ticks_hi"].astype(np.int64) << 32) + r["ticks_lo"].astype(np.int64) - self.overhead_ticks

    @property
    def instructions(self) -> np.ndarray:
        """Instructions of each measured call (ticks × 1.25)."""
        return self.ticks * INSTRUCTIONS_PER_TICK


def parse_results(data: bytes, layout: Layout, count: int, step: bool = False) -> Results:
    """Decode results.bin (``step``: of step mode); a file of another layout or length is an
    error (ValueError)."""
    if step and not layout.nd:
        raise ValueError("step mode needs a solver generated with [estimator]")
    rdt = result_dtype(layout.nu, layout.double, layout.nd if step else 0)
    if len(data) < HEADER.itemsize:
        raise ValueError(f"results.bin has {len(data)} bytes, less than its header")
    h = np.frombuffer(data[:HEADER.itemsize], HEADER)[0]
    if int(h["magic"]) != RESULT_MAGIC or int(h["version"]) != VERSION:
        raise ValueError("results.bin is not a PIL result file of this version")
    if int(h["record_bytes"]) != rdt.itemsize:
        raise ValueError(f"results.bin records are {int(h['record_bytes'])} bytes, expected {rdt.itemsize}")
    body = data[HEADER.itemsize:]
    if int(h["count"]) != count or len(body) != count * rdt.itemsize:
        raise ValueError(f"results.bin holds {len(body) // rdt.itemsize} of {count} results")
    return Results(records=np.frombuffer(body, rdt).copy(), overhead_ticks=int(h["overhead_ticks"]))
