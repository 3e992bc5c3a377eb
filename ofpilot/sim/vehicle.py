"""A multicopter that tracks position + yaw setpoints the way PX4's position controller does.

Pure and clock-free: ``step(state, setpoint, dt_s, params)`` returns the next state. The same
model flies the simulator and the fake autopilot.

Model (a kinematic sketch of PX4 ``mc_pos_control`` + ``mc_att_control``):

* position P loop -> desired velocity, ``MPC_XY_P`` / ``MPC_Z_P`` gains, limited to
  ``MPC_XY_VEL_MAX``, ``MPC_Z_VEL_MAX_UP`` / ``MPC_Z_VEL_MAX_DN``;
* velocity follows the desired velocity first-order with time constant ``tau_vel_s``, the
  acceleration limited to ``MPC_ACC_HOR`` / ``MPC_ACC_UP_MAX`` / ``MPC_ACC_DOWN_MAX``;
* yaw P loop (``MC_YAW_P``) -> yaw rate limited to ``MPC_YAWRAUTO_MAX``, followed first-order
  with ``tau_yaw_s``;
* tilt from acceleration (switchable): a multicopter leans into its horizontal acceleration,
  pitch = -atan(a_forward / g), roll = atan(a_right / g), so the camera sees it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ofpilot.guidance.law import wrap_angle_rad as wrap_pi
from ofpilot.messages import Setpoint, VehicleState

GRAVITY_M_S2 = 9.80665

__all__ = ["GRAVITY_M_S2", "TruthState", "VehicleParams", "step", "wrap_pi"]


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Vehicle parameters, named after the PX4 parameters they mimic (indoor values)."""

    mpc_xy_p: float = 0.95
    """MPC_XY_P: horizontal position gain, 1/s (PX4 default 0.95)."""
    mpc_z_p: float = 1.0
    """MPC_Z_P: vertical position gain, 1/s (PX4 default 1.0)."""
    mpc_xy_vel_max_m_s: float = 2.0
    """MPC_XY_VEL_MAX: horizontal speed limit, m/s (PX4 default 12; indoor 2)."""
    mpc_z_vel_max_up_m_s: float = 1.0
    """MPC_Z_VEL_MAX_UP: climb-rate limit, m/s (PX4 default 3; indoor 1)."""
    mpc_z_vel_max_dn_m_s: float = 1.0
    """MPC_Z_VEL_MAX_DN: descent-rate limit, m/s (PX4 default 1.5; indoor 1)."""
    mpc_acc_hor_m_s2: float = 3.0
    """MPC_ACC_HOR: horizontal acceleration limit, m/s^2 (PX4 default 3)."""
    mpc_acc_up_max_m_s2: float = 4.0
    """MPC_ACC_UP_MAX: upward acceleration limit, m/s^2 (PX4 default 4)."""
    mpc_acc_down_max_m_s2: float = 3.0
    """MPC_ACC_DOWN_MAX: downward acceleration limit, m/s^2 (PX4 default 3)."""
    mc_yaw_p: float = 2.8
    """MC_YAW_P: yaw angle gain, 1/s (PX4 default 2.8)."""
    mpc_yawrauto_max_rad_s: float = math.radians(45.0)
    """MPC_YAWRAUTO_MAX: yaw-rate limit, rad/s (PX4 default 45 deg/s)."""
    tau_vel_s: float = 0.25
    """Velocity response time constant, s."""
    tau_yaw_s: float = 0.15
    """Yaw-rate response time constant, s."""
    tilt_from_accel: bool = True
    """Lean into horizontal acceleration (the camera sees the tilt)."""
    size_x_m: float = 0.665
    """Vehicle length, m (the paper's vehicle)."""
    size_y_m: float = 0.665
    """Vehicle width, m (the paper's vehicle: collision radius 1.5 x 0.665/2 = 0.499 m)."""
    size_z_m: float = 0.165
    """Vehicle height, m (the paper's vehicle: collision radius 1.5 x 0.165/2 = 0.124 m)."""


@dataclass(frozen=True, slots=True)
class TruthState:
    """The vehicle's true state in local NED."""

    time_s: float
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rate_rad_s: float = 0.0
    pitch_rate_rad_s: float = 0.0

    def to_vehicle_state(self) -> VehicleState:
        return VehicleState(
            time_s=self.time_s,
            north_m=self.north_m,
            east_m=self.east_m,
            down_m=self.down_m,
            vn_m_s=self.vn_m_s,
            ve_m_s=self.ve_m_s,
            vd_m_s=self.vd_m_s,
            roll_rad=self.roll_rad,
            pitch_rad=self.pitch_rad,
            yaw_rad=self.yaw_rad,
            roll_rate_rad_s=self.roll_rate_rad_s,
            pitch_rate_rad_s=self.pitch_rate_rad_s,
            yaw_rate_rad_s=self.yaw_rate_rad_s,
        )

    def hold_setpoint(self) -> Setpoint:
        """A hold-here setpoint at the current pose."""
        return Setpoint(self.time_s, self.north_m, self.east_m, self.down_m, self.yaw_rad, "hold")


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _limit_norm(a: float, b: float, limit: float) -> tuple[float, float]:
    n = math.hypot(a, b)
    if n > limit > 0.0:
        s = limit / n
        return a * s, b * s
    return a, b


def step(
    state: TruthState, setpoint: Setpoint | None, dt_s: float, params: VehicleParams
) -> TruthState:
    """Advance the vehicle by ``dt_s`` seconds tracking ``setpoint``.

    With no setpoint the vehicle brakes to a stop and keeps its yaw (as a position controller
    with no new target holds).
    """
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be positive, got {dt_s!r}")
    p = params
    if setpoint is None:
        vn_des, ve_des, vd_des = 0.0, 0.0, 0.0
        yaw_rate_des = 0.0
    else:
        vn_des, ve_des = _limit_norm(
            p.mpc_xy_p * (setpoint.north_m - state.north_m),
            p.mpc_xy_p * (setpoint.east_m - state.east_m),
            p.mpc_xy_vel_max_m_s,
        )
        vd_des = _clamp(
            p.mpc_z_p * (setpoint.down_m - state.down_m),
            -p.mpc_z_vel_max_up_m_s,
            p.mpc_z_vel_max_dn_m_s,
        )
        yaw_rate_des = _clamp(
            p.mc_yaw_p * wrap_pi(setpoint.yaw_rad - state.yaw_rad),
            -p.mpc_yawrauto_max_rad_s,
            p.mpc_yawrauto_max_rad_s,
        )

    # First-order velocity response, acceleration limited; dividing by max(tau, dt) keeps a
    # long step from overshooting the desired velocity.
    tau = max(p.tau_vel_s, dt_s)
    an, ae = _limit_norm(
        (vn_des - state.vn_m_s) / tau, (ve_des - state.ve_m_s) / tau, p.mpc_acc_hor_m_s2
    )
    ad = _clamp((vd_des - state.vd_m_s) / tau, -p.mpc_acc_up_max_m_s2, p.mpc_acc_down_max_m_s2)

    vn = state.vn_m_s + an * dt_s
    ve = state.ve_m_s + ae * dt_s
    vd = state.vd_m_s + ad * dt_s
    north = state.north_m + 0.5 * (state.vn_m_s + vn) * dt_s
    east = state.east_m + 0.5 * (state.ve_m_s + ve) * dt_s
    down = state.down_m + 0.5 * (state.vd_m_s + vd) * dt_s

    yaw_blend = min(1.0, dt_s / p.tau_yaw_s)
    yaw_rate = state.yaw_rate_rad_s + (yaw_rate_des - state.yaw_rate_rad_s) * yaw_blend
    yaw = wrap_pi(state.yaw_rad + 0.5 * (state.yaw_rate_rad_s + yaw_rate) * dt_s)

    if p.tilt_from_accel:
        c, s = math.cos(yaw), math.sin(yaw)
        a_fwd = an * c + ae * s
        a_right = -an * s + ae * c
        pitch = -math.atan2(a_fwd, GRAVITY_M_S2)
        roll = math.atan2(a_right, GRAVITY_M_S2)
    else:
        pitch = roll = 0.0

    return replace(
        state,
        time_s=state.time_s + dt_s,
        north_m=north,
        east_m=east,
        down_m=down,
        vn_m_s=vn,
        ve_m_s=ve,
        vd_m_s=vd,
        yaw_rad=yaw,
        yaw_rate_rad_s=yaw_rate,
        roll_rad=roll,
        pitch_rad=pitch,
        roll_rate_rad_s=(roll - state.roll_rad) / dt_s,
        pitch_rate_rad_s=(pitch - state.pitch_rad) / dt_s,
    )
