"""The strategies of the hybrid law as pure scalar functions (eqs 14-29).

Sign conventions are those of the vehicle, NED with yaw clockwise from north (docs/design.md §2): a
positive yaw rate turns right, a positive climb rate goes up. They are chosen so that the
vehicle turns away from the half of the horizontal window with more flow (eq 14) or more
expansion (eq 19) and climbs when the lower half of the vertical window has more flow (eq 16).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ofpilot.guidance.config import GuidanceConfig

_EXP_LIMIT = 700.0
"""math.exp overflows just above 709; the logistic is 0 or 1 to double precision long before."""


def wrap_angle_rad(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi], rad."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def clamp(value: float, low: float, high: float) -> float:
    """``value`` limited to [low, high]."""
    return min(max(value, low), high)


def logistic(z: float) -> float:
    """1 / (1 + exp(-z)), without overflow for any finite ``z``."""
    return 1.0 / (1.0 + math.exp(-clamp(z, -_EXP_LIMIT, _EXP_LIMIT)))


@dataclass(frozen=True, slots=True)
class Weights:
    """The sigmoid weights of eqs 25-27, each in [0, 1]; ``sigma_rl + sigma_eta = 1``."""

    sigma_rl: float
    sigma_eta: float
    sigma_wp: float


def sigmoid_weights(*, eta_sum_1_s: float, config: GuidanceConfig) -> Weights:
    """Eqs 25-27: how much balance, frontal avoidance and waypoint guidance count.

    Parameters
    ----------
    eta_sum_1_s
        Mean EOF over the horizontal window, 1/s.
    config
        Supplies the slopes ``k_eta``, ``k_wp`` (s) and thresholds ``eta_eta0_1_s``,
        ``eta_wp0_1_s`` (1/s).

    Returns
    -------
    Weights
        σ_rl falls and σ_eta rises through 1/2 at η_eta,0; σ_wp falls through 1/2 at η_wp,0.
    """
    z_eta = config.k_eta * (eta_sum_1_s - config.eta_eta0_1_s)
    z_wp = config.k_wp * (eta_sum_1_s - config.eta_wp0_1_s)
    return Weights(
        sigma_rl=logistic(-z_eta),  # eq 25
        sigma_eta=logistic(z_eta),  # eq 26
        sigma_wp=logistic(-z_wp),  # eq 27
    )


def horizontal_balance_rad_s(
    *, e_rl_rad_s: float, e_rl_dot_rad_s2: float, config: GuidanceConfig
) -> float:
    """Eq 14: yaw rate of the horizontal balance strategy, rad/s.

    ``e_rl_rad_s`` = M_left - M_right: more flow on the left (a nearer obstacle there) gives a
    positive error and a positive (right, clockwise) yaw rate, away from it.
    """
    return config.k_p_rl * e_rl_rad_s + config.k_d_rl * e_rl_dot_rad_s2


def damped_vertical_error_rad_s(
    *, e_ud_rad_s: float, climb_rate_m_s: float, config: GuidanceConfig
) -> float:
    """Eq 15: e_m,ud = e_ud / (1 + k_P,m |climb rate|), rad/s.

    ``e_ud_rad_s`` = M_down - M_up. A fast climb or descent adds flow of its own; the error is
    shrunk as the measured climb rate (m/s) grows so that it cannot run away.
    """
    return e_ud_rad_s / (1.0 + config.k_p_m_s_m * abs(climb_rate_m_s))


def vertical_balance_m_s(
    *, e_m_ud_rad_s: float, e_m_ud_dot_rad_s2: float, config: GuidanceConfig
) -> float:
    """Eq 16: climb rate of the vertical balance strategy, m/s (positive = up).

    More flow in the lower half (ground or an obstacle below is nearer) climbs.
    """
    return config.k_p_ud * e_m_ud_rad_s + config.k_d_ud * e_m_ud_dot_rad_s2


def turn_direction(*, e_eta_1_s: float, previous: int | None, config: GuidanceConfig) -> int:
    """The frontal turn direction, +1 (right) or -1 (left): sign(e_eta) of eq 19.

    ``e_eta_1_s`` = η_left - η_right (the paper's η_right - η_left, written for yaw clockwise
    from north): more expansion on the left turns right. Inside the deadband the previous
    direction is kept, so noise around a wall straight ahead does not make the vehicle
    alternate; with no previous direction, ``config.default_turn`` decides (sign(0) = 0 would
    fly straight into the wall).
    """
    if e_eta_1_s > config.eta_direction_deadband_1_s:
        return 1
    if e_eta_1_s < -config.eta_direction_deadband_1_s:
        return -1
    if previous is not None:
        return previous
    return 1 if config.default_turn == "right" else -1


def vertical_asymmetry(*, eta_up_1_s: float, eta_down_1_s: float) -> float:
    """|η_down - η_up| / (|η_down| + |η_up|) of the vertical window, in [0, 1] whatever the
    signs (a contracting half, as at an engage, reads as all asymmetry, never more); 0 when
    both halves read 0."""
    eta_v = abs(eta_up_1_s) + abs(eta_down_1_s)
    return abs(eta_down_1_s - eta_up_1_s) / eta_v if eta_v > 0.0 else 0.0


def turning_eta_1_s(*, eta_sum_1_s: float, asymmetry: float, config: GuidanceConfig) -> float:
    """The EOF that turns the vehicle, 1/s: η_sum less the share that one expanding vertical
    half explains (a floor or a beam ahead, which the frontal climb answers),
    η_sum × (1 - d × max(0, a - a0) / (1 - a0)). Never larger than η_sum in size."""
    a0 = config.frontal_vertical_deadband
    excess = max(0.0, asymmetry - a0) / (1.0 - a0)
    return eta_sum_1_s * (1.0 - config.frontal_vertical_discount * excess)


@dataclass(frozen=True, slots=True)
class FrontalTerm:
    """The frontal avoidance yaw rate (eq 19, with eq 32 when switched on), rad/s."""

    yaw_rate_rad_s: float
    """The frontal strategy's yaw rate including the compensation, rad/s."""
    compensation_rad_s: float
    """The eq 32 part k_psi·(measured yaw rate), rad/s (0 when the compensator is off)."""


def frontal_avoidance(
    *,
    direction: int,
    eta_sum_1_s: float,
    eta_sum_dot_1_s2: float,
    measured_yaw_rate_rad_s: float,
    config: GuidanceConfig,
) -> FrontalTerm:
    """Eqs 19 and 32: yaw rate of the frontal avoidance strategy, rad/s.

    ``direction`` (+1 right, -1 left) times k_P,η·η_sum + k_D,η·dη_sum/dt, plus the eq 32
    compensator k_psi·ψ̇ (k_psi ≤ 0, ψ̇ the measured yaw rate). The paper writes k_psi·ψ̇ inside
    sign(e_eta)(·) and describes it as a term that "took the opposite sign of" the command;
    taken literally inside the sign it would damp turns one way and amplify them the other.
    It is applied here as that damping: a measured yaw rate in the turn's direction always
    reduces the commanded rate, whichever way the turn goes.
    """
    magnitude = config.k_p_eta * eta_sum_1_s + config.k_d_eta * eta_sum_dot_1_s2
    compensation = config.k_psi * measured_yaw_rate_rad_s if config.yaw_rate_compensator else 0.0
    return FrontalTerm(
        yaw_rate_rad_s=direction * magnitude + compensation, compensation_rad_s=compensation
    )


def bearing_rad(
    *, from_north_m: float, from_east_m: float, to_north_m: float, to_east_m: float
) -> float:
    """Bearing from one point to another, clockwise from north, rad in (-pi, pi]."""
    return math.atan2(to_east_m - from_east_m, to_north_m - from_north_m)


def waypoint_yaw_rate_rad_s(
    *, e_psi_rad: float, e_psi_dot_rad_s: float, config: GuidanceConfig
) -> float:
    """Eq 21: yaw rate toward the waypoint, rad/s; ``e_psi_rad`` wrapped to (-pi, pi] (eq 23)."""
    return config.k_p_wp_psi * e_psi_rad + config.k_d_wp_psi * e_psi_dot_rad_s


def waypoint_climb_rate_m_s(*, e_h_m: float, e_h_dot_m_s: float, config: GuidanceConfig) -> float:
    """Eq 22: climb rate toward the waypoint's height, m/s; ``e_h_m`` = h_wp - h_c (eq 24)."""
    return config.k_p_wp_h * e_h_m + config.k_d_wp_h * e_h_dot_m_s


def blend_yaw_rate_rad_s(
    *, weights: Weights, balance_rad_s: float, frontal_rad_s: float, waypoint_rad_s: float
) -> float:
    """Eq 28: σ_rl·balance + σ_eta·frontal + σ_wp·waypoint, rad/s (not yet limited)."""
    return (
        weights.sigma_rl * balance_rad_s
        + weights.sigma_eta * frontal_rad_s
        + weights.sigma_wp * waypoint_rad_s
    )


def limit_climb_rate_m_s(
    *, climb_rate_m_s: float, altitude_m: float, period_s: float, config: GuidanceConfig
) -> float:
    """The climb rate limited to the rate limits and, over one period, to the altitude band.

    First limited to [-max_descent_rate, max_climb_rate]; then, if one period at that rate
    would leave [min_altitude_m, max_altitude_m] (``altitude_m`` is above the same origin),
    reduced to reach the band's edge exactly, but never beyond the rate limits: a vehicle
    outside the band is brought back at most at the limited rate.
    """
    c = clamp(climb_rate_m_s, -config.max_descent_rate_m_s, config.max_climb_rate_m_s)
    if altitude_m + c * period_s > config.max_altitude_m:
        c = max((config.max_altitude_m - altitude_m) / period_s, -config.max_descent_rate_m_s)
    elif altitude_m + c * period_s < config.min_altitude_m:
        c = min((config.min_altitude_m - altitude_m) / period_s, config.max_climb_rate_m_s)
    return c
