"""Run the PIL firmware on QEMU's MPS2 boards with semihosting and a deterministic
instruction clock (-icount shift=5: SysTick ticks count instructions × 0.8)."""
from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

from firmware_sim.pil import PilError
from firmware_sim.pil.protocol import ICOUNT_SHIFT, Layout, Results, parse_results

QEMU = "qemu-system-arm"
EXIT_MEANINGS = {10: "a semihosting file could not be opened, read or written",
                 11: "the test vectors do not match the firmware's solver",
                 70: "the firmware faulted"}


def qemu_command(elf: str | Path, machine: str) -> list[str]:
    return [QEMU, "-M", machine, "-nographic", "-monitor", "none", "-serial", "none",
            "-semihosting-config", "enable=on,target=native", "-icount", f"shift={ICOUNT_SHIFT}",
            "-kernel", str(elf)]


def check_qemu() -> None:
    if shutil.which(QEMU) is None:
        raise PilError(f"{QEMU} not found: install the Debian package qemu-system-arm")


def run_firmware(elf: str | Path, machine: str, vectors: bytes, layout: Layout, count: int,
                 timeout_s: float, step: bool = False) -> tuple[Results, str]:
    """Run ``elf`` on ``machine`` with ``vectors`` as vectors.bin; returns the decoded
    results.bin (``step``: step-mode vectors) and the firmware's console text."""
    check_qemu()
    with tempfile.TemporaryDirectory(prefix="mpcgen-pil-") as work:
        work = Path(work)
        (work / "vectors.bin").write_bytes(vectors)
        try:
            proc = subprocess.run(qemu_command(Path(elf).resolve(), machine), cwd=work, capture_output=True,
                                  text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise PilError(f"QEMU {machine}: no exit within {timeout_s:.0f} s (firmware hung?)") from None
        console = (proc.stdout + proc.stderr).strip()
        if proc.returncode != 0:
            why = EXIT_MEANINGS.get(proc.returncode, "QEMU failed")
            last = console.splitlines()[-1] if console else "no output"
            raise PilError(f"QEMU {machine}: exit status {proc.returncode} ({why}): {last}")
        out = work / "results.bin"
        if not out.exists():
            raise PilError(f"QEMU {machine}: the firmware wrote no results.bin")
        try:
            return parse_results(out.read_bytes(), layout, count, step), console
        except ValueError as err:
            raise PilError(f"QEMU {machine}: {err}") from None
