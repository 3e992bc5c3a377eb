"""``ofpilot bench sweep``: sweep throughput — flights per second per core, and how it scales
from one local worker to several.

Flies one small sweep (the shipped defaults on ``--worlds`` x ``--seeds`` seeds, each flight cut
at ``--flight-s``) through ``ofpilot sim sweep``'s own runner once per worker count, each into a
fresh directory, after a one-second flight in every world in this process (kernels loaded,
texture tiles made; the pool's workers are forked from it): the steady state of a long sweep.
Prints flights per second, per worker, simulated seconds per wall second, the speed-up over
one worker and its efficiency, and whether every worker count gave the same table.

Beyond the machine's cores, the scaling on a cluster is modelled: the Dask scheduler handles
every task in turn, so with N workers each taking T s a flight it must take a task every T / N
s. The benchmark measures the scheduler's cost per task, tau (a two-worker ``LocalCluster``,
tasks that carry a flight's configuration and do nothing, through the executor ``sim sweep
--cluster`` uses), and prints the speed-up N / (1 + N tau / T) for several N: efficiency
halves at N = T / tau. Network latency and a busier scheduler on a real cluster only add to
tau; the model is a ceiling.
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
from ofpilot.sim.config import PAPER_WORLDS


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
        default=list(PAPER_WORLDS),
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
    p.add_argument(
        "--no-scheduler",
        action="store_true",
        help="skip measuring the Dask scheduler's cost per task (the cluster scaling model)",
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


MODEL_WORKERS = (2, 8, 32, 128, 512, 2048)
"""Worker counts the cluster model predicts the speed-up for."""


def modelled_speedup(workers: int, *, flight_s: float, task_overhead_s: float) -> float:
    """Speed-up over one worker of ``workers`` workers each flying a flight in ``flight_s``,
    behind one scheduler spending ``task_overhead_s`` on every task: N / (1 + N tau / T)."""
    return workers / (1.0 + workers * task_overhead_s / flight_s)


def _noop(index: int, config_json: str) -> int:
    """A task as a flight's is shipped (its configuration travels with it), doing nothing."""
    del config_json
    return index


def scheduler_overhead_s(config_json: str, *, tasks: int = 400) -> float | None:
    """The Dask scheduler's wall time per task (s), measured on a two-worker ``LocalCluster``
    with tasks that carry ``config_json`` and do nothing; None without Dask distributed."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        return None
    from concurrent.futures import as_completed

    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster, set_as_default=False) as client,
    ):
        executor = client.get_executor(pure=False)
        for f in as_completed([executor.submit(_noop, i, config_json) for i in range(20)]):
            f.result()  # workers up, function shipped
        t0 = time.perf_counter()
        for f in as_completed([executor.submit(_noop, i, config_json) for i in range(tasks)]):
            f.result()
        return (time.perf_counter() - t0) / tasks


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
    first = report["runs"][0]
    flight_wall_s = first["wall_s"] * first["workers"] / max(1, first["flights"])
    tau = None if args.no_scheduler else scheduler_overhead_s(warm)
    report["cluster_model"] = (
        None
        if tau is None
        else {
            "task_overhead_ms": tau * 1e3,
            "flight_wall_s": flight_wall_s,
            "half_efficiency_workers": flight_wall_s / tau,
            "speedup": {
                str(n): modelled_speedup(n, flight_s=flight_wall_s, task_overhead_s=tau)
                for n in MODEL_WORKERS
            },
        }
    )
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
    model = report["cluster_model"]
    if model is None:
        why = "--no-scheduler" if args.no_scheduler else "Dask distributed is not installed"
        print(f"cluster model: not measured ({why})")
        return 0
    print(
        f"cluster model: the Dask scheduler takes {model['task_overhead_ms']:.2f} ms a task "
        f"(LocalCluster, 2 workers), a flight {model['flight_wall_s']:.2f} s on one worker: "
        f"efficiency halves at {model['half_efficiency_workers']:.0f} workers"
    )
    print(
        "  workers  "
        + "  ".join(f"{n:>6d}" for n in MODEL_WORKERS)
        + "\n  speed-up "
        + "  ".join(f"{model['speedup'][str(n)]:6.0f}" for n in MODEL_WORKERS)
    )
    return 0
