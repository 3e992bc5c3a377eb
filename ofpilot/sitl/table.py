"""The real-flight table: N flights per world through the daemon against a real autopilot,
in the shape of ``sim table`` (same start poses per seed, same judge, same figures), plus what
only the real loop has (holds by reason, setpoint-stream jitter, flights that could not be
flown as scripted).

Flights run side by side on ``parallel`` autopilot instances (instance N shifts the ports);
each flight gets a fresh autopilot process. The table says which pose the referee judged (the
autopilot's ground truth, or the pose it reports) and which the camera rendered from.
"""

from __future__ import annotations

import itertools
import math
import queue
import resource
import statistics
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from ofpilot.sim.config import PAPER_WORLDS
from ofpilot.sim.table import format_table, map_stats, paper_row
from ofpilot.sitl.autopilots import AutopilotName
from ofpilot.sitl.flight import (
    SETUP_PHASES,
    FlightResult,
    FlightSpec,
    PoseSourceName,
    fly,
    stop_all_flights,
)


def real_map_stats(results: Sequence[FlightResult]) -> dict[str, Any]:
    """``sim table``'s per-map figures, plus holds by reason, jitter and scripting errors.

    A flight that could not be flown as scripted (status ``error``) counts as a failure in
    the rates; the distance and time figures are over the flights that were flown."""
    flown = [r.summary for r in results if r.summary.status != "error"]
    stats = map_stats(flown, paper=None)
    n = len(results)
    for key, status in (("success_rate", "goal"), ("goal_rate", "goal")):
        stats[key] = sum(r.summary.status == status for r in results) / n if n else 0.0
    stats["collision_free_rate"] = (
        sum(r.summary.status in ("goal", "timeout") for r in results) / n if n else 0.0
    )
    stats["runs"] = n
    stats["flown"] = len(flown)
    holds: dict[str, int] = {}
    for r in results:
        for k, v in r.holds.items():
            holds[k] = holds.get(k, 0) + v
    jitter = [r.stream_jitter_p99_ms for r in results if math.isfinite(r.stream_jitter_p99_ms)]
    completed = [r for r in results if r.setup_s > 0]
    setups = [r.setup_s for r in completed]
    stats.update(
        holds=holds,
        stream_jitter_p99_ms_mean=statistics.fmean(jitter) if jitter else math.nan,
        stream_jitter_p99_ms_max=max(jitter) if jitter else math.nan,
        autopilot_clock_slow_flights=sum(r.autopilot_clock_slow_s > 0 for r in results),
        autopilot_clock_slow_s_max=max((r.autopilot_clock_slow_s for r in results), default=0.0),
        errors=[f"seed {r.summary.seed}: {r.error}" for r in results if r.error],
        setup_s_median=statistics.median(setups) if setups else math.nan,
        setup_phases_s_median={  # over the set-ups that completed, as the set-up median
            p: statistics.median(r.setup_phases_s[p] for r in completed if p in r.setup_phases_s)
            for p in SETUP_PHASES
            if any(p in r.setup_phases_s for r in completed)
        },
        engage_altitude_mean_m=statistics.fmean(
            r.engage_altitude_m for r in results if math.isfinite(r.engage_altitude_m)
        )
        if any(math.isfinite(r.engage_altitude_m) for r in results)
        else math.nan,
    )
    stats["statuses"]["error"] = sum(r.summary.status == "error" for r in results)
    return stats


START_GAP_S = 8.0
"""Least time between two flights' starts, s. An autopilot's boot and a daemon's start are
the costliest seconds of a flight: four PX4 SIH booting at once beside four daemons starting
(load 8, timesync RTT 150-300 ms) lost their estimates, and none of the four reached its
start pose."""


@dataclass(frozen=True, slots=True)
class Part:
    """One autopilot's share of a table: the worlds it flies, and what PX4 estimates from."""

    autopilot: AutopilotName
    worlds: tuple[str, ...] = PAPER_WORLDS
    pose: PoseSourceName = "gps"


ARDUPILOT_WORLDS = ("l-shape", "t-junction")
"""The worlds ArduCopter flies in the whole table (``whole_table``): its targets name the L
and the T."""


def whole_table(worlds: Sequence[str] = PAPER_WORLDS, *, px4_pose: PoseSourceName) -> list[Part]:
    """The whole real-flight table: PX4 SIH and the fake autopilot on ``worlds``, ArduCopter
    on those of them in ``ARDUPILOT_WORLDS``."""
    parts = [Part("px4", tuple(worlds), px4_pose), Part("fake", tuple(worlds))]
    apm = tuple(w for w in worlds if w in ARDUPILOT_WORLDS)
    if apm:
        parts.append(Part("ardupilot", apm))
    return parts


def run_real_table(
    *,
    autopilot: AutopilotName,
    runs: int = 20,
    worlds: Sequence[str] = PAPER_WORLDS,
    pose: PoseSourceName = "gps",
    **kwargs: Any,
) -> dict[str, Any]:
    """Fly ``runs`` seeded flights per world against one autopilot; the table as a dict shaped
    like ``run_table``'s (``maps``, ``flights``, ``seconds``) with ``autopilot`` and the
    real-loop extras. Keywords: as ``run_real_tables``."""
    out = run_real_tables([Part(autopilot, tuple(worlds), pose)], runs=runs, **kwargs)
    return one_table(out, autopilot)


def one_table(out: dict[str, Any], autopilot: str) -> dict[str, Any]:
    """``autopilot``'s table of a ``run_real_tables`` result with the run's wall time and
    CPU: the shape of one autopilot's table (``run_real_table``)."""
    table: dict[str, Any] = out["tables"][autopilot]
    return {**table, "seconds": out["seconds"], "cpu_seconds": out["cpu_seconds"]}


def run_real_tables(
    parts: Sequence[Part],
    *,
    runs: int = 20,
    seed0: int = 0,
    parallel: int = 2,
    out_dir: Path | None = None,
    instance0: int = 0,
    time_limit_s: float | None = None,
    daemon_overrides: dict[str, dict[str, Any]] | None = None,
    on_done: Callable[[FlightResult], None] | None = None,
    start_gap_s: float = START_GAP_S,
) -> dict[str, Any]:
    """Fly ``runs`` seeded flights per world of every part, ``parallel`` at a time in one
    pool: ``{"tables": {autopilot: table}, "seconds", "cpu_seconds"}``. The parts' flights
    take turns in the queue, so a heavy autopilot's (PX4's) run beside light ones rather
    than all at once. Each autopilot has instances ``instance0`` .. ``instance0 + parallel
    - 1`` (their ports differ from the others'). No two flights start within
    ``start_gap_s`` of each other (``START_GAP_S``). With more than one part every flight's
    logs go to ``out_dir/AUTOPILOT/WORLD-SEED``, else to ``out_dir/WORLD-SEED``."""
    t0 = time.perf_counter()
    cpu0 = cpu_seconds()
    instances: dict[str, queue.Queue[int]] = {}
    for part in parts:
        instances[part.autopilot] = queue.Queue()
        for i in range(parallel):
            instances[part.autopilot].put(instance0 + i)

    def folder(part: Part, world: str, seed: int) -> Path | None:
        if out_dir is None:
            return None
        base = out_dir / part.autopilot if len(parts) > 1 else out_dir
        return base / f"{world}-{seed}"

    per_part = [
        [
            FlightSpec(
                world=w,
                seed=seed0 + i,
                autopilot=part.autopilot,
                out_dir=folder(part, w, seed0 + i),
                time_limit_s=time_limit_s,
                daemon_overrides=daemon_overrides or {},
                pose=part.pose,
            )
            for w in part.worlds
            for i in range(runs)
        ]
        for part in parts
    ]
    # Round robin over the parts: the queue mixes the autopilots from the first flight on.
    specs = [s for turn in itertools.zip_longest(*per_part) for s in turn if s is not None]

    gate = threading.Lock()
    last_start = [-math.inf]

    def one(spec: FlightSpec) -> FlightResult:
        pool = instances[spec.autopilot]
        n = pool.get()
        try:
            with gate:  # one start at a time, start_gap_s apart
                wait_s = last_start[0] + start_gap_s - time.monotonic()
                if wait_s > 0:
                    time.sleep(wait_s)
                last_start[0] = time.monotonic()
            return fly(replace(spec, instance=n))
        finally:
            pool.put(n)

    results: list[FlightResult | None] = [None] * len(specs)
    ex = ThreadPoolExecutor(max_workers=parallel)
    try:
        futures = {ex.submit(one, s): i for i, s in enumerate(specs)}
        for f in as_completed(futures):
            r = f.result()
            results[futures[f]] = r
            if on_done is not None:
                on_done(r)
    except BaseException:  # Ctrl-C (or SIGTERM, as the command maps it): nothing left running
        ex.shutdown(wait=False, cancel_futures=True)
        stop_all_flights()
        raise
    ex.shutdown()
    done = [r for r in results if r is not None]
    return {
        "tables": {
            part.autopilot: _table(part, [r for r in done if r.autopilot == part.autopilot])
            for part in parts
        },
        "seconds": time.perf_counter() - t0,
        "cpu_seconds": cpu_seconds() - cpu0,
    }


def _table(part: Part, done: Sequence[FlightResult]) -> dict[str, Any]:
    maps: dict[str, Any] = {}
    for w in part.worlds:
        m = real_map_stats([r for r in done if r.summary.world == w])
        m["paper"] = paper_row(w)
        maps[w] = m
    return {
        "autopilot": part.autopilot,
        "judged_pose": _one_of(r.judged_pose for r in done),
        "camera_pose": _one_of(r.camera_pose for r in done),
        "autopilot_pose": _one_of(r.autopilot_pose for r in done),
        "maps": maps,
        "flights": [
            {**asdict(r.summary), **{k: v for k, v in asdict(r).items() if k != "summary"}}
            for r in done
        ],
    }


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and of every process it has waited for,
    theirs included: the autopilots, the daemons and their flow workers of the flights
    done."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _one_of(values: Any) -> str:
    """The value all flights share, or the values joined (a mixed table)."""
    seen = sorted(set(values))
    return "/".join(seen) if seen else "-"


AUTOPILOT_POSE_NAMES = {
    "gps": "its own sensors (SIH's simulated GPS, IMU, magnetometer, barometer)",
    "truth": "the simulator's ground truth relayed as external vision (motion capture)",
}

POSE_NAMES = {
    "truth": "the autopilot's ground truth (HIL_STATE_QUATERNION)",
    "estimate": "the pose the autopilot reports (LOCAL_POSITION_NED, ATTITUDE)",
}


def format_real_table(table: dict[str, Any], *, wall: bool = True) -> str:
    """``sim table``'s text, headed by the autopilot, with the real-loop rows under it;
    ``wall`` False: without the wall-time line (the run's, when the table is one of many)."""
    maps: dict[str, Any] = table["maps"]
    names = list(maps)
    w = 13
    lines = [f"real flights through the daemon against: {table['autopilot']}"]
    for key, what in (("judged_pose", "judged from"), ("camera_pose", "camera rendered from")):
        pose = str(table.get(key, "-"))
        lines.append(f"{what}: {POSE_NAMES.get(pose, pose)}")
    ap_pose = str(table.get("autopilot_pose", "gps"))
    if table["autopilot"] == "px4" or ap_pose != "gps":
        lines.append(f"PX4 estimated from: {AUTOPILOT_POSE_NAMES.get(ap_pose, ap_pose)}")
    lines.append(format_table(table))
    extra = []

    def row(label: str, fn: Callable[[dict[str, Any]], str]) -> None:
        extra.append(label.ljust(34) + "".join(fn(maps[n]).rjust(w) for n in names))

    row("not flown as scripted", lambda m: str(m["statuses"].get("error", 0)))
    row("engage altitude [m]", lambda m: f"{m['engage_altitude_mean_m']:.2f}")
    row("stream jitter p99 [ms] mean", lambda m: f"{m['stream_jitter_p99_ms_mean']:.1f}")
    row("stream jitter p99 [ms] max", lambda m: f"{m['stream_jitter_p99_ms_max']:.1f}")
    row("autopilot clock slow: flights", lambda m: str(m["autopilot_clock_slow_flights"]))
    row("autopilot clock slow [s] max", lambda m: f"{m['autopilot_clock_slow_s_max']:.1f}")
    row("set-up [s] median", lambda m: f"{m.get('setup_s_median', math.nan):.1f}")
    for phase in SETUP_PHASES:
        if not any(phase in m.get("setup_phases_s_median", {}) for m in maps.values()):
            continue

        def took(m: dict[str, Any], p: str = phase) -> str:
            return f"{m.get('setup_phases_s_median', {}).get(p, math.nan):.1f}"

        row(f"  {phase} [s] median", took)
    reasons = sorted({k for m in maps.values() for k in m["holds"]})
    for reason in reasons:

        def count(m: dict[str, Any], r: str = reason) -> str:
            return str(m["holds"].get(r, 0))

        row(f"holds: {reason}"[:34], count)
    # The wall-time line stays last, with the CPU the flights took.
    body = lines[-1].splitlines()
    cpu = table.get("cpu_seconds")
    n = len(table.get("flights", []))
    if cpu is not None and n:
        body[-1] = body[-1][:-1] + f", {cpu:.0f} CPU s: {cpu / n:.1f} a flight)"
    lines[-1] = "\n".join(body[:-1] + extra + (body[-1:] if wall else []))
    errors = [e for m in maps.values() for e in m["errors"]]
    if errors:
        lines.append("flights not flown as scripted:")
        lines.extend(f"  {e}" for e in errors)
    return "\n".join(lines)


def format_real_tables(out: dict[str, Any]) -> str:
    """Every part's table (``format_real_table``), then one line with the wall time and CPU
    of them all: the parts shared the pool, so neither is any one part's."""
    texts = []
    n = 0
    for table in out["tables"].values():
        n += len(table["flights"])
        texts.append(format_real_table({**table, "seconds": out["seconds"]}, wall=False))
    cpu = out["cpu_seconds"]
    per = f": {cpu / n:.1f} a flight" if n else ""
    tail = f"(all {n} flights: {out['seconds']:.0f} s wall, {cpu:.0f} CPU s{per})"
    return "\n\n".join(texts) + "\n\n" + tail
