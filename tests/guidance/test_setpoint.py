"""Eqs 30-31 and the streamer's re-projection of a command at the current pose."""

from __future__ import annotations

import dataclasses
import math

import pytest

from ofpilot.guidance import (
    Guidance,
    GuidanceConfig,
    guidance_setpoint,
    project_setpoint,
    reproject_command,
)
from ofpilot.messages import Command, Setpoint
from tests.guidance.helpers import avoidance_only, samples, state


def test_eq30_31_one_period_ahead() -> None:
    v = state(3.0, north=2.0, east=1.0, down=-1.5, yaw=0.5)
    sp = guidance_setpoint(
        vehicle=v,
        yaw_rate_rad_s=0.2,
        climb_rate_m_s=0.3,
        t_s=3.0,
        period_s=2.0,
        cruise_speed_m_s=1.5,
    )
    heading = 0.5 + 0.2 * 2.0
    assert sp.yaw_rad == pytest.approx(heading)
    assert sp.north_m == pytest.approx(2.0 + 3.0 * math.cos(heading))
    assert sp.east_m == pytest.approx(1.0 + 3.0 * math.sin(heading))
    assert sp.down_m == pytest.approx(-1.5 - 0.6)
    assert sp.time_s == 3.0
    assert sp.kind == "guidance"


def test_setpoint_yaw_is_wrapped() -> None:
    v = state(yaw=math.pi - 0.1)
    sp = guidance_setpoint(
        vehicle=v,
        yaw_rate_rad_s=0.5,
        climb_rate_m_s=0.0,
        t_s=1.0,
        period_s=1.0,
        cruise_speed_m_s=1.0,
    )
    assert sp.yaw_rad == pytest.approx(-math.pi + 0.4)


def a_command(climb_m_s: float) -> Command:
    m_down, m_up = (0.3 + climb_m_s, 0.3) if climb_m_s >= 0 else (0.3, 0.3 - climb_m_s)
    # the lead: test_frontal_switches; the track holds: test_track_ramp_lead (these tests are
    # of the height from the current one, capped at the decided height)
    lead_off = {
        "lead_cross_gain": 0.0,
        "lead_along_gain": 0.0,
        "track_hold": False,
        "vertical_track_hold": False,
    }
    c = Guidance(avoidance_only(k_p_ud=1.0, **lead_off), []).step(
        t_s=1.0,
        samples=samples(1.0, m_left=0.5, m_right=0.3, m_down=m_down, m_up=m_up),
        vehicle=state(1.0, down=-1.5),
    )
    assert isinstance(c, Command)
    return c


def test_projection_keeps_heading_and_steps_along_it_from_the_current_pose() -> None:
    c = a_command(0.2)
    now = state(1.4, north=0.5, east=0.1, down=-1.55, yaw=0.05)
    sp = project_setpoint(c, now, t_s=1.4, lookahead_s=1.0, cruise_speed_m_s=1.0)
    assert sp.yaw_rad == c.setpoint.yaw_rad
    assert sp.north_m == pytest.approx(0.5 + math.cos(c.setpoint.yaw_rad))
    assert sp.east_m == pytest.approx(0.1 + math.sin(c.setpoint.yaw_rad))
    assert sp.time_s == 1.4
    assert sp.kind == "guidance"


def test_projection_climbs_at_the_rate_but_not_past_the_decided_height() -> None:
    c = a_command(0.2)
    assert c.climb_rate_m_s == pytest.approx(0.2)
    decided = c.setpoint.down_m  # -1.7
    early = project_setpoint(
        c, state(1.1, down=-1.5), t_s=1.1, lookahead_s=0.5, cruise_speed_m_s=1.0
    )
    assert early.down_m == pytest.approx(-1.6)
    late = project_setpoint(
        c, state(1.9, down=-1.65), t_s=1.9, lookahead_s=1.0, cruise_speed_m_s=1.0
    )
    assert late.down_m == pytest.approx(decided)


def test_projection_descends_not_past_the_decided_height() -> None:
    c = a_command(-0.2)
    assert c.climb_rate_m_s == pytest.approx(-0.2)
    sp = project_setpoint(c, state(1.9, down=-1.4), t_s=1.9, lookahead_s=1.0, cruise_speed_m_s=1.0)
    assert sp.down_m == pytest.approx(c.setpoint.down_m)


def test_projection_with_no_climb_holds_the_decided_height() -> None:
    c = a_command(0.0)
    sp = project_setpoint(c, state(1.5, down=-1.3), t_s=1.5, lookahead_s=1.0, cruise_speed_m_s=1.0)
    assert sp.down_m == pytest.approx(-1.5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lookahead_s": 0.0}, "lookahead_s"),
        ({"lookahead_s": math.nan}, "lookahead_s"),
        ({"cruise_speed_m_s": -1.0}, "cruise_speed_m_s"),
        ({"t_s": math.inf}, "t_s"),
    ],
)
def test_projection_rejects_bad_numbers(kwargs: dict[str, float], match: str) -> None:
    args = {"t_s": 1.0, "lookahead_s": 1.0, "cruise_speed_m_s": 1.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        project_setpoint(a_command(0.0), state(), **args)


def test_projection_rejects_a_non_finite_vehicle_state() -> None:
    with pytest.raises(ValueError, match="vehicle"):
        project_setpoint(
            a_command(0.0),
            dataclasses.replace(state(), east_m=math.nan),
            t_s=1.0,
            lookahead_s=1.0,
            cruise_speed_m_s=1.0,
        )


def test_reprojection_takes_the_lookahead_and_cruise_from_the_command() -> None:
    # A command 2 m ahead of the pose it was written from, decided for a 0.5 s period: a
    # 4 m/s cruise; the next point is 4 m/s x 0.5 s ahead of where the vehicle is now.
    c = Command(1.0, 0.0, 0.0, Setpoint(1.0, 2.0, 0.0, -1.5, 0.0), terms={"period_s": 0.5})
    written, now = state(1.0), state(1.2, north=0.5)
    kw = {"written_at": written, "t_s": 1.2, "sideslip_rad": None}
    sp = reproject_command(c, now, lookahead_s=None, cruise_speed_m_s=None, **kw)
    assert sp.north_m == pytest.approx(now.north_m + 2.0)
    assert sp.time_s == 1.2
    set_ = reproject_command(c, now, lookahead_s=1.0, cruise_speed_m_s=1.5, **kw)
    assert set_.north_m == pytest.approx(now.north_m + 1.5)


def test_reprojection_flies_the_ticks_decided_speed_as_the_simulator_does() -> None:
    """A tick's setpoint also carries its sideways centring step: its distance over the period
    is not the decided speed. The daemon re-projects at ``speed_cmd_m_s``, as ``sim`` does."""
    terms = {"period_s": 1.0, "speed_cmd_m_s": 0.9}
    c = Command(1.0, 0.0, 0.0, Setpoint(1.0, 0.9, 0.4, -1.5, 0.0), terms=terms)  # 0.4 m step
    now = state(1.2, north=0.2)
    kw = {"written_at": state(1.0), "t_s": 1.2, "sideslip_rad": None, "lookahead_s": None}
    sp = reproject_command(c, now, cruise_speed_m_s=None, **kw)
    ref = project_setpoint(c, now, t_s=1.2, lookahead_s=1.0, cruise_speed_m_s=0.9)
    assert (sp.north_m, sp.east_m) == pytest.approx((ref.north_m, ref.east_m))
    assert sp.north_m == pytest.approx(now.north_m + 0.9)


@pytest.mark.parametrize(
    "missing", ["period", "pose_at_write", "pose_now", "non_finite_pose"], ids=str
)
def test_reprojection_without_what_it_needs_sends_the_command_unchanged(missing: str) -> None:
    c = a_command(0.0)
    if missing == "period":
        c = dataclasses.replace(c, terms={})
    if missing == "pose_at_write":  # needed only by a command without its decided speed
        c = dataclasses.replace(c, terms={k: v for k, v in c.terms.items() if k != "speed_cmd_m_s"})
    now = state(1.2, north=0.3)
    if missing == "non_finite_pose":
        now = dataclasses.replace(now, east_m=math.nan)
    sp = reproject_command(
        c,
        None if missing == "pose_now" else now,
        written_at=None if missing == "pose_at_write" else state(1.0),
        t_s=1.2,
        lookahead_s=None,
        cruise_speed_m_s=None,
        sideslip_rad=None,
    )
    assert sp is c.setpoint


def test_command_setpoint_uses_the_config_period_and_cruise_speed() -> None:
    cfg = GuidanceConfig(rate_hz=2.0, cruise_speed_m_s=1.6, start_ramp_s=0.0, frontal_slowdown=0)
    c = Guidance(cfg, []).step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0))
    assert isinstance(c, Command)
    assert math.hypot(c.setpoint.north_m, c.setpoint.east_m) == pytest.approx(0.8)
    assert c.terms["period_s"] == 0.5


# -- guidance.setpoint_anchor = "path" -------------------------------------------------------


def test_path_anchor_starts_the_next_setpoint_from_the_previous_one_within_the_leash() -> None:
    from ofpilot.guidance.setpoint import path_anchor
    from ofpilot.messages import Setpoint

    prev = Setpoint(1.0, 5.0, 0.0, -1.5, 0.0)
    near = state(2.0, north=4.2, east=0.3)  # 0.85 m behind and beside it: the hold error
    far = state(2.0, north=1.0, east=0.0)
    assert path_anchor(prev, near, leash_m=2.5) is prev
    assert path_anchor(prev, far, leash_m=2.5) is None
    assert path_anchor(None, near, leash_m=2.5) is None
    sp = guidance_setpoint(
        vehicle=near,
        yaw_rate_rad_s=0.0,
        climb_rate_m_s=0.0,
        t_s=2.0,
        period_s=1.0,
        cruise_speed_m_s=1.0,
        anchor=prev,
    )
    # One step along the heading from the previous setpoint, not from the pose: the 0.3 m the
    # vehicle is off to the side does not move the path.
    assert (sp.north_m, sp.east_m) == pytest.approx((6.0, 0.0))


def test_a_vehicle_off_the_path_is_steered_back_and_not_followed() -> None:
    # Two ticks on the same straight samples: with the path anchor the second setpoint stays
    # on the first's line although the vehicle drifted 0.4 m east; with the pose anchor the
    # line moves east with it.
    def second_setpoint_east(anchor: str) -> float:
        g = Guidance(avoidance_only(setpoint_anchor=anchor), [])
        g.step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0))
        out = g.step(t_s=2.0, samples=samples(2.0), vehicle=state(2.0, north=1.0, east=0.4))
        assert isinstance(out, Command)
        return out.setpoint.east_m

    assert second_setpoint_east("path") == pytest.approx(0.0, abs=1e-3)
    assert second_setpoint_east("pose") == pytest.approx(0.4, abs=1e-3)
    # The track anchor takes track_pull (0.3) of the drift out and keeps the rest.
    assert second_setpoint_east("track") == pytest.approx(0.4 * 0.7, abs=1e-3)


# -- guidance.setpoint_anchor = "track" ------------------------------------------------------


def test_track_anchor_moves_the_pose_back_across_the_previous_track_only() -> None:
    from ofpilot.guidance.setpoint import track_anchor

    heading = math.radians(30.0)
    prev = Setpoint(1.0, 5.0, 1.0, -1.5, heading)
    along, across = -0.6, 0.5  # 0.6 m short of the previous setpoint, 0.5 m to its right
    v = state(
        2.0,
        north=5.0 + along * math.cos(heading) - across * math.sin(heading),
        east=1.0 + along * math.sin(heading) + across * math.cos(heading),
        down=-1.7,
    )
    a = track_anchor(prev, v, pull=0.4, leash_m=2.5)
    assert a is not None
    # 0.4 of the 0.5 m across is taken out; along the track and in height it is the pose.
    assert a.north_m == pytest.approx(v.north_m + 0.2 * math.sin(heading))
    assert a.east_m == pytest.approx(v.east_m - 0.2 * math.cos(heading))
    assert a.down_m == -1.7
    assert track_anchor(prev, v, pull=0.0, leash_m=2.5) == dataclasses.replace(
        prev, north_m=v.north_m, east_m=v.east_m, down_m=v.down_m
    )
    # Beyond the leash, or without a previous setpoint: start from the pose.
    assert track_anchor(prev, state(2.0, north=1.0, east=1.0), pull=0.4, leash_m=2.5) is None
    assert track_anchor(None, v, pull=0.4, leash_m=2.5) is None


# -- guidance.heading_leash_rad --------------------------------------------------------------


def test_heading_turns_from_the_previous_decided_heading_while_the_yaw_lags_within_the_leash() -> (
    None
):
    # Two ticks asking for the same right turn (more flow on the left). The vehicle's yaw lags:
    # at the second tick it has turned 0.1 rad of the first tick's step. With the heading leash
    # the second heading is the first decided one plus a step; without it (the paper) the lag
    # is lost, the step is taken from the measured yaw; beyond the leash, from the measured yaw.
    def headings(leash_rad: float, lag_yaw: float) -> tuple[float, float, float]:
        g = Guidance(avoidance_only(heading_leash_rad=leash_rad), [])
        flows = {"m_left": 0.5, "m_right": 0.3}
        first = g.step(t_s=1.0, samples=samples(1.0, **flows), vehicle=state(1.0))
        second = g.step(
            t_s=2.0, samples=samples(2.0, **flows), vehicle=state(2.0, north=1.0, yaw=lag_yaw)
        )
        assert isinstance(first, Command)
        assert isinstance(second, Command)
        assert second.yaw_rate_rad_s == pytest.approx(first.yaw_rate_rad_s)
        return first.setpoint.yaw_rad, second.setpoint.yaw_rad, second.yaw_rate_rad_s

    h1, h2, rate = headings(0.6, lag_yaw=0.1)
    assert h1 > 0.2  # a right turn of more than the lagging 0.1 rad
    assert h2 == pytest.approx(h1 + rate)
    _, h2_paper, _ = headings(0.0, lag_yaw=0.1)
    assert h2_paper == pytest.approx(0.1 + rate)
    _, h2_far, _ = headings(0.05, lag_yaw=0.1)  # the lag exceeds this leash
    assert h2_far == pytest.approx(0.1 + rate)
