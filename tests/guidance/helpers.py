"""Hand-made inputs for the guidance tests."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from ofpilot.guidance import GuidanceConfig
from ofpilot.messages import FlowSample, VehicleState, Waypoint, WindowFigures

FLOW_RATE_HZ = 8.0


def sample(
    t_s: float = 1.0,
    *,
    m_left: float = 0.3,
    m_right: float = 0.3,
    m_up: float = 0.3,
    m_down: float = 0.3,
    eta_left: float = 0.05,
    eta_right: float = 0.05,
    eta_sum: float | None = None,
    eta_up: float = 0.0,
    eta_down: float = 0.0,
    texture: float = 0.8,
    texture_up: float | None = None,
    texture_down: float | None = None,
    quality: float = 0.9,
    valid: bool = True,
) -> FlowSample:
    """One flow sample whose newer frame is at ``t_s``; η_sum defaults to the halves' mean."""
    figures = WindowFigures(
        m_left_rad_s=m_left,
        m_right_rad_s=m_right,
        m_up_rad_s=m_up,
        m_down_rad_s=m_down,
        eta_left_1_s=eta_left,
        eta_right_1_s=eta_right,
        eta_sum_1_s=(eta_left + eta_right) / 2.0 if eta_sum is None else eta_sum,
        texture_left=texture,
        texture_right=texture,
        texture_up=texture if texture_up is None else texture_up,
        texture_down=texture if texture_down is None else texture_down,
        quality=quality,
        eta_up_1_s=eta_up,
        eta_down_1_s=eta_down,
    )
    reason = None if valid else "test: marked invalid"
    return FlowSample(t_s - 1.0 / FLOW_RATE_HZ, t_s, figures, valid=valid, reason=reason)


def with_figures(s: FlowSample, **changes: float) -> FlowSample:
    """``s`` with some of its window figures changed."""
    return dataclasses.replace(s, figures=dataclasses.replace(s.figures, **changes))


def samples(t_s: float, *, n: int = 8, **kwargs: Any) -> list[FlowSample]:
    """``n`` identical samples at the flow rate, the newest at ``t_s``, oldest first."""
    return [sample(t_s - (n - 1 - k) / FLOW_RATE_HZ, **kwargs) for k in range(n)]


def state(
    t_s: float = 1.0,
    *,
    north: float = 0.0,
    east: float = 0.0,
    down: float = -1.5,
    yaw: float = 0.0,
    yaw_rate: float = 0.0,
    climb_rate: float = 0.0,
    speed: float = 1.0,
) -> VehicleState:
    """A level vehicle flying along its heading at ``speed``."""
    return VehicleState(
        time_s=t_s,
        north_m=north,
        east_m=east,
        down_m=down,
        vn_m_s=speed * math.cos(yaw),
        ve_m_s=speed * math.sin(yaw),
        vd_m_s=-climb_rate,
        roll_rad=0.0,
        pitch_rad=0.0,
        yaw_rad=yaw,
        yaw_rate_rad_s=yaw_rate,
    )


def avoidance_only(**overrides: object) -> GuidanceConfig:
    """Defaults with derivatives off, no speed ramp from rest and a constant cruise (no
    frontal slow-down), so one tick's output is the proportional law alone."""
    base: dict[str, object] = {
        "start_ramp_s": 0.0,
        "frontal_slowdown": 0.0,
        "k_d_rl": 0.0,
        "k_d_ud": 0.0,
        "k_d_eta": 0.0,
        "k_d_wp_psi": 0.0,
        "k_d_wp_h": 0.0,
    }
    base.update(overrides)
    return GuidanceConfig.model_validate(base)


FAR_NORTH = Waypoint(north_m=1000.0, east_m=0.0, down_m=-1.5)
