"""The table's per-map figures and its text form, from known flights."""

from __future__ import annotations

import pytest

from ofpilot.sim.table import RunSummary, format_table, map_stats, paper_row


def _run(seed: int, status: str, d: float) -> RunSummary:
    return RunSummary("l-shape", seed, status, d, 20.0 + seed, seed % 2, 6.0, 1.0)


def test_map_stats_counts_collisions_goals_and_distance_spread() -> None:
    runs = [
        _run(0, "goal", 0.6),
        _run(1, "collision", 0.4),
        _run(2, "timeout", 0.8),
        _run(3, "goal", 0.6),
    ]
    m = map_stats(runs, paper=paper_row("l-shape"))
    assert m["runs"] == 4
    assert m["success_rate"] == 0.5  # a timeout is not a success
    assert m["collision_free_rate"] == 0.75  # ... but it is collision-free
    assert m["goal_rate"] == 0.5
    assert m["min_distance_mean_m"] == pytest.approx(0.6)
    assert m["min_distance_sd_m"] == pytest.approx(0.163299, rel=1e-4)  # sample SD
    assert m["u_turns_mean"] == 0.5
    assert m["statuses"] == {"goal": 2, "collision": 1, "timeout": 1}
    assert m["paper"] == {
        "success_rate": 1.0,
        "min_distance_mean_m": 0.62,
        "min_distance_sd_m": 0.0747,
    }


def test_text_table_puts_ours_beside_the_papers() -> None:
    m = map_stats([_run(0, "goal", 0.7), _run(1, "goal", 0.8)], paper=paper_row("l-shape"))
    text = format_table({"maps": {"l-shape": m}, "seconds": 3.0})
    rows = {line[:34].strip(): line[34:].split() for line in text.splitlines()}
    assert rows["map"] == ["l-shape"]
    assert rows["success rate [%]  (ours)"] == ["100"]
    assert rows["min distance [m]  (ours)"] == ["0.75"]
    assert rows["min distance [m]  (paper)"] == ["0.62"]
    assert rows["SD [m]            (paper)"] == ["0.0747"]


def test_the_table_does_not_depend_on_the_worker_count() -> None:
    from ofpilot.sim.config import load_sim_config
    from ofpilot.sim.table import run_jobs

    cfg = load_sim_config().with_overrides({"sim": {"time_limit_s": 2.0}})
    jobs = [("l-shape", 0, cfg), ("ramp", 1, cfg), ("t-junction", 2, cfg)]

    def key(r: RunSummary) -> tuple[object, ...]:
        return (r.world, r.seed, r.status, r.min_distance_m, r.flight_time_s)

    serial = [key(r) for r in run_jobs(jobs, workers=1)]
    parallel = [key(r) for r in run_jobs(jobs, workers=2)]
    assert serial == parallel
    assert [k[:2] for k in serial] == [("l-shape", 0), ("ramp", 1), ("t-junction", 2)]
