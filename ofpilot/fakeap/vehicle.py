"""The vehicle as the fake autopilot flies it: ``ofpilot.sim.vehicle.step`` with what an
autopilot adds around it -- the target of the mode it is in (OFFBOARD / GUIDED setpoints, the
hold where a mode began, AUTO.TAKEOFF at MPC_TKO_SPEED, AUTO.LAND at MPC_LAND_SPEED), ground
contact, the land detector, the hover noise and the estimate's error.

Pure: time, arming and the mode (``ofpilot.fakeap.commander``) are arguments.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import replace

from ofpilot.fakeap.commander import LANDING_MODES, Personality
from ofpilot.messages import Setpoint
from ofpilot.sim.vehicle import HoverNoise, NoiseSample, TruthState, VehicleParams, step, wrap_pi

PX4_LAND_DETECT_S = 3.5
"""PX4 SIH's land detector reported ON_GROUND ~3.5 s after touchdown (recorded); the
COM_DISARM_LAND delay starts then."""
GUIDED_MODES = ("OFFBOARD", "GUIDED")


class EstimateError:
    """Reported minus true position (north, east, down), m: a fixed ``offset_m``, a slow z
    wander of amplitude ``z_wander_m`` (PX4 at rest wanders about 0.3 m) and, in each report,
    white noise of SD ``noise_m``. Seeded: the wander's phase and the noise come from
    ``seed``."""

    def __init__(
        self,
        *,
        seed: int,
        offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        z_wander_m: float = 0.3,
        z_wander_period_s: float = 40.0,
        noise_m: float = 0.0,
    ) -> None:
        self.offset_m = offset_m
        self.z_wander_m = z_wander_m
        self.z_wander_period_s = z_wander_period_s
        self.noise_m = noise_m
        self._phase_rad = random.Random(seed).uniform(0.0, 2.0 * math.pi)
        self._rng = random.Random(seed + 2)

    def at(self, t_s: float) -> tuple[float, float, float]:
        """The error at ``t_s`` without the white noise."""
        n, e, d = self.offset_m
        wander = self.z_wander_m * math.sin(
            2.0 * math.pi * t_s / self.z_wander_period_s + self._phase_rad
        )
        return n, e, d + wander

    def draw(self, t_s: float) -> tuple[float, float, float]:
        """The error of one report at ``t_s``: ``at`` plus a fresh draw of the white noise."""
        n, e, d = self.at(t_s)
        sd = self.noise_m
        if sd > 0.0:
            g = self._rng.gauss
            n, e, d = n + g(0.0, sd), e + g(0.0, sd), d + g(0.0, sd)
        return n, e, d


class Vehicle:
    """The airframe under the fake autopilot.

    ``autopilot_params``: the autopilot's parameters, read live (MPC_LAND_SPEED,
    MPC_TKO_SPEED); ``hover_noise``: how the airframe wanders and jitters in the air (None:
    it flies clean). Targets are in the reported (estimate) frame, as an autopilot flies its
    estimate; ``truth`` is where the vehicle really is.
    """

    def __init__(
        self,
        params: VehicleParams,
        *,
        personality: Personality,
        autopilot_params: Mapping[str, tuple[float, int]],
        start: TruthState,
        estimate: EstimateError,
        hover_noise: HoverNoise | None = None,
    ) -> None:
        self.params = params
        self.personality = personality
        self._ap_params = autopilot_params
        self.truth = start
        self.ground_down_m = 0.0
        self.estimate = estimate
        self._noise = hover_noise
        self._noise_now = NoiseSample()
        self.target: Setpoint | None = None
        """The OFFBOARD / GUIDED target (reported frame)."""
        self.takeoff_down_m: float | None = None
        """Where a takeoff climbs to (true frame, as ``ground_down_m``), m; None: no takeoff."""
        self.landed_since_s: float | None = 0.0
        self.land_detected_s: float | None = 0.0
        """When the land detector said on-ground (None: in the air)."""
        self._hold: TruthState | None = None
        self._face_travel = False

    # -- what the autopilot reports --------------------------------------------------------

    def on_ground(self) -> bool:
        return self.truth.down_m >= self.ground_down_m - 0.02 and abs(self.truth.vd_m_s) < 0.1

    def _flying_noise(self, armed: bool) -> NoiseSample | None:
        """This step's hover noise while the vehicle is in the air (None on the ground)."""
        if self._noise is None or not armed or self.on_ground():
            return None
        return self._noise_now

    def estimated(self, tr: TruthState, *, armed: bool) -> TruthState:
        """Position and velocity as the estimate has them in the air (``NoiseSample.estimated``:
        the velocity estimate's error and what it leaves in the position)."""
        noise = self._flying_noise(armed)
        return tr if noise is None else noise.estimated(tr)

    def attitude_jittered(self, tr: TruthState, *, armed: bool) -> TruthState:
        """``tr`` with the airframe's hover jitter in the air, as ATTITUDE / ODOMETRY report it
        and HIL_STATE_QUATERNION carries it."""
        noise = self._flying_noise(armed)
        return tr if noise is None else noise.on_attitude(tr)

    def reported_position(self, now_s: float) -> tuple[float, float, float]:
        """The position LOCAL_POSITION_NED / ODOMETRY report: the truth plus the estimate's
        error, with a fresh draw of its white noise."""
        tr = self.truth
        err_n, err_e, err_d = self.estimate.draw(now_s)
        return tr.north_m + err_n, tr.east_m + err_e, tr.down_m + err_d

    def reported_pose(self, now_s: float) -> tuple[float, float, float, float]:
        """(north_m, east_m, down_m, yaw_rad) as reported, without the white noise and the
        attitude jitter."""
        tr = self.truth
        err_n, err_e, err_d = self.estimate.at(now_s)
        return tr.north_m + err_n, tr.east_m + err_e, tr.down_m + err_d, wrap_pi(tr.yaw_rad)

    # -- what the autopilot decides --------------------------------------------------------

    def mode_entered(self, mode: str) -> None:
        """A new mode holds where it began; ArduPilot keeps no old target across mode changes
        (PX4 flies the newest setpoint)."""
        self._hold = None
        if mode not in GUIDED_MODES:
            self._face_travel = False
        if mode == "GUIDED" and self.personality == "ardupilot":
            self.target = None

    def armed_here(self) -> None:
        """Armed: the ground is where it stands."""
        self.ground_down_m = self.truth.down_m
        self._hold = None

    def hold(self, at: TruthState) -> None:
        """Hold ``at`` (true frame) until the mode changes."""
        self._hold = at

    def px4_setpoint(
        self, now_s: float, north_m: float, east_m: float, down_m: float, yaw_rad: float | None
    ) -> None:
        """PX4's OFFBOARD target; no yaw: the last target's (or the vehicle's) heading."""
        if yaw_rad is None:
            yaw_rad = self.target.yaw_rad if self.target else self.truth.yaw_rad
        self.target = Setpoint(now_s, north_m, east_m, down_m, yaw_rad)

    def guided_target(
        self,
        now_s: float,
        ned_m: tuple[float, float, float],
        yaw_rad: float,
        *,
        relative: bool,
        face_travel: bool,
    ) -> None:
        """ArduCopter's GUIDED target (``relative``: offsets from the current position);
        ``face_travel``: the vehicle faces its direction of travel (yaw ignored)."""
        n, e, d = ned_m
        if relative:
            err_n, err_e, err_d = self.estimate.at(now_s)
            tr = self.truth
            n, e, d = tr.north_m + err_n + n, tr.east_m + err_e + e, tr.down_m + err_d + d
        self._face_travel = face_travel
        self.target = Setpoint(now_s, n, e, d, yaw_rad)
        self.takeoff_down_m = None

    def stop(self) -> None:
        """ArduCopter on a bad target: stop and hold."""
        self.target = None
        self._hold = None

    def _hold_here(self, tr: TruthState) -> TruthState:
        if self._hold is None:
            # Hold where the mode began; the position controller brakes back to it.
            self._hold = tr
        return self._hold

    # -- the physics step ------------------------------------------------------------------

    def step(self, dt_s: float, now_s: float, *, armed: bool, mode: str) -> bool:
        """One physics step of ``dt_s`` at ``now_s`` in ``mode``; True when it completed a
        takeoff (the caller ends AUTO.TAKEOFF; an ArduCopter GUIDED climb holds there)."""
        if self._noise is not None:
            self._noise_now = self._noise.step(dt_s)
        tr = self.truth
        err_n, err_e, bias = self.estimate.at(now_s)
        if not armed:
            self.truth = _at_rest(tr, now_s)
            return False
        px4_like = self.params.response == "px4"
        z_noise = True  # the hold wanders vertically too (not while landing or taking off)
        took_off = False
        if mode in GUIDED_MODES and self.target is not None:
            t = self.target
            yaw = t.yaw_rad
            if self._face_travel:
                dn, de = t.north_m - tr.north_m, t.east_m - tr.east_m
                yaw = math.atan2(de, dn) if math.hypot(dn, de) > 0.2 else tr.yaw_rad
            sp = Setpoint(now_s, t.north_m - err_n, t.east_m - err_e, t.down_m - bias, yaw)
        elif mode in LANDING_MODES:
            h = self._hold_here(tr)
            down = self.ground_down_m + 1.0
            if px4_like:  # PX4 descends at MPC_LAND_SPEED (recorded: 0.7-0.9 m/s)
                down = tr.down_m + float(self._ap_params["MPC_LAND_SPEED"][0]) / self.params.mpc_z_p
            sp = Setpoint(now_s, h.north_m, h.east_m, down, h.yaw_rad)
            z_noise = False
        elif self.takeoff_down_m is not None and mode in ("AUTO.TAKEOFF", "GUIDED"):
            h = self._hold_here(tr)
            down = self.takeoff_down_m
            if px4_like and self.personality == "px4":  # climbs at MPC_TKO_SPEED
                tko = float(self._ap_params["MPC_TKO_SPEED"][0]) / self.params.mpc_z_p
                down = max(down, tr.down_m - tko)
            sp = Setpoint(now_s, h.north_m, h.east_m, down, h.yaw_rad)
            z_noise = False
            if abs(tr.down_m - self.takeoff_down_m) < 0.1:
                took_off = True
                if mode == "GUIDED":  # ArduCopter GUIDED takeoff done: hold there as its target
                    self.target = Setpoint(
                        now_s,
                        h.north_m + err_n,
                        h.east_m + err_e,
                        self.takeoff_down_m + bias,
                        h.yaw_rad,
                    )
                self.takeoff_down_m = None
        else:
            h = self._hold_here(tr)
            sp = Setpoint(now_s, h.north_m, h.east_m, h.down_m, h.yaw_rad)
        on_ground = self.on_ground()
        # ArduCopter in GUIDED on the ground ignores position targets until a takeoff command.
        copter_idle = self.personality == "ardupilot" and on_ground and self.takeoff_down_m is None
        if copter_idle or (on_ground and sp.down_m >= self.ground_down_m - 0.05):
            # Sitting on the ground with nowhere to climb to: the motors idle.
            self.truth = _at_rest(tr, now_s, down_m=self.ground_down_m)
        else:
            noise = self._noise_now if self._noise is not None and not on_ground else None
            if noise is not None:
                # Where a real vehicle holds wanders (PX4 SIH: ~0.3 m from its target).
                sp = noise.held_target(sp, tr.yaw_rad, height=z_noise)
            v_err = noise.velocity_error_ned(tr.yaw_rad) if noise is not None else (0.0, 0.0)
            nxt = step(tr, sp, dt_s, self.params, velocity_error=v_err)
            if nxt.down_m > self.ground_down_m:  # ground contact
                nxt = replace(nxt, down_m=self.ground_down_m, vd_m_s=0.0)
            self.truth = replace(nxt, time_s=now_s)
        self._detect_land(now_s)
        return took_off

    def _detect_land(self, now_s: float) -> None:
        """The land detector: at once on ArduCopter, ``PX4_LAND_DETECT_S`` after touchdown on
        PX4."""
        if not self.on_ground():
            self.landed_since_s = None
            self.land_detected_s = None
            return
        if self.landed_since_s is None:
            self.landed_since_s = now_s
        if self.land_detected_s is None and (
            self.personality != "px4" or now_s - self.landed_since_s >= PX4_LAND_DETECT_S
        ):
            self.land_detected_s = now_s


def _at_rest(tr: TruthState, now: float, **kw: float) -> TruthState:
    """``tr`` standing still, level, its controller state reset (PX4 resets its integrators
    on the ground)."""
    return replace(
        tr,
        time_s=now,
        vn_m_s=0.0,
        ve_m_s=0.0,
        vd_m_s=0.0,
        yaw_rate_rad_s=0.0,
        roll_rad=0.0,
        pitch_rad=0.0,
        roll_rate_rad_s=0.0,
        pitch_rate_rad_s=0.0,
        vel_int_n_m_s2=0.0,
        vel_int_e_m_s2=0.0,
        vel_int_d_m_s2=0.0,
        accel_d_m_s2=0.0,
        yaw_acc_rad_s2=0.0,
        **kw,
    )
