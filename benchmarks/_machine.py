"""What every benchmark prints and times the same way: the machine line and best-of timing."""
from __future__ import annotations

import os
import platform
import time

import numpy as np


def cpu_name() -> str:
    """The processor's model name (from /proc/cpuinfo where there is one)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_line() -> str:
    """One line naming the machine: CPU, logical cores, Python and numpy versions, load."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"machine: {cpu_name()}, {os.cpu_count()} logical CPUs, Python "
            f"{platform.python_version()}, numpy {np.__version__}, load {load:.1f}")


def best_time(fn, repeats: int) -> float:
    """The shortest wall time (s) of ``repeats`` calls of ``fn()``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)
