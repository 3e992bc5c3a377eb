"""Two switches beyond the paper: lateral centring (``guidance.k_center_m``) moves the setpoint
away from the side with more flow; ``guidance.eta_per_speed`` reads the EOF per unit of speed, so
a vehicle that slows still sees a wall as near as it is."""

from __future__ import annotations

import math

import pytest

from ofpilot.guidance import Guidance
from ofpilot.messages import Command, Hold
from tests.guidance.helpers import avoidance_only, samples, state


def command(result: Command | Hold) -> Command:
    assert isinstance(result, Command), f"expected a Command, got {result!r}"
    return result


def centring_step(k: float, m_left: float, m_right: float, *, yaw: float = 0.0) -> Command:
    cfg = avoidance_only(k_center_m=k, k_p_rl=0.0, max_center_step_m=0.5)
    g = Guidance(cfg, [])
    return command(
        g.step(
            t_s=1.0,
            samples=samples(1.0, m_left=m_left, m_right=m_right),
            vehicle=state(1.0, yaw=yaw),
        )
    )


def shift_m(k: float, m_left: float, m_right: float, *, yaw: float = 0.0) -> tuple[float, float]:
    """How far the setpoint moved against the same tick without centring: (to the right of
    the decided heading, along it), m."""
    on = centring_step(k, m_left, m_right, yaw=yaw)
    off = centring_step(0.0, m_left, m_right, yaw=yaw)
    assert on.setpoint.yaw_rad == pytest.approx(off.setpoint.yaw_rad)
    psi = on.setpoint.yaw_rad
    dn, de = on.setpoint.north_m - off.setpoint.north_m, on.setpoint.east_m - off.setpoint.east_m
    return -dn * math.sin(psi) + de * math.cos(psi), dn * math.cos(psi) + de * math.sin(psi)


def test_more_flow_on_the_left_moves_the_setpoint_right_by_the_flow_ratio() -> None:
    # (0.3 - 0.1) / (0.3 + 0.1) = 0.5: in a corridor, half its half-width off centre.
    c = centring_step(0.8, 0.3, 0.1)
    assert c.terms["center_step_m"] == pytest.approx(0.8 * c.terms["sigma_rl"] * 0.5)
    right, along = shift_m(0.8, 0.3, 0.1)
    assert right == pytest.approx(c.terms["center_step_m"])
    assert along == pytest.approx(0.0, abs=1e-12)  # the eq 30 step ahead is unchanged


def test_more_flow_on_the_right_moves_it_left_across_whatever_heading() -> None:
    yaw = math.radians(120.0)
    c = centring_step(0.8, 0.1, 0.3, yaw=yaw)
    assert c.terms["center_step_m"] < -0.1
    right, _ = shift_m(0.8, 0.1, 0.3, yaw=yaw)
    assert right == pytest.approx(c.terms["center_step_m"])


def test_the_ratio_does_not_depend_on_the_speed_and_the_step_is_limited() -> None:
    slow, fast = centring_step(0.8, 0.03, 0.01), centring_step(0.8, 0.3, 0.1)
    assert slow.terms["center_step_m"] == pytest.approx(fast.terms["center_step_m"])
    assert centring_step(5.0, 0.3, 0.0).terms["center_step_m"] == pytest.approx(0.5)


def test_off_or_balanced_there_is_no_step() -> None:
    assert centring_step(0.0, 0.3, 0.1).terms["center_step_m"] == 0.0
    assert centring_step(0.8, 0.2, 0.2).terms["center_step_m"] == pytest.approx(0.0)
    assert shift_m(0.8, 0.2, 0.2) == pytest.approx((0.0, 0.0), abs=1e-12)


def frontal(per_speed: bool, speed: float, *, eof: float = 1.0) -> Command:
    """One tick seeing a wall ahead (η_left, η_right = 0.3, 0.1, times ``eof``) at ``speed``."""
    cfg = avoidance_only(eta_per_speed=per_speed, frontal_tie_fraction=0.0)
    g = Guidance(cfg, [])
    return command(
        g.step(
            t_s=1.0,
            samples=samples(1.0, eta_left=0.3 * eof, eta_right=0.1 * eof),
            vehicle=state(1.0, speed=speed),
        )
    )


def test_per_speed_a_slowed_vehicle_weighs_the_same_wall_as_at_cruise() -> None:
    # Half the speed halves the EOF of the same wall; read per speed, the weights and the
    # frontal turn are those of the cruise.
    at_cruise = frontal(True, 1.0)
    slowed = frontal(True, 0.5)
    assert slowed.terms["eta_speed_scale"] == pytest.approx(2.0)
    c_half = frontal(True, 0.5, eof=0.5)
    assert c_half.terms["sigma_eta"] == pytest.approx(at_cruise.terms["sigma_eta"])
    assert c_half.yaw_rate_rad_s == pytest.approx(at_cruise.yaw_rate_rad_s)
    # Off, the slowed vehicle's smaller EOF weighs less.
    off = frontal(False, 0.5, eof=0.5)
    assert off.terms["sigma_eta"] < at_cruise.terms["sigma_eta"]


def test_per_speed_the_scale_is_at_most_two_however_slow_or_backward() -> None:
    assert frontal(True, 0.1).terms["eta_speed_scale"] == pytest.approx(2.0)
    assert frontal(True, -0.5).terms["eta_speed_scale"] == pytest.approx(2.0)
    assert frontal(True, 2.0).terms["eta_speed_scale"] == pytest.approx(0.5)
    assert frontal(False, 0.5).terms["eta_speed_scale"] == 1.0
