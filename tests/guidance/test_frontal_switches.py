"""The switches beyond the paper's frontal term: the turn latch, the tie toward the waypoint,
the frontal slow-down, and the setpoint lead against an autopilot's lag."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from ofpilot.guidance import Guidance, project_setpoint
from ofpilot.guidance.setpoint import velocity_lead_m
from ofpilot.messages import Command, Hold, Waypoint
from tests.guidance.helpers import avoidance_only, samples, state

PAPER_FRONTAL = {
    "frontal_latch": False,
    "frontal_tie_fraction": 0.0,
    "frontal_slowdown": 0.0,
    "lead_cross_gain": 0.0,
    "lead_along_gain": 0.0,
}


def command(result: Command | Hold) -> Command:
    assert isinstance(result, Command), f"expected a Command, got {result!r}"
    return result


def directions(latch: bool, etas: list[tuple[float, float]]) -> list[float]:
    """The turn direction of each tick fed (η_left, η_right) pairs, one tick per second."""
    g = Guidance(avoidance_only(**{**PAPER_FRONTAL, "frontal_latch": latch}), [])
    out = []
    for i, (left, right) in enumerate(etas, start=1):
        c = command(
            g.step(
                t_s=float(i),
                samples=samples(float(i), eta_left=left, eta_right=right),
                vehicle=state(float(i)),
            )
        )
        out.append(c.terms["turn_direction"])
    return out


def test_latch_keeps_the_turn_chosen_at_the_threshold_while_the_eof_stays_above_it() -> None:
    # Rising past η_eta,0 (0.4) with more EOF on the left: turn right; mid-turn the wall the
    # vehicle turns toward shows more expansion on the right; then the EOF falls away.
    etas = [(0.5, 0.4), (0.5, 0.7), (0.6, 0.9), (0.1, 0.3)]
    assert directions(False, etas) == [1.0, -1.0, -1.0, -1.0]
    assert directions(True, etas) == [1.0, 1.0, 1.0, -1.0]


def test_latch_chooses_afresh_once_the_eof_has_fallen_below_the_threshold() -> None:
    etas = [(0.6, 0.4), (0.1, 0.2), (0.4, 0.7)]
    assert directions(True, etas) == [1.0, -1.0, -1.0]


def test_latch_is_forgotten_by_a_hold() -> None:
    g = Guidance(avoidance_only(**{**PAPER_FRONTAL, "frontal_latch": True}), [])
    first = command(
        g.step(t_s=1.0, samples=samples(1.0, eta_left=0.6, eta_right=0.4), vehicle=state(1.0))
    )
    assert first.terms["turn_direction"] == 1.0
    held = g.step(t_s=2.0, samples=[], vehicle=state(2.0))
    assert isinstance(held, Hold)
    again = command(
        g.step(t_s=3.0, samples=samples(3.0, eta_left=0.4, eta_right=0.6), vehicle=state(3.0))
    )
    assert again.terms["turn_direction"] == -1.0


@pytest.mark.parametrize(("wp_east", "turn"), [(10.0, 1.0), (-10.0, -1.0)])
def test_a_tie_in_the_eof_turns_toward_the_waypoint(wp_east: float, turn: float) -> None:
    # Slightly more EOF on the right (the paper would turn left), within 20 % of η_sum.
    cfg = avoidance_only(**{**PAPER_FRONTAL, "frontal_tie_fraction": 0.2})
    g = Guidance(cfg, [Waypoint(north_m=10.0, east_m=wp_east, down_m=-1.5)])
    c = command(
        g.step(t_s=1.0, samples=samples(1.0, eta_left=0.78, eta_right=0.82), vehicle=state(1.0))
    )
    assert c.terms["turn_direction"] == turn


def test_a_clear_difference_in_the_eof_wins_over_the_waypoint() -> None:
    cfg = avoidance_only(**{**PAPER_FRONTAL, "frontal_tie_fraction": 0.2})
    g = Guidance(cfg, [Waypoint(north_m=10.0, east_m=10.0, down_m=-1.5)])
    c = command(
        g.step(t_s=1.0, samples=samples(1.0, eta_left=0.5, eta_right=0.9), vehicle=state(1.0))
    )
    assert c.terms["turn_direction"] == -1.0  # away from the nearer wall, not to the goal


def test_frontal_slowdown_shortens_the_step_as_the_frontal_weight_rises() -> None:
    cfg = avoidance_only(**{**PAPER_FRONTAL, "frontal_slowdown": 0.5})
    far = command(
        Guidance(cfg, []).step(
            t_s=1.0, samples=samples(1.0, eta_left=0.05, eta_right=0.05), vehicle=state(1.0)
        )
    )
    near = command(
        Guidance(cfg, []).step(
            t_s=1.0, samples=samples(1.0, eta_left=0.9, eta_right=0.8), vehicle=state(1.0)
        )
    )
    assert far.terms["speed_cmd_m_s"] == pytest.approx(cfg.cruise_speed_m_s, rel=1e-2)
    assert near.terms["speed_cmd_m_s"] == pytest.approx(0.5 * cfg.cruise_speed_m_s, rel=1e-3)
    step_far = math.hypot(far.setpoint.north_m, far.setpoint.east_m)
    step_near = math.hypot(near.setpoint.north_m, near.setpoint.east_m)
    assert step_near / step_far == pytest.approx(
        near.terms["speed_cmd_m_s"] / far.terms["speed_cmd_m_s"], rel=1e-6
    )
    assert step_near < 0.51 * step_far


def test_lead_vanishes_when_the_vehicle_flies_what_was_decided() -> None:
    n, e = velocity_lead_m(
        heading_cos=0.6,
        heading_sin=0.8,
        vn_m_s=0.6,
        ve_m_s=0.8,
        speed_m_s=1.0,
        lookahead_s=1.0,
        cross_gain=2.0,
        along_gain=2.0,
    )
    assert (n, e) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_lead_pushes_against_a_velocity_that_lags_a_turn() -> None:
    # Heading east, the vehicle still moves north at 0.5 m/s and east at 0.5 m/s.
    n, e = velocity_lead_m(
        heading_cos=0.0,
        heading_sin=1.0,
        vn_m_s=0.5,
        ve_m_s=0.5,
        speed_m_s=1.0,
        lookahead_s=1.0,
        cross_gain=2.0,
        along_gain=1.0,
    )
    assert n == pytest.approx(-1.0)  # against the northward drift: 2 x 0.5
    assert e == pytest.approx(0.5)  # the missing half m/s eastward: 1 x 0.5


def test_projection_applies_the_commands_lead_gains() -> None:
    cfg = avoidance_only(
        **{**PAPER_FRONTAL, "lead_cross_gain": 2.0, "lead_along_gain": 0.0, "lead_max_m": 10.0}
    )
    c = command(Guidance(cfg, []).step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0)))
    assert c.terms["lead_cross_gain"] == 2.0
    drifting = replace(state(1.2, yaw=c.setpoint.yaw_rad, speed=0.0), ve_m_s=0.3)
    sp = project_setpoint(c, drifting, t_s=1.2, lookahead_s=1.0, cruise_speed_m_s=1.0)
    plain = project_setpoint(
        Command(
            time_s=c.time_s,
            yaw_rate_rad_s=c.yaw_rate_rad_s,
            climb_rate_m_s=c.climb_rate_m_s,
            setpoint=c.setpoint,
            terms={},
        ),
        drifting,
        t_s=1.2,
        lookahead_s=1.0,
        cruise_speed_m_s=1.0,
    )
    # Heading ~north, drifting east at 0.3 m/s: the lead moves the point 0.6 m west.
    assert plain.east_m - sp.east_m == pytest.approx(
        2.0 * 0.3 * math.cos(c.setpoint.yaw_rad), rel=1e-6
    )


def climb_and_yaw(
    mode: str,
    *,
    eta_up: float,
    eta_down: float,
    eta: float = 0.8,
    texture_up: float = 0.8,
    min_weight: float = 0.5,
) -> Command:
    """One tick with a high EOF ahead (η_left = η_right = ``eta``), balanced flow, no
    waypoint, and the vertical window's halves at ``eta_up`` / ``eta_down``."""
    g = Guidance(
        avoidance_only(
            frontal_climb=mode,
            frontal_climb_min_weight=min_weight,
            k_p_eta_ud=2.0,
            vertical_balance=False,
            frontal_vertical_discount=0.0,  # σ_eta in the terms is then the climb's own
        ),
        [],
    )
    return command(
        g.step(
            t_s=1.0,
            samples=samples(
                1.0,
                eta_left=eta,
                eta_right=eta,
                eta_up=eta_up,
                eta_down=eta_down,
                texture_up=texture_up,
            ),
            vehicle=state(1.0),
        )
    )


@pytest.mark.parametrize("mode", ["weighted", "always"])
def test_frontal_climb_climbs_over_what_looms_below_and_descends_under_what_looms_above(
    mode: str,
) -> None:
    over = climb_and_yaw(mode, eta_up=0.1, eta_down=0.6)
    under = climb_and_yaw(mode, eta_up=0.6, eta_down=0.1)
    assert over.terms["climb_rate_frontal_m_s"] == pytest.approx(
        2.0 * over.terms["sigma_eta"] * 0.5 if mode == "weighted" else 2.0 * 0.5
    )
    assert over.climb_rate_m_s > 0.2
    assert under.climb_rate_m_s < -0.2
    level = climb_and_yaw(mode, eta_up=0.3, eta_down=0.3)
    assert level.climb_rate_m_s == pytest.approx(0.0, abs=1e-9)


def test_frontal_climb_weighted_waits_for_the_eof_ahead_and_off_is_the_paper() -> None:
    # σ_eta alone (min weight 0) waits for the EOF ahead; the shipped floor climbs at half the
    # unweighted rate while the whole window's EOF is still low (a beam just below).
    quiet = climb_and_yaw("weighted", eta_up=0.1, eta_down=0.6, eta=0.05, min_weight=0.0)
    assert quiet.terms["sigma_eta"] < 0.01
    assert abs(quiet.climb_rate_m_s) < 0.01
    floor = climb_and_yaw("weighted", eta_up=0.1, eta_down=0.6, eta=0.05)
    assert floor.terms["climb_rate_frontal_m_s"] == pytest.approx(2.0 * 0.5 * 0.5)
    always = climb_and_yaw("always", eta_up=0.1, eta_down=0.6, eta=0.05)
    assert always.terms["climb_rate_frontal_m_s"] == pytest.approx(2.0 * 0.5)
    off = climb_and_yaw("off", eta_up=0.1, eta_down=0.6)
    assert off.terms["climb_rate_frontal_m_s"] == 0.0
    assert off.climb_rate_m_s == pytest.approx(0.0, abs=1e-9)


def test_frontal_climb_ignores_a_bare_vertical_window() -> None:
    # Too little texture above (a white ceiling): its EOF is no measurement, as for the balance.
    bare = climb_and_yaw("weighted", eta_up=0.0, eta_down=0.6, texture_up=0.02)
    assert bare.terms["climb_rate_frontal_m_s"] == 0.0
    textured = climb_and_yaw("weighted", eta_up=0.0, eta_down=0.6, texture_up=0.5)
    assert textured.terms["climb_rate_frontal_m_s"] > 0.5


def turn_and_climb(
    *,
    discount: float,
    deadband: float = 0.0,
    eta_up: float,
    eta_down: float,
    eta_left: float = 0.9,
    eta_right: float = 0.7,
) -> Command:
    """One tick with the horizontal halves at ``eta_left`` / ``eta_right`` (by default a
    high EOF ahead, more of it on the left: turn right) and the vertical window's halves at
    ``eta_up`` / ``eta_down``."""
    cfg = avoidance_only(
        **PAPER_FRONTAL,
        frontal_climb="weighted",
        vertical_balance=False,
        frontal_vertical_discount=discount,
        frontal_vertical_deadband=deadband,
    )
    g = Guidance(cfg, [])
    return command(
        g.step(
            t_s=1.0,
            samples=samples(
                1.0, eta_left=eta_left, eta_right=eta_right, eta_up=eta_up, eta_down=eta_down
            ),
            vehicle=state(1.0),
        )
    )


def test_vertical_discount_lets_a_floor_ahead_climb_without_turning() -> None:
    paper = turn_and_climb(discount=0.0, eta_up=0.0, eta_down=0.8)
    floor = turn_and_climb(discount=1.0, eta_up=0.0, eta_down=0.8)
    # Without the discount the rising floor turns the vehicle hard; with it, not at all.
    assert paper.terms["yaw_rate_frontal_rad_s"] > 1.0
    assert paper.terms["sigma_eta"] > 0.99
    assert floor.terms["eta_vertical_asymmetry"] == pytest.approx(1.0)
    assert floor.terms["eta_turn_1_s"] == pytest.approx(0.0)
    assert floor.terms["yaw_rate_frontal_rad_s"] == pytest.approx(0.0)
    assert floor.terms["sigma_eta"] < 0.01
    # The climb still reads the whole EOF ahead: the same as without the discount.
    assert floor.terms["climb_rate_frontal_m_s"] == pytest.approx(
        paper.terms["climb_rate_frontal_m_s"]
    )
    assert floor.climb_rate_m_s > 0.4


def test_vertical_discount_leaves_a_wall_ahead_alone() -> None:
    paper = turn_and_climb(discount=0.0, eta_up=0.5, eta_down=0.5)
    wall = turn_and_climb(discount=1.0, eta_up=0.5, eta_down=0.5)
    assert wall.terms["eta_vertical_asymmetry"] == pytest.approx(0.0)
    assert wall.yaw_rate_rad_s == pytest.approx(paper.yaw_rate_rad_s)
    assert wall.yaw_rate_rad_s > 0.9  # turns right, away from the left's expansion


@pytest.mark.parametrize(
    ("eta_up", "eta_down", "share"),
    [
        (0.4, 0.6, 1.0),  # a = 0.2: inside the deadband, no discount
        (0.15, 0.65, 0.5),  # a = 0.625: (0.625 - 0.25) / 0.75 = half discounted
        (0.0, 0.6, 0.0),  # a = 1: all of it
    ],
)
def test_vertical_discount_deadband(eta_up: float, eta_down: float, share: float) -> None:
    c = turn_and_climb(discount=1.0, deadband=0.25, eta_up=eta_up, eta_down=eta_down)
    assert c.terms["eta_turn_1_s"] == pytest.approx(share * c.terms["eta_sum_1_s"])


@pytest.mark.parametrize(
    ("eta_left", "eta_right", "eta_up", "eta_down"),
    [
        (-0.25, 0.17, 0.02, -0.3),  # an engage: the halves contract and expand at once
        (-0.3, 0.2, -0.2, 0.21),  # η_up + η_down near zero
        (0.6, 0.5, -0.4, -0.1),
    ],
)
def test_vertical_discount_never_makes_the_eof_that_turns_larger(
    eta_left: float, eta_right: float, eta_up: float, eta_down: float
) -> None:
    c = turn_and_climb(
        discount=1.0, eta_left=eta_left, eta_right=eta_right, eta_up=eta_up, eta_down=eta_down
    )
    assert 0.0 <= c.terms["eta_vertical_asymmetry"] <= 1.0
    assert abs(c.terms["eta_turn_1_s"]) <= abs(c.terms["eta_sum_1_s"]) + 1e-12
    if c.terms["eta_sum_1_s"] < avoidance_only().eta_eta0_1_s:
        assert c.terms["sigma_eta"] < 0.5  # no frontal turn from an EOF below the threshold
