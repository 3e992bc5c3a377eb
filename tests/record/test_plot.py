"""``ofpilot log plot`` on a daemon log: waypoints where they were flown (every mission, in the
local frame), holds by reason, faults marked, a side view along the path, time from the start."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ofpilot.config import OfpilotConfig
from ofpilot.messages import Command, Hold, Setpoint, VehicleState, Waypoint
from ofpilot.record import LogReader, Recorder
from ofpilot.record.config import RecordConfig
from ofpilot.record.plot import (
    _load,
    event_marks,
    hold_spans,
    path_distance_m,
    plot_log,
    section_along_path,
    time_origin,
    waypoint_sets,
)
from ofpilot.record.summary import summarize
from ofpilot.sim.world import load_world

T0 = 5000.0  # a daemon's clock: seconds since boot
MISSION = (Waypoint(10.0, 0.0, 0.0, 0.5), Waypoint(10.0, 10.0, -0.5, 0.5))


def _state(t_s: float, north_m: float, east_m: float, down_m: float = -2.0) -> VehicleState:
    return VehicleState(t_s, north_m, east_m, down_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _l_path(t_start: float) -> list[VehicleState]:
    """10 m north, then 10 m east, 2 m up: an L."""
    out = [_state(t_start + 0.1 * k, 0.1 * k, 0.0) for k in range(101)]
    out += [_state(t_start + 10.0 + 0.1 * k, 10.0, 0.1 * k) for k in range(1, 101)]
    return out


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("plot") / "daemon.mcap"
    rec = Recorder.open(
        path, config=RecordConfig(), resolved_config=OfpilotConfig().model_dump(mode="json")
    )
    for s in _l_path(T0):
        rec.telemetry(s)
    rec.event(T0 + 1.0, "engage.engaged", origin_north_m=0.0, origin_east_m=0.0, origin_down_m=-2.0)
    rec.waypoints(T0 + 1.1, MISSION, frame_origin_ned_m=(0.0, 0.0, -2.0))
    for k in range(2, 5):
        sp = Setpoint(T0 + k, float(k), 0.0, -2.0, 0.0)
        rec.guidance(Command(T0 + k, 0.0, 0.0, sp))
        rec.setpoint(sp)
    rec.event(T0 + 5.0, "guidance.reset", reason="outside fence")
    rec.guidance(Hold(T0 + 6.0, "texture below gate"))
    rec.event(T0 + 6.5, "engage.fault", reason="telemetry_stale", state="engaged")
    rec.guidance(Command(T0 + 7.0, 0.0, 0.0, Setpoint(T0 + 7.0, 7.0, 0.0, -2.0, 0.0)))
    # A re-engage 10 m north, 5 m east, 2.5 m up; this waypoint record carries no origin (as
    # logs written before it did): the engage event before it says where the mission went.
    rec.event(
        T0 + 8.0, "engage.engaged", origin_north_m=10.0, origin_east_m=5.0, origin_down_m=-2.5
    )
    rec.event(T0 + 8.0, "mission.restarted", engagement=2)
    rec.waypoints(T0 + 8.1, MISSION)
    rec.close()
    return path


def test_every_mission_is_drawn_in_the_local_frame_at_its_height(log: Path) -> None:
    sets = waypoint_sets(_load(LogReader(log)))
    assert [s.engagement for s in sets] == [1, 2]
    first = [(w.north_m, w.east_m, w.down_m) for w in sets[0].waypoints]
    second = [(w.north_m, w.east_m, w.down_m) for w in sets[1].waypoints]
    assert first == [(10.0, 0.0, -2.0), (10.0, 10.0, -2.5)]  # up_m 0 is 2 m up, not the floor
    assert second == [(20.0, 5.0, -2.5), (20.0, 15.0, -3.0)]


def test_a_simulator_log_keeps_its_waypoints_where_they_are(tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    rec = Recorder.open(path, config=RecordConfig(), resolved_config={})
    rec.waypoints(0.0, MISSION)
    rec.telemetry(_state(0.0, 0.0, 0.0))
    rec.close()
    (only,) = waypoint_sets(_load(LogReader(path)))
    assert only.waypoints == MISSION


def test_holds_are_spans_with_their_reason_the_daemons_vetoes_included(log: Path) -> None:
    spans = hold_spans(_load(LogReader(log)))
    assert [(a - T0, b - T0, r) for a, b, r in spans] == [
        (5.0, 6.0, "outside fence"),
        (6.0, 7.0, "texture below gate"),
    ]


def test_faults_engages_and_restarts_are_marked(log: Path) -> None:
    marks = [(t - T0, label) for t, label, _ in event_marks(_load(LogReader(log)))]
    assert marks == [
        (1.0, "engaged"),
        (6.5, "fault: telemetry_stale"),
        (8.0, "engaged"),
        (8.0, "mission restarted"),
    ]


def test_log_info_counts_the_engage_machines_faults_and_the_daemons_holds(log: Path) -> None:
    info = summarize(LogReader(log))
    assert [f.name for f in info.faults] == ["engage.fault"]
    assert info.decisions == {"command": 4, "texture below gate": 1, "outside fence": 1}
    assert "guidance: 6 ticks, 4 command, 2 hold (outside fence: 1, texture below gate: 1)" in (
        info.format()
    )


def test_time_starts_at_the_first_sample(log: Path) -> None:
    assert time_origin(_load(LogReader(log))) == T0


def test_the_side_view_unrolls_the_path() -> None:
    s = _l_path(0.0)
    n = np.array([v.north_m for v in s])
    e = np.array([v.east_m for v in s])
    d = path_distance_m(n, e)
    assert d[-1] == pytest.approx(20.0)  # the east leg goes on, not back onto north 10
    assert np.all(np.diff(d) >= 0)
    world = load_world("l-shape")
    start = world.mean_start()
    # The L's corridor from its start: north up the first leg, then east along the second.
    n = start.north_m + np.concatenate([np.linspace(0, 12, 50), np.full(50, 12.0)])
    e = start.east_m + np.concatenate([np.zeros(50), np.linspace(0, 12, 50)])
    dist, up, solid = section_along_path(world, n, e)
    assert dist[-1] == pytest.approx(24.0, abs=0.2)
    mid = np.abs(up - 1.5).argmin()
    assert not solid[mid].any(), "the corridor is free at flight height all along"
    assert solid[up < -0.05].all(), "the floor"
    assert solid[up > 3.05].all(), "the ceiling"


def test_the_figures_are_written(log: Path, tmp_path: Path) -> None:
    paths, notes = plot_log(LogReader(log), tmp_path)
    assert [p.name for p in paths] == ["daemon-trajectory.png", "daemon-timeseries.png"]
    assert notes == []
    assert all(p.stat().st_size > 20_000 for p in paths)
    assert not math.isnan(time_origin(_load(LogReader(log))))
