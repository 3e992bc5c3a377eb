"""Flying a sweep: on this machine's cores by default, on a Dask cluster with an address.

Every flight is ``ofpilot.sim.table.fly_summary(world, seed, config_json)``: a module-level
function of plain data, so a worker — a local process or a Dask worker on another machine with
the same ofpilot installed — gets three small arguments and compiles its own numba kernels
(from its on-disk cache after the first time); nothing compiled crosses the wire. The result
does not depend on who flew it or in which order, so the table is the same whatever the
executor and the number of workers.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Generator, Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from contextlib import closing, contextmanager
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from ofpilot.cpu import prefer_512_bit_vectors
from ofpilot.errors import ConfigError
from ofpilot.sim.sweep.spec import Flight, Sweep
from ofpilot.sim.sweep.store import FlightKey, ResultStore, missing
from ofpilot.sim.table import RunSummary, fly_summary

CLUSTER_TIMEOUT_S = 10.0
"""How long to wait for a Dask scheduler to answer before giving up."""


@dataclass(frozen=True)
class SweepRun:
    """What a run of a sweep did."""

    table: pa.Table
    flown: int
    """Flights flown by this run."""
    reused: int
    """Flights of the sweep found in the output directory and not flown again."""
    seconds: float
    workers: int


def run_sweep(
    sweep: Sweep,
    *,
    out: Path,
    workers: int | None = None,
    cluster: str | None = None,
    on_start: Callable[[int], None] | None = None,
    on_flight: Callable[[Flight, RunSummary], None] | None = None,
    on_point: Callable[[int], None] | None = None,
) -> SweepRun:
    """Fly every flight of ``sweep`` that ``out`` holds no result for and write the table.

    ``workers``: local processes (default: the cores available; 1 flies in this process);
    ``cluster``: a Dask scheduler address (``tcp://host:8786``) to fly on instead.
    ``on_start(n)`` gets the number of flights to fly, ``on_flight`` each flight as it lands,
    ``on_point`` each point whose flights are all in (its part file written).
    """
    t0 = time.perf_counter()
    store = ResultStore(out)
    results: dict[FlightKey, RunSummary] = store.load()
    reused = sum(1 for f in sweep.flights if f.key in results)
    todo = missing(sweep, results)
    if on_start is not None:
        on_start(len(todo))
    waiting: dict[int, set[FlightKey]] = {}
    points_of: dict[FlightKey, list[int]] = {}
    for f in sweep.flights:
        if f.key not in results:
            waiting.setdefault(f.point, set()).add(f.key)
            points_of.setdefault(f.key, [])
            if f.point not in points_of[f.key]:
                points_of[f.key].append(f.point)
    payload = [(f, sweep.configs[f.config_digest].model_dump_json()) for f in todo]
    with _flights(payload, workers=workers, cluster=cluster) as (n_workers, landed):
        for flight, summary in landed:
            results[flight.key] = summary
            if on_flight is not None:
                on_flight(flight, summary)
            for point in points_of[flight.key]:
                left = waiting[point]
                left.discard(flight.key)
                if not left:
                    store.write_part(sweep, point, results)
                    if on_point is not None:
                        on_point(point)
    out.mkdir(parents=True, exist_ok=True)
    table = store.write_table(sweep, results)
    return SweepRun(
        table=table,
        flown=len(todo),
        reused=reused,
        seconds=time.perf_counter() - t0,
        workers=n_workers,
    )


Landed = Generator[tuple[Flight, RunSummary], None, None]


@contextmanager
def _flights(
    payload: Sequence[tuple[Flight, str]], *, workers: int | None, cluster: str | None
) -> Iterator[tuple[int, Landed]]:
    """(worker count, the flights as they land). Leaving early cancels what has not
    started."""
    if cluster is not None:
        with _dask_executor(cluster) as (executor, n), closing(_landed(executor, payload)) as g:
            yield n, g
        return
    n = min(workers or len(os.sched_getaffinity(0)), max(1, len(payload)))
    if n <= 1:
        yield 1, ((f, fly_summary(f.world, f.seed, cfg)) for f, cfg in payload)
        return
    _warm_up(payload)
    pool = ProcessPoolExecutor(max_workers=n, initializer=_ignore_sigint)
    try:
        with closing(_landed(pool, payload)) as g:
            yield n, g
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _landed(executor: Executor, payload: Sequence[tuple[Flight, str]]) -> Landed:
    futures: dict[Future[RunSummary], Flight] = {
        executor.submit(fly_summary, f.world, f.seed, cfg): f for f, cfg in payload
    }
    try:
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
    finally:
        for fut in futures:
            fut.cancel()


def _warm_up(payload: Sequence[tuple[Flight, str]]) -> None:
    """Fly a few steps in every world of the sweep in this process before the pool forks:
    each worker then starts with the numba kernels loaded and the worlds' texture tiles made
    (0.5-1 s a world, otherwise paid again by every worker for every world it flies)."""
    from ofpilot.sim.config import SimConfig
    from ofpilot.sim.loop import run_flight
    from ofpilot.sim.world import load_world

    seen: set[str] = set()
    for flight, cfg in payload:
        if flight.world not in seen:
            seen.add(flight.world)
            config = SimConfig.model_validate_json(cfg)
            run_flight(load_world(flight.world), seed=flight.seed, config=config, time_limit_s=0.5)


def _ignore_sigint() -> None:
    """Ctrl-C stops the sweep in the parent; the workers finish (or drop) their flight
    instead of each printing a traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def _dask_executor(address: str) -> Iterator[tuple[Executor, int]]:
    """A ``concurrent.futures`` executor on the Dask cluster at ``address`` and its worker
    thread count."""
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError(
            "--cluster: flying on a cluster needs Dask distributed: pip install 'ofpilot[cluster]'"
        ) from None
    try:
        client = Client(address, set_as_default=False, timeout=CLUSTER_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as e:
        raise ConfigError(f"--cluster: no Dask scheduler answers at {address!r}: {e}") from None
    try:
        client.run(prefer_512_bit_vectors)  # as this process did, before a flight loads numba
        n = sum(client.nthreads().values())
        # pure=False: two submissions of the same arguments are two tasks (a point that
        # repeats another's configuration is flown once anyway, by key).
        executor = client.get_executor(pure=False)
        yield executor, n
    finally:
        client.close()
