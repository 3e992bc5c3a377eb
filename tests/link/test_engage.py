"""The engage state machine, stepped by hand (no sockets, no clock)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ofpilot.link.config import LinkConfig
from ofpilot.link.engage import EngageMachine, EngageSettings
from ofpilot.link.types import LandedStatus, ModeStatus
from ofpilot.messages import Command, Hold, Setpoint, VehicleState
from tests.guidance.helpers import sample as flow_sample

OFF = "OFFBOARD"


def pose(
    t: float, n: float = 0.0, e: float = 0.0, d: float = -2.0, yaw: float = 0.0
) -> VehicleState:
    return VehicleState(t, n, e, d, 0.0, 0.0, 0.0, 0.0, 0.0, yaw)


def machine(**kw: object) -> EngageMachine:
    return EngageMachine(EngageSettings(offboard_mode=OFF, **kw))  # type: ignore[arg-type]


def stream(
    m: EngageMachine,
    t0: float,
    t1: float,
    *,
    dt: float = 0.05,
    n: float = 0.0,
    heartbeat: str | None = None,
) -> None:
    """Feed poses and send ticks from t0 to t1 as a healthy 20 Hz loop would; with
    ``heartbeat``, also a 1 Hz heartbeat in that mode (armed) at t0, t0 + 1, ..."""
    k = 0
    while (t := t0 + k * dt) <= t1 + 1e-9:
        if heartbeat is not None and k % round(1.0 / dt) == 0:
            m.on_mode(ModeStatus(t, heartbeat, True))
        m.on_pose(pose(t, n=n))
        sp, _ = m.tick(time_s=t)
        if sp is not None:
            m.on_sent(time_s=t)
        k += 1


def ready(m: EngageMachine, *, mode: str = "POSCTL") -> None:
    """Link up, airborne, armed in ``mode`` (1 Hz heartbeats, the last at 2 s), stream
    established for 2 s."""
    m.on_link(time_s=0.0, connected=True)
    m.on_landed(LandedStatus(0.0, "in_air"))
    stream(m, 0.0, 2.0, heartbeat=mode)


def engage(m: EngageMachine, t: float = 2.0) -> None:
    events = m.on_mode(ModeStatus(t, OFF, True))
    assert [e.name for e in events] == ["engaged"]


def test_operator_switch_into_offboard_engages_at_current_pose() -> None:
    m = machine()
    ready(m)
    assert m.state == "waiting"
    engage(m)
    assert m.engaged
    assert m.origin is not None
    assert m.origin.down_m == -2.0


def test_offboard_already_active_at_start_never_engages() -> None:
    # A restarted daemon finds the vehicle in OFFBOARD (PX4 went back by itself): no transition
    # was seen by this process, so it holds only.
    m = machine()
    m.on_link(time_s=0.0, connected=True)
    m.on_landed(LandedStatus(0.0, "in_air"))
    # Said at once, and with words the operator can act on ...
    events = m.on_mode(ModeStatus(0.0, OFF, True))
    assert [e.name for e in events] == ["engage_refused"]
    assert events[0].detail["reason"] == "no_switch_seen"
    assert "switch away and back" in str(events[0].detail["message"])
    stream(m, 0.0, 3.0)
    assert m.on_mode(ModeStatus(3.0, OFF, True)) == []  # ... once, not every heartbeat
    assert m.state == "waiting"
    m.on_guidance(Setpoint(3.0, 5.0, 0.0, -2.0, 0.0), time_s=3.0)
    sp, _ = m.tick(time_s=3.05)
    assert sp is not None
    assert sp.kind == "hold"
    assert sp.north_m == 0.0


def test_px4_auto_return_after_stream_resumes_is_not_an_engage() -> None:
    m = machine()
    ready(m)
    m.on_mode(ModeStatus(2.5, "AUTO.LOITER", True))  # failsafe while the link was down
    # Our stream resumes at 10 s; PX4 re-enters OFFBOARD ~20 ms later.
    stream(m, 10.0, 10.02)
    events = m.on_mode(ModeStatus(10.03, OFF, True))
    assert [e.name for e in events] == ["engage_refused"]
    # The report before it came long before our stream (re)started: PX4 may have returned.
    assert events[0].detail["reason"] == "stream_not_established_before_switch"
    assert not m.engaged


@pytest.mark.parametrize(
    ("returns_by_itself", "reason"),
    [(False, "link_not_established"), (True, "stream_not_established_before_switch")],
)
def test_engage_needs_link_up_long_enough(returns_by_itself: bool, reason: str) -> None:
    m = machine(engage_min_stream_s=1.5, autopilot_returns_to_offboard=returns_by_itself)
    m.on_landed(LandedStatus(0.0, "in_air"))
    m.on_mode(ModeStatus(0.0, "POSCTL", True))
    m.on_link(time_s=0.0, connected=True)
    stream(m, 0.0, 1.0)
    events = m.on_mode(ModeStatus(1.0, OFF, True))
    assert events[0].detail["reason"] == reason


def test_no_engage_on_the_ground_unless_allowed() -> None:
    for allow, expect in ((False, "waiting"), (True, "engaged")):
        m = machine(allow_ground_engage=allow)
        m.on_link(time_s=0.0, connected=True)
        m.on_landed(LandedStatus(0.0, "on_ground"))
        m.on_mode(ModeStatus(0.0, "POSCTL", False))
        stream(m, 0.0, 2.0)
        m.on_mode(ModeStatus(1.5, "POSCTL", False))
        m.on_mode(ModeStatus(1.8, OFF, False))  # a switch into OFFBOARD seen, disarmed
        events = m.on_mode(ModeStatus(2.0, OFF, True))  # armed in OFFBOARD on the ground
        assert m.state == expect
        if not allow:
            assert [e.name for e in events] == ["engage_refused"]
            assert m.on_mode(ModeStatus(3.0, OFF, True)) == []  # said once, not every heartbeat


def ardupilot_machine(**kw: object) -> EngageMachine:
    return EngageMachine(
        EngageSettings(
            offboard_mode="GUIDED",
            stream_while_waiting=False,
            engage_on_liftoff=True,
            autopilot_returns_to_offboard=False,
            **kw,  # type: ignore[arg-type]
        )
    )


def on_ground_armed_in_guided(m: EngageMachine, *, switch_seen: bool) -> None:
    m.on_link(time_s=0.0, connected=True)
    m.on_landed(LandedStatus(0.0, "on_ground"))
    m.on_mode(ModeStatus(0.0, "STABILIZE" if switch_seen else "GUIDED", False))
    m.on_mode(ModeStatus(0.5, "GUIDED", False))
    m.on_mode(ModeStatus(1.0, "GUIDED", True))
    stream(m, 0.0, 2.0)


def test_lift_off_in_guided_engages_after_the_operator_switch() -> None:
    m = ardupilot_machine()
    on_ground_armed_in_guided(m, switch_seen=True)
    assert m.tick(time_s=2.0)[0] is None  # ArduPilot: nothing streamed before the first engage
    m.on_landed(LandedStatus(2.0, "takeoff"))
    assert not m.engaged
    m.on_landed(LandedStatus(2.5, "in_air"))
    assert m.engaged


def test_lift_off_in_guided_without_a_switch_seen_does_not_engage() -> None:
    # The daemon started with the vehicle already in GUIDED: no switch was seen by this process.
    m = ardupilot_machine()
    on_ground_armed_in_guided(m, switch_seen=False)
    m.on_landed(LandedStatus(2.0, "takeoff"))
    m.on_landed(LandedStatus(2.5, "in_air"))
    assert m.state == "waiting"


def test_lift_off_after_a_fault_needs_a_fresh_switch() -> None:
    m = ardupilot_machine()
    on_ground_armed_in_guided(m, switch_seen=True)
    m.on_link(time_s=2.0, connected=False)  # a fault after the switch
    m.on_link(time_s=2.1, connected=True, since_s=0.0)
    stream(m, 2.1, 4.0)
    m.on_landed(LandedStatus(4.0, "in_air"))
    assert m.state == "waiting"


def engaged_ardupilot() -> EngageMachine:
    m = ardupilot_machine(hold_only_in_offboard_airborne=True)
    on_ground_armed_in_guided(m, switch_seen=True)
    m.on_landed(LandedStatus(2.0, "in_air"))
    assert m.engaged
    stream(m, 2.0, 2.5)
    return m


def test_ardupilot_fault_in_guided_flight_streams_hold_here() -> None:
    m = engaged_ardupilot()
    m.on_link(time_s=2.6, connected=False)
    assert m.state == "faulted"
    m.on_pose(pose(2.65, n=0.3))
    sp, _ = m.tick(time_s=2.65)
    assert sp is not None
    assert sp.kind == "hold"


def test_ardupilot_after_takeover_streams_nothing_outside_guided_or_on_the_ground() -> None:
    m = engaged_ardupilot()
    m.on_mode(ModeStatus(2.6, "LOITER", True))
    assert m.state == "taken_over"
    m.on_pose(pose(2.65))
    assert m.tick(time_s=2.65)[0] is None  # ArduPilot ignores targets outside GUIDED
    # The operator lands, switches to GUIDED on the ground and takes off again: no hold target
    # may cancel that takeoff, neither streamed nor as the last act on exit.
    m.on_landed(LandedStatus(3.0, "on_ground"))
    m.on_mode(ModeStatus(3.5, "GUIDED", True))
    m.on_pose(pose(3.6, d=0.0))
    assert m.tick(time_s=3.6)[0] is None
    assert m.final_hold(time_s=3.6) is None
    m.on_landed(LandedStatus(3.7, "takeoff"))
    m.on_pose(pose(3.8, d=-0.3))
    assert m.tick(time_s=3.8)[0] is None
    assert m.final_hold(time_s=3.8) is None


def test_lift_off_in_offboard_never_engages_on_px4() -> None:
    m = machine()  # PX4: engage_on_liftoff is off
    m.on_link(time_s=0.0, connected=True)
    m.on_landed(LandedStatus(0.0, "on_ground"))
    m.on_mode(ModeStatus(0.0, "POSCTL", False))
    m.on_mode(ModeStatus(0.5, OFF, False))  # a real switch into OFFBOARD, then armed
    m.on_mode(ModeStatus(1.0, OFF, True))
    stream(m, 0.0, 2.0)
    m.on_landed(LandedStatus(2.0, "takeoff"))
    m.on_landed(LandedStatus(2.5, "in_air"))
    assert m.state == "waiting"


def test_guidance_command_is_relative_to_engage_pose() -> None:
    m = machine()
    ready(m)
    engage(m)
    cmd = Command(2.1, 0.1, 0.0, Setpoint(2.1, 1.0, 2.0, -0.5, 0.3))
    m.on_guidance(cmd, time_s=2.1)
    sp, _ = m.tick(time_s=2.15)
    assert sp is not None
    assert (sp.kind, sp.north_m, sp.east_m, sp.down_m, sp.yaw_rad) == (
        "guidance",
        1.0,
        2.0,
        -2.5,
        0.3,
    )


def test_engage_soon_after_an_unrequested_failsafe_exit_is_refused() -> None:
    # One-way loss: our sends succeed all along, PX4 failsafes to Hold and returns by itself.
    m = machine(failsafe_modes=("AUTO.LOITER", "AUTO.LAND"), failsafe_engage_block_s=3.0)
    ready(m)
    engage(m)
    stream(m, 2.0, 3.5)
    m.on_mode(ModeStatus(3.5, "AUTO.LOITER", True))
    assert m.state == "taken_over"
    stream(m, 3.5, 4.0)
    events = m.on_mode(ModeStatus(4.0, OFF, True))
    assert [e.name for e in events] == ["engage_refused"]
    assert str(events[0].detail["reason"]).startswith("unrequested_exit_to:AUTO.LOITER")
    assert not m.engaged
    # Outside the window an operator switch engages again.
    m.on_mode(ModeStatus(6.4, "POSCTL", True))
    stream(m, 4.0, 7.0)
    assert [e.name for e in m.on_mode(ModeStatus(7.0, OFF, True))] == ["engaged"]


def test_a_requested_change_to_hold_does_not_block_the_next_engage() -> None:
    m = machine(failsafe_modes=("AUTO.LOITER",), failsafe_engage_block_s=3.0)
    ready(m)
    engage(m)
    m.on_mode_requested("AUTO.LOITER", time_s=2.4)
    m.on_mode(ModeStatus(2.5, "AUTO.LOITER", True))
    stream(m, 2.0, 3.0)
    assert [e.name for e in m.on_mode(ModeStatus(3.0, OFF, True))] == ["engaged"]


def test_local_frame_switch_sends_commands_unchanged() -> None:
    m = machine(setpoint_frame="local")
    ready(m)
    engage(m)
    m.on_guidance(Setpoint(2.1, 1.0, 2.0, -0.5, 0.3), time_s=2.1)
    sp, _ = m.tick(time_s=2.15)
    assert sp is not None
    assert sp.down_m == -0.5


def _command(t: float, n: float, e: float, d: float, yaw: float, climb: float) -> Command:
    return Command(t, 0.3, climb, Setpoint(t, n, e, d, yaw), terms={"period_s": 1.0})


def test_reprojection_keeps_the_decided_heading_and_lead_from_the_current_pose() -> None:
    m = machine(reproject_setpoint=True)
    ready(m)
    engage(m)  # origin at (0, 0, -2)
    # Decided at the pose (0, 0, -2) yaw 0: 1 m ahead along yaw 0.2, the height 0.5 m up.
    m.on_guidance(_command(2.1, math.cos(0.2), math.sin(0.2), -0.5, 0.2, 0.5), time_s=2.1)
    m.on_pose(pose(2.5, n=0.6, yaw=0.1))
    sp, _ = m.tick(time_s=2.5)
    assert sp is not None
    assert sp.kind == "guidance"
    assert sp.north_m == pytest.approx(0.6 + math.cos(0.2))  # lead 1 m from the current pose
    assert sp.east_m == pytest.approx(math.sin(0.2))
    assert sp.yaw_rad == pytest.approx(0.2)  # the decided heading, not pose yaw + offset
    assert sp.down_m == pytest.approx(-2.5)  # current height + climb x period, at the cap


def test_reprojection_does_not_drift_over_many_ticks() -> None:
    # The vehicle follows each re-projected setpoint; heading and height must stay at the
    # decision (yaw 0.4 rad, 0.5 m above the engage pose), however many ticks go by.
    m = machine(reproject_setpoint=True, stale_setpoint_s=10.0)
    ready(m)
    engage(m)
    m.on_guidance(_command(2.0, math.cos(0.4), math.sin(0.4), -0.5, 0.4, 0.5), time_s=2.0)
    n, e, d, yaw = 0.0, 0.0, -2.0, 0.0
    yaws, downs = [], []
    for k in range(1, 181):  # 9 s at 20 Hz, the cell stays fresh
        t = 2.0 + 0.05 * k
        m.on_pose(pose(t, n=n, e=e, d=d, yaw=yaw))
        sp, _ = m.tick(time_s=t)
        assert sp is not None
        assert sp.kind == "guidance"
        yaws.append(sp.yaw_rad)
        downs.append(sp.down_m)
        # A vehicle that moves a fifth of the way to each target per tick.
        n += 0.2 * (sp.north_m - n)
        e += 0.2 * (sp.east_m - e)
        d += 0.2 * (sp.down_m - d)
        yaw += 0.2 * (sp.yaw_rad - yaw)
    assert max(abs(y - 0.4) for y in yaws) < 1e-9
    assert min(downs) >= -2.5 - 1e-9  # never above the decided height
    assert d == pytest.approx(-2.5, abs=0.01)
    assert yaw == pytest.approx(0.4, abs=0.01)
    assert math.atan2(e, n) == pytest.approx(0.4, abs=1e-6)  # flew along the decided heading


def test_reprojection_with_configured_lookahead_and_cruise() -> None:
    m = machine(reproject_setpoint=True, reproject_lookahead_s=0.5, reproject_cruise_speed_m_s=2.0)
    ready(m)
    engage(m)
    m.on_guidance(_command(2.1, 0.0, 5.0, 0.0, math.pi / 2, 0.0), time_s=2.1)
    m.on_pose(pose(2.3, n=0.2, e=0.3))
    sp, _ = m.tick(time_s=2.3)
    assert sp is not None
    assert sp.north_m == pytest.approx(0.2)
    assert sp.east_m == pytest.approx(0.3 + 1.0)  # 2 m/s x 0.5 s along east
    assert sp.down_m == pytest.approx(-2.0)  # zero climb: the decided height


def test_reprojection_leads_against_the_sideslip_of_the_latest_flow_samples() -> None:
    m = machine(reproject_setpoint=True)
    ready(m)
    engage(m)  # origin at (0, 0, -2)
    terms = {"period_s": 1.0, "lead_cross_gain": 2.0, "lead_max_m": 1.0, "lead_flow_sideslip": 1.0}
    c = Command(2.1, 0.0, 0.0, Setpoint(2.1, 1.0, 0.0, -0.0, 0.0), terms=terms)
    m.on_guidance(c, time_s=2.1)
    # The flow says the vehicle goes 0.2 rad right of its heading at the reported speed.
    moving = replace(pose(2.6, n=0.5), vn_m_s=1.0)
    m.on_pose(moving)
    plain, _ = m.tick(time_s=2.6)
    m.on_flow_sample(replace(flow_sample(2.55), foe_sideslip_rad=0.2))
    led, _ = m.tick(time_s=2.6)
    assert plain is not None
    assert led is not None
    assert plain.east_m == pytest.approx(0.0)  # the estimate's velocity has no drift
    assert led.east_m == pytest.approx(-2.0 * math.tan(0.2))  # the lead opposes the flow's
    assert led.north_m == pytest.approx(plain.north_m)
    # Samples older than the command's window (0.5 s default) lead no more.
    m.on_pose(replace(pose(3.2, n=1.1), vn_m_s=1.0))
    late, _ = m.tick(time_s=3.2)
    assert late is not None
    assert late.east_m == pytest.approx(0.0)


def test_stale_cell_and_hold_turn_into_a_frozen_hold() -> None:
    m = machine(stale_setpoint_s=1.0)
    ready(m)
    engage(m)
    m.on_guidance(Setpoint(2.0, 3.0, 0.0, 0.0, 0.0), time_s=2.0)
    stream(m, 2.05, 2.9, n=0.5)
    sp, _ = m.tick(time_s=2.95)
    assert sp is not None
    assert sp.kind == "guidance"
    m.on_pose(pose(3.1, n=0.7))
    sp, events = m.tick(time_s=3.1)
    assert sp is not None
    assert sp.kind == "hold"
    assert sp.north_m == 0.7
    assert "guidance_stale" in [e.name for e in events]
    m.on_pose(pose(3.2, n=0.8))  # drifts on: the hold point stays where the hold began
    sp, _ = m.tick(time_s=3.2)
    assert sp is not None
    assert sp.north_m == 0.7
    m.on_guidance(Hold(3.3, "no texture"), time_s=3.3)
    sp, _ = m.tick(time_s=3.3)
    assert sp is not None
    assert sp.kind == "hold"


def test_takeover_stops_guidance_and_holds_here() -> None:
    m = machine(hold_leash_m=0.3)
    ready(m)
    engage(m)
    m.on_guidance(Setpoint(2.0, 3.0, 0.0, 0.0, 0.0), time_s=2.0)
    events = m.on_mode(ModeStatus(2.2, "POSCTL", True))
    assert [e.name for e in events] == ["takeover"]
    # Hold-here starts where the vehicle is, stays there within the leash (0.3 m), and
    # moves to the vehicle beyond it.
    for t, n, held in ((2.25, 0.4, 0.4), (2.3, 0.5, 0.4), (2.35, 0.7, 0.4), (2.4, 0.75, 0.75)):
        m.on_pose(pose(t, n=n))
        sp, _ = m.tick(time_s=t)
        assert sp is not None
        assert sp.kind == "hold"
        assert sp.north_m == held
        assert sp.time_s == t


def _hold_norths(m: EngageMachine, norths: list[float], *, t0: float = 2.0) -> list[float]:
    """The hold-here north sent for each pose in ``norths`` (one per 20 Hz tick)."""
    out = []
    for k, n in enumerate(norths):
        t = t0 + 0.05 * (k + 1)
        m.on_pose(pose(t, n=n))
        sp, _ = m.tick(time_s=t)
        assert sp is not None
        assert sp.kind == "hold"
        out.append(sp.north_m)
    return out


def test_hold_here_before_the_switch_does_not_chase_a_drifting_vehicle() -> None:
    # PX4 switches to OFFBOARD before ofpilot hears of it: the target it then flies to must
    # not move with a vehicle that drifts at 0.4 m/s.
    drift = [0.02 * k for k in range(1, 21)]  # 1 s at 0.4 m/s
    leashed = _hold_norths(machine(hold_leash_m=0.3), drift)
    assert max(abs(h - n) for h, n in zip(leashed, drift, strict=True)) <= 0.3 + 1e-9
    assert len(set(leashed)) <= 3  # re-anchored at most twice in 0.4 m
    following = _hold_norths(machine(hold_leash_m=0.0), drift)
    assert following == drift


def test_a_hovering_vehicle_is_held_where_it_is_at_an_unheard_switch() -> None:
    # A hover wandering +-0.15 m over 2 s (PX4 SIH's): wherever it is when PX4 takes
    # OFFBOARD unheard, the point it then flies to is within the default leash of it (the
    # 0.3 m leash left it 0.12 m away at the median, 0.25 m at p90, measured on SIH).
    rng = np.random.default_rng(7)
    wander = list(0.15 * np.sin(np.linspace(0.0, 2.0 * np.pi, 40)) + rng.normal(0, 0.01, 40))
    m = machine()
    ready(m)
    held = _hold_norths(m, wander)
    gaps = [abs(h - n) for h, n in zip(held, wander, strict=True)]
    assert max(gaps) <= EngageSettings(offboard_mode=OFF).hold_leash_m + 1e-9
    assert EngageSettings(offboard_mode=OFF).hold_leash_m == LinkConfig().hold_leash_m == 0.05
    assert len(set(held)) < len(held), "a still point between re-anchors, not one per tick"
    wide_m = machine(hold_leash_m=0.3)
    ready(wide_m)
    wide = _hold_norths(wide_m, wander)
    assert max(abs(h - n) for h, n in zip(wide, wander, strict=True)) > 0.1


def test_the_default_leash_follows_a_drifting_vehicle_closely() -> None:
    # The short leash's trade-off: a vehicle drifting at 0.4 m/s when PX4 takes OFFBOARD
    # unheard is held where it is then (it brakes there), not pulled back up to a leash.
    drift = [0.02 * k for k in range(1, 21)]  # 1 s at 0.4 m/s
    m = machine()
    ready(m)
    held = _hold_norths(m, drift)
    assert max(n - h for h, n in zip(held, drift, strict=True)) <= 0.05 + 1e-9
    assert held[-1] > 0.3, "the point moved on with the vehicle"
    assert len(set(held)) > 5


def test_hold_here_leash_covers_heading_and_height() -> None:
    m = machine(hold_leash_m=0.3)
    ready(m)
    m.on_pose(pose(2.05, n=1.0, d=-2.0, yaw=0.0))
    first, _ = m.tick(time_s=2.05)
    m.on_pose(pose(2.1, n=1.0, d=-2.25, yaw=0.15))  # inside both halves of the leash
    sp, _ = m.tick(time_s=2.1)
    assert first is not None
    assert sp is not None
    assert (sp.down_m, sp.yaw_rad) == (first.down_m, first.yaw_rad) == (-2.0, 0.0)
    m.on_pose(pose(2.15, n=1.0, d=-2.25, yaw=0.25))  # turned beyond 0.2 rad
    sp, _ = m.tick(time_s=2.15)
    assert sp is not None
    assert (sp.down_m, sp.yaw_rad) == (-2.25, 0.25)
    m.on_pose(pose(2.2, n=1.0, d=-2.6, yaw=0.25))  # climbed 0.35 m
    sp, _ = m.tick(time_s=2.2)
    assert sp is not None
    assert sp.down_m == -2.6


def test_engage_after_the_leash_starts_from_the_pose_not_the_hold_point() -> None:
    m = machine()
    ready(m)
    _hold_norths(m, [0.1, 0.2, 0.3])
    m.on_pose(pose(2.2, n=0.35))
    engage(m, t=2.2)
    assert m.origin is not None
    assert m.origin.north_m == 0.35


def test_takeover_without_hold_switch_sends_nothing() -> None:
    m = machine(hold_after_takeover=False)
    ready(m)
    engage(m)
    m.on_mode(ModeStatus(2.2, "POSCTL", True))
    assert m.tick(time_s=2.25)[0] is None


def test_disarm_while_engaged_disengages() -> None:
    m = machine()
    ready(m)
    engage(m)
    assert [e.name for e in m.on_mode(ModeStatus(2.5, OFF, False))] == ["disarmed"]
    assert not m.engaged


@pytest.mark.parametrize("fault", ["stale", "nan", "link"])
def test_faults_latch_hold_until_a_fresh_engage(fault: str) -> None:
    m = machine()
    ready(m)
    engage(m)
    m.on_guidance(Setpoint(2.0, 3.0, 0.0, 0.0, 0.0), time_s=2.0)
    if fault == "stale":
        events = m.tick(time_s=2.0 + 0.6)[1]
    elif fault == "nan":
        events = m.on_pose(replace_nan(pose(2.1)))
    else:
        events = m.on_link(time_s=2.1, connected=False)
    assert [e.name for e in events] == ["fault"]
    assert m.state == "faulted"
    sp, _ = m.tick(time_s=2.7)
    assert sp is not None
    assert sp.kind == "hold"
    assert sp.north_m == 0.0
    # The fault clears; the vehicle is still in OFFBOARD, yet guidance does not resume...
    m.on_link(time_s=3.0, connected=True)
    stream(m, 3.0, 5.0)
    m.on_guidance(Setpoint(5.0, 3.0, 0.0, 0.0, 0.0), time_s=5.0)
    sp, _ = m.tick(time_s=5.0)
    assert sp is not None
    assert sp.kind == "hold"
    # ...until the operator switches out and back in.
    m.on_mode(ModeStatus(5.1, "POSCTL", True))
    assert [e.name for e in m.on_mode(ModeStatus(5.2, OFF, True))] == ["engaged"]


def test_a_late_pose_with_input_waiting_holds_and_latches_no_fault() -> None:
    # A busy machine, or a garbage burst ahead of the poses: the latest pose parsed is old
    # while bytes from the autopilot wait to be parsed. That is late input, not stale
    # telemetry: hold while it lasts, guide on once the fresh poses are in.
    m = machine()
    ready(m)
    engage(m)
    m.on_guidance(Setpoint(2.0, 3.0, 0.0, 0.0, 0.0), time_s=2.0)
    assert m.tick(time_s=2.05)[0].kind == "guidance"  # type: ignore[union-attr]
    sp, events = m.tick(time_s=2.0 + 0.6, input_pending=True)
    assert [e.name for e in events] == ["telemetry_late"]
    assert sp is not None
    assert sp.kind == "hold"
    assert sp.north_m == 0.0  # where the last pose put the vehicle, not the target
    sp, events = m.tick(time_s=3.5, input_pending=True)
    assert (events, sp.kind if sp else None) == ([], "hold")
    assert m.engaged
    assert not m.faults
    m.on_pose(pose(3.45))  # the backlog parsed: a fresh pose
    m.on_guidance(Setpoint(3.5, 3.0, 0.0, 0.0, 0.0), time_s=3.5)
    sp, events = m.tick(time_s=3.5)
    assert [e.name for e in events] == ["telemetry_caught_up"]
    assert sp is not None
    assert sp.kind == "guidance"
    assert sp.north_m == pytest.approx(3.0)


def test_an_old_pose_with_nothing_waiting_is_stale() -> None:
    m = machine()
    ready(m)
    engage(m)
    assert [e.name for e in m.tick(time_s=2.6, input_pending=True)[1]] == ["telemetry_late"]
    # Parsed up: still no fresh pose, so none came -- stale after all.
    events = m.tick(time_s=2.65, input_pending=False)[1]
    assert [e.name for e in events] == ["fault"]
    assert events[0].detail["reason"] == "telemetry_stale"
    assert m.state == "faulted"
    m.on_pose(pose(2.7))
    assert m.tick(time_s=2.7)[0].kind == "hold"  # type: ignore[union-attr]
    assert m.state == "faulted"  # latched


def test_a_pose_late_beyond_the_limit_is_stale_whatever_waits() -> None:
    # A flood the parser never catches up with must not put the fault off for ever.
    m = machine(telemetry_late_max_s=1.0)
    ready(m)
    engage(m)
    assert [e.name for e in m.tick(time_s=2.6, input_pending=True)[1]] == ["telemetry_late"]
    assert m.tick(time_s=2.9, input_pending=True)[1] == []
    events = m.tick(time_s=3.05, input_pending=True)[1]
    assert [(e.name, e.detail.get("reason")) for e in events] == [("fault", "telemetry_stale")]
    assert m.state == "faulted"


def replace_nan(p: VehicleState) -> VehicleState:
    return VehicleState(p.time_s, math.nan, p.east_m, p.down_m, 0, 0, 0, 0, 0, p.yaw_rad)


def test_nan_pose_is_not_kept_and_final_hold_uses_last_finite_pose() -> None:
    m = machine()
    ready(m)
    m.on_pose(replace_nan(pose(2.1)))
    assert m.pose is not None
    assert math.isfinite(m.pose.north_m)
    final = m.final_hold(time_s=2.2)
    assert final is not None
    assert final.kind == "hold"
    assert math.isfinite(final.north_m)


def test_no_pose_no_setpoint() -> None:
    m = machine()
    assert m.tick(time_s=0.0)[0] is None
    assert m.final_hold(time_s=0.0) is None


def test_non_finite_guidance_is_held_not_sent() -> None:
    m = machine()
    ready(m)
    engage(m)
    m.on_guidance(Setpoint(2.1, math.nan, 0.0, 0.0, 0.0), time_s=2.1)
    sp, events = m.tick(time_s=2.15)
    assert sp is not None
    assert sp.kind == "hold"
    assert math.isfinite(sp.north_m)
    assert [e.name for e in events] == ["guidance_nonfinite"]
    assert m.tick(time_s=2.2)[1] == []  # reported once
    m.on_guidance(Setpoint(2.3, 1.0, 0.0, 0.0, 0.0), time_s=2.3)
    sp, _ = m.tick(time_s=2.35)
    assert sp is not None
    assert sp.kind == "guidance"


def test_a_jump_of_the_estimate_ends_the_engage_and_holds_at_the_new_pose() -> None:
    # PX4's estimate jumped by thousands of km once (a new origin). Nothing a vehicle can fly:
    # guidance stops, hold-here goes to the new pose, and only a fresh engage resumes.
    m = machine()
    ready(m)
    engage(m)
    m.on_guidance(Setpoint(2.05, 1.0, 0.0, 0.0, 0.0), time_s=2.05)
    assert m.tick(time_s=2.05)[0].kind == "guidance"  # type: ignore[union-attr]
    events = m.on_pose(pose(2.1, n=5.227e6))
    assert [e.name for e in events] == ["fault"]
    assert events[0].detail["reason"] == "pose_jump"
    assert events[0].detail["jump_m"] == pytest.approx(5.227e6)
    assert m.state == "faulted"
    sp, _ = m.tick(time_s=2.1)
    assert sp is not None
    assert sp.kind == "hold"
    assert sp.north_m == pytest.approx(5.227e6)
    # The next pose follows on from the new one: the fault is over, the engage stays ended.
    events = m.on_pose(pose(2.15, n=5.227e6 + 0.05))
    assert [e.name for e in events] == ["fault_cleared"]
    m.on_guidance(Setpoint(2.2, 1.0, 0.0, 0.0, 0.0), time_s=2.2)
    sp, _ = m.tick(time_s=2.2)
    assert sp is not None
    assert sp.kind == "hold"
    assert not m.engaged


@pytest.mark.parametrize(
    ("dt_s", "moved_m", "limit_m", "jump"),
    [
        (0.05, 3.5, 2.0, True),  # 3.5 m in one report: more than 2 m + 20 m/s x 0.05 s
        (0.05, 1.5, 2.0, False),  # within the distance
        (1.0, 15.0, 2.0, False),  # after a telemetry gap, within 20 m/s x 1 s + 2 m
        (1.0, 25.0, 2.0, True),
        (0.05, 1000.0, 0.0, False),  # switched off
    ],
)
def test_what_counts_as_a_jump_of_the_estimate(
    dt_s: float, moved_m: float, limit_m: float, jump: bool
) -> None:
    m = machine(pose_jump_m=limit_m)
    ready(m)
    engage(m)
    events = m.on_pose(pose(2.0 + dt_s, e=moved_m))
    assert ("fault" in [e.name for e in events]) is jump
    assert m.engaged is not jump
