"""What keeps an autopilot with a drifting velocity estimate on the decided path: the track
hold of re-projected setpoints, the limited lead (its sideways velocity from the flow's own
FOE), and the speed ramp from rest."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from ofpilot.guidance import FlowSideslip, Guidance, project_setpoint
from ofpilot.guidance.setpoint import sideslip_velocity_ned, velocity_lead_m
from ofpilot.messages import Command, FlowSample, Hold
from tests.guidance.helpers import avoidance_only, sample, samples, state


def command(result: Command | Hold) -> Command:
    assert isinstance(result, Command), f"expected a Command, got {result!r}"
    return result


def tick(**overrides: object) -> Command:
    cfg = avoidance_only(**{"lead_cross_gain": 0.0, "lead_along_gain": 0.0, **overrides})
    return command(Guidance(cfg, []).step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0)))


@pytest.mark.parametrize("hold", [False, True])
def test_track_hold_keeps_the_point_on_the_ticks_line_whatever_the_drift(hold: bool) -> None:
    c = tick(track_hold=hold, start_ramp_s=0.0)
    assert c.terms["track_hold"] == (1.0 if hold else 0.0)
    yaw = c.setpoint.yaw_rad
    # 0.5 s on, the vehicle has drifted 0.4 m to the right of the track.
    drifted = replace(
        state(1.5, north=0.5 * math.cos(yaw), east=0.5 * math.sin(yaw), yaw=yaw),
        north_m=0.5 * math.cos(yaw) - 0.4 * math.sin(yaw),
        east_m=0.5 * math.sin(yaw) + 0.4 * math.cos(yaw),
    )
    sp = project_setpoint(c, drifted, t_s=1.5, lookahead_s=1.0, cruise_speed_m_s=1.0)
    # Across the heading, from the tick's point: 0 on the track, the drift without the hold.
    cross = -(sp.north_m - c.setpoint.north_m) * math.sin(yaw) + (
        sp.east_m - c.setpoint.east_m
    ) * math.cos(yaw)
    along = (sp.north_m - drifted.north_m) * math.cos(yaw) + (
        sp.east_m - drifted.east_m
    ) * math.sin(yaw)
    assert cross == pytest.approx(0.0 if hold else 0.4, abs=1e-9)
    assert along == pytest.approx(1.0, abs=1e-9)  # the step ahead of the vehicle either way


def test_lead_is_limited_in_length_and_keeps_its_direction() -> None:
    def lead(**limit: float) -> tuple[float, float]:
        return velocity_lead_m(
            heading_cos=1.0,
            heading_sin=0.0,
            vn_m_s=0.0,
            ve_m_s=0.3,
            speed_m_s=1.0,
            lookahead_s=1.0,
            cross_gain=3.0,
            along_gain=2.0,
            **limit,
        )

    free, limited = lead(), lead(max_m=0.5)
    assert free == pytest.approx((2.0, -0.9))  # from rest: 2 m ahead, 0.9 m against the drift
    assert math.hypot(*limited) == pytest.approx(0.5)
    assert limited[0] / limited[1] == pytest.approx(free[0] / free[1])


def test_projection_applies_the_commands_lead_limit() -> None:
    c = tick(lead_along_gain=2.0, lead_max_m=0.5, start_ramp_s=0.0)
    at_rest = state(1.0, yaw=c.setpoint.yaw_rad, speed=0.0)
    sp = project_setpoint(c, at_rest, t_s=1.0, lookahead_s=1.0, cruise_speed_m_s=1.0)
    # The step (1 m) plus the lead, at most 0.5 m, not the 2 m the gain asks for from rest.
    assert math.hypot(sp.north_m, sp.east_m) == pytest.approx(1.5, abs=1e-9)


def test_speed_ramps_up_from_rest_and_again_after_a_hold() -> None:
    cfg = avoidance_only(lead_cross_gain=0.0, lead_along_gain=0.0, start_ramp_s=2.0)
    g = Guidance(cfg, [])
    speeds = []
    for t in (1.0, 2.0, 3.0):
        speeds.append(
            command(g.step(t_s=t, samples=samples(t), vehicle=state(t))).terms["speed_cmd_m_s"]
        )
    assert isinstance(g.step(t_s=4.0, samples=[], vehicle=state(4.0)), Hold)
    after = command(g.step(t_s=5.0, samples=samples(5.0), vehicle=state(5.0)))
    r = cfg.cruise_speed_m_s
    assert speeds == pytest.approx([0.5 * r, r, r])
    assert after.terms["speed_cmd_m_s"] == pytest.approx(0.5 * r)
    step = math.hypot(after.setpoint.north_m, after.setpoint.east_m)
    assert step == pytest.approx(0.5 * r * cfg.period_s, rel=1e-6)


def test_without_a_ramp_the_first_tick_asks_for_the_full_speed() -> None:
    c = tick(start_ramp_s=0.0)
    assert c.terms["speed_cmd_m_s"] == pytest.approx(avoidance_only().cruise_speed_m_s)


def slipping(t_s: float, sideslip_rad: float, *, valid: bool = True) -> FlowSample:
    return replace(sample(t_s, valid=valid), foe_sideslip_rad=sideslip_rad)


def test_flow_sideslip_is_the_mean_over_the_window_and_skips_what_has_none() -> None:
    s = FlowSideslip(keep_s=2.0)
    for t, b in ((9.0, 0.9), (9.6, 0.1), (9.8, 0.3)):
        s.add(slipping(t, b))
    s.add(slipping(9.9, math.nan))  # the flow pinned no FOE down
    s.add(slipping(9.95, 0.7, valid=False))  # an invalid sample is no measurement
    assert s.at(10.0, window_s=0.5) == pytest.approx(0.2)
    assert s.at(10.0, window_s=1.5) == pytest.approx((0.9 + 0.1 + 0.3) / 3)
    assert s.at(9.7, window_s=0.5) == pytest.approx(0.1)  # nothing from after the time asked
    assert s.at(11.0, window_s=0.5) is None  # none fresh: the reported velocity leads
    s.add(slipping(12.0, -0.2))  # keeps only keep_s of samples
    assert s.at(12.0, window_s=10.0) == pytest.approx(-0.2)
    with pytest.raises(ValueError, match="keep_s"):
        FlowSideslip(keep_s=0.0)


@pytest.mark.parametrize("switch", [True, False])
def test_the_lead_opposes_the_drift_the_flow_sees_that_the_estimate_misses(switch: bool) -> None:
    c = tick(lead_cross_gain=3.0, lead_max_m=0.5, lead_flow_sideslip=switch, start_ramp_s=0.0)
    assert c.terms["lead_flow_sideslip"] == (1.0 if switch else 0.0)
    yaw = c.setpoint.yaw_rad
    # The estimate says straight along the heading at 1 m/s; the flow's FOE says 0.1 rad right.
    here = state(1.5, north=0.5 * math.cos(yaw), east=0.5 * math.sin(yaw), yaw=yaw)
    flow = FlowSideslip()
    flow.add(slipping(1.45, 0.1))
    sp = project_setpoint(
        c, here, t_s=1.5, lookahead_s=1.0, cruise_speed_m_s=1.0,
        sideslip_rad=flow.for_command(c, 1.5),
    )  # fmt: skip
    plain = project_setpoint(c, here, t_s=1.5, lookahead_s=1.0, cruise_speed_m_s=1.0)
    cross = -(sp.north_m - plain.north_m) * math.sin(yaw) + (sp.east_m - plain.east_m) * math.cos(
        yaw
    )
    if switch:
        # 3 x (0 - tan(0.1) m/s) x 1 s, to the left: the other way from the drift.
        assert cross == pytest.approx(-3.0 * math.tan(0.1), abs=1e-6)
        assert flow.for_command(c, 1.5) == pytest.approx(0.1)
    else:
        assert cross == pytest.approx(0.0, abs=1e-12)
        assert flow.for_command(c, 1.5) is None


def test_the_flows_velocity_keeps_the_reported_forward_speed() -> None:
    v = state(1.0, yaw=math.pi / 2, speed=0.8)  # flying east at 0.8 m/s
    vn, ve = sideslip_velocity_ned(v, math.atan(0.25))
    assert ve == pytest.approx(0.8)  # along the heading: as reported
    assert vn == pytest.approx(-0.2)  # across it, to the right of east (south): 0.8 x 0.25


@pytest.mark.parametrize("hold", [True, False])
def test_the_vertical_track_hold_keeps_the_decided_height_whatever_the_estimate_says(
    hold: bool,
) -> None:
    c = tick(vertical_track_hold=hold, start_ramp_s=0.0)
    c = replace(c, climb_rate_m_s=0.3, setpoint=replace(c.setpoint, down_m=-1.8))
    assert c.terms["vertical_track_hold"] == (1.0 if hold else 0.0)
    # The estimate's height jumps 5 cm up and down between two streamed setpoints.
    downs = [
        project_setpoint(
            c, replace(state(1.5), down_m=d), t_s=1.5, lookahead_s=1.0, cruise_speed_m_s=1.0
        ).down_m
        for d in (-1.30, -1.35)
    ]
    if hold:
        assert downs == [pytest.approx(-1.8), pytest.approx(-1.8)]
    else:  # the current height plus 0.3 m of climb: the noise goes out with it
        assert downs == [pytest.approx(-1.6), pytest.approx(-1.65)]
