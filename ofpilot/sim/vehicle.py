"""A multicopter that tracks position + yaw setpoints the way PX4's position controller does.

Pure and clock-free: ``step(state, setpoint, dt_s, params)`` returns the next state. The same
model flies the simulator and the fake autopilot.

Two responses, chosen by ``VehicleParams.response`` (the parameters are configuration:
``ofpilot.sim.config``):

``kinematic`` (the default; a sketch of PX4 ``mc_pos_control`` + ``mc_att_control``):

* position P loop -> desired velocity, ``MPC_XY_P`` / ``MPC_Z_P`` gains, limited to
  ``MPC_XY_VEL_MAX``, ``MPC_Z_VEL_MAX_UP`` / ``MPC_Z_VEL_MAX_DN``;
* velocity follows the desired velocity first-order with time constant ``tau_vel_s``, the
  acceleration limited to ``MPC_ACC_HOR`` / ``MPC_ACC_UP_MAX`` / ``MPC_ACC_DOWN_MAX``;
* yaw P loop (``MC_YAW_P``) -> yaw rate limited to ``MPC_YAWRAUTO_MAX``, followed first-order
  with ``tau_yaw_s``;
* tilt from acceleration (switchable): a multicopter leans into its horizontal acceleration,
  pitch = -atan(a_forward / g), roll = atan(a_right / g), so the camera sees it.

``px4`` (PX4 v1.16's cascade on an SIH-like airframe, fitted to recordings of a real PX4 v1.16
SIH answering OFFBOARD position + yaw steps; docs/design.md, "The fake autopilot against a real
PX4 v1.16 SIH"; ``PX4_SIH_VEHICLE`` holds the fitted values):

* position P (``MPC_XY_P``, ``MPC_Z_P``) -> velocity setpoint, no trajectory smoothing (PX4 feeds
  OFFBOARD position setpoints to the position controller as they come);
* velocity PID (``MPC_XY_VEL_P/I/D_ACC``, ``MPC_Z_VEL_P/I_ACC``, PX4's tracking anti-windup)
  -> acceleration setpoint, tilt-limited (``MPC_TILTMAX_AIR``);
* attitude: roll / pitch follow the tilt the acceleration asks for through a P loop
  (``MC_ROLL_P``/``MC_PITCH_P``) limited to ``MC_ROLLRATE_MAX``, its rate lagging by
  ``tau_rate_s`` (what bounds the jerk and makes the tilt overshoot, as PX4's does);
* the airframe accelerates with its tilt, g*tan(tilt), against a linear drag (SIH_KDV /
  SIH_MASS), vertically through a thrust lag ``tau_thrust_s``;
* yaw: P loop -> yaw rate (``MC_YAWRATE_MAX``), the yaw acceleration limited and lagging (a
  quadrotor's weak yaw authority: PX4 overshoots a 90 deg step by about 11 deg, the model
  by 15, and a few-degree heading step by ~10 %).

Signs (both responses): accelerating forward pitches the nose down (pitch < 0), accelerating
to the right rolls right (roll > 0), as PX4 reports them in ATTITUDE.

``HoverNoise`` adds what a real vehicle does on top (seeded; not part of ``step``): a slow
wander of where it holds and broadband attitude jitter.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from ofpilot.guidance.law import wrap_angle_rad as wrap_pi
from ofpilot.messages import Setpoint, VehicleState
from ofpilot.sim.config import Response, VehicleParams

GRAVITY_M_S2 = 9.80665

__all__ = [
    "GRAVITY_M_S2",
    "PX4_SIH_NOISE",
    "PX4_SIH_VEHICLE",
    "HoverNoise",
    "HoverNoiseParams",
    "NoiseSample",
    "Response",
    "TruthState",
    "VehicleParams",
    "step",
    "wrap_pi",
]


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
    # Controller state of the ``px4`` response (stays 0 with ``kinematic``).
    vel_int_n_m_s2: float = 0.0
    """Velocity integrator, north, m/s^2."""
    vel_int_e_m_s2: float = 0.0
    vel_int_d_m_s2: float = 0.0
    accel_d_m_s2: float = 0.0
    """Vertical acceleration from thrust (after the thrust lag), down, m/s^2."""
    yaw_acc_rad_s2: float = 0.0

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

    def with_estimate_error(
        self, *, north_m: float, east_m: float, vn_m_s: float, ve_m_s: float
    ) -> TruthState:
        """This state with another horizontal position and velocity (``dataclasses.replace``
        spelled out: it runs at the physics rate)."""
        return TruthState(
            self.time_s,
            north_m,
            east_m,
            self.down_m,
            vn_m_s,
            ve_m_s,
            self.vd_m_s,
            self.yaw_rad,
            self.yaw_rate_rad_s,
            self.roll_rad,
            self.pitch_rad,
            self.roll_rate_rad_s,
            self.pitch_rate_rad_s,
            self.vel_int_n_m_s2,
            self.vel_int_e_m_s2,
            self.vel_int_d_m_s2,
            self.accel_d_m_s2,
            self.yaw_acc_rad_s2,
        )

    def with_attitude(
        self,
        *,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
        roll_rate_rad_s: float,
        pitch_rate_rad_s: float,
        yaw_rate_rad_s: float,
    ) -> TruthState:
        """This state with another attitude and body rates (as ``with_estimate_error``)."""
        return TruthState(
            self.time_s,
            self.north_m,
            self.east_m,
            self.down_m,
            self.vn_m_s,
            self.ve_m_s,
            self.vd_m_s,
            yaw_rad,
            yaw_rate_rad_s,
            roll_rad,
            pitch_rad,
            roll_rate_rad_s,
            pitch_rate_rad_s,
            self.vel_int_n_m_s2,
            self.vel_int_e_m_s2,
            self.vel_int_d_m_s2,
            self.accel_d_m_s2,
            self.yaw_acc_rad_s2,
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


def _position_loop(
    state: TruthState,
    setpoint: Setpoint | None,
    p: VehicleParams,
    *,
    yaw_rate_max_rad_s: float,
) -> tuple[float, float, float, float]:
    """PX4's position P loop: velocity setpoint (north, east, down, m/s, speed-limited) and
    yaw-rate setpoint (rad/s); all zero without a setpoint."""
    if setpoint is None:
        return 0.0, 0.0, 0.0, 0.0
    vn, ve = _limit_norm(
        p.mpc_xy_p * (setpoint.north_m - state.north_m),
        p.mpc_xy_p * (setpoint.east_m - state.east_m),
        p.mpc_xy_vel_max_m_s,
    )
    vd = _clamp(
        p.mpc_z_p * (setpoint.down_m - state.down_m),
        -p.mpc_z_vel_max_up_m_s,
        p.mpc_z_vel_max_dn_m_s,
    )
    yaw_rate = _clamp(
        p.mc_yaw_p * wrap_pi(setpoint.yaw_rad - state.yaw_rad),
        -yaw_rate_max_rad_s,
        yaw_rate_max_rad_s,
    )
    return vn, ve, vd, yaw_rate


def step(
    state: TruthState,
    setpoint: Setpoint | None,
    dt_s: float,
    params: VehicleParams,
    *,
    velocity_error: tuple[float, float] = (0.0, 0.0),
) -> TruthState:
    """Advance the vehicle by ``dt_s`` seconds tracking ``setpoint``.

    ``velocity_error`` (north, east, m/s; ``px4`` response only): the error of the velocity
    estimate the controller holds (true − estimated), so the vehicle moves by it.

    With no setpoint the vehicle brakes to a stop and keeps its yaw (as a position controller
    with no new target holds).
    """
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be positive, got {dt_s!r}")
    p = params
    if p.response == "px4":
        return _step_px4(state, setpoint, dt_s, p, velocity_error)
    vn_des, ve_des, vd_des, yaw_rate_des = _position_loop(
        state, setpoint, p, yaw_rate_max_rad_s=p.mpc_yawrauto_max_rad_s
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

    # The constructor, not dataclasses.replace: this runs at the physics rate.
    return TruthState(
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
        vel_int_n_m_s2=state.vel_int_n_m_s2,
        vel_int_e_m_s2=state.vel_int_e_m_s2,
        vel_int_d_m_s2=state.vel_int_d_m_s2,
        accel_d_m_s2=state.accel_d_m_s2,
        yaw_acc_rad_s2=state.yaw_acc_rad_s2,
    )


def _step_px4(
    state: TruthState,
    setpoint: Setpoint | None,
    dt: float,
    p: VehicleParams,
    velocity_error: tuple[float, float] = (0.0, 0.0),
) -> TruthState:
    """The ``px4`` response: PX4 v1.16 ``PositionControl`` + attitude loop on an SIH-like
    airframe (semi-implicit Euler; fitted at dt = 0.01 s)."""
    g = GRAVITY_M_S2
    s = state
    vn_sp, ve_sp, vd_sp, yaw_rate_sp = _position_loop(
        s, setpoint, p, yaw_rate_max_rad_s=p.mc_yawrate_max_rad_s
    )
    c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)

    # The velocity derivative the D term uses: the acceleration the airframe has now.
    a_fwd = -g * math.tan(s.pitch_rad)
    a_right = g * math.tan(s.roll_rad)
    dvn = a_fwd * c - a_right * sn - p.drag_per_s * s.vn_m_s
    dve = a_fwd * sn + a_right * c - p.drag_per_s * s.ve_m_s

    # Velocity PID -> acceleration setpoint (PositionControl::_velocityControl).
    # It holds its velocity estimate, which errs by ``velocity_error``.
    en = vn_sp - (s.vn_m_s - velocity_error[0])
    ee = ve_sp - (s.ve_m_s - velocity_error[1])
    ed = vd_sp - s.vd_m_s
    an = p.mpc_xy_vel_p_acc * en + s.vel_int_n_m_s2 - p.mpc_xy_vel_d_acc * dvn
    ae = p.mpc_xy_vel_p_acc * ee + s.vel_int_e_m_s2 - p.mpc_xy_vel_d_acc * dve
    ad = _clamp(p.mpc_z_vel_p_acc * ed + s.vel_int_d_m_s2, -g, 0.75 * g)
    lan, lae = _limit_norm(an, ae, g * math.tan(p.mpc_tiltmax_air_rad))
    # PX4's tracking anti-windup: a saturated output bleeds the integrator.
    arw = 2.0 / p.mpc_xy_vel_p_acc
    int_n = s.vel_int_n_m_s2 + p.mpc_xy_vel_i_acc * (en - arw * (an - lan)) * dt
    int_e = s.vel_int_e_m_s2 + p.mpc_xy_vel_i_acc * (ee - arw * (ae - lae)) * dt
    int_d = _clamp(s.vel_int_d_m_s2 + p.mpc_z_vel_i_acc * ed * dt, -g, g)

    # Attitude: the tilt the acceleration asks for, in the body frame, through a rate-limited
    # P loop whose rate lags.
    pitch_sp = -math.atan2(lan * c + lae * sn, g)
    roll_sp = math.atan2(-lan * sn + lae * c, g)
    rmax = p.mc_rp_rate_max_rad_s
    blend = min(1.0, dt / p.tau_rate_s)
    pitch_rate_sp = _clamp(p.mc_att_p * (pitch_sp - s.pitch_rad), -rmax, rmax)
    roll_rate_sp = _clamp(p.mc_att_p * (roll_sp - s.roll_rad), -rmax, rmax)
    pitch_rate = s.pitch_rate_rad_s + (pitch_rate_sp - s.pitch_rate_rad_s) * blend
    roll_rate = s.roll_rate_rad_s + (roll_rate_sp - s.roll_rate_rad_s) * blend
    pitch = s.pitch_rad + pitch_rate * dt
    roll = s.roll_rad + roll_rate * dt
    accel_d = s.accel_d_m_s2 + (ad - s.accel_d_m_s2) * min(1.0, dt / p.tau_thrust_s)

    # The airframe: it accelerates where it leans, against its drag.
    a_fwd = -g * math.tan(pitch)
    a_right = g * math.tan(roll)
    vn = s.vn_m_s + (a_fwd * c - a_right * sn - p.drag_per_s * s.vn_m_s) * dt
    ve = s.ve_m_s + (a_fwd * sn + a_right * c - p.drag_per_s * s.ve_m_s) * dt
    vd = s.vd_m_s + (accel_d - p.drag_per_s * s.vd_m_s) * dt

    # Yaw: a rate-limited P loop, the yaw acceleration limited and lagging.
    yaw_acc_sp = _clamp(
        p.yaw_rate_gain_per_s * (yaw_rate_sp - s.yaw_rate_rad_s),
        -p.yaw_acc_max_rad_s2,
        p.yaw_acc_max_rad_s2,
    )
    yaw_acc = s.yaw_acc_rad_s2 + (yaw_acc_sp - s.yaw_acc_rad_s2) * min(1.0, dt / p.tau_yaw_acc_s)
    yaw_rate = s.yaw_rate_rad_s + yaw_acc * dt

    return TruthState(
        time_s=s.time_s + dt,
        north_m=s.north_m + vn * dt,
        east_m=s.east_m + ve * dt,
        down_m=s.down_m + vd * dt,
        vn_m_s=vn,
        ve_m_s=ve,
        vd_m_s=vd,
        yaw_rad=wrap_pi(s.yaw_rad + yaw_rate * dt),
        yaw_rate_rad_s=yaw_rate,
        roll_rad=roll,
        pitch_rad=pitch,
        roll_rate_rad_s=roll_rate,
        pitch_rate_rad_s=pitch_rate,
        vel_int_n_m_s2=int_n,
        vel_int_e_m_s2=int_e,
        vel_int_d_m_s2=int_d,
        accel_d_m_s2=accel_d,
        yaw_acc_rad_s2=yaw_acc,
    )


PX4_SIH_VEHICLE = VehicleParams(
    response="px4",
    mpc_xy_vel_max_m_s=12.0,  # PX4 defaults: the recorded 3 m step asked for 2.75 m/s
    mpc_z_vel_max_up_m_s=3.0,
    mpc_z_vel_max_dn_m_s=1.5,
    mc_yaw_p=2.30,  # effective (MC_YAW_P 2.8 through MC_YAW_WEIGHT and the rate loop; fitted)
)
"""PX4 v1.16 SIH at its defaults, as recorded (``../shared/real-px4``)."""


@dataclass(frozen=True, slots=True)
class HoverNoiseParams:
    """What a real vehicle adds to the controller's response: where it holds wanders slowly
    (a Gauss-Markov process, per axis), and its attitude jitters. The jitter of each axis is a
    resonant low-frequency part (an angle wobble, ``jitter_freq_hz``; its rate SD given) plus
    a white part on the rate only (as a gyro's); the rate SD is their quadrature sum."""

    wander_xy_sd_m: float = 0.0
    """Horizontal wander SD per axis, m."""
    wander_z_sd_m: float = 0.0
    """Vertical wander SD, m."""
    wander_tau_s: float = 4.0
    """Correlation time of the horizontal wander, s."""
    wander_z_tau_s: float = 15.0
    """Correlation time of the vertical wander, s (slower: PX4's z offset held for a hover)."""
    wander_smooth_s: float = 2.0
    """Low-pass on the wander (keeps its velocity small), s."""
    roll_rate_lf_sd_rad_s: float = 0.0
    roll_rate_hf_sd_rad_s: float = 0.0
    pitch_rate_lf_sd_rad_s: float = 0.0
    pitch_rate_hf_sd_rad_s: float = 0.0
    yaw_rate_lf_sd_rad_s: float = 0.0
    yaw_rate_hf_sd_rad_s: float = 0.0
    velocity_error_fwd_sd_m_s: float = 0.0
    """SD of the error of the autopilot's velocity estimate along the body's x axis, m/s: its
    velocity loop holds the estimate, so the vehicle truly moves by the error, and it reports
    the estimate (a Gauss-Markov process of ``velocity_error_tau_s``)."""
    velocity_error_right_sd_m_s: float = 0.0
    """The same along the body's y axis, m/s (PX4 SIH: its accelerometer is noisiest there)."""
    velocity_error_tau_s: float = 1.3
    """Correlation time of the velocity-estimate error, s."""
    position_error_tau_s: float = 0.7
    """How fast the estimator takes out of its position what the velocity error put in, s:
    the position estimate errs by the velocity error through a first-order lag of this time
    constant (PX4 SIH on relayed truth: 0.04 / 0.10 m SD forward / right)."""
    jitter_freq_hz: float = 1.5
    """Centre of the low-frequency jitter, Hz."""
    jitter_damping: float = 0.5
    """Damping ratio of the low-frequency jitter (its bandwidth)."""


PX4_SIH_NOISE = HoverNoiseParams(
    wander_xy_sd_m=0.25,
    velocity_error_fwd_sd_m_s=0.08,
    velocity_error_right_sd_m_s=0.17,
    velocity_error_tau_s=1.3,
    wander_z_sd_m=0.08,
    roll_rate_lf_sd_rad_s=0.086,
    roll_rate_hf_sd_rad_s=0.070,
    pitch_rate_lf_sd_rad_s=0.015,
    pitch_rate_hf_sd_rad_s=0.040,
    yaw_rate_lf_sd_rad_s=0.010,
    yaw_rate_hf_sd_rad_s=0.015,
)
"""PX4 v1.16 SIH hovering at a fixed OFFBOARD target (recorded): horizontal hold error
0.32 m mean / 0.6 m max, roll-rate SD 0.11 rad/s (half its power above 4 Hz), pitch-rate SD
0.05 rad/s (~65 % above 4 Hz), yaw-rate SD 0.02-0.03 rad/s. Its velocity estimate (EKF2 on
SIH's IMU, flown on relayed ground truth) errs by 0.08 / 0.17 m/s SD forward / right (the
medians of 66 daemon flights; correlation time 1.2-1.5 s) -- docs/realloop.md."""


@dataclass(frozen=True, slots=True)
class NoiseSample:
    """One step of ``HoverNoise``: add the offsets to the hold target and the attitude terms
    to the reported attitude and body rates."""

    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    roll_rate_rad_s: float = 0.0
    pitch_rate_rad_s: float = 0.0
    yaw_rate_rad_s: float = 0.0
    v_err_fwd_m_s: float = 0.0
    v_err_right_m_s: float = 0.0
    p_err_fwd_m: float = 0.0
    p_err_right_m: float = 0.0

    def is_zero(self) -> bool:
        """``self == NoiseSample()``, stopping at the first non-zero field (it runs at the
        physics rate)."""
        return (
            self.north_m == 0.0
            and self.east_m == 0.0
            and self.down_m == 0.0
            and self.roll_rad == 0.0
            and self.pitch_rad == 0.0
            and self.yaw_rad == 0.0
            and self.roll_rate_rad_s == 0.0
            and self.pitch_rate_rad_s == 0.0
            and self.yaw_rate_rad_s == 0.0
            and self.v_err_fwd_m_s == 0.0
            and self.v_err_right_m_s == 0.0
            and self.p_err_fwd_m == 0.0
            and self.p_err_right_m == 0.0
        )

    def velocity_error_ned(self, yaw_rad: float) -> tuple[float, float]:
        """The velocity estimate's error (true − estimated), north and east, m/s."""
        return _ned(self.v_err_fwd_m_s, self.v_err_right_m_s, yaw_rad)

    def position_error_ned(self, yaw_rad: float) -> tuple[float, float]:
        """The position estimate's error (true − estimated) that the velocity error leaves,
        north and east, m."""
        return _ned(self.p_err_fwd_m, self.p_err_right_m, yaw_rad)

    def held_target(self, sp: Setpoint, yaw_rad: float, *, height: bool = True) -> Setpoint:
        """The point the vehicle truly holds for target ``sp``: off by the wander and, since
        the autopilot holds its estimate there, by the estimate's position error; ``height``
        off: the wander leaves the height alone."""
        pn, pe = self.position_error_ned(yaw_rad)
        return Setpoint(
            sp.time_s,
            sp.north_m + self.north_m + pn,
            sp.east_m + self.east_m + pe,
            sp.down_m + (self.down_m if height else 0.0),
            sp.yaw_rad,
            sp.kind,
        )

    def estimated(self, tr: TruthState) -> TruthState:
        """``tr`` (as the camera sees it) as the autopilot reports it: its position and
        velocity estimates' errors taken off."""
        pn, pe = self.position_error_ned(tr.yaw_rad)
        vn, ve = self.velocity_error_ned(tr.yaw_rad)
        if pn == pe == vn == ve == 0.0:
            return tr
        return tr.with_estimate_error(
            north_m=tr.north_m - pn,
            east_m=tr.east_m - pe,
            vn_m_s=tr.vn_m_s - vn,
            ve_m_s=tr.ve_m_s - ve,
        )

    def reported(self, tr: TruthState) -> VehicleState:
        """``tr`` as the autopilot reports it (``estimated``), as a ``VehicleState``."""
        return self.estimated(tr).to_vehicle_state()

    def on_attitude(self, tr: TruthState) -> TruthState:
        """``tr`` with the attitude jitter added: the attitude and body rates as the
        autopilot reports them and the camera sees them."""
        return tr.with_attitude(
            roll_rad=tr.roll_rad + self.roll_rad,
            pitch_rad=tr.pitch_rad + self.pitch_rad,
            yaw_rad=wrap_pi(tr.yaw_rad + self.yaw_rad),
            roll_rate_rad_s=tr.roll_rate_rad_s + self.roll_rate_rad_s,
            pitch_rate_rad_s=tr.pitch_rate_rad_s + self.pitch_rate_rad_s,
            yaw_rate_rad_s=tr.yaw_rate_rad_s + self.yaw_rate_rad_s,
        )


def _ned(fwd: float, right: float, yaw_rad: float) -> tuple[float, float]:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return fwd * c - right * s, fwd * s + right * c


class _Wander:
    """A second-order Gauss-Markov process with SD ``sd``: stationary from the start, or
    (``from_rest``) starting at zero and growing to its SD over its correlation time."""

    def __init__(
        self,
        rng: random.Random,
        sd: float,
        tau_s: float,
        smooth_s: float,
        *,
        from_rest: bool = False,
    ) -> None:
        self._rng = rng
        self._tau = tau_s
        self._smooth = smooth_s
        k = tau_s / (tau_s + smooth_s)
        self._sd1 = sd / math.sqrt(k) if sd > 0 else 0.0
        self.x1 = rng.gauss(0.0, self._sd1) if sd > 0 else 0.0
        if smooth_s > 0.0:
            spread = math.sqrt(max(sd * sd - k * k * self._sd1**2, 0.0))
            self.x2 = k * self.x1 + rng.gauss(0.0, spread)
        else:
            self.x2 = self.x1  # no low-pass: first order
        if from_rest:  # the draws above still made: the rest of the seed's noise is unchanged
            self.x1 = self.x2 = 0.0

    def step(self, dt: float) -> float:
        if self._sd1 == 0.0:
            return 0.0
        self.x1 += -self.x1 / self._tau * dt + self._sd1 * math.sqrt(
            2.0 * dt / self._tau
        ) * self._rng.gauss(0.0, 1.0)
        if self._smooth > 0.0:
            self.x2 += (self.x1 - self.x2) * min(1.0, dt / self._smooth)
        else:
            self.x2 = self.x1
        return self.x2


class _Jitter:
    """A resonant angle wobble whose rate has SD ``lf_sd`` plus white rate noise ``hf_sd``."""

    def __init__(
        self, rng: random.Random, lf_sd: float, hf_sd: float, freq_hz: float, zeta: float
    ) -> None:
        self._rng = rng
        self._w = 2.0 * math.pi * freq_hz
        self._zeta = zeta
        self._q = lf_sd * math.sqrt(4.0 * zeta * self._w)
        self._hf = hf_sd
        self.angle = rng.gauss(0.0, lf_sd / self._w) if lf_sd > 0 else 0.0
        self.rate = rng.gauss(0.0, lf_sd) if lf_sd > 0 else 0.0

    def step(self, dt: float) -> tuple[float, float]:
        """(angle, rate) offsets, rad and rad/s."""
        w = self._w
        if self._q > 0.0:
            self.rate += (-2.0 * self._zeta * w * self.rate - w * w * self.angle) * dt + self._q * (
                math.sqrt(dt) * self._rng.gauss(0.0, 1.0)
            )
            self.angle += self.rate * dt
        hf = self._rng.gauss(0.0, self._hf) if self._hf > 0.0 else 0.0
        return self.angle, self.rate + hf


class HoverNoise:
    """Seeded ``HoverNoiseParams`` in time: ``step(dt_s)`` -> ``NoiseSample``."""

    def __init__(
        self, params: HoverNoiseParams, seed: int = 0, *, wander_from_rest: bool = False
    ) -> None:
        """``wander_from_rest``: the hold's wander starts at zero, as for a vehicle engaged at
        rest on the target it was just given (the lockstep start; the real-flight rig
        switches only on a vehicle at rest at its start, and the daemon's first hold is the
        pose it reports there). Stationary from the start, the wander's first value, 0.25 m
        SD a side, was a step of the held point at the engage: the vehicle flew it within a
        second (0.28 m/s toward the wall for seed 13 of the L, 0.58 m from it)."""
        self.params = p = params
        rng = random.Random(seed)
        rest = wander_from_rest
        self._n = _Wander(rng, p.wander_xy_sd_m, p.wander_tau_s, p.wander_smooth_s, from_rest=rest)
        self._e = _Wander(rng, p.wander_xy_sd_m, p.wander_tau_s, p.wander_smooth_s, from_rest=rest)
        self._d = _Wander(rng, p.wander_z_sd_m, p.wander_z_tau_s, p.wander_smooth_s, from_rest=rest)
        f, z = p.jitter_freq_hz, p.jitter_damping
        self._roll = _Jitter(rng, p.roll_rate_lf_sd_rad_s, p.roll_rate_hf_sd_rad_s, f, z)
        self._pitch = _Jitter(rng, p.pitch_rate_lf_sd_rad_s, p.pitch_rate_hf_sd_rad_s, f, z)
        self._yaw = _Jitter(rng, p.yaw_rate_lf_sd_rad_s, p.yaw_rate_hf_sd_rad_s, f, z)
        self._v_fwd = _Wander(rng, p.velocity_error_fwd_sd_m_s, p.velocity_error_tau_s, 0.0)
        self._v_right = _Wander(rng, p.velocity_error_right_sd_m_s, p.velocity_error_tau_s, 0.0)
        self._p_fwd = 0.0
        self._p_right = 0.0

    def step(self, dt_s: float) -> NoiseSample:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        r, rr = self._roll.step(dt_s)
        pt, pr = self._pitch.step(dt_s)
        y, yr = self._yaw.step(dt_s)
        vf, vr = self._v_fwd.step(dt_s), self._v_right.step(dt_s)
        lag = min(1.0, dt_s / self.params.position_error_tau_s)
        self._p_fwd += vf * dt_s - self._p_fwd * lag
        self._p_right += vr * dt_s - self._p_right * lag
        return NoiseSample(
            self._n.step(dt_s),
            self._e.step(dt_s),
            self._d.step(dt_s),
            r,
            pt,
            y,
            rr,
            pr,
            yr,
            vf,
            vr,
            self._p_fwd,
            self._p_right,
        )
