"""``ofpilot bench NAME``: benchmarks that print figures.

Each module ``ofpilot.bench.NAME`` exposes ``register(subparsers)`` adding ``ofpilot bench NAME``.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any

BENCH_MODULES: tuple[str, ...] = ("flow", "sim", "sweep", "link", "record", "daemon")


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "bench",
        help="run a benchmark and print its figures",
        description="Benchmarks print measured figures (and ratios against peers measured in "
        "the same run); they are never pass/fail tests.",
    )
    bench_sub = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    for name in BENCH_MODULES:
        importlib.import_module(f"ofpilot.bench.{name}").register(bench_sub)
