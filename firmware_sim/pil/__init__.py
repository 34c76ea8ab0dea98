"""Processor-in-the-loop: the generated solver cross-compiled for a Cortex-M target board and
run on QEMU's MPS2 emulation of it.

- ``cross``: generate + cross-compile (firmware.mk, the generated mpc.mk) + size and stack report
  (``make cross``);
- ``qemu``, ``protocol``: run the firmware (startup.S, pil_main.c) under QEMU with semihosting
  test vectors and an instruction clock;
- ``runner``: ``mpcgen pil``, closed-loop states on the target compared with the host solver.
- ``step``: ``mpcgen pil --mode step``, the whole controller ``mpc_step`` on a SIL flight's
  measurements, the estimator state on the board; ``flown``: the flown folder and its float64 twin.
- ``board_loop``: ``mpcgen pil --mode flight``, the board's ``mpc_step`` flying the SIL's plant.
"""


class PilError(RuntimeError):
    """A cross-compilation or emulation step failed; the message is one line for the user."""
