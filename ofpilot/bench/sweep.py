"""``ofpilot bench sweep``: sweep throughput — flights per second per core, and how it scales
from one local worker to several.

Flies one small sweep (the shipped defaults on ``--worlds`` x ``--seeds`` seeds, each flight cut
at ``--flight-s``) through ``ofpilot sim sweep``'s own runner once per worker count, each into a
fresh directory, after a one-second flight in every world in this process (kernels loaded,
texture tiles made; the pool's workers are forked from it): the steady state of a long sweep.
Prints flights per second, per worker, simulated seconds per wall second, the speed-up over
one worker and its efficiency, and whether every worker count gave the same table.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from ofpilot.bench.machine import machine_info


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "sweep",
        help="sweep throughput: flights/s per core, scaling from 1 to N local workers",
        description="Fly the same small sweep with 1 to N local worker processes and print "
        "flights per second and the scaling, to size a sweep before starting it.",
    )
    p.add_argument(
        "--worlds",
        nargs="+",
        default=["l-shape", "t-junction", "ramp", "complex"],
        help="worlds to fly (default: l-shape t-junction ramp complex)",
    )
    p.add_argument("--seeds", type=int, default=3, help="seeds per world (default 3)")
    p.add_argument("--flight-s", type=float, default=20.0, help="flight time limit, s (default 20)")
    p.add_argument(
        "--workers",
        type=int,
        nargs="+",
        help="worker counts to measure (default: 1 up to the cores available)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _sweep_file(directory: Path, *, worlds: list[str], seeds: int, flight_s: float) -> Path:
    path = directory / "bench.toml"
    path.write_text(
        f'[base]\n"sim.time_limit_s" = {flight_s}\n\n'
        f"[protocol]\nworlds = {json.dumps(worlds)}\nseeds = {seeds}\n"
    )
    return path


def run(args: argparse.Namespace) -> int:
    from ofpilot.sim.sweep import load_sweep, run_sweep
    from ofpilot.sim.table import fly_summary

    counts = args.workers or list(range(1, len(os.sched_getaffinity(0)) + 1))
    report: dict[str, Any] = {"machine": machine_info(), "runs": []}
    with tempfile.TemporaryDirectory(prefix="ofpilot-bench-sweep-") as tmp:
        root = Path(tmp)
        sweep = load_sweep(
            _sweep_file(root, worlds=args.worlds, seeds=args.seeds, flight_s=args.flight_s)
        )
        cfg = next(iter(sweep.configs.values()))
        warm = cfg.with_overrides({"sim": {"time_limit_s": 1.0}}).model_dump_json()
        for world in args.worlds:  # kernels loaded, texture tiles made: steady state
            fly_summary(world, 0, warm)
        tables = []
        for n in counts:
            t0 = time.perf_counter()
            result = run_sweep(sweep, out=root / f"w{n}", workers=n)
            wall = time.perf_counter() - t0
            tables.append(result.table)
            sim_s = sum(result.table.column("flight_time_s").to_pylist())
            report["runs"].append(
                {
                    "workers": n,
                    "flights": result.flown,
                    "wall_s": wall,
                    "flights_per_s": result.flown / wall,
                    "flights_per_s_per_worker": result.flown / wall / n,
                    "sim_s_per_wall_s": sim_s / wall,
                    "sim_s_per_wall_s_per_worker": sim_s / wall / n,
                }
            )
    one = report["runs"][0]["flights_per_s"] / report["runs"][0]["workers"]
    for r in report["runs"]:
        r["speedup_vs_one"] = r["flights_per_s"] / one
        r["efficiency"] = r["speedup_vs_one"] / r["workers"]
    report["same_table"] = all(t.equals(tables[0]) for t in tables)
    report["flights_per_sweep"] = len(sweep.flights)
    report["flight_s"] = args.flight_s
    if args.json:
        print(json.dumps(report))
        return 0
    m = report["machine"]
    print(
        f"machine: {m['cpu']}, {m['cores_available']} cores available, "
        f"load {m['load_avg_1min']:.2f}, Python {m['python']}"
    )
    print(
        f"{report['flights_per_sweep']} flights ({len(args.worlds)} worlds x {args.seeds} "
        f"seeds, at most {args.flight_s:g} s each), shipped defaults"
    )
    print(
        f"{'workers':>7s} {'wall s':>8s} {'flights/s':>10s} {'per worker':>11s} "
        f"{'x real time':>12s} {'per worker':>11s} {'speed-up':>9s} {'efficiency':>11s}"
    )
    for r in report["runs"]:
        print(
            f"{r['workers']:7d} {r['wall_s']:8.1f} {r['flights_per_s']:10.2f} "
            f"{r['flights_per_s_per_worker']:11.2f} {r['sim_s_per_wall_s']:12.1f} "
            f"{r['sim_s_per_wall_s_per_worker']:11.1f} {r['speedup_vs_one']:9.2f} "
            f"{100 * r['efficiency']:10.0f}%"
        )
    print(f"same table for every worker count: {'yes' if report['same_table'] else 'NO'}")
    return 0
