"""The paper's §4 protocol: N seeded runs per map, our figures beside the paper's Table 1.

A run succeeds when it reaches the goal with no collision; "no collision" counts timeouts too.

Runs go to a process pool (one worker per core); every run is a pure function of (world,
seed, config), so the table is the same whatever the worker count or completion order.
Run ``i`` of a map uses seed ``seed0 + i``.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from typing import Any

from ofpilot.sim.config import PAPER_WORLDS, SimConfig
from ofpilot.sim.loop import run_flight
from ofpilot.sim.world import load_world

COMPENSATOR_WORLDS: tuple[str, ...] = ("t-junction", "complex")
COMPENSATOR_VARIANTS: dict[str, dict[str, dict[str, Any]]] = {
    "compensator off": {"flow": {"derotate": False}, "guidance": {"yaw_rate_compensator": False}},
    "compensator on": {"flow": {"derotate": False}, "guidance": {"yaw_rate_compensator": True}},
    "derotation": {"flow": {"derotate": True}, "guidance": {"yaw_rate_compensator": False}},
    "derotation + compensator": {
        "flow": {"derotate": True},
        "guidance": {"yaw_rate_compensator": True},
    },
}


@dataclass(frozen=True, slots=True)
class RunSummary:
    """What the table keeps of one flight (picklable and small)."""

    world: str
    seed: int
    status: str
    min_distance_m: float
    flight_time_s: float
    u_turns: int
    yaw_rate_sign_changes_per_min: float
    wall_time_s: float


def fly_summary(world: str, seed: int, config_json: str) -> RunSummary:
    """One flight of ``world`` with ``seed`` and the configuration ``config_json`` (a
    ``SimConfig`` as JSON: plain data that any worker process can take), as the table keeps
    it. The table and ``sim sweep`` score every flight through this function."""
    cfg = SimConfig.model_validate_json(config_json)
    r = run_flight(load_world(world), seed=seed, config=cfg)
    return RunSummary(
        r.world,
        seed,
        r.status.value,
        r.min_distance_m,
        r.flight_time_s,
        r.u_turns,
        r.yaw_rate_sign_changes_per_min,
        r.wall_time_s,
    )


def map_stats(runs: Sequence[RunSummary], *, paper: dict[str, float] | None) -> dict[str, Any]:
    """Per-map figures (the JSON shape ``sim table --json`` prints)."""
    n = len(runs)
    md = [r.min_distance_m for r in runs]
    return {
        "runs": n,
        # Success: the goal reached with no collision (a run ends at its first collision, so
        # every goal run is collision-free). A timeout is a failure, not a success.
        "success_rate": sum(r.status == "goal" for r in runs) / n if n else 0.0,
        "collision_free_rate": sum(r.status != "collision" for r in runs) / n if n else 0.0,
        "goal_rate": sum(r.status == "goal" for r in runs) / n if n else 0.0,
        "min_distance_mean_m": statistics.fmean(md) if md else 0.0,
        "min_distance_sd_m": statistics.stdev(md) if n > 1 else 0.0,
        "flight_time_mean_s": statistics.fmean(r.flight_time_s for r in runs) if n else 0.0,
        "u_turns_mean": statistics.fmean(r.u_turns for r in runs) if n else 0.0,
        "yaw_rate_sign_changes_per_min_mean": (
            statistics.fmean(r.yaw_rate_sign_changes_per_min for r in runs) if n else 0.0
        ),
        "statuses": {s: sum(r.status == s for r in runs) for s in ("goal", "collision", "timeout")},
        "paper": paper,
    }


def run_jobs(
    jobs: Sequence[tuple[str, int, SimConfig]],
    *,
    workers: int | None = None,
    on_done: Callable[[RunSummary], None] | None = None,
) -> list[RunSummary]:
    """Fly every (world, seed, config) job, in parallel on ``workers`` processes (default: the
    cores available); results in job order."""
    n_workers = workers or len(os.sched_getaffinity(0))
    payload = [(w, s, c.model_dump_json()) for w, s, c in jobs]
    out: list[RunSummary | None] = [None] * len(jobs)
    if n_workers <= 1:
        for i, p in enumerate(payload):
            out[i] = fly_summary(*p)
            if on_done is not None:
                on_done(out[i])  # type: ignore[arg-type]
    else:
        with ProcessPoolExecutor(max_workers=n_workers) as ex:
            futures = {ex.submit(fly_summary, *p): i for i, p in enumerate(payload)}
            for f in as_completed(futures):
                res = f.result()
                out[futures[f]] = res
                if on_done is not None:
                    on_done(res)
    return [r for r in out if r is not None]


def paper_row(world: str) -> dict[str, float] | None:
    p = load_world(world).spec.paper
    return p.model_dump() if p is not None else None


def run_table(
    *,
    config: SimConfig,
    runs: int = 20,
    worlds: Sequence[str] = PAPER_WORLDS,
    seed0: int = 0,
    compensator: bool = False,
    workers: int | None = None,
    on_done: Callable[[RunSummary], None] | None = None,
) -> dict[str, Any]:
    """The table as a dict: ``{"maps": {world: map_stats}, "seconds": wall s}``; with
    ``compensator`` also ``"compensator": {world: {variant: map_stats}}`` for the T-junction and
    complex worlds, flown with the eq 32 yaw-rate compensator off and on without derotation,
    with derotation instead of it, and with both (``COMPENSATOR_VARIANTS``)."""
    t0 = time.perf_counter()
    jobs: list[tuple[str, int, SimConfig]] = []
    keys: list[tuple[str, str]] = []
    for w in worlds:
        for i in range(runs):
            jobs.append((w, seed0 + i, config))
            keys.append(("maps", w))
    if compensator:
        for w in COMPENSATOR_WORLDS:
            for name, ov in COMPENSATOR_VARIANTS.items():
                cfg = config.with_overrides(ov)
                for i in range(runs):
                    jobs.append((w, seed0 + i, cfg))
                    keys.append((name, w))
    results = run_jobs(jobs, workers=workers, on_done=on_done)
    grouped: dict[tuple[str, str], list[RunSummary]] = {}
    for key, res in zip(keys, results, strict=True):
        grouped.setdefault(key, []).append(res)
    table: dict[str, Any] = {
        "maps": {w: map_stats(grouped[("maps", w)], paper=paper_row(w)) for w in worlds}
    }
    if compensator:
        table["compensator"] = {
            w: {name: map_stats(grouped[(name, w)], paper=None) for name in COMPENSATOR_VARIANTS}
            for w in COMPENSATOR_WORLDS
        }
    table["flights"] = [asdict(r) for r in results]
    table["seconds"] = time.perf_counter() - t0
    return table


def format_table(table: dict[str, Any]) -> str:
    """Our figures beside the paper's Table 1, as text."""
    maps: dict[str, Any] = table["maps"]
    names = list(maps)
    w = 13
    lines = ["map".ljust(34) + "".join(n.rjust(w) for n in names)]

    def row(label: str, fn: Callable[[dict[str, Any]], str]) -> None:
        lines.append(label.ljust(34) + "".join(fn(maps[n]).rjust(w) for n in names))

    def pap(key: str, fmt: str) -> Callable[[dict[str, Any]], str]:
        return lambda m: format(m["paper"][key], fmt) if m["paper"] else "-"

    row("runs", lambda m: str(m["runs"]))
    row("success rate [%]  (ours)", lambda m: f"{100 * m['success_rate']:.0f}")
    row(
        "success rate [%]  (paper)",
        lambda m: f"{100 * m['paper']['success_rate']:.0f}" if m["paper"] else "-",
    )
    row("goal reached [%]  (ours)", lambda m: f"{100 * m['goal_rate']:.0f}")
    row("no collision [%]  (ours)", lambda m: f"{100 * m['collision_free_rate']:.0f}")
    row("min distance [m]  (ours)", lambda m: f"{m['min_distance_mean_m']:.2f}")
    row("min distance [m]  (paper)", pap("min_distance_mean_m", ".2f"))
    row("SD [m]            (ours)", lambda m: f"{m['min_distance_sd_m']:.4f}")
    row("SD [m]            (paper)", pap("min_distance_sd_m", ".4f"))
    row("mean flight time [s]", lambda m: f"{m['flight_time_mean_s']:.1f}")
    row("U-turns per run", lambda m: f"{m['u_turns_mean']:.2f}")
    row("yaw-rate sign changes [/min]", lambda m: f"{m['yaw_rate_sign_changes_per_min_mean']:.1f}")
    comp = table.get("compensator")
    if comp:
        lines.append("")
        lines.append("yaw-rate compensator (eq 32) vs derotation")
        head = "world / variant".ljust(34) + "success %".rjust(11) + "goal %".rjust(9)
        head += "min d [m]".rjust(11) + "U-turns".rjust(9) + "sign chg/min".rjust(14)
        lines.append(head)
        for world, variants in comp.items():
            for name, m in variants.items():
                lines.append(
                    f"{world} / {name}".ljust(34)
                    + f"{100 * m['success_rate']:.0f}".rjust(11)
                    + f"{100 * m['goal_rate']:.0f}".rjust(9)
                    + f"{m['min_distance_mean_m']:.2f}".rjust(11)
                    + f"{m['u_turns_mean']:.2f}".rjust(9)
                    + f"{m['yaw_rate_sign_changes_per_min_mean']:.1f}".rjust(14)
                )
    lines.append(f"({table['seconds']:.0f} s wall)")
    return "\n".join(lines)
