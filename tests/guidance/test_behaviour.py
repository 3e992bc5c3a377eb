"""The law's behaviour in NED (docs/design.md §2): what the vehicle does, not which formula runs."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ofpilot.guidance import Guidance, GuidanceConfig, HoldReason, wrap_angle_rad
from ofpilot.messages import Command, Hold, Waypoint
from tests.guidance.helpers import avoidance_only, samples, state


def command(result: Command | Hold) -> Command:
    assert isinstance(result, Command), f"expected a Command, got {result!r}"
    return result


def one_tick(
    config: GuidanceConfig, waypoints: list[Waypoint] | None = None, **flow: Any
) -> Command:
    g = Guidance(config, waypoints or [])
    return command(g.step(t_s=1.0, samples=samples(1.0, **flow), vehicle=state(1.0)))


def test_more_flow_on_the_left_turns_right() -> None:
    c = one_tick(avoidance_only(), m_left=0.6, m_right=0.3)
    assert c.yaw_rate_rad_s > 0.0
    # Heading north and turning right (clockwise): the setpoint lies to the east.
    assert c.setpoint.yaw_rad > 0.0
    assert c.setpoint.east_m > 0.0
    assert c.terms["e_rl_rad_s"] == pytest.approx(0.3)


def test_more_flow_on_the_right_turns_left() -> None:
    c = one_tick(avoidance_only(), m_left=0.3, m_right=0.6)
    assert c.yaw_rate_rad_s < 0.0
    assert c.setpoint.yaw_rad < 0.0
    assert c.setpoint.east_m < 0.0


def test_balanced_flow_flies_straight_at_cruise_speed() -> None:
    cfg = avoidance_only()
    c = one_tick(cfg, eta_left=0.0, eta_right=0.0)
    assert c.yaw_rate_rad_s == pytest.approx(0.0, abs=1e-9)
    assert c.climb_rate_m_s == pytest.approx(0.0, abs=1e-9)
    assert c.setpoint.north_m == pytest.approx(cfg.cruise_speed_m_s * cfg.period_s)
    assert c.setpoint.east_m == pytest.approx(0.0, abs=1e-9)
    assert c.setpoint.kind == "guidance"


def test_more_flow_below_climbs() -> None:
    c = one_tick(avoidance_only(), m_down=0.6, m_up=0.3)
    assert c.climb_rate_m_s > 0.0
    assert c.setpoint.down_m < state().down_m  # up is smaller down


def test_more_flow_above_descends() -> None:
    c = one_tick(avoidance_only(), m_down=0.3, m_up=0.6)
    assert c.climb_rate_m_s < 0.0
    assert c.setpoint.down_m > state().down_m


def test_vertical_balance_switch_turns_climbing_off() -> None:
    c = one_tick(avoidance_only(vertical_balance=False), m_down=0.6, m_up=0.3)
    assert c.climb_rate_m_s == 0.0
    assert c.terms["vertical_balance_active"] == 0.0


def test_bare_vertical_window_pauses_vertical_balance_only() -> None:
    cfg = avoidance_only(min_texture_fraction=0.2)
    c = one_tick(cfg, m_down=0.6, m_up=0.3, m_left=0.6, texture_up=0.05)
    assert c.climb_rate_m_s == 0.0
    assert c.yaw_rate_rad_s > 0.0  # the horizontal window still steers


def test_eq15_climb_rate_damps_the_vertical_error() -> None:
    cfg = avoidance_only(k_p_m_s_m=2.0)
    g = Guidance(cfg, [])
    still = command(g.step(t_s=1.0, samples=samples(1.0, m_down=0.6), vehicle=state(1.0)))
    g.reset()
    climbing = command(
        g.step(t_s=1.0, samples=samples(1.0, m_down=0.6), vehicle=state(1.0, climb_rate=0.5))
    )
    assert climbing.terms["e_m_ud_rad_s"] == pytest.approx(still.terms["e_m_ud_rad_s"] / 2.0)


@pytest.mark.parametrize(("eta_left", "eta_right", "turn"), [(0.82, 0.78, 1), (0.78, 0.82, -1)])
def test_strong_symmetric_expansion_turns_sharply_toward_less_eof(
    eta_left: float, eta_right: float, turn: int
) -> None:
    cfg = avoidance_only(frontal_tie_fraction=0.0)  # the paper's sign of the EOF difference
    c = one_tick(
        cfg,
        [Waypoint(north_m=100.0, east_m=0.0, down_m=-1.5)],
        eta_left=eta_left,
        eta_right=eta_right,
    )
    assert c.terms["sigma_eta"] == pytest.approx(1.0, abs=1e-3)
    assert c.terms["sigma_wp"] < 1e-3
    # Sharp: at (or within 10 % of) the yaw-rate limit, toward the side with less EOF.
    assert turn * c.yaw_rate_rad_s >= 0.9 * cfg.max_yaw_rate_rad_s


@pytest.mark.parametrize(("default_turn", "turn"), [("left", -1), ("right", 1)])
def test_a_wall_dead_ahead_still_turns(default_turn: str, turn: int) -> None:
    """Equal EOF both sides: sign(0) must not mean 'fly straight on'."""
    cfg = avoidance_only(default_turn=default_turn)
    c = one_tick(cfg, eta_left=0.8, eta_right=0.8)
    assert turn * c.yaw_rate_rad_s >= 0.9 * cfg.max_yaw_rate_rad_s


def test_frontal_direction_holds_through_noise_inside_the_deadband() -> None:
    cfg = avoidance_only(
        eta_direction_deadband_1_s=0.05, frontal_latch=False, frontal_tie_fraction=0.0
    )
    g = Guidance(cfg, [])
    first = command(
        g.step(t_s=1.0, samples=samples(1.0, eta_left=0.7, eta_right=0.9), vehicle=state(1.0))
    )
    assert first.yaw_rate_rad_s < 0.0
    # Now slightly more expansion on the left, but inside the deadband: keep turning left.
    second = command(
        g.step(t_s=2.0, samples=samples(2.0, eta_left=0.82, eta_right=0.8), vehicle=state(2.0))
    )
    assert second.yaw_rate_rad_s < 0.0
    # Outside the deadband the direction follows the EOF again.
    third = command(
        g.step(t_s=3.0, samples=samples(3.0, eta_left=0.9, eta_right=0.7), vehicle=state(3.0))
    )
    assert third.yaw_rate_rad_s > 0.0


@pytest.mark.parametrize("turn", [1, -1])
def test_compensator_reduces_the_turn_when_already_yawing_that_way(turn: int) -> None:
    cfg = avoidance_only(k_psi=-0.3, max_yaw_rate_rad_s=2.0)
    eta: dict[str, Any] = {"eta_left": 0.5 + 0.05 * turn, "eta_right": 0.5 - 0.05 * turn}

    def frontal_command(measured_yaw_rate: float, config: GuidanceConfig) -> float:
        g = Guidance(config, [])
        vehicle = state(1.0, yaw_rate=measured_yaw_rate)
        return command(g.step(t_s=1.0, samples=samples(1.0, **eta), vehicle=vehicle)).yaw_rate_rad_s

    calm = frontal_command(0.0, cfg)
    yawing = frontal_command(0.8 * turn, cfg)
    assert turn * calm > 0.0
    assert 0.0 < turn * yawing < turn * calm
    off = cfg.model_copy(update={"yaw_rate_compensator": False})
    assert frontal_command(0.8 * turn, off) == pytest.approx(frontal_command(0.0, off))


def test_no_flow_and_a_waypoint_to_the_east_heads_east() -> None:
    cfg = GuidanceConfig()
    g = Guidance(cfg, [Waypoint(north_m=0.0, east_m=200.0, down_m=-1.5)])
    vehicle = state(0.0)
    for k in range(1, 41):
        t = float(k)
        vehicle = state(
            t, north=vehicle.north_m, east=vehicle.east_m, down=vehicle.down_m, yaw=vehicle.yaw_rad
        )
        c = command(
            g.step(
                t_s=t,
                samples=samples(
                    t, m_left=0.0, m_right=0.0, m_up=0.0, m_down=0.0, eta_left=0.0, eta_right=0.0
                ),
                vehicle=vehicle,
            )
        )
        if k == 1:
            assert c.yaw_rate_rad_s > 0.0  # east of north is a right turn
        sp = c.setpoint
        step_east_m = sp.east_m - vehicle.east_m
        # A perfect tracker: the vehicle is where the setpoint was one period later.
        vehicle = state(t, north=sp.north_m, east=sp.east_m, down=sp.down_m, yaw=sp.yaw_rad)
    assert abs(wrap_angle_rad(vehicle.yaw_rad - math.pi / 2.0)) < 0.1
    assert step_east_m > 0.95 * cfg.cruise_speed_m_s * cfg.period_s
    assert vehicle.east_m > 20.0


@pytest.mark.parametrize(("yaw", "bearing_sign"), [(math.pi - 0.1, 1), (-math.pi + 0.1, -1)])
def test_heading_error_across_pi_wraps_the_short_way(yaw: float, bearing_sign: int) -> None:
    """Heading 174°, waypoint at bearing -174° (186°): 12° right, not 348° left."""
    target_bearing = -yaw  # mirror across ±pi
    wp = Waypoint(
        north_m=100.0 * math.cos(target_bearing),
        east_m=100.0 * math.sin(target_bearing),
        down_m=-1.5,
    )
    g = Guidance(avoidance_only(), [wp])
    c = command(
        g.step(
            t_s=1.0,
            samples=samples(1.0, m_left=0.0, m_right=0.0, eta_left=0.0, eta_right=0.0),
            vehicle=state(1.0, yaw=yaw),
        )
    )
    assert c.terms["e_psi_rad"] == pytest.approx(bearing_sign * 0.2, abs=1e-9)
    assert bearing_sign * c.yaw_rate_rad_s > 0.0


def test_waypoint_above_climbs_and_below_descends() -> None:
    g = Guidance(avoidance_only(), [Waypoint(north_m=100.0, east_m=0.0, down_m=-3.0)])
    up = command(g.step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0, down=-1.5)))
    assert up.climb_rate_m_s > 0.0
    g = Guidance(avoidance_only(), [Waypoint(north_m=100.0, east_m=0.0, down_m=-0.5)])
    down = command(g.step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0, down=-1.5)))
    assert down.climb_rate_m_s < 0.0


def test_limits_clamp_a_huge_imbalance() -> None:
    cfg = avoidance_only(max_yaw_rate_rad_s=0.4, max_climb_rate_m_s=0.3)
    c = one_tick(cfg, m_left=9.0, m_right=0.0, m_down=9.0, m_up=0.0)
    assert c.yaw_rate_rad_s == pytest.approx(0.4)
    assert c.climb_rate_m_s == pytest.approx(0.3)
    assert c.terms["yaw_rate_blend_rad_s"] > 0.4


def test_altitude_band_ceiling_stops_the_climb_at_the_band() -> None:
    cfg = avoidance_only(max_altitude_m=1.2, max_climb_rate_m_s=1.0)
    g = Guidance(cfg, [], origin_down_m=0.0)
    c = command(
        g.step(t_s=1.0, samples=samples(1.0, m_down=0.9, m_up=0.0), vehicle=state(1.0, down=-1.0))
    )
    assert c.climb_rate_m_s == pytest.approx(0.2)
    assert c.setpoint.down_m == pytest.approx(-1.2)


def test_below_the_band_climbs_back_at_the_rate_limit() -> None:
    cfg = avoidance_only(min_altitude_m=0.0, max_climb_rate_m_s=0.5)
    g = Guidance(cfg, [], origin_down_m=-2.0)  # engaged at 2 m; now 1 m below that
    c = command(
        g.step(t_s=1.0, samples=samples(1.0, m_up=0.9, m_down=0.0), vehicle=state(1.0, down=-1.0))
    )
    assert c.terms["altitude_m"] == pytest.approx(-1.0)
    assert c.climb_rate_m_s == pytest.approx(0.5)


def test_goal_reached_holds_and_stays_held() -> None:
    wp = Waypoint(north_m=5.0, east_m=0.0, down_m=-1.5, acceptance_radius_m=0.5)
    g = Guidance(avoidance_only(), [wp])
    assert g.active_waypoint == wp
    h = g.step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0, north=4.7))
    assert isinstance(h, Hold)
    assert h.reason == HoldReason.GOAL_REACHED == "goal reached"
    assert g.goal_reached
    assert g.active_waypoint is None
    assert isinstance(g.step(t_s=2.0, samples=samples(2.0), vehicle=state(2.0)), Hold)


def test_reaching_a_waypoint_moves_on_to_the_next() -> None:
    first = Waypoint(north_m=5.0, east_m=0.0, down_m=-1.5)
    second = Waypoint(north_m=5.0, east_m=10.0, down_m=-1.5)
    g = Guidance(avoidance_only(), [first, second])
    c = command(g.step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0, north=4.8)))
    assert g.active_waypoint == second
    assert c.terms["waypoint_index"] == 1.0
    assert c.terms["e_psi_rad"] == pytest.approx(math.pi / 2.0, abs=0.05)
    assert not g.goal_reached


def test_no_waypoints_never_reaches_a_goal() -> None:
    g = Guidance(avoidance_only(), [])
    c = command(g.step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0)))
    assert g.active_waypoint is None
    assert not g.goal_reached
    assert c.terms["waypoint_index"] == -1.0
    assert c.terms["yaw_rate_waypoint_rad_s"] == 0.0


@settings(max_examples=200, deadline=None)
@given(
    yaw=st.floats(min_value=-20.0, max_value=20.0),
    bearing=st.floats(min_value=-math.pi + 1e-3, max_value=math.pi),
)
def test_waypoint_turn_always_takes_the_short_way(yaw: float, bearing: float) -> None:
    wp = Waypoint(north_m=100.0 * math.cos(bearing), east_m=100.0 * math.sin(bearing), down_m=-1.5)
    c = Guidance(avoidance_only(), [wp]).step(
        t_s=1.0,
        samples=samples(1.0, eta_left=0.0, eta_right=0.0, m_left=0.0, m_right=0.0),
        vehicle=state(1.0, yaw=yaw),
    )
    assert isinstance(c, Command)
    short_way = wrap_angle_rad(bearing - yaw)
    assert -math.pi < c.terms["e_psi_rad"] <= math.pi
    assert wrap_angle_rad(c.terms["e_psi_rad"] - short_way) == pytest.approx(0.0, abs=1e-6)
    if 1e-3 < abs(short_way) < math.pi - 1e-3:  # exactly behind, either way is the short way
        assert math.copysign(1.0, c.yaw_rate_rad_s) == math.copysign(1.0, short_way)
