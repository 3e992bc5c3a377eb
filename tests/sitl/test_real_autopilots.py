"""The daemon as users run it (``ofpilot run``, its own processes) against real autopilots: the
fake always, PX4 SIH when ``PX4_DIR`` names a build, ArduCopter SITL when ``ARDUPILOT_DIR``
does (skipped with the reason otherwise). A scripted ground station engages by mode switch;
each check is one flight of the T-junction world.

What they check is the safety behaviour, not the success rate (the real-flight table's
business): an engage by the operator's switch, guidance until the operator takes over and
none after, an operator re-engage, no guidance after an offboard-loss failsafe and PX4's own
return to OFFBOARD, none from a restarted daemon, and a final hold that takes effect -- and,
against PX4 SIH, that its ground truth arrives and is what the camera renders and the referee
judges, while guidance flies the estimate.
"""

from __future__ import annotations

import bisect
import math
import os
import shutil
import signal
import time
from pathlib import Path

import pytest

from ofpilot.messages import Setpoint, VehicleState
from ofpilot.record.reader import Event, GuidanceRecord, LogReader
from ofpilot.sitl.autopilots import available
from ofpilot.sitl.flight import SETUP_PHASES, Flight, FlightSpec
from ofpilot.sitl.ground import GroundStation, GroundStationError

pytestmark = pytest.mark.sitl

AUTOPILOTS = ["fake", "px4", "ardupilot"]
INSTANCE = 7  # ports of their own: a SITL the developer runs on instance 0 is not disturbed

# SIH holding a fixed target wanders ~0.3 m, 0.5 m at most (recorded); ArduCopter less.
HOLD_TOLERANCE_M = {"fake": 0.8, "px4": 1.0, "ardupilot": 0.6}
"""How far from the final hold the vehicle may settle: its braking from cruise speed plus its
own hold wander (PX4 SIH on its GPS: the estimate wanders 0.3-0.5 m; one settled 0.83 m off)."""


def _need(autopilot: str) -> None:
    why = available(autopilot)  # type: ignore[arg-type]
    if why:
        pytest.skip(f"{autopilot}: {why}")


def _spec(autopilot: str, tmp_path: Path, **kw: object) -> FlightSpec:
    return FlightSpec(
        world="t-junction",
        seed=0,
        autopilot=autopilot,  # type: ignore[arg-type]
        instance=INSTANCE,
        out_dir=tmp_path,
        **kw,  # type: ignore[arg-type]
    )


def _begin(autopilot: str, tmp_path: Path) -> tuple[Flight, GroundStation]:
    """The scripted set-up up to the operator's switch. An autopilot that fails its own
    start-up before the daemon guides -- PX4 SIH starved of the CPU for a moment loses its
    simulated sensors ("Preflight Fail: No valid data from Baro 0") and fails safe during the
    takeoff -- is started once more, from scratch, and the test says so; a second failure
    fails the test."""
    f = Flight(_spec(autopilot, tmp_path), tmp_path)
    try:
        return f, f.begin()
    except GroundStationError as e:
        daemon_died = f.daemon is not None and f.daemon.poll() is not None
        f.end()
        if daemon_died:  # the daemon's own failure is never retried
            raise
        print(f"{autopilot}: the set-up failed ({e}); starting it once more")
    shutil.rmtree(tmp_path)
    tmp_path.mkdir()
    f = Flight(_spec(autopilot, tmp_path), tmp_path)
    try:
        return f, f.begin()
    except BaseException:
        f.end()
        raise


def _daemon_log(workdir: Path, index: int = -1) -> tuple[list[Event], list[Setpoint]]:
    logs = sorted((workdir / "log").glob("*.mcap"))
    assert logs, f"no daemon log in {workdir / 'log'}"
    events: list[Event] = []
    setpoints: list[Setpoint] = []
    for e in LogReader(logs[index], recover=True).entries(["/events", "/setpoint"]):
        if isinstance(e.value, Event):
            events.append(e.value)
        elif isinstance(e.value, Setpoint):
            setpoints.append(e.value)
    return events, setpoints


def _named(events: list[Event], name: str) -> list[Event]:
    return [e for e in events if e.name == name]


def _hold_mode(gcs: GroundStation) -> str:
    return "AUTO.LOITER" if gcs.kind == "px4" else "BRAKE"


def _offboard(gcs: GroundStation) -> str:
    return "OFFBOARD" if gcs.kind == "px4" else "GUIDED"


def _switch(gcs: GroundStation, mode: str, timeout_s: float = 10.0) -> None:
    gcs.set_mode(mode)
    gcs.wait(mode, lambda: gcs.mode == mode, timeout_s)


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_engage_by_mode_switch_flies_and_the_final_hold_takes_effect(
    autopilot: str, tmp_path: Path
) -> None:
    _need(autopilot)
    t0 = time.monotonic()
    f, gcs = _begin(autopilot, tmp_path)
    setup_s = time.monotonic() - t0
    # Every phase of the set-up ran and was timed, and they account for it (a retried
    # set-up's first attempt is not in the second's phases).
    assert list(f.phases) == list(SETUP_PHASES)
    assert all(v >= 0.0 for v in f.phases.values())
    assert sum(f.phases.values()) <= setup_s
    try:
        if autopilot == "ardupilot":
            gcs.request_interval(85, 5.0)  # POSITION_TARGET_LOCAL_NED: what it flies to
        gcs.poll(4.0)  # guidance flies the corridor
        rc = f.stop_daemon()  # SIGTERM: the daemon's last act is a hold-here target
        gcs.poll(2.0)
        # Where it settled: the mean of the last two seconds, so that the hold's own wander
        # (PX4 SIH: its estimate drifts 0.2-0.5 m/s unseen; the fake's as SIH's) does not decide.
        last: list[tuple[float, float]] = []
        before = gcs.on_pose
        gcs.on_pose = lambda p: (last.append((p.north_m, p.east_m)), before and before(p))
        gcs.poll(2.0)
        gcs.on_pose = before
        assert last, "no position in the last second"
        settled = (
            sum(n for n, _ in last) / len(last),
            sum(e for _, e in last) / len(last),
        )
        target = gcs.position_target
    finally:
        f.end()
    assert rc == 0
    events, setpoints = _daemon_log(tmp_path)
    assert len(_named(events, "engage.engaged")) == 1
    guidance = [sp for sp in setpoints if sp.kind == "guidance"]
    assert guidance, "guidance flew after the operator's switch"
    hold = _final_hold(tmp_path / "daemon.log")
    last_target = (guidance[-1].north_m, guidance[-1].east_m)
    assert math.dist(hold, last_target) > 0.5
    if autopilot == "ardupilot":
        # Position targets never expire on ArduCopter: the hold must have replaced the last
        # guidance target as the one it flies to. (It then creeps back from where it stopped
        # at a few cm/s, ArduCopter's own business.)
        assert target is not None
        assert math.dist(target[:2], hold) < 0.05
    else:
        # The vehicle stays at the final hold (within its braking and the autopilot's own
        # hold wander), short of the last guidance target it was flying to (about a metre
        # ahead): without the hold it would fly on to that target (and past it) until its
        # offboard-loss failsafe held it there. Braking from cruise overshoots the hold by up
        # to ~0.7 m (0.53 and 0.76 of the way measured), so the line is at 0.9 of the way.
        assert math.dist(settled, hold) < HOLD_TOLERANCE_M[autopilot]
        ahead = (last_target[0] - hold[0], last_target[1] - hold[1])
        gone = (settled[0] - hold[0]) * ahead[0] + (settled[1] - hold[1]) * ahead[1]
        assert gone / math.hypot(*ahead) < 0.9 * math.hypot(*ahead), (settled, hold, last_target)


def _final_hold(daemon_log: Path) -> tuple[float, float]:
    """(north_m, east_m) of the daemon's ``final_hold_sent`` line."""
    for line in daemon_log.read_text(errors="replace").splitlines():
        if "final_hold_sent" in line:
            fields = dict(w.split("=", 1) for w in line.split() if "=" in w)
            return float(fields["north_m"]), float(fields["east_m"])
    raise AssertionError(f"no final_hold_sent in {daemon_log}")


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_takeover_stops_guidance_and_the_operator_can_re_engage(
    autopilot: str, tmp_path: Path
) -> None:
    _need(autopilot)
    f, gcs = _begin(autopilot, tmp_path)
    try:
        gcs.poll(3.0)  # guidance flies
        _switch(gcs, _hold_mode(gcs))  # the operator takes over
        taken_at = time.monotonic()
        gcs.poll(3.0)
        p = gcs.pose
        held = (p.north_m, p.east_m)
        gcs.poll(2.0)
        drift = math.dist(held, (gcs.pose.north_m, gcs.pose.east_m))
        _switch(gcs, _offboard(gcs))  # and gives it back
        gcs.poll(2.5)
        assert f.daemon is not None
        assert f.daemon.poll() is None, "the daemon keeps running through a takeover"
    finally:
        rc = f.end()
    assert rc == 0
    assert time.monotonic() > taken_at
    assert drift < HOLD_TOLERANCE_M[autopilot], "the vehicle holds where the operator left it"
    events, setpoints = _daemon_log(tmp_path)
    engaged = _named(events, "engage.engaged")
    takeovers = _named(events, "engage.takeover")
    assert len(engaged) == 2, [e.name for e in events]
    assert len(takeovers) >= 1
    t_over, t_back = takeovers[0].time_s, engaged[1].time_s
    # A setpoint already on its way when the mode report came in may carry a later stamp by
    # one stream slot (the report's own stamp is its arrival): none after that.
    between = [sp for sp in setpoints if t_over + 0.06 < sp.time_s < t_back]
    if autopilot != "ardupilot":
        # PX4 takes OFFBOARD back only while setpoints flow: hold-here streams. ArduCopter
        # needs none, and a target outside GUIDED is ignored: it streams nothing.
        assert between, "hold-here streams after the takeover"
    assert all(sp.kind == "hold" for sp in between), "no guidance setpoint after takeover"
    assert any(sp.kind == "guidance" and sp.time_s > t_back for sp in setpoints)


def test_px4_offboard_loss_and_its_own_return_to_offboard_never_re_engage(
    tmp_path: Path,
) -> None:
    _need("px4")
    _offboard_loss(tmp_path, "px4")


def test_the_fake_offboard_loss_answers_as_px4_did(tmp_path: Path) -> None:
    _offboard_loss(tmp_path, "fake")


def _offboard_loss(tmp_path: Path, autopilot: str) -> None:
    f, gcs = _begin(autopilot, tmp_path)
    modes: list[tuple[str, int]] = []
    try:
        gcs.poll(2.0)
        assert f.daemon is not None
        os.killpg(f.daemon.pid, signal.SIGSTOP)  # the companion falls silent
        frozen_at = time.monotonic()
        try:
            end = frozen_at + 3.0
            while time.monotonic() < end:
                gcs.poll(0.1)
                modes.append((gcs.mode, gcs.system_status))
        finally:
            os.killpg(f.daemon.pid, signal.SIGCONT)
        gcs.wait("PX4's own return to OFFBOARD", lambda: gcs.mode == "OFFBOARD", 10.0)
        gcs.poll(4.0)  # guidance would have ticked several times by now
    finally:
        rc = f.end()
    assert rc == 0
    assert ("AUTO.LOITER", 5) in modes, f"a failsafe (Hold, CRITICAL) was expected: {modes[-5:]}"
    events, setpoints = _daemon_log(tmp_path)
    assert len(_named(events, "engage.engaged")) == 1
    stopped = max(sp.time_s for sp in setpoints if sp.kind == "guidance")
    late = [sp for sp in setpoints if sp.time_s > stopped]
    assert late, "the daemon streams after it resumes"
    assert all(sp.kind == "hold" for sp in late)
    assert _named(events, "engage.engage_refused") or _named(events, "engage.fault")


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_a_restarted_daemon_never_guides_before_a_fresh_engage(
    autopilot: str, tmp_path: Path
) -> None:
    _need(autopilot)
    f, gcs = _begin(autopilot, tmp_path)
    try:
        gcs.poll(2.0)
        assert f.daemon is not None
        assert f.ports is not None
        os.killpg(f.daemon.pid, signal.SIGKILL)  # the daemon dies mid-flight
        f.daemon.wait(10.0)
        f.start_daemon(f.ports.daemon_url)  # systemd restarts it
        f.wait_daemon_ready()
        gcs.poll(6.0)
    finally:
        rc = f.end()
    assert rc == 0
    events, setpoints = _daemon_log(tmp_path)  # the restarted daemon's log
    if autopilot != "ardupilot":
        assert setpoints, "the restarted daemon streams hold-here (PX4 returns to OFFBOARD)"
    assert not any(sp.kind == "guidance" for sp in setpoints)
    assert not _named(events, "engage.engaged")
    assert _named(events, "engage.engage_refused"), "the operator is told why it does not fly"


def test_px4_sends_its_ground_truth_and_the_camera_and_the_referee_use_it(
    tmp_path: Path,
) -> None:
    _need("px4")
    f, gcs = _begin("px4", tmp_path)
    try:
        assert f.judged_pose == "truth"
        n0 = gcs.truths
        fed: list[VehicleState] = []

        def judge(p: VehicleState) -> None:  # as Flight.watch feeds its referee
            fed.append(p)
            f.judge.update(
                p.time_s, north_m=p.north_m, east_m=p.east_m, down_m=p.down_m, yaw_rad=p.yaw_rad
            )

        gcs.on_truth = judge
        t0 = time.monotonic()
        gcs.poll(3.0)  # guidance flies
        rate_hz = (gcs.truths - n0) / (time.monotonic() - t0)
        assert gcs.truth is not None
        est_vs_truth = math.dist(
            (gcs.pose.north_m, gcs.pose.east_m, gcs.pose.down_m),
            (gcs.truth.north_m, gcs.truth.east_m, gcs.truth.down_m),
        )
    finally:
        rc = f.end()
    assert rc == 0
    assert rate_hz > 30.0, "HIL_STATE_QUATERNION at the 50 Hz asked for"
    assert len(fed) > 90, "the referee is fed every truth"
    # What the referee judged is the truth as the ground station mapped it (it stops at the
    # first verdict: a collision may come within a second).
    assert f.judge.poses > 0
    _, north, east, down, _ = f.judge.trajectory[0]
    assert (north, east, down) == (fed[0].north_m, fed[0].east_m, fed[0].down_m)
    assert est_vs_truth < 2.0, "the truth maps onto the estimate's local frame"
    assert 'sim_pose = "truth"' in (tmp_path / "ofpilot.toml").read_text()

    logs = sorted((tmp_path / "log").glob("*.mcap"))
    reader = LogReader(logs[-1], recover=True)
    truths: list[VehicleState] = []
    frames: list[float] = []
    guided: list[VehicleState] = []
    for e in reader.entries(["/vehicle/truth", "/camera/image", "/guidance/output"]):
        if e.topic == "/vehicle/truth":
            truths.append(e.value)
        elif e.topic == "/camera/image":
            frames.append(e.publish_time_s)
        elif isinstance(e.value, GuidanceRecord) and e.value.vehicle is not None:
            guided.append(e.value.vehicle)
    assert len(truths) > 200, "the daemon got the truth and logged it"
    span = truths[-1].time_s - truths[0].time_s
    assert len(truths) / span > 30.0
    # Every frame is stamped with the truth sample it was rendered from (none without one).
    stamps = sorted(t.time_s for t in truths)
    assert len(frames) > 20
    assert max(_to_nearest(t, stamps) for t in frames) < 1e-6
    # Guidance flew the estimate: its pose is not the truth it was handed beside.
    assert guided
    offsets = [
        math.dist(
            (v.north_m, v.east_m, v.down_m),
            _nearest(truths, v.time_s),
        )
        for v in guided
    ]
    assert max(offsets) > 0.01, "guidance's pose is the estimate, not the truth"


def _to_nearest(t: float, stamps: list[float]) -> float:
    """Distance from ``t`` to the nearest of the sorted ``stamps``, s."""
    i = bisect.bisect_left(stamps, t)
    return min(abs(t - s) for s in stamps[max(0, i - 1) : i + 1])


def _nearest(states: list[VehicleState], t_s: float) -> tuple[float, float, float]:
    s = min(states, key=lambda x: abs(x.time_s - t_s))
    return s.north_m, s.east_m, s.down_m


def test_the_fake_sends_its_truth_and_is_judged_from_it_as_px4_sih(tmp_path: Path) -> None:
    f, gcs = _begin("fake", tmp_path)
    try:
        gcs.poll(1.0)
    finally:
        rc = f.end()
    assert rc == 0
    assert f.judged_pose == "truth"
    assert f.camera_pose == "truth"
    assert gcs.truths > 0
    assert 'sim_pose = "truth"' in (tmp_path / "ofpilot.toml").read_text()
