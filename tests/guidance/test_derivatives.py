"""PD derivatives: measured dt, first-order low-pass, no kick after start, hold or reset."""

from __future__ import annotations

import math

import pytest

from ofpilot.guidance import FilteredDerivative, Guidance, GuidanceConfig
from ofpilot.messages import Command, Hold, Waypoint
from tests.guidance.helpers import samples, state

# Only the horizontal balance derivative acts: k_P,rl = 0 isolates it.
D_ONLY = GuidanceConfig(
    k_p_rl=0.0,
    k_d_rl=1.0,
    k_d_ud=0.0,
    k_d_eta=0.0,
    k_p_eta=0.0,
    derivative_time_constant_s=0.0,
    max_yaw_rate_rad_s=10.0,
)


def yaw(result: Command | Hold) -> float:
    assert isinstance(result, Command), result
    return result.yaw_rate_rad_s


def test_first_update_has_no_kick_then_raw_difference_over_dt() -> None:
    d = FilteredDerivative(0.0)
    assert d.update(value=5.0, dt_s=None) == 0.0
    assert d.update(value=6.0, dt_s=0.5) == pytest.approx(2.0)


def test_low_pass_is_first_order_with_the_time_constant() -> None:
    d = FilteredDerivative(1.0)
    d.update(value=0.0, dt_s=None)
    # A ramp of slope 1: the filtered derivative approaches 1 as 1 - (tau/(tau+dt))^n.
    outs = [d.update(value=float(k), dt_s=1.0) for k in range(1, 6)]
    assert outs == pytest.approx([1.0 - 0.5**n for n in range(1, 6)])


def test_angle_derivative_wraps() -> None:
    d = FilteredDerivative(0.0, wrap_angle=True)
    d.update(value=math.pi - 0.05, dt_s=None)
    assert d.update(value=-math.pi + 0.05, dt_s=1.0) == pytest.approx(0.1)


def test_bad_dt_is_an_error() -> None:
    d = FilteredDerivative(0.0)
    d.update(value=1.0, dt_s=None)
    with pytest.raises(ValueError, match="dt_s"):
        d.update(value=1.0, dt_s=0.0)


def test_guidance_uses_the_measured_time_between_ticks() -> None:
    g = Guidance(D_ONLY, [])
    assert yaw(g.step(t_s=1.0, samples=samples(1.0, m_left=0.3), vehicle=state(1.0))) == 0.0
    # e_rl goes 0.0 -> 0.5 over 0.5 s (a late-early tick pair, not the nominal 1 s).
    c = g.step(t_s=1.5, samples=samples(1.5, m_left=0.8), vehicle=state(1.5))
    assert isinstance(c, Command)
    assert c.terms["e_rl_dot_rad_s2"] == pytest.approx(1.0)
    assert c.terms["dt_s"] == pytest.approx(0.5)
    assert yaw(c) == pytest.approx(c.terms["sigma_rl"] * 1.0)


def test_no_kick_on_the_first_tick_after_a_hold() -> None:
    g = Guidance(D_ONLY, [])
    g.step(t_s=1.0, samples=samples(1.0, m_left=0.3), vehicle=state(1.0))
    assert isinstance(g.step(t_s=2.0, samples=[], vehicle=state(2.0)), Hold)
    c = g.step(t_s=3.0, samples=samples(3.0, m_left=3.0), vehicle=state(3.0))
    assert yaw(c) == 0.0
    assert isinstance(c, Command)
    assert c.terms["derivative_active"] == 0.0


def test_no_kick_after_reset() -> None:
    g = Guidance(D_ONLY, [])
    g.step(t_s=1.0, samples=samples(1.0, m_left=0.3), vehicle=state(1.0))
    g.reset()
    assert yaw(g.step(t_s=2.0, samples=samples(2.0, m_left=3.0), vehicle=state(2.0))) == 0.0


def test_no_kick_after_a_long_gap() -> None:
    g = Guidance(D_ONLY.model_copy(update={"max_tick_gap_s": 2.0}), [])
    g.step(t_s=1.0, samples=samples(1.0, m_left=0.3), vehicle=state(1.0))
    assert yaw(g.step(t_s=5.0, samples=samples(5.0, m_left=3.0), vehicle=state(5.0))) == 0.0


def test_no_kick_when_the_waypoint_switches() -> None:
    cfg = GuidanceConfig(
        k_p_wp_psi=0.0,
        k_d_wp_psi=1.0,
        derivative_time_constant_s=0.0,
        max_yaw_rate_rad_s=10.0,
        k_p_rl=0.0,
        k_d_rl=0.0,
        k_p_eta=0.0,
        k_d_eta=0.0,
    )
    route = [
        Waypoint(north_m=5.0, east_m=0.0, down_m=-1.5),
        Waypoint(north_m=5.0, east_m=50.0, down_m=-1.5),
    ]
    g = Guidance(cfg, route)
    g.step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0, north=0.0))
    # Reaching the first waypoint swings the heading error by ~90°; no derivative from that.
    c = g.step(t_s=2.0, samples=samples(2.0), vehicle=state(2.0, north=4.9))
    assert isinstance(c, Command)
    assert c.terms["waypoint_index"] == 1.0
    assert c.terms["e_psi_dot_rad_s"] == 0.0
