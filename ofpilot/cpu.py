"""The CPU features numba compiles the kernels for, chosen at the entry points.

The numba code generator is process-wide and fixes its CPU features when the first ``njit``
function is created, so the choice is made before any kernel module is imported: by the
``ofpilot`` command, ``python -m ofpilot.warmup`` and a sweep's Dask workers. ``ofpilot run``
is the exception: the daemon's own process runs no kernel unless its camera is the
simulator's, so it chooses only then (``load_checked_config``), and its flow worker chooses in
its own process; a process started by one that chose inherits the environment, hence the
choice. numba's on-disk cache is keyed by the features, so each process loads what the warm-up
compiled.
"""

from __future__ import annotations

import functools
import os
import platform
import re
import sys


@functools.cache
def prefer_512_bit_vectors() -> bool:
    """Let LLVM vectorise with 512-bit registers on an AVX-512 host; True if it took effect
    in this process.

    LLVM's default tuning on AVX-512 Xeons ("prefer-256-bit") keeps auto-vectorised loops at
    256 bits. The HS row loop is bound by instruction throughput (loads and flops of data in
    L1): 16 lanes per instruction instead of 8 run it 1.9x as fast on L1-resident rows (0.73 ->
    0.38 ns/px), 1.1x on whole 160x120 solves (unaligned loads then split cache lines). Once
    numba is imported it is too late (its configuration is read); the kernels then still run,
    at 256 bits. An explicit ``NUMBA_CPU_FEATURES`` in the environment always wins. Without
    fastmath the result of every lane is IEEE arithmetic in a fixed order, so the vector width
    does not change a single bit of the flow.
    """
    if os.environ.get("NUMBA_CPU_FEATURES") or "numba" in sys.modules:
        return False
    if not _may_have_avx512():
        return False  # without loading LLVM (~100 MB resident) to ask
    from llvmlite import binding  # type: ignore[import-untyped]

    features = binding.get_host_cpu_features()
    if not features.get("avx512f", False):
        return False
    os.environ["NUMBA_CPU_FEATURES"] = features.flatten() + ",-prefer-256-bit"
    return True


def _may_have_avx512() -> bool:
    """False where the host surely has no AVX-512: not x86-64 (a Raspberry Pi, a Jetson), or
    Linux's /proc/cpuinfo without the ``avx512f`` flag; True where LLVM must be asked."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            cpuinfo = f.read()
    except OSError:
        return True
    return re.search(r"^flags\s*:.*\bavx512f\b", cpuinfo, flags=re.MULTILINE) is not None
