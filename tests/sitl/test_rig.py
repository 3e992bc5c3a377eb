"""The real-flight rig's choices, without an autopilot: which pose the daemon's camera renders
from, how the ground station takes PX4's ground truth, and what the table says it judged."""

from __future__ import annotations

import math
import socket
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ofpilot.config import load_config
from ofpilot.link.truth import GlobalOrigin, global_from_local
from ofpilot.sim.table import RunSummary, paper_row
from ofpilot.sim.world import load_world
from ofpilot.sitl.autopilots import make
from ofpilot.sitl.flight import (
    SETUP_PHASES,
    Flight,
    FlightResult,
    FlightSpec,
    Rest,
    daemon_config,
    start_pose,
    write_toml,
)
from ofpilot.sitl.ground import GroundStation, GroundStationError, Pose
from ofpilot.sitl.table import format_real_table, real_map_stats


@pytest.mark.parametrize(
    ("autopilot", "pose"), [("px4", "truth"), ("fake", "truth"), ("ardupilot", "estimate")]
)
def test_the_camera_renders_from_the_truth_where_the_autopilot_sends_one(
    autopilot: str, pose: str, tmp_path: Path
) -> None:
    spec = FlightSpec(world="l-shape", seed=0, autopilot=autopilot)  # type: ignore[arg-type]
    process = make(spec.autopilot, 0, tmp_path)
    sections = daemon_config(
        spec,
        load_world("l-shape"),
        daemon_url="udp://:14540",
        kind=process.kind,
        record_dir=tmp_path,
        ground_truth=process.ground_truth,
    )
    path = tmp_path / "ofpilot.toml"
    write_toml(sections, path)
    assert load_config(path, use_environment=False).camera.sim_pose == pose


def test_an_override_says_what_the_camera_renders_from(tmp_path: Path) -> None:
    spec = FlightSpec(
        world="l-shape",
        seed=0,
        autopilot="px4",
        daemon_overrides={"camera": {"sim_pose": "estimate"}},
    )
    sections = daemon_config(
        spec,
        load_world("l-shape"),
        daemon_url="udp://:14540",
        kind="px4",
        record_dir=tmp_path,
        ground_truth=True,
    )
    assert sections["camera"]["sim_pose"] == "estimate"


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _decoded(msg: Any) -> Any:
    """``msg`` as the ground station receives it: packed by system 1 and parsed again."""
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    (out,) = parser.parse_buffer(msg.pack(sender))
    return out


def test_the_ground_station_maps_px4_ground_truth_onto_the_local_frame() -> None:
    clock = _Clock()
    gcs = GroundStation(f"udpin:127.0.0.1:{_free_port()}", kind="px4", clock=clock)
    judged: list[Any] = []
    gcs.on_truth = judged.append
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    origin = GlobalOrigin(47.397745, 8.5455936, 488.989)
    lat, lon, alt = global_from_local(origin, north_m=3.0, east_m=-4.0, down_m=-1.5)
    hil = enc.hil_state_quaternion_encode(
        0,
        [math.cos(0.25), 0.0, 0.0, math.sin(0.25)],  # yaw 0.5 rad
        0.0,
        0.0,
        0.1,
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1e3),
        50,
        -20,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    try:
        gcs._handle(_decoded(hil))
        assert gcs.truth is None, "no truth before the origin is known"
        gcs._handle(_decoded(enc.gps_global_origin_encode(473977450, 85455936, 488989, 0)))
        gcs._handle(_decoded(hil))
    finally:
        gcs.close()
    t = gcs.truth
    assert t is not None
    assert judged == [t]
    assert (t.north_m, t.east_m, t.down_m) == (
        pytest.approx(3.0, abs=0.006),
        pytest.approx(-4.0, abs=0.006),
        pytest.approx(-1.5, abs=0.001),
    )
    assert (t.vn_m_s, t.ve_m_s, t.yaw_rad) == pytest.approx((0.5, -0.2, 0.5))
    assert gcs.truth_fresh()
    clock.t += 1.5
    assert not gcs.truth_fresh(), "a truth that stopped arriving is not fresh"


def test_the_table_says_what_was_judged_and_rendered() -> None:
    runs = [
        FlightResult(
            RunSummary("l-shape", seed, "collision", 0.2, 5.0, 0, 0.0, 60.0),
            "px4",
            judged_pose="truth",
            camera_pose="truth",
        )
        for seed in range(2)
    ]
    stats = real_map_stats(runs)
    stats["paper"] = paper_row("l-shape")
    table = {
        "autopilot": "px4",
        "judged_pose": "truth",
        "camera_pose": "truth",
        "maps": {"l-shape": stats},
        "flights": [],
        "seconds": 120.0,
    }
    text = format_real_table(table)
    assert "judged from: the autopilot's ground truth (HIL_STATE_QUATERNION)" in text
    assert "camera rendered from: the autopilot's ground truth" in text
    assert text.splitlines()[-1] == "(120 s wall)", "the wall-time line stays last"


def test_a_flight_on_the_truth_relays_it_and_sends_px4_the_simulators_origin(
    tmp_path: Path,
) -> None:
    from ofpilot.sitl.flight import EV_PARAMS, SIH_ORIGIN, Flight

    spec = FlightSpec(world="l-shape", seed=0, autopilot="px4", pose="truth")
    sections = daemon_config(
        spec,
        load_world("l-shape"),
        daemon_url="udp://:14540",
        kind="px4",
        record_dir=tmp_path,
        ground_truth=True,
    )
    path = tmp_path / "ofpilot.toml"
    write_toml(sections, path)
    cfg = load_config(path, use_environment=False)
    assert cfg.pose.source == "autopilot-truth"
    assert cfg.pose.frame == "ned"
    assert cfg.pose.origin == pytest.approx(SIH_ORIGIN, abs=1e-9)
    assert cfg.link.backend == "pymavlink"
    assert cfg.camera.sim_pose == "truth"
    flight = Flight(spec, tmp_path)
    assert flight.autopilot.params == EV_PARAMS  # type: ignore[attr-defined]
    assert EV_PARAMS["EKF2_GPS_CTRL"] == 0
    assert EV_PARAMS["SIH_LOC_H0"] == 0  # the origin's altitude: 0 m


def test_a_flight_on_gps_relays_nothing(tmp_path: Path) -> None:
    from ofpilot.sitl.flight import Flight

    spec = FlightSpec(world="l-shape", seed=0, autopilot="px4")
    sections = daemon_config(
        spec,
        load_world("l-shape"),
        daemon_url="udp://:14540",
        kind="px4",
        record_dir=tmp_path,
        ground_truth=True,
    )
    assert "pose" not in sections
    assert Flight(spec, tmp_path).autopilot.params == {}  # type: ignore[attr-defined]


@pytest.mark.parametrize("autopilot", ["fake", "ardupilot"])
def test_only_px4_flies_on_the_truth(autopilot: str, tmp_path: Path) -> None:
    from ofpilot.sitl.flight import Flight

    spec = FlightSpec(world="l-shape", seed=0, autopilot=autopilot, pose="truth")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="PX4 SIH only"):
        Flight(spec, tmp_path)


def test_the_table_says_what_px4_estimated_from() -> None:
    runs = [
        FlightResult(
            RunSummary("l-shape", 0, "goal", 0.8, 9.0, 0, 0.0, 60.0),
            "px4",
            judged_pose="truth",
            camera_pose="truth",
            autopilot_pose="truth",
        )
    ]
    stats = real_map_stats(runs)
    stats["paper"] = paper_row("l-shape")
    table = {
        "autopilot": "px4",
        "judged_pose": "truth",
        "camera_pose": "truth",
        "autopilot_pose": "truth",
        "maps": {"l-shape": stats},
        "flights": [],
        "seconds": 60.0,
    }
    text = format_real_table(table)
    assert "PX4 estimated from: the simulator's ground truth relayed as external vision" in text
    table["autopilot_pose"] = "gps"
    assert "PX4 estimated from: its own sensors" in format_real_table(table)


def test_the_cli_refuses_the_truth_pose_for_other_autopilots(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from ofpilot.cli import main

    rc = main(["sitl", "fly", "--autopilot", "fake", "--pose", "truth", "--out", str(tmp_path)])
    assert rc == 2
    assert "--pose truth flies PX4 SIH only" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "refused"),
    [
        (["table", "--instance0", "8", "--parallel", "4"], True),  # 8-11: 14550 is the GCS's
        (["table", "--instance0", "6", "--parallel", "4", "--worlds", "nosuchworld"], False),
        (["fly", "--instance", "10"], True),
    ],
)
def test_the_cli_refuses_px4_instances_whose_ports_meet_the_ground_stations(
    argv: list[str], refused: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from ofpilot.cli import main

    extra = ["--out", str(tmp_path)] if argv[0] == "fly" else []
    rc = main(["sitl", *argv, "--autopilot", "px4", *extra])
    err = capsys.readouterr().err
    assert rc == 2
    assert ("PX4 SITL takes instances 0-9" in err) == refused, err


class _DriftingVehicle:
    """A ground station's view of a vehicle that reads as arrived while its reposition still
    overshoots: west at 0.2 m/s for 3 s from 0.1 m east of the start, then hovering 0.5 m
    west of it, until it is flown to the start again (then still, on it)."""

    def __init__(self, start: tuple[float, float]) -> None:
        self.t = 0.0
        self.start = start
        self.returned_at: float | None = None
        self.pose = Pose()
        self.truth: Pose | None = None
        self._update()

    def monotonic(self) -> float:
        return self.t

    def truth_fresh(self) -> bool:
        return self.truth is not None

    def poll(self, dt_s: float) -> None:
        self.t += dt_s
        self._update()

    def _update(self) -> None:
        n0, e0 = self.start
        if self.returned_at is not None:
            e, ve = e0, 0.0
        elif self.t < 3.0:
            e, ve = e0 + 0.1 - 0.2 * self.t, -0.2
        else:
            e, ve = e0 - 0.5, 0.0
        self.pose = Pose(self.t, n0, e, -1.5, 0.0, ve, 0.0, 0.0)


def _settle_flown(
    flight: Flight, vehicle: Any, start: Any, monkeypatch: pytest.MonkeyPatch
) -> list[float]:
    """``settle_at_start`` on ``vehicle``, on its own clock; the times it was flown back."""
    import ofpilot.sitl.flight as flight_module

    monkeypatch.setattr(flight_module, "time", SimpleNamespace(monotonic=vehicle.monotonic))
    flown: list[float] = []

    def fly_to_start(gcs: Any, p: Any) -> None:
        flown.append(vehicle.t)
        vehicle.returned_at = vehicle.t

    monkeypatch.setattr(flight, "fly_to_start", fly_to_start)
    flight.settle_at_start(vehicle, start)
    return flown


@pytest.mark.parametrize(
    ("autopilot", "pose", "returns"), [("px4", "truth", 1), ("px4", "gps", 0), ("fake", "gps", 1)]
)
def test_the_switch_waits_for_a_vehicle_still_at_its_start_pose(
    autopilot: str, pose: str, returns: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The fake starts on its pose, but its takeoff drifts as SIH's hover does: it is held to
    # the tight test of relayed truth and sent back too.

    spec = FlightSpec(world="l-shape", seed=3, autopilot=autopilot, pose=pose)  # type: ignore[arg-type]
    flight = Flight(spec, tmp_path)
    start = (2.0, 0.0, -1.5, 0.0)  # mid-corridor: the drift stays clear of the walls
    vehicle = _DriftingVehicle(start[:2])
    flown = _settle_flown(flight, vehicle, start, monkeypatch)
    p = vehicle.pose
    off = math.hypot(p.north_m - start[0], p.east_m - start[1])
    if returns:
        # On relayed truth the overshoot is seen out: flown back, engaged on the start.
        assert len(flown) == returns
        assert off < 0.3
    else:
        # GPS's looser test (its hold wanders ~0.5 m anyway) takes the drift as still.
        assert flown == []
        assert 0.05 < off < 0.4
        assert vehicle.t < 3.0


def test_a_jittering_hover_with_no_net_motion_is_still_on_relayed_truth(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import ofpilot.sitl.flight as flight_module

    class Jitter(_DriftingVehicle):
        def _update(self) -> None:  # ±0.05 m at 2 Hz: 0.3 m/s at its fastest, going nowhere
            e = 0.05 * math.sin(2 * math.pi * 2.0 * self.t)
            ve = 0.05 * 2 * math.pi * 2.0 * math.cos(2 * math.pi * 2.0 * self.t)
            self.pose = Pose(self.t, 0.0, e, -1.5, 0.0, ve, 0.0, 0.0)

    vehicle = Jitter((0.0, 0.0))
    monkeypatch.setattr(flight_module, "time", SimpleNamespace(monotonic=vehicle.monotonic))
    Flight.settle(vehicle, rest=Rest(for_s=2.0, spread_m=0.2))  # type: ignore[arg-type]
    assert vehicle.t == pytest.approx(2.0, abs=0.15)
    # The instantaneous-speed test (GPS's) never calls it still.
    with pytest.raises(GroundStationError, match="did not come to rest"):
        Flight.settle(vehicle, speed_m_s=0.1, for_s=2.0)  # type: ignore[arg-type]


def test_the_fake_at_rest_near_its_start_is_not_flown(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import ofpilot.sitl.flight as flight_module

    flight = Flight(FlightSpec(world="l-shape", seed=5, autopilot="fake"), tmp_path)
    start = (-0.8, -0.4, -1.5, 0.0)
    vehicle = _DriftingVehicle(start[:2])
    vehicle.returned_at = 0.0  # still, 0.2 m east of its start: inside the tight test
    vehicle.start = (start[0], start[1] + 0.2)
    vehicle._update()
    monkeypatch.setattr(flight_module, "time", SimpleNamespace(monotonic=vehicle.monotonic))
    monkeypatch.setattr(flight, "fly_to_start", lambda *a, **k: pytest.fail("the fake was flown"))
    flight.settle_at_start(vehicle, start)  # type: ignore[arg-type]
    assert vehicle.t == pytest.approx(2.1, abs=0.15)  # the 2 s net-motion settle, then at once


@pytest.mark.parametrize(("autopilot", "pose"), [("px4", "truth"), ("fake", "gps")])
def test_the_switch_waits_for_the_vehicle_clear_of_the_walls_near_a_start_close_to_one(
    autopilot: str, pose: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # L seed 13 starts 0.58 m from the west wall, 0.08 m outside the 0.499 m boundary: a hover
    # 0.1 m west of it is within the start test but inside the boundary, and a switch there
    # is judged a collision at once. It is sent back until it is as clear as its start.
    import ofpilot.sitl.flight as flight_module

    flight = Flight(FlightSpec(world="l-shape", seed=13, autopilot=autopilot, pose=pose), tmp_path)  # type: ignore[arg-type]
    world = flight.world
    start = start_pose(world, 13)
    start_clear = world.distance_m(*start[:3])
    assert world.collision_radius_m < start_clear < world.collision_radius_m + 0.1
    west = min((-0.1, 0.1), key=lambda de: world.distance_m(start[0], start[1] + de, start[2]))
    vehicle = _DriftingVehicle(start[:2])
    vehicle.returned_at = 0.0  # at rest from the first instant...
    vehicle.start = (start[0], start[1] + west)  # ...0.1 m toward the wall
    vehicle._update()
    if pose == "truth":
        vehicle.truth = vehicle.pose
    assert (
        world.distance_m(vehicle.pose.north_m, vehicle.pose.east_m, -1.5) < world.collision_radius_m
    )
    monkeypatch.setattr(flight_module, "time", SimpleNamespace(monotonic=vehicle.monotonic))
    flown: list[float] = []

    def fly_to_start(gcs: Any, p: Any) -> None:
        flown.append(vehicle.t)
        vehicle.start = (start[0], start[1])
        vehicle._update()
        if pose == "truth":
            vehicle.truth = vehicle.pose

    monkeypatch.setattr(flight, "fly_to_start", fly_to_start)
    flight.settle_at_start(vehicle, start)  # type: ignore[arg-type]
    assert len(flown) == 1
    p = vehicle.pose
    assert world.distance_m(p.north_m, p.east_m, p.down_m) >= start_clear - 1e-9


def test_a_vehicle_that_never_clears_the_boundary_is_not_flown(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import ofpilot.sitl.flight as flight_module

    flight = Flight(FlightSpec(world="l-shape", seed=13, autopilot="fake"), tmp_path)
    start = start_pose(flight.world, 13)
    west = min(
        (-0.1, 0.1), key=lambda de: flight.world.distance_m(start[0], start[1] + de, start[2])
    )
    vehicle = _DriftingVehicle(start[:2])
    vehicle.returned_at = 0.0
    vehicle.start = (start[0], start[1] + west)
    vehicle._update()
    monkeypatch.setattr(flight_module, "time", SimpleNamespace(monotonic=vehicle.monotonic))
    monkeypatch.setattr(flight, "fly_to_start", lambda *a, **k: None)
    with pytest.raises(GroundStationError, match="clear of the walls"):
        flight.settle_at_start(vehicle, start)  # type: ignore[arg-type]


def test_the_fake_knows_every_parameter_the_rig_sets_on_px4() -> None:
    """PX4 answers a PARAM_SET of a parameter it has at once; one the fake did not know went
    unanswered, and the ground station waited out its three retries (1.5 s) for each."""
    from ofpilot.fakeap.autopilot import PX4_DEFAULT_PARAMS
    from ofpilot.sitl.flight import PX4_RIG_PARAMS

    names = [name for name, _ in PX4_RIG_PARAMS] + ["MIS_TAKEOFF_ALT"]
    assert [n for n in names if n not in PX4_DEFAULT_PARAMS] == []


def test_the_table_says_where_the_set_up_time_went() -> None:
    runs = [
        FlightResult(
            RunSummary("l-shape", seed, "goal", 0.8, 25.0, 0, 0.0, 60.0),
            "px4",
            setup_s=20.0 + seed,
            setup_phases_s={"boot": 4.0 + seed, "takeoff": 10.0, "settle": 2.0 * seed},
        )
        for seed in range(3)
    ]
    runs.append(  # not flown as scripted: its settle timed out, and is left out
        FlightResult(
            RunSummary("l-shape", 3, "error", math.nan, 0.0, 0, 0.0, 5.0),
            "px4",
            setup_phases_s={"boot": 9.0, "takeoff": 40.0, "settle": 90.0},
        )
    )
    stats = real_map_stats(runs)
    assert stats["setup_s_median"] == 21.0
    assert stats["setup_phases_s_median"] == {"boot": 5.0, "takeoff": 10.0, "settle": 2.0}
    stats["paper"] = paper_row("l-shape")
    table = {"autopilot": "px4", "maps": {"l-shape": stats}, "flights": [], "seconds": 99.0}
    lines = format_real_table(table).splitlines()
    rows = {ln[:34].strip(): ln[34:].strip() for ln in lines if "median" in ln[:34]}
    assert rows == {
        "set-up [s] median": "21.0",
        "boot [s] median": "5.0",
        "takeoff [s] median": "10.0",
        "settle [s] median": "2.0",
    }
    assert list(stats["setup_phases_s_median"]) == [
        p for p in SETUP_PHASES if p in ("boot", "takeoff", "settle")
    ], "in the set-up's order"
    assert "set-up not completed" in runs[-1].describe()


def test_the_fake_is_flown_to_its_start_after_its_takeoff(tmp_path: Path) -> None:
    # It starts on its pose, but its takeoff drifts 0.3-1 m as SIH's does: a reposition to
    # the start comes first, not a wait for a drifting hover to pass the start test.
    flight = Flight(FlightSpec(world="l-shape", seed=3, autopilot="fake"), tmp_path)
    start = (2.0, 0.0, -1.5, 0.0)
    asked: list[tuple[float, float, float, float]] = []

    class Station:
        kind = "px4"
        pose = Pose(0.0, 2.6, 0.3, -1.5, 0.0, 0.0, 0.0, 0.0)  # 0.67 m off, at rest

        def global_reference(self, timeout_s: float) -> tuple[float, float, float]:
            return (47.0, 8.0, 500.0)

        def reposition(self, lat: float, lon: float, alt: float, yaw: float) -> None:
            asked.append((lat, lon, alt, yaw))
            self.pose = Pose(0.0, *start[:3], 0.0, 0.0, 0.0, 0.0)

        def wait(self, what: str, cond: Any, timeout_s: float) -> None:
            assert cond(), what

    flight.fly_to_start(Station(), start)  # type: ignore[arg-type]
    assert len(asked) == 1
    assert asked[0][2] == pytest.approx(501.5)


def test_an_interrupted_table_stops_every_flight_and_says_so(tmp_path: Path) -> None:
    # SIGTERM (as Ctrl-C) in the middle of a flight: the daemon and the autopilot it flies
    # against are stopped, no further flight starts, and the command says so (130); it used to
    # die leaving both running (SIGTERM) or fly the whole table on (Ctrl-C).
    import signal
    import subprocess
    import sys
    import time

    import psutil

    out = tmp_path / "table"
    argv = ["sitl", "table", "--autopilot", "fake", "--runs", "3", "--worlds", "t-junction"]
    argv += ["--parallel", "1", "--instance0", "7", "--out", str(out)]
    table = subprocess.Popen(
        [sys.executable, "-m", "ofpilot", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        end = time.monotonic() + 120.0
        while not (out / "t-junction-0" / "daemon.log").exists():
            assert table.poll() is None, table.communicate()
            assert time.monotonic() < end, "the first flight's daemon never started"
            time.sleep(0.2)
        time.sleep(1.0)
        children = psutil.Process(table.pid).children(recursive=True)
        assert len(children) >= 2, "an autopilot and a daemon"
        table.send_signal(signal.SIGTERM)
        _, err = table.communicate(timeout=60)
    finally:
        if table.poll() is None:
            table.kill()
    assert table.returncode == 130
    assert b"interrupted" in err
    _, alive = psutil.wait_procs(children, timeout=5.0)
    assert not alive, [p.cmdline() for p in alive]
    assert not (out / "t-junction-1").exists(), "no flight after the interrupt"


def test_sitl_start_leaves_px4s_startup_as_it_is_and_flights_are_lean(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Flown by hand, PX4 keeps its ulog and QGroundControl's link on 14550; the rig's flights
    # stop what no flight reads.
    import signal

    import ofpilot.sitl.autopilots as autopilots
    from ofpilot.cli import main

    seen: list[bool] = []

    def start(self: autopilots.Px4Process, **_: Any) -> None:
        seen.append(self.lean)
        raise autopilots.AutopilotUnavailable("not started here")

    monkeypatch.setattr(autopilots.Px4Process, "start", start)
    monkeypatch.setattr(autopilots, "available", lambda name: None)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = main(["sitl", "start", "--autopilot", "px4", "--dir", str(tmp_path)])
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    assert rc == 1
    assert seen == [False]
    assert Flight(FlightSpec(world="l-shape", seed=0, autopilot="px4"), tmp_path).autopilot.lean


@pytest.mark.parametrize("periods", [3, 7])
def test_a_hold_swinging_through_the_start_is_not_engaged_on_relayed_truth(
    periods: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # PX4 SIH's hold on a loaded machine (L seed 13): +-0.35 m east-west, a 5.6 s period,
    # here for 3 or 7 periods and then at rest on the start. The 2 s around each turning
    # point move 0.13 m and end at 0.3 m/s, and the swing passes the start at 0.4 m/s: the
    # switch waits for the rest (past 30 s of it, after a fly back to the start).
    import ofpilot.sitl.flight as flight_module

    class Swing(_DriftingVehicle):
        def _update(self) -> None:
            n0, e0 = self.start
            w = 2 * math.pi / 5.6
            if self.t < periods * 5.6:
                e, ve = e0 + 0.35 * math.sin(w * self.t), 0.35 * w * math.cos(w * self.t)
            else:
                e, ve = e0, 0.0
            self.pose = Pose(self.t, n0, e, -1.5, 0.0, ve, 0.0, 0.0)

    flight = Flight(FlightSpec(world="l-shape", seed=5, autopilot="px4", pose="truth"), tmp_path)
    start = (-0.8, 0.0, -1.5, 0.0)
    vehicle = Swing(start[:2])
    monkeypatch.setattr(flight_module, "time", SimpleNamespace(monotonic=vehicle.monotonic))
    flown: list[float] = []
    monkeypatch.setattr(flight, "fly_to_start", lambda *a, **k: flown.append(vehicle.t))
    flight.settle_at_start(vehicle, start)  # type: ignore[arg-type]
    assert vehicle.t > periods * 5.6  # not during the swing
    assert len(flown) == (periods * 5.6 > 30.0)
    assert vehicle.pose.ve_m_s == 0.0


def test_on_relayed_truth_the_truth_must_be_at_rest_not_only_the_estimate(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # PX4 T seed 3 on a loaded machine: its estimate still, its truth drifting at 0.11 m/s
    # toward the wall, 0.12 m off the estimate; switched, it was inside the boundary before
    # the switch was heard. The switch waits for the truth the referee judges to rest.

    class Drifting(_DriftingVehicle):
        def _update(self) -> None:
            n0, e0 = self.start
            self.pose = Pose(self.t, n0, e0, -1.5, 0.0, 0.0, 0.0, 0.0)
            e = e0 + 0.25 - 0.11 * min(self.t, 4.5)
            ve = -0.11 if self.t < 4.5 else 0.0
            self.truth = Pose(self.t, n0, e, -1.5, 0.0, ve, 0.0, 0.0)

    spec = FlightSpec(world="l-shape", seed=3, autopilot="px4", pose="truth")
    flight = Flight(spec, tmp_path)
    assert flight.judged_pose == "truth"
    start = (2.0, 0.0, -1.5, 0.0)
    vehicle = Drifting(start[:2])
    flown = _settle_flown(flight, vehicle, start, monkeypatch)
    assert flown == []
    assert vehicle.t > 4.5  # not while the truth drifted (on the estimate: 2 s in)
    assert vehicle.truth is not None
    assert vehicle.truth.ve_m_s == 0.0


def test_the_rest_test_passes_jitter_and_fails_a_swing_at_its_turning_point() -> None:
    def run(e_of_t: Any, until_s: float) -> bool:
        rest, still, t = Rest(for_s=2.0, spread_m=0.2), False, 0.0
        while t <= until_s + 1e-9:
            still = rest.still(t, Pose(t, 0.0, e_of_t(t), -1.5))
            t += 0.1
        return still

    w = 2 * math.pi / 5.6
    # At the window's end 1 s past the swing's turning point (t = 1.4 s + 1 s).
    assert not run(lambda t: 0.35 * math.sin(w * t), 1.4 + 1.0)
    assert run(lambda t: 0.05 * math.sin(2 * math.pi * 2.0 * t), 3.0)  # jitter, no net motion
    assert not run(lambda t: 0.12 * t, 3.0)  # a steady creep: 0.24 m in 2 s


def test_a_vehicle_at_rest_above_its_start_on_relayed_truth_is_flown_down_to_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:

    class High(_DriftingVehicle):  # at rest on the start, 0.5 m above it, until flown back
        def _update(self) -> None:
            n0, e0 = self.start
            up = 1.5 if self.returned_at is not None else 2.0
            self.pose = Pose(self.t, n0, e0, -up, 0.0, 0.0, 0.0, 0.0)

    flight = Flight(FlightSpec(world="l-shape", seed=5, autopilot="px4", pose="truth"), tmp_path)
    start = (-0.8, -0.4, -1.5, 0.0)
    vehicle = High(start[:2])
    assert len(_settle_flown(flight, vehicle, start, monkeypatch)) == 1
    assert vehicle.pose.down_m == -1.5


def test_the_table_counts_the_cpu_of_the_processes_it_waited_for() -> None:
    import subprocess
    import sys

    from ofpilot.sitl.table import cpu_seconds

    before = cpu_seconds()
    # A grandchild's CPU too, once its parent waited for it (a daemon's flow worker).
    busy = "import time; e = time.process_time() + 0.4\nwhile time.process_time() < e: pass"
    inner = f"import subprocess, sys; subprocess.run([sys.executable, '-c', {busy!r}])"
    subprocess.run([sys.executable, "-c", inner], check=True)
    assert cpu_seconds() - before >= 0.4

    runs = [
        FlightResult(RunSummary("l-shape", s, "goal", 0.8, 25.0, 0, 0.0, 60.0), "px4")
        for s in range(2)
    ]
    stats = real_map_stats(runs)
    stats["paper"] = paper_row("l-shape")
    table = {
        "autopilot": "px4",
        "maps": {"l-shape": stats},
        "flights": [{}, {}],
        "seconds": 120.0,
        "cpu_seconds": 50.0,
    }
    last = format_real_table(table).splitlines()[-1]
    assert last == "(120 s wall, 50 CPU s: 25.0 a flight)"


def test_no_two_flights_of_a_table_start_within_the_gap(monkeypatch: pytest.MonkeyPatch) -> None:
    import itertools
    import threading
    import time

    import ofpilot.sitl.table as table_module

    starts: list[float] = []
    lock = threading.Lock()

    def fly(spec: FlightSpec) -> FlightResult:  # the scheduler's view of a flight: its start
        with lock:
            starts.append(time.monotonic())
        time.sleep(0.5)
        return FlightResult(
            RunSummary(spec.world, spec.seed, "goal", 0.8, 25.0, 0, 0.0, 0.5), spec.autopilot
        )

    monkeypatch.setattr(table_module, "fly", fly)
    table = table_module.run_real_table(
        autopilot="fake", runs=4, worlds=["l-shape"], parallel=4, start_gap_s=0.3
    )
    assert len(table["flights"]) == 4
    gaps = [b - a for a, b in itertools.pairwise(starts)]
    assert min(gaps) >= 0.29, gaps


def test_the_whole_table_shares_one_pool_and_keeps_a_table_per_autopilot(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import threading
    import time

    import ofpilot.sitl.table as table_module

    order: list[str] = []
    live: dict[str, set[int]] = {}
    most = [0]
    lock = threading.Lock()

    def fly(spec: FlightSpec) -> FlightResult:
        with lock:
            order.append(spec.autopilot)
            mine = live.setdefault(spec.autopilot, set())
            assert spec.instance not in mine, "one instance flown twice at once"
            mine.add(spec.instance)
            most[0] = max(most[0], sum(len(v) for v in live.values()))
        time.sleep(0.05)
        with lock:
            live[spec.autopilot].discard(spec.instance)
        status = "collision" if spec.autopilot == "fake" else "goal"
        assert spec.out_dir == tmp_path / spec.autopilot / f"{spec.world}-{spec.seed}"
        return FlightResult(
            RunSummary(spec.world, spec.seed, status, 0.8, 25.0, 0, 0.0, 0.5), spec.autopilot
        )

    monkeypatch.setattr(table_module, "fly", fly)
    parts = table_module.whole_table(["l-shape", "ramp"], px4_pose="truth")
    assert [(p.autopilot, p.worlds, p.pose) for p in parts] == [
        ("px4", ("l-shape", "ramp"), "truth"),
        ("fake", ("l-shape", "ramp"), "gps"),
        ("ardupilot", ("l-shape",), "gps"),
    ]
    out = table_module.run_real_tables(
        parts, runs=3, parallel=3, instance0=4, out_dir=tmp_path, start_gap_s=0.0
    )
    assert most[0] <= 3
    assert order[:3] == ["px4", "fake", "ardupilot"]  # the parts take turns from the first
    tables = out["tables"]
    assert {k: len(t["flights"]) for k, t in tables.items()} == {
        "px4": 6,
        "fake": 6,
        "ardupilot": 3,
    }
    assert tables["px4"]["maps"]["ramp"]["success_rate"] == 1.0
    assert tables["fake"]["maps"]["l-shape"]["success_rate"] == 0.0
    assert list(tables["ardupilot"]["maps"]) == ["l-shape"]
    text = table_module.format_real_tables(out)
    assert text.count("real flights through the daemon against:") == 3
    assert text.count(" s wall") == 1
    assert text.splitlines()[-1].startswith("(all 15 flights: ")


def test_the_cli_asks_for_every_build_the_whole_table_flies(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from ofpilot.cli import main

    monkeypatch.setenv("PX4_DIR", str(Path(__file__).parent))  # no PX4 build there
    rc = main(["sitl", "table", "--autopilot", "all", "--pose", "truth"])
    assert rc == 2
    assert "no " in capsys.readouterr().err
    monkeypatch.delenv("PX4_DIR")
    rc = main(["sitl", "table", "--autopilot", "all"])
    assert rc == 2
    assert "PX4_DIR is not set" in capsys.readouterr().err


def test_the_table_prints_a_line_per_flight_as_it_ends(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from ofpilot.cli import main
    from ofpilot.sitl import table as table_mod

    done = [
        FlightResult(
            RunSummary("t-junction", 1, "goal", 0.81, 24.5, 0, 0.0, 50.0), "fake", setup_s=14.2
        ),
        FlightResult(
            RunSummary("t-junction", 2, "collision", 0.49, 7.0, 0, 0.0, 30.0),
            "fake",
            setup_s=12.0,
            holds={"no flow samples": 1},
        ),
    ]

    def flights(parts: Any, **kw: Any) -> dict[str, Any]:
        for r in done:
            kw["on_done"](r)
        return {
            "tables": {"fake": table_mod._table(parts[0], done)},
            "seconds": 80.0,
            "cpu_seconds": 40.0,
        }

    monkeypatch.setattr(table_mod, "run_real_tables", flights)
    rc = main(["sitl", "table", "--autopilot", "fake", "--worlds", "t-junction", "--runs", "2"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "t-junction seed 1 against fake: goal after 24.5 s, min distance 0.81 m" in err
    assert "t-junction seed 2 against fake: collision after 7.0 s, min distance 0.49 m" in err
    assert "holds {'no flow samples': 1}" in err
    assert "set-up 14 s" in err
