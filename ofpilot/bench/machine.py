"""What machine a benchmark ran on: every benchmark prints it beside its figures."""

from __future__ import annotations

import os
import platform
from typing import Any


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo, else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict[str, Any]:
    """CPU, cores this process may use, Python version and the 1-minute load average."""
    return {
        "cpu": cpu_name(),
        "cores_available": len(os.sched_getaffinity(0)),
        "python": platform.python_version(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }


def machine_line() -> str:
    """``machine_info`` as one line for a text report."""
    m = machine_info()
    return (
        f"{m['cpu']}, {m['cores_available']} cores available, Python {m['python']}, "
        f"load {m['load_avg_1min']}"
    )
