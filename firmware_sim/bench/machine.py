"""The machine and software a benchmark ran on, as the report states them (installed versions
from importlib.metadata, the compiler's own --version line, the load average)."""
from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

import numpy as np

from .harness import HOST_CFLAGS, host_compiler
from .spec import package_version


def _first_line(cmd: list[str]) -> str:
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
        return (out.stdout or out.stderr).strip().splitlines()[0]
    except (OSError, IndexError):
        return "unknown"


def machine_info() -> dict:
    cpu = platform.processor() or "unknown"
    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
            if line.startswith("flags") and not flags:
                have = set(line.split(":", 1)[1].split())
                flags = " ".join(f for f in ("sse4_2", "avx", "avx2", "fma", "avx512f") if f in have)
    except OSError:
        pass
    os_name = platform.system()
    try:
        for line in Path("/etc/os-release").read_text().splitlines():
            if line.startswith("PRETTY_NAME="):
                os_name = line.split("=", 1)[1].strip('"')
    except OSError:
        pass
    return {
        "cpu": cpu, "cpu_flags": flags, "logical_cpus": os.cpu_count(), "os": os_name,
        "kernel": platform.release(), "compiler": _first_line([host_compiler(), "--version"]),
        "cflags": " ".join(HOST_CFLAGS), "python": platform.python_version(),
        "numpy": np.__version__, "osqp": package_version("osqp"), "daqp": package_version("daqp"),
        "load_average_at_start": load_average(),
    }


def load_average() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]
