"""The referee of real flights: sim table's boundary and goal test on reported poses, and the
table's arithmetic for flights that could not be flown."""

from __future__ import annotations

import math

from ofpilot.sim.table import RunSummary
from ofpilot.sim.world import load_world
from ofpilot.sitl.flight import FlightResult
from ofpilot.sitl.judge import Judge, clock_slow_s
from ofpilot.sitl.table import real_map_stats


def test_a_pose_inside_the_boundary_is_a_collision_and_the_first_verdict_stands() -> None:
    j = Judge(load_world("l-shape"))  # corridor walls at east +-1.5 m, boundary 0.499 m
    assert j.update(0.0, north_m=2.0, east_m=0.0, down_m=-1.5, yaw_rad=0.0) == "flying"
    assert j.update(1.0, north_m=3.0, east_m=1.2, down_m=-1.5, yaw_rad=0.0) == "collision"
    assert j.decided_s == 1.0
    assert j.min_distance_m == pytest_approx(0.3)
    # Later poses (the goal, even) change nothing.
    assert j.update(2.0, north_m=12.0, east_m=13.0, down_m=-1.5, yaw_rad=0.0) == "collision"


def test_the_goal_is_the_last_waypoint_within_its_acceptance_radius() -> None:
    w = load_world("l-shape")
    goal = w.waypoints[-1]
    j = Judge(w)
    j.update(0.0, north_m=12.0, east_m=10.0, down_m=goal.down_m, yaw_rad=0.0)
    assert j.status == "flying"
    j.update(5.0, north_m=goal.north_m, east_m=goal.east_m - 0.5, down_m=goal.down_m, yaw_rad=0)
    assert j.status == "goal"
    assert j.flight_time_s == 5.0


def test_nan_poses_prove_nothing_and_time_runs_out() -> None:
    j = Judge(load_world("l-shape"))
    assert j.update(0.0, north_m=math.nan, east_m=0.0, down_m=-1.5, yaw_rad=0.0) == "flying"
    assert j.poses == 0
    j.update(1.0, north_m=1.0, east_m=0.0, down_m=-1.5, yaw_rad=0.0)
    j.time_out(60.0)
    assert j.status == "timeout"


def _result(status: str, d: float) -> FlightResult:
    return FlightResult(
        RunSummary("l-shape", 0, status, d, 10.0, 0, 0.0, 20.0),
        "fake",
        error="could not" if status == "error" else None,
    )


def test_flights_not_flown_count_as_failures_but_not_in_the_distances() -> None:
    m = real_map_stats(
        [_result("goal", 0.8), _result("collision", 0.4), _result("error", math.nan)]
    )
    assert m["runs"] == 3
    assert m["flown"] == 2
    assert m["success_rate"] == 1 / 3
    assert m["min_distance_mean_m"] == pytest_approx(0.6)
    assert m["statuses"]["error"] == 1
    assert m["errors"] == ["seed 0: could not"]


def test_a_slow_autopilot_clock_is_counted_in_wall_seconds() -> None:
    # 10 s heard at 20 Hz; from 4 s to 6.2 s the autopilot's clock ran at half speed, then
    # caught up at once (that window is not slow).
    samples = []
    for k in range(201):
        t = 0.05 * k
        boot = 100.0 + (t if t < 4.0 else 4.0 + 0.5 * (t - 4.0) if t < 6.2 else t)
        samples.append((t, boot))
    assert clock_slow_s(samples) == pytest_approx(2.0)  # four 0.5 s windows
    assert clock_slow_s(samples, min_rate=0.4) == 0.0
    steady = [(0.05 * k, 7.0 + 0.05 * k) for k in range(201)]
    assert clock_slow_s(steady) == 0.0
    assert clock_slow_s(steady[:1]) == 0.0


def test_the_table_counts_flights_with_a_slow_autopilot_clock() -> None:
    slow = _result("collision", 0.4)
    slow.autopilot_clock_slow_s = 1.5
    m = real_map_stats([_result("goal", 0.8), slow])
    assert m["autopilot_clock_slow_flights"] == 1
    assert m["autopilot_clock_slow_s_max"] == 1.5


def pytest_approx(x: float) -> object:
    import pytest

    return pytest.approx(x, abs=1e-9)
