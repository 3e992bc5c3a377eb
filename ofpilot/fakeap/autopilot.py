"""A fake autopilot that speaks real MAVLink on real sockets and behaves like PX4 (or, with a
switch, like ArduCopter) where ofpilot depends on it (docs/design.md §4).

PX4 personality (observed on PX4 v1.16 SITL; checked against recordings of a real PX4 v1.16
SIH by tests/fakeap/test_px4_recordings.py, numbers in docs/design.md):
* sits where PX4 SITL's offboard-API link does: listens on UDP 14580, sends to 14540; a ground
  station link listens on 18570 and sends to 14550;
* streams ATTITUDE ~100 Hz, LOCAL_POSITION_NED and ODOMETRY ~33 Hz, SYS_STATUS and
  EXTENDED_SYS_STATE 5 Hz, HEARTBEAT 1 Hz with ``custom_mode = main << 16 | sub << 24`` and
  PX4's ``base_mode`` flags, CURRENT_MODE (436: standard mode, custom mode and the user's
  ``intended_custom_mode``) every 2 s or at the interval SET_MESSAGE_INTERVAL asks -- but, as
  PX4 sends it only on a fresh vehicle_status (2 Hz, and on every change), never faster than
  that: asked for 5 Hz, PX4 sent 2 Hz and showed a change up to one interval late;
* OFFBOARD and the offboard-loss failsafe as ``ofpilot.fakeap.commander`` says; DO_SET_MODE is
  acknowledged twice; while the failsafe lasts HEARTBEAT.system_status is CRITICAL and
  CURRENT_MODE keeps the intended mode OFFBOARD;
* the vehicle is ``PX4_SIH_VEHICLE`` (PX4's cascade as recorded: lag, overshoot, tilt) with
  ``PX4_SIH_NOISE`` (the hold wanders ~0.3 m, the attitude jitters) unless the config names
  another; AUTO.TAKEOFF climbs at MPC_TKO_SPEED and AUTO.LAND descends at MPC_LAND_SPEED;
* the local z estimate wanders +-0.3 m (a slow seeded drift), so "z at rest" is not 0;
* its ground truth: HIL_STATE_QUATERNION as PX4 SIH builds it (the true attitude quaternion
  and body rates, latitude / longitude 1e-7 deg, altitude mm, NED velocity cm/s, ``time_usec``
  0), only while SET_MESSAGE_INTERVAL asks for it (PX4 does not stream it on the offboard
  link); the local frame's origin as GPS_GLOBAL_ORIGIN once at start and on
  MAV_CMD_REQUEST_MESSAGE. Its attitude and rates jitter as ATTITUDE's do (on PX4 SIH the
  airframe itself jitters: truth and estimate agree to 0.003 rad); the reported pose differs
  from it by the z wander, the velocity estimate's error and, when configured, a fixed offset
  and white noise (``estimate_offset_m``, ``estimate_noise_m``).

ArduCopter personality (observed on ArduCopter 4.7-dev SITL): TCP server on 5760; nothing but
HEARTBEAT is streamed until SET_MESSAGE_INTERVAL asks; modes STABILIZE 0, GUIDED 4, LAND 9;
position targets are ignored outside GUIDED, never acknowledged and never expire; a bad frame or
type_mask stops the vehicle and holds; when the yaw bit is ignored the vehicle faces its
direction of travel; takeoff (MAV_CMD_NAV_TAKEOFF) in GUIDED climbs to param7 m above home.

External pose (motion capture), both personalities: ODOMETRY and VISION_POSITION_ESTIMATE
are taken as the real ones take them -- counted and kept (``external_poses``), never
acknowledged; the vehicle keeps flying on its own truth. ArduCopter's EKF origin: a
SET_GPS_GLOBAL_ORIGIN before ``ekf_starts_after_s`` is lost (EKF3 not yet started), the first
one after it sets the origin for good (answered with GPS_GLOBAL_ORIGIN) and GLOBAL_POSITION_INT
(streamed when asked) shows latitude and longitude 0 until then. PX4 sends TIMESYNC requests
at 10 Hz, as on its onboard link, and keeps the answers (``timesync_answers``).

Three layers: ``FakeAutopilot`` here owns the endpoints and translates MAVLink to calls on the
pure models and their state back to MAVLink; ``ofpilot.fakeap.commander`` decides arming, modes
and failsafes; ``ofpilot.fakeap.vehicle`` flies (``ofpilot.sim.vehicle.step`` with what an
autopilot adds around it: targets, ground contact, land detection, the estimate's error).

The clock is injectable and ``attach`` / ``tick`` drive the fake without sockets or asyncio
(``ofpilot.fakeap.lockstep``: faster than real time, same MAVLink bytes).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import random
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

import structlog
from pymavlink.dialects.v20 import all as mavlink  # "all": ardupilotmega + CURRENT_MODE (436)

from ofpilot.fakeap.commander import LANDING_MODES, Commander, Personality, Result, SwitchBy
from ofpilot.fakeap.endpoints import Endpoint, TcpServerEndpoint, UdpEndpoint
from ofpilot.fakeap.referee import Referee
from ofpilot.fakeap.vehicle import EstimateError, Vehicle
from ofpilot.link.modes import (
    COPTER_MODES,
    copter_mode_name,
    mode_name,
    offboard_mode,
    px4_custom_mode,
    px4_mode_of,
)
from ofpilot.link.truth import GlobalOrigin, global_from_local, local_ned_m
from ofpilot.messages import euler_from_quaternion_wxyz, quaternion_wxyz_from_euler
from ofpilot.sim.vehicle import (
    PX4_SIH_NOISE,
    PX4_SIH_VEHICLE,
    HoverNoise,
    HoverNoiseParams,
    TruthState,
    VehicleParams,
    wrap_pi,
)
from ofpilot.sim.world import load_world

log = structlog.get_logger("ofpilot.fakeap")

PX4_DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    # name: (value, MAV_PARAM_TYPE)
    "COM_OF_LOSS_T": (1.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "COM_OBL_RC_ACT": (0, mavlink.MAV_PARAM_TYPE_INT32),
    "COM_FAIL_ACT_T": (5.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "COM_DISARM_LAND": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MIS_TAKEOFF_ALT": (2.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_XY_VEL_MAX": (2.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_LAND_SPEED": (0.7, mavlink.MAV_PARAM_TYPE_REAL32),
    "MPC_TKO_SPEED": (1.5, mavlink.MAV_PARAM_TYPE_REAL32),
    "NAV_RCL_ACT": (2, mavlink.MAV_PARAM_TYPE_INT32),
    "NAV_DLL_ACT": (0, mavlink.MAV_PARAM_TYPE_INT32),
    "COM_RCL_EXCEPT": (0, mavlink.MAV_PARAM_TYPE_INT32),
    "MAV_SYS_ID": (1, mavlink.MAV_PARAM_TYPE_INT32),
    "SYS_AUTOSTART": (10040, mavlink.MAV_PARAM_TYPE_INT32),
}
COPTER_DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    "GUID_TIMEOUT": (3.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "SYSID_THISMAV": (1, mavlink.MAV_PARAM_TYPE_INT32),
    "LAND_SPEED": (50, mavlink.MAV_PARAM_TYPE_INT16),
    "WPNAV_SPEED": (200.0, mavlink.MAV_PARAM_TYPE_REAL32),
}

GcsMode = Literal["normal", "minimal"]
"""PX4 MAVLink modes a ground-station link may run in (``FakeAutopilotConfig.gcs_mode``)."""

_NO_FRAME_START = bytes.maketrans(b"\xfd\xfe", b"\x00\x00")
"""``send_garbage``: MAVLink 2 and 1 frame starts made zero bytes."""
# type_mask bits (POSITION_TARGET_TYPEMASK)
_IGNORE_POS = 0x7
_IGNORE_YAW = 0x400
_PX4_STREAM_INTERVALS_S = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.01,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.03,
    mavlink.MAVLINK_MSG_ID_ODOMETRY: 0.03,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 0.2,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
    mavlink.MAVLINK_MSG_ID_CURRENT_MODE: 2.0,  # PX4's 0.5 Hz default
    mavlink.MAVLINK_MSG_ID_TIMESYNC: 0.1,  # requests, 10 Hz on PX4's onboard link
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.02,  # 48 Hz in the recorded onboard link
}
"""The offboard-API link (PX4's ``onboard`` MAVLink mode, as recorded)."""
_PX4_GCS_STREAM_INTERVALS_S: dict[GcsMode, dict[int, float]] = {
    # PX4 v1.16's ``configure_streams_to_default`` (mavlink_main.cpp), of what the fake
    # builds: SITL's ground-station link on 18570 runs ``normal``; `mavlink start -m minimal`
    # (a telemetry radio, or the sitl rig's link) ``minimal``. Neither sends TIMESYNC
    # requests or ODOMETRY.
    "normal": {
        mavlink.MAVLINK_MSG_ID_ATTITUDE: 1.0 / 15.0,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        mavlink.MAVLINK_MSG_ID_CURRENT_MODE: 2.0,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.2,
    },
    "minimal": {
        mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.1,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 10.0,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 10.0,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.2,
    },
}
# CURRENT_MODE.standard_mode of PX4 modes (MAV_STANDARD_MODE; LOITER and OFFBOARD report 0).
_PX4_STANDARD_MODES = {
    "POSCTL": mavlink.MAV_STANDARD_MODE_POSITION_HOLD,
    "ALTCTL": mavlink.MAV_STANDARD_MODE_ALTITUDE_HOLD,
    "AUTO.RTL": mavlink.MAV_STANDARD_MODE_SAFE_RECOVERY,
    "AUTO.MISSION": mavlink.MAV_STANDARD_MODE_MISSION,
    "AUTO.LAND": mavlink.MAV_STANDARD_MODE_LAND,
    "AUTO.TAKEOFF": mavlink.MAV_STANDARD_MODE_TAKEOFF,
}
_TELEMETRY_IDS = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ODOMETRY,
}


@dataclass(frozen=True, slots=True)
class FakeAutopilotConfig:
    """Where the fake sits and how it behaves. Addresses are ``(host, port)``; port 0 picks
    a free one (read it back from ``FakeAutopilot.addresses``)."""

    personality: Personality = "px4"
    offboard_local: tuple[str, int] = ("127.0.0.1", 14580)
    offboard_remote: tuple[str, int] = ("127.0.0.1", 14540)
    gcs_local: tuple[str, int] | None = ("127.0.0.1", 18570)
    gcs_remote: tuple[str, int] = ("127.0.0.1", 14550)
    gcs_mode: GcsMode = "normal"
    """What the ground-station link streams unasked: PX4's ``normal`` MAVLink mode (SITL's
    link on 18570) or ``minimal`` (``mavlink start -m minimal``)."""
    tcp_local: tuple[str, int] = ("127.0.0.1", 5760)
    start_north_m: float = 0.0
    start_east_m: float = 0.0
    start_yaw_rad: float = 0.0
    seed: int = 0
    physics_rate_hz: float = 100.0
    z_wander_m: float = 0.3
    """Amplitude of the local z estimate's drift, m (PX4 at rest wanders about this much)."""
    z_wander_period_s: float = 40.0
    arm_refused_for_s: float = 0.0
    """ArduPilot pre-arm checks: arming is refused (FAILED) for this long after start, s."""
    ekf_starts_after_s: float = 0.0
    """ArduPilot: SET_GPS_GLOBAL_ORIGIN before this long after start is lost (EKF3 has not
    started), s."""
    vehicle: VehicleParams | None = None
    """None: the personality's own -- PX4: ``PX4_SIH_VEHICLE`` (PX4's cascade, as recorded);
    ArduPilot: the kinematic ``VehicleParams()``."""
    judge_world: str | None = None
    """A world (built-in name or file) to judge collisions against: the fake's true pose
    within the world's collision radius of an obstacle is logged and sent as a STATUSTEXT
    (once per contact); ``FakeAutopilot.referee`` keeps count (``ofpilot.fakeap.referee``)."""
    hover_noise: HoverNoiseParams | None = None
    """None: ``PX4_SIH_NOISE`` when the vehicle is the PX4 personality's own, else none (a
    named vehicle flies clean unless noise is named too)."""
    estimate_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """A fixed error of the reported position (north, east, down), m, on top of the z wander:
    the estimate is the truth plus this. The vehicle flies its setpoints in the reported
    frame, as an autopilot flies its estimate."""
    estimate_noise_m: float = 0.0
    """SD of white noise on each reported position coordinate (LOCAL_POSITION_NED, ODOMETRY),
    drawn per message, m."""
    local_origin: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    """PX4: the local frame's origin its GPS_GLOBAL_ORIGIN reports and its ground truth is
    placed by (latitude deg, longitude deg, altitude AMSL m): PX4 SIH's default SIH_LOC_LAT0 /
    SIH_LOC_LON0 and a field's altitude."""

    def vehicle_params(self) -> VehicleParams:
        """The vehicle this config flies."""
        if self.vehicle is not None:
            return self.vehicle
        return PX4_SIH_VEHICLE if self.personality == "px4" else VehicleParams()

    def hover_noise_params(self) -> HoverNoiseParams | None:
        """The hover noise this config flies with (None: none)."""
        if self.hover_noise is not None:
            return self.hover_noise
        return PX4_SIH_NOISE if self.personality == "px4" and self.vehicle is None else None


@dataclass(frozen=True, slots=True)
class ReceivedSetpoint:
    """A SET_POSITION_TARGET_LOCAL_NED as the fake took it (reported local frame)."""

    time_s: float
    north_m: float
    east_m: float
    down_m: float
    yaw_rad: float
    mode: str
    type_mask: int
    frame: int
    vehicle_north_m: float = math.nan
    """Where the fake reported the vehicle when the setpoint arrived (local frame), m."""
    vehicle_east_m: float = math.nan
    vehicle_down_m: float = math.nan


@dataclass(frozen=True, slots=True)
class ReceivedPose:
    """An ODOMETRY or VISION_POSITION_ESTIMATE as the fake took it (the fields as sent;
    ODOMETRY's quaternion also as Euler angles)."""

    time_s: float
    """When it arrived, on the fake's clock (s since its start: its boot time)."""
    message: str
    stamp_us: int
    """``time_usec`` (ODOMETRY) or ``usec`` (VISION_POSITION_ESTIMATE)."""
    x_m: float
    y_m: float
    z_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    q: tuple[float, float, float, float] | None = None
    frame_id: int | None = None
    child_frame_id: int | None = None
    estimator_type: int | None = None
    """ODOMETRY: PX4's EKF2 fuses VISION / VIO (and UNKNOWN, NAIVE) ones only; MOCAP ones go
    to another topic that EKF2 does not read."""
    velocity_m_s: tuple[float, float, float] | None = None
    """ODOMETRY's vx, vy, vz (NaN: not measured, not fused)."""
    covariance0: float = math.nan
    """The first pose covariance entry (NaN: unknown, the autopilot uses its parameters)."""


class FakeAutopilot:
    """Run with ``async with FakeAutopilot(cfg) as ap:``; faults are methods.

    The MAVLink edge of the fake: it owns the endpoints, turns what arrives into calls on its
    ``commander`` (arming, modes, failsafe) and ``vehicle`` (targets, physics), and sends their
    state back as PX4 or ArduCopter would."""

    def __init__(
        self,
        config: FakeAutopilotConfig | None = None,
        *,
        clock: Callable[[], float] | None = None,
    ) -> None:
        """``clock``: seconds, monotonic (default ``time.monotonic``); a lockstep driver passes
        its own and calls ``tick``."""
        self.config = cfg = config or FakeAutopilotConfig()
        self.personality = cfg.personality
        self._clock = clock or time.monotonic
        self._local_origin = GlobalOrigin(*cfg.local_origin)
        self._origin_sent = False
        self._t0 = self._clock()
        self.params = dict(
            PX4_DEFAULT_PARAMS if cfg.personality == "px4" else COPTER_DEFAULT_PARAMS
        )
        self._param_names = list(self.params)
        self.commander = Commander(
            cfg.personality, self.params, arm_refused_for_s=cfg.arm_refused_for_s
        )
        noise = cfg.hover_noise_params()
        self.vehicle = Vehicle(
            cfg.vehicle_params(),
            personality=cfg.personality,
            autopilot_params=self.params,
            start=TruthState(
                0.0, cfg.start_north_m, cfg.start_east_m, 0.0, yaw_rad=cfg.start_yaw_rad
            ),
            estimate=EstimateError(
                seed=cfg.seed,
                offset_m=cfg.estimate_offset_m,
                z_wander_m=cfg.z_wander_m,
                z_wander_period_s=cfg.z_wander_period_s,
                noise_m=cfg.estimate_noise_m,
            ),
            hover_noise=HoverNoise(noise, seed=cfg.seed + 1) if noise is not None else None,
        )
        self.referee = Referee(load_world(cfg.judge_world) if cfg.judge_world is not None else None)
        self.setpoints: list[ReceivedSetpoint] = []
        self.external_poses: list[ReceivedPose] = []
        self.origin: tuple[float, float, float] | None = None
        """ArduPilot's EKF origin (latitude_deg, longitude_deg, altitude_m) once set."""
        self.origin_messages = 0
        """SET_GPS_GLOBAL_ORIGIN received (lost ones too)."""
        self.timesync_answers: list[tuple[float, float]] = []
        """(fake's time when the answer arrived, the answer's tc1 as s): PX4 personality."""
        self.heartbeats_from_companion = 0
        self.heartbeat_log: list[tuple[float, str, bool]] = []
        """(time_s, mode, armed) of every heartbeat that went out."""
        self._sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._endpoints: list[Endpoint] = []
        self._tasks: list[asyncio.Task[None]] = []
        self._next_heartbeat = 0.0
        self._fault_until: dict[str, float] = {}  # injected faults: until when they last

    # -- state (the commander's, the vehicle's) -------------------------------------------

    @property
    def now_s(self) -> float:
        return self._clock() - self._t0

    @property
    def mode(self) -> str:
        return self.commander.mode

    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def truth(self) -> TruthState:
        return self.vehicle.truth

    def reported_pose(self) -> tuple[float, float, float, float]:
        """(north_m, east_m, down_m, yaw_rad) as LOCAL_POSITION_NED / ATTITUDE report them
        (without the white noise of ``estimate_noise_m``, and the attitude jitter)."""
        return self.vehicle.reported_pose(self.now_s)

    # -- lifecycle -------------------------------------------------------------------------

    def streams(self, endpoint: str) -> dict[int, float]:
        """What the link named ``endpoint`` streams: message id -> interval, s."""
        return {
            k: v for ep in self._endpoints if ep.name == endpoint for k, v in ep.intervals.items()
        }

    def attach(self, endpoint: Endpoint) -> None:
        """Serve ``endpoint`` too (it hands messages to ``on_message``); for lockstep drivers,
        whose endpoints need no start."""
        self._serve(endpoint)

    def _serve(self, endpoint: Endpoint, defaults: dict[int, float] | None = None) -> None:
        """``endpoint`` streams ``defaults`` (message id -> interval, s; PX4's onboard set
        unless named; ArduPilot: nothing until asked), and SET_MESSAGE_INTERVAL's "default
        rate" on it is the one there."""
        if self.personality == "px4":
            endpoint.defaults = dict(_PX4_STREAM_INTERVALS_S if defaults is None else defaults)
            endpoint.intervals = dict(endpoint.defaults)
        self._endpoints.append(endpoint)

    async def __aenter__(self) -> FakeAutopilot:
        cfg = self.config
        if cfg.personality == "px4":
            self._serve(
                UdpEndpoint(
                    self.on_message,
                    local=cfg.offboard_local,
                    remote=cfg.offboard_remote,
                    name="offboard",
                )
            )
            if cfg.gcs_local is not None:
                self._serve(
                    UdpEndpoint(
                        self.on_message, local=cfg.gcs_local, remote=cfg.gcs_remote, name="gcs"
                    ),
                    _PX4_GCS_STREAM_INTERVALS_S[cfg.gcs_mode],
                )
        else:
            self._serve(TcpServerEndpoint(self.on_message, local=cfg.tcp_local, name="serial0"))
        for ep in self._endpoints:
            await ep.start()
        self._t0 = self._clock()
        self._tasks.append(asyncio.create_task(self._run(), name="fake-autopilot"))
        log.info("fake_autopilot_up", personality=cfg.personality, addresses=self.addresses)
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        for ep in self._endpoints:
            await ep.close()

    @property
    def addresses(self) -> dict[str, tuple[str, int]]:
        """``{endpoint name: bound (host, port)}``."""
        return {ep.name: tuple(ep.local) for ep in self._endpoints}  # type: ignore[attr-defined]

    @property
    def bad_frames(self) -> int:
        return sum(ep.bad_frames for ep in self._endpoints)

    # -- faults (for tests and the CLI) ----------------------------------------------------

    def _fault(self, name: str, duration_s: float) -> None:
        self._fault_until[name] = self.now_s + duration_s
        log.warning(f"fault_{name}", duration_s=duration_s)

    def _faulted(self, name: str, now: float) -> bool:
        return now < self._fault_until.get(name, -math.inf)

    def drop_link(self, duration_s: float) -> None:
        """Nothing in or out on any endpoint for ``duration_s`` (a radio dropout)."""
        for ep in self._endpoints:
            ep.enabled = False
        self._fault("link_drop", duration_s)

    def drop_setpoints(self, duration_s: float) -> None:
        """Lose every incoming SET_POSITION_TARGET_LOCAL_NED for ``duration_s`` while all else
        flows (one-way packet loss: the sender's sends still succeed)."""
        self._fault("setpoint_loss", duration_s)

    def stall_telemetry(self, duration_s: float) -> None:
        """Stop ATTITUDE / LOCAL_POSITION_NED / ODOMETRY; heartbeats go on."""
        self._fault("telemetry_stall", duration_s)

    def stall_ground_truth(self, duration_s: float) -> None:
        """Stop HIL_STATE_QUATERNION for ``duration_s``; all else flows."""
        self._fault("ground_truth_stall", duration_s)

    def inject_nan(self, duration_s: float) -> None:
        """Report NaN position and attitude for ``duration_s``."""
        self._fault("nan_telemetry", duration_s)

    def reject_mode(self, mode: str, times: int = 1) -> None:
        """Deny the next ``times`` requests to switch into ``mode``."""
        self.commander.reject_modes[mode] = times

    def send_garbage(self, *, n_bytes: int = 100_000, seed: int = 1) -> int:
        """Send ``n_bytes`` random bytes and a set of malformed frames to every peer.

        Returns the number of bytes sent per peer."""
        rng = random.Random(seed)
        # Random bytes almost never hold a frame with a valid checksum; to be sure none slips
        # through, break the magic byte of anything that looks like a frame start. (Made in
        # one go: a byte at a time took the event loop the fake shares with its peers in a
        # test for tens of ms, hundreds on a busy machine.)
        junk = rng.randbytes(n_bytes).translate(_NO_FRAME_START)
        good = self._sender.heartbeat_encode(2, 12, 0, 0, 0).pack(self._sender)
        malformed = [
            good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]]),  # bad CRC
            good[: len(good) // 2],  # truncated
            bytes([0xFD, 0xFF]) + bytes(20),  # length longer than the data
            bytes([0xFE, 0x05, 0, 1, 1, 0xEE]) + bytes(7),  # v1 frame, unknown id, bad CRC
            bytes([0xFD, 0x09, 0x01, 0, 0, 1, 1, 0, 0, 0]) + bytes(11),  # incompat flag, no sig
        ]
        payload = junk + b"".join(malformed * 20)
        for ep in self._endpoints:
            for i in range(0, len(payload), 1024):
                ep.send(payload[i : i + 1024])
        log.warning("fault_garbage_sent", n_bytes=len(payload))
        return len(payload)

    def operator_set_mode(self, mode: str) -> None:
        """Switch mode as the operator's RC switch would (always accepted)."""
        if not self.commander.known_mode(mode):
            raise ValueError(f"unknown {self.personality} mode {mode!r}")
        self._set_mode(mode, by="operator")

    # -- the loop --------------------------------------------------------------------------

    async def _run(self) -> None:
        dt = 1.0 / self.config.physics_rate_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += dt
            self.tick(dt)
            delay = next_t - loop.time()
            if delay < -0.25:  # starved (a busy machine): don't try to catch up in a burst
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    def tick(self, dt_s: float) -> None:
        """One physics step of ``dt_s`` at the clock's now: failsafes, vehicle, streams."""
        now = self.now_s
        c, v = self.commander, self.vehicle
        if not self._faulted("link_drop", now) and not all(ep.enabled for ep in self._endpoints):
            for ep in self._endpoints:
                ep.enabled = True
            log.warning("fault_link_restored")
        if c.tick(now):
            v.mode_entered(c.mode)
        if v.step(dt_s, now, armed=c.armed, mode=c.mode):
            if c.mode == "AUTO.TAKEOFF":
                self._set_mode("AUTO.LOITER", by="takeoff_done")
            # The landed state leaves TAKEOFF now: report it on this tick (one phase of PX4's
            # 5 Hz stream), not after the mode change a heartbeat may already carry.
            ess = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
            for ep in self._endpoints:
                if ess in ep.next_send:
                    ep.next_send[ess] = now
            log.info("takeoff_done")
        if c.landed(now_s=now, land_detected_s=v.land_detected_s):
            v.takeoff_down_m = None
        self._judge(now)
        self._stream(now)

    def _judge(self, now: float) -> None:
        """The referee's verdict on this step, told as a log line and a STATUSTEXT."""
        tr, w = self.truth, self.referee.world
        offboard = self.mode == offboard_mode(self.personality)
        flying = self.armed and self.mode not in LANDING_MODES
        d = self.referee.judge(tr, flying=flying, offboard=offboard)
        if d is None or w is None:
            return
        log.warning(
            "collision",
            world=w.name,
            mode=self.mode,
            distance_m=round(d, 3),
            north_m=round(tr.north_m, 2),
            east_m=round(tr.east_m, 2),
            down_m=round(tr.down_m, 2),
            t_s=round(now, 2),
        )
        self._broadcast(
            self._sender.statustext_encode(
                mavlink.MAV_SEVERITY_CRITICAL,
                f"collision: {d:.2f} m from {w.name}"[:50].encode(),
            )
        )

    # -- commands to the model -------------------------------------------------------------

    def _set_mode(self, mode: str, *, by: SwitchBy) -> None:
        if self.commander.set_mode(mode, now_s=self.now_s, by=by):
            self.vehicle.mode_entered(mode)

    def _request_mode(self, mode: str) -> int:
        """A DO_SET_MODE / SET_MODE request: returns the MAV_RESULT."""
        result, changed = self.commander.request_mode(mode, now_s=self.now_s)
        if changed:
            self.vehicle.mode_entered(mode)
        return result

    def _decode_mode(self, p2: float, p3: float) -> str:
        """The mode a DO_SET_MODE asks for (param2/param3: PX4 main/sub, or Copter number)."""
        if not (math.isfinite(p2) and math.isfinite(p3)):
            return "UNKNOWN"
        if self.personality == "px4":
            main, sub = int(p2), int(p3)
            return px4_mode_of(main, sub) or f"UNKNOWN({main},{sub})"
        return copter_mode_name(int(p2))

    def _arm(self, arm: bool, *, force: bool) -> int:
        c, v = self.commander, self.vehicle
        if not arm:
            result = c.disarm(on_ground=v.on_ground(), force=force)
            if result == Result.ACCEPTED:
                v.takeoff_down_m = None
            return result
        was_armed = c.armed
        result = c.arm(now_s=self.now_s)
        if c.armed and not was_armed:
            v.armed_here()
        return result

    def _takeoff(self, altitude_param: float) -> int:
        v = self.vehicle
        if not self.armed or not v.on_ground():
            return mavlink.MAV_RESULT_DENIED
        if self.personality == "px4":
            v.takeoff_down_m = v.ground_down_m - float(self.params["MIS_TAKEOFF_ALT"][0])
            self._set_mode("AUTO.TAKEOFF", by="command")
            return mavlink.MAV_RESULT_ACCEPTED
        if self.mode != "GUIDED" or not (math.isfinite(altitude_param) and altitude_param > 0):
            return mavlink.MAV_RESULT_DENIED
        v.takeoff_down_m = v.ground_down_m - altitude_param
        v.target = None
        return mavlink.MAV_RESULT_ACCEPTED

    def _reposition(self, msg: Any) -> int:
        """PX4 v1.16's MAV_CMD_DO_REPOSITION (COMMAND_INT, global frame, altitude AMSL), as its
        commander and navigator take it: unsupported unless param2 is exactly
        MAV_DO_REPOSITION_FLAGS_CHANGE_MODE; then Hold (AUTO.LOITER), and -- armed only -- Hold
        holds the point given, in the estimate's frame (a NaN altitude or yaw keeps the
        current one)."""
        if msg.frame not in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            return mavlink.MAV_RESULT_UNSUPPORTED
        if not math.isfinite(msg.param2) or int(msg.param2) != (
            mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        ):
            return mavlink.MAV_RESULT_UNSUPPORTED
        self._set_mode("AUTO.LOITER", by="command")
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED  # the navigator keeps no point while disarmed
        tr = self.truth
        err_n, err_e, bias = self.vehicle.estimate.at(self.now_s)
        north, east, down = local_ned_m(
            self._local_origin,
            lat_deg=msg.x / 1e7,
            lon_deg=msg.y / 1e7,
            alt_m=msg.z if math.isfinite(msg.z) else self._local_origin.alt_m - tr.down_m - bias,
        )
        yaw = math.radians(msg.param4) if math.isfinite(msg.param4) else tr.yaw_rad
        # The hold in the true frame, as an OFFBOARD target is (the estimate's error off).
        self.vehicle.hold(
            replace(tr, north_m=north - err_n, east_m=east - err_e, down_m=down - bias, yaw_rad=yaw)
        )
        log.info("reposition", north_m=north, east_m=east, down_m=down, yaw_rad=yaw)
        return mavlink.MAV_RESULT_ACCEPTED

    # -- MAVLink in ------------------------------------------------------------------------

    def _reply(self, ep: Endpoint, msg: Any) -> None:
        ep.send(msg.pack(self._sender))

    def _ack(self, ep: Endpoint, command: int, result: int, src: tuple[int, int]) -> None:
        self._reply(ep, self._sender.command_ack_encode(command, result, 0, 0, src[0], src[1]))

    def on_message(self, msg: Any, ep: Endpoint) -> None:
        """A parsed MAVLink message from ``ep``."""
        mtype = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER:
                self.heartbeats_from_companion += 1
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if not self._faulted("setpoint_loss", self.now_s):
                self._on_position_target(msg)
        elif mtype == "COMMAND_LONG":
            if msg.target_system in (0, 1) and msg.target_component in (0, 1):
                self._on_command(msg, ep, src)
        elif mtype == "COMMAND_INT":
            if msg.target_system in (0, 1) and msg.target_component in (0, 1):
                result = mavlink.MAV_RESULT_UNSUPPORTED
                if msg.command == mavlink.MAV_CMD_DO_REPOSITION and self.personality == "px4":
                    result = self._reposition(msg)
                self._ack(ep, msg.command, result, src)
        elif mtype == "SET_MODE":
            if msg.target_system in (0, 1):
                self._request_mode(mode_name(self.personality, msg.custom_mode))
        elif mtype == "PARAM_REQUEST_LIST":
            for i, name in enumerate(self._param_names):
                self._send_param(ep, name, i)
        elif mtype == "PARAM_REQUEST_READ":
            i, names = msg.param_index, self._param_names
            name = msg.param_id if i < 0 else (names[i] if i < len(names) else "")
            if name in self.params:
                self._send_param(ep, name, self._param_names.index(name))
        elif mtype == "PARAM_SET":
            self._on_param_set(msg, ep)
        elif mtype == "TIMESYNC" and msg.tc1 == 0:
            self._reply(ep, self._sender.timesync_encode(int(self.now_s * 1e9), msg.ts1))
        elif mtype == "TIMESYNC":
            if self.personality == "px4":
                self.timesync_answers.append((self.now_s, msg.tc1 / 1e9))
        elif mtype in ("ODOMETRY", "VISION_POSITION_ESTIMATE"):
            self.external_poses.append(_received_pose(msg, self.now_s))
        elif mtype == "SET_GPS_GLOBAL_ORIGIN":
            self._on_origin(msg, ep)
        elif mtype == "PING" and msg.target_system == 0:
            self._reply(ep, self._sender.ping_encode(msg.time_usec, msg.seq, src[0], src[1]))

    def _on_origin(self, msg: Any, ep: Endpoint) -> None:
        self.origin_messages += 1
        if self.personality != "ardupilot" or self.origin is not None:
            return  # ArduPilot keeps the first origin it could set
        if self.now_s < self.config.ekf_starts_after_s:
            log.info("origin_lost", reason="EKF not started")
            return
        self.origin = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        log.info("origin_set", origin=self.origin)
        self._reply(
            ep,
            self._sender.gps_global_origin_encode(
                msg.latitude, msg.longitude, msg.altitude, int(self.now_s * 1e6)
            ),
        )

    def _on_position_target(self, msg: Any) -> None:
        if msg.target_system not in (0, 1) or msg.target_component not in (0, 1):
            return
        now = self.now_s
        vn, ve, vd, _ = self.reported_pose()
        self.setpoints.append(
            ReceivedSetpoint(
                now,
                msg.x,
                msg.y,
                msg.z,
                msg.yaw,
                self.mode,
                msg.type_mask,
                msg.coordinate_frame,
                vn,
                ve,
                vd,
            )
        )
        pos_ok = not (msg.type_mask & _IGNORE_POS) and all(
            math.isfinite(v) for v in (msg.x, msg.y, msg.z)
        )
        v = self.vehicle
        if self.personality == "px4":
            if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED or not pos_ok:
                return  # not a position setpoint this fake understands: no offboard signal
            yaw_ok = not (msg.type_mask & _IGNORE_YAW) and math.isfinite(msg.yaw)
            v.px4_setpoint(now, msg.x, msg.y, msg.z, msg.yaw if yaw_ok else None)
            if self.commander.offboard_setpoint(now):
                v.mode_entered(self.mode)
            return
        # ArduCopter: ignored outside GUIDED; frames 1, 7, 8, 9 only; bad -> stop and hold.
        if self.mode != "GUIDED":
            return
        if msg.coordinate_frame not in (1, 7, 8, 9) or not pos_ok:
            v.stop()
            return
        v.guided_target(
            now,
            (msg.x, msg.y, msg.z),
            msg.yaw if math.isfinite(msg.yaw) else 0.0,
            relative=msg.coordinate_frame in (7, 9),  # offsets from the current position
            face_travel=bool(msg.type_mask & _IGNORE_YAW),
        )

    def _on_command(self, msg: Any, ep: Endpoint, src: tuple[int, int]) -> None:
        cmd = msg.command
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            mode = self._decode_mode(msg.param2, msg.param3)
            result = self._request_mode(mode)
            self._ack(ep, cmd, result, src)
            if self.personality == "px4":
                self._ack(ep, cmd, result, src)  # PX4 may acknowledge DO_SET_MODE twice
        elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self._ack(ep, cmd, self._arm(msg.param1 > 0.5, force=msg.param2 == 21196.0), src)
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            self._ack(ep, cmd, self._takeoff(msg.param7), src)
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            self._set_mode("AUTO.LAND" if self.personality == "px4" else "LAND", by="command")
            self._ack(ep, cmd, mavlink.MAV_RESULT_ACCEPTED, src)
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(msg.param1) and math.isfinite(msg.param2)):
                self._ack(ep, cmd, mavlink.MAV_RESULT_DENIED, src)
                return
            msg_id, interval_us = int(msg.param1), msg.param2
            default = ep.defaults.get(msg_id)
            # On the link it came in on, as PX4's and ArduPilot's MAVLink instances do.
            if interval_us < 0:
                ep.intervals.pop(msg_id, None)
            elif interval_us > 0:
                ep.intervals[msg_id] = interval_us / 1e6
            elif default is not None:  # 0: the default rate (PX4's own streams)
                ep.intervals[msg_id] = default
            ep.next_send.pop(msg_id, None)
            self._ack(ep, cmd, mavlink.MAV_RESULT_ACCEPTED, src)
        elif cmd in (
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
        ):
            want = (
                int(msg.param1)
                if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE and math.isfinite(msg.param1)
                else 148
            )
            sent = self._send_once(ep, want)
            self._ack(
                ep,
                cmd,
                mavlink.MAV_RESULT_ACCEPTED if sent else mavlink.MAV_RESULT_UNSUPPORTED,
                src,
            )
        else:
            self._ack(ep, cmd, mavlink.MAV_RESULT_UNSUPPORTED, src)

    # -- parameters ------------------------------------------------------------------------

    def _param_wire(self, name: str) -> tuple[float, int]:
        value, ptype = self.params[name]
        if self.personality == "px4" and ptype == mavlink.MAV_PARAM_TYPE_INT32:
            # PX4 sends INT32 parameters as their raw bits in the float field.
            return struct.unpack("<f", struct.pack("<i", int(value)))[0], ptype
        return float(value), ptype

    def _send_param(self, ep: Endpoint, name: str, index: int) -> None:
        wire, ptype = self._param_wire(name)
        self._reply(
            ep,
            self._sender.param_value_encode(
                name.encode(), wire, ptype, len(self._param_names), index
            ),
        )

    def _on_param_set(self, msg: Any, ep: Endpoint) -> None:
        name = msg.param_id
        if name not in self.params:
            return  # PX4 and ArduPilot stay silent about unknown names
        _, ptype = self.params[name]
        if self.personality == "px4" and ptype == mavlink.MAV_PARAM_TYPE_INT32:
            value: float = struct.unpack("<i", struct.pack("<f", msg.param_value))[0]
        else:
            value = float(msg.param_value)
        self.params[name] = (value, ptype)
        self._send_param(ep, name, self._param_names.index(name))

    # -- MAVLink out -----------------------------------------------------------------------

    def _broadcast(self, msg: Any) -> None:
        data = msg.pack(self._sender)
        for ep in self._endpoints:
            ep.send(data)

    def _system_status(self) -> int:
        if not self.armed:
            return int(mavlink.MAV_STATE_STANDBY)
        if self.personality == "px4" and self.commander.failsafe_active:
            return int(mavlink.MAV_STATE_CRITICAL)  # PX4 while a failsafe is active
        return int(mavlink.MAV_STATE_ACTIVE)

    def _heartbeat(self) -> Any:
        s = self._sender
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        )
        if self.personality == "px4":
            return s.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_PX4,
                base | _px4_mode_flags(self.mode),
                px4_custom_mode(self.mode),
                self._system_status(),
            )
        return s.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base,
            COPTER_MODES[self.mode],
            mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY,
        )

    def _landed_state(self) -> int:
        v = self.vehicle
        if self.armed and v.takeoff_down_m is not None:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if not self.armed or (v.on_ground() and v.land_detected_s is not None):
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode in LANDING_MODES:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _reported(self, tr: TruthState, now: float) -> tuple[float, float, float, TruthState]:
        """The reported position (a fresh draw of the estimate's error) with what the
        velocity estimate's error leaves in it (``Vehicle.estimated`` of ``tr``), and that
        estimate."""
        x, y, z = self.vehicle.reported_position(now)
        est = self.vehicle.estimated(tr, armed=self.armed)
        return x + (est.north_m - tr.north_m), y + (est.east_m - tr.east_m), z, est

    def _message(self, msg_id: int, now: float) -> Any:
        s = self._sender
        v = self.vehicle
        tr = self.truth
        ms = int(now * 1000) & 0xFFFFFFFF
        nan = self._faulted("nan_telemetry", now)
        if msg_id == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION and self.personality == "px4":
            # The airframe truly jitters: SIH's truth carries the jitter its estimate reports
            # (corr 1.00, 0.003 rad apart); the position stays the true one.
            return self._ground_truth_message(v.attitude_jittered(tr, armed=self.armed))
        if msg_id == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN and self.personality == "px4":
            o = self._local_origin
            return s.gps_global_origin_encode(
                round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), round(o.alt_m * 1e3), 0
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            if nan:
                return s.attitude_encode(ms, math.nan, math.nan, math.nan, 0, 0, 0)
            tr = v.attitude_jittered(tr, armed=self.armed)
            return s.attitude_encode(
                ms,
                tr.roll_rad,
                tr.pitch_rad,
                tr.yaw_rad,
                tr.roll_rate_rad_s,
                tr.pitch_rate_rad_s,
                tr.yaw_rate_rad_s,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            x, y, z, est = self._reported(tr, now)
            if nan:
                return s.local_position_ned_encode(ms, math.nan, math.nan, math.nan, 0, 0, 0)
            return s.local_position_ned_encode(ms, x, y, z, est.vn_m_s, est.ve_m_s, est.vd_m_s)
        if msg_id == mavlink.MAVLINK_MSG_ID_ODOMETRY:
            tr = v.attitude_jittered(tr, armed=self.armed)
            x, y, z, est = self._reported(tr, now)
            q = _quaternion(tr)
            # PX4 reports the velocity in the body (FRD) frame: rotate NED by yaw (small tilt).
            c, sn = math.cos(tr.yaw_rad), math.sin(tr.yaw_rad)
            vx, vy = c * est.vn_m_s + sn * est.ve_m_s, -sn * est.vn_m_s + c * est.ve_m_s
            cov = [math.nan] + [0.0] * 20
            return s.odometry_encode(
                int(now * 1e6),
                mavlink.MAV_FRAME_LOCAL_NED,
                mavlink.MAV_FRAME_BODY_FRD,
                math.nan if nan else x,
                y,
                z,
                q,
                vx,
                vy,
                tr.vd_m_s,
                tr.roll_rate_rad_s,
                tr.pitch_rate_rad_s,
                tr.yaw_rate_rad_s,
                cov,
                cov,
                0,
                mavlink.MAV_ESTIMATOR_TYPE_VISION,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return self._global_position(ms)
        if msg_id == mavlink.MAVLINK_MSG_ID_TIMESYNC and self.personality == "px4":
            return s.timesync_encode(0, int(now * 1e9))
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            return s.sys_status_encode(0, 0, 0, 200, 12600, 500, 80, 0, 0, 0, 0, 0, 0)
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return s.extended_sys_state_encode(
                mavlink.MAV_VTOL_STATE_UNDEFINED, self._landed_state()
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat()
        if msg_id == mavlink.MAVLINK_MSG_ID_CURRENT_MODE and self.personality == "px4":
            return s.current_mode_encode(
                _PX4_STANDARD_MODES.get(self.mode, mavlink.MAV_STANDARD_MODE_NON_STANDARD),
                px4_custom_mode(self.mode),
                px4_custom_mode(self.commander.intended_mode),
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (
                mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            )
            version = (1 << 24) | (16 << 16) if self.personality == "px4" else (4 << 24) | (7 << 16)
            return s.autopilot_version_encode(
                caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1
            )
        return None

    def _global_position(self, ms: int) -> Any:
        """GLOBAL_POSITION_INT: PX4's from its estimate at the local frame's origin; 0, 0
        until ArduPilot has an origin (as ArduCopter SITL)."""
        tr = vel = self.truth
        down = tr.down_m
        lat = lon = alt_mm = 0
        if self.personality == "px4":
            x, y, down, vel = self._reported(tr, self.now_s)
            lat_deg, lon_deg, alt_m = global_from_local(
                self._local_origin, north_m=x, east_m=y, down_m=down
            )
            lat, lon, alt_mm = round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000.0)
        elif self.origin is not None:
            lat0, lon0, alt0 = self.origin
            lat_deg = lat0 + math.degrees(tr.north_m / 6_378_137.0)
            lon_deg = lon0 + math.degrees(
                tr.east_m / (6_378_137.0 * max(math.cos(math.radians(lat0)), 1e-6))
            )
            lat, lon = round(lat_deg * 1e7), round(lon_deg * 1e7)
            alt_mm = round((alt0 - tr.down_m) * 1000.0)
        return self._sender.global_position_int_encode(
            ms,
            lat,
            lon,
            alt_mm,
            round(-(down - self.vehicle.ground_down_m) * 1000.0),
            round(vel.vn_m_s * 100),
            round(vel.ve_m_s * 100),
            round(vel.vd_m_s * 100),
            round(math.degrees(wrap_pi(tr.yaw_rad)) % 360.0 * 100),
        )

    def _ground_truth_message(self, tr: TruthState) -> Any:
        """HIL_STATE_QUATERNION from the true state, with PX4's scalings and its empty
        ``time_usec``."""
        lat, lon, alt = global_from_local(
            self._local_origin, north_m=tr.north_m, east_m=tr.east_m, down_m=tr.down_m
        )

        def cm_s(v: float) -> int:
            return max(-32768, min(32767, round(v * 100.0)))

        return self._sender.hil_state_quaternion_encode(
            0,
            _quaternion(tr),
            tr.roll_rate_rad_s,
            tr.pitch_rate_rad_s,
            tr.yaw_rate_rad_s,
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1e3),
            cm_s(tr.vn_m_s),
            cm_s(tr.ve_m_s),
            cm_s(tr.vd_m_s),
            0,
            0,
            0,
            0,
            0,
        )

    def _send_once(self, ep: Endpoint, msg_id: int) -> bool:
        msg = self._message(msg_id, self.now_s)
        if msg is None:
            return False
        self._reply(ep, msg)
        return True

    def _stream(self, now: float) -> None:
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            self._broadcast(self._heartbeat())
            if self._endpoints and self._endpoints[0].enabled:
                self.heartbeat_log.append((now, self.mode, self.armed))
        if not self._origin_sent and self.personality == "px4":
            # PX4 sends the origin once it has one, and again only when it moves.
            self._origin_sent = True
            self._broadcast(self._message(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, now))
        stalled = self._faulted("telemetry_stall", now)
        truth_stalled = self._faulted("ground_truth_stall", now)
        built: dict[int, bytes | None] = {}  # one message per id and tick, for every link
        for ep in self._endpoints:
            for msg_id, interval in list(ep.intervals.items()):
                if stalled and msg_id in _TELEMETRY_IDS:
                    continue
                if truth_stalled and msg_id == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                    continue
                if now < ep.next_send.get(msg_id, 0.0):
                    continue
                if msg_id == mavlink.MAVLINK_MSG_ID_CURRENT_MODE:
                    if ep.status_sent == self.commander.status_count:
                        continue  # PX4 sends it on a fresh vehicle_status only
                    ep.status_sent = self.commander.status_count
                ep.next_send[msg_id] = now + interval
                if msg_id not in built:
                    msg = self._message(msg_id, now)
                    built[msg_id] = None if msg is None else msg.pack(self._sender)
                data = built[msg_id]
                if data is not None:
                    ep.send(data)


def _quaternion(tr: TruthState) -> list[float]:
    """``tr``'s attitude as MAVLink's (w, x, y, z)."""
    return list(
        quaternion_wxyz_from_euler(roll_rad=tr.roll_rad, pitch_rad=tr.pitch_rad, yaw_rad=tr.yaw_rad)
    )


def _received_pose(msg: Any, now_s: float) -> ReceivedPose:
    """An ODOMETRY or VISION_POSITION_ESTIMATE as the fake keeps it."""
    if msg.get_type() == "VISION_POSITION_ESTIMATE":
        return ReceivedPose(
            now_s,
            "VISION_POSITION_ESTIMATE",
            int(msg.usec),
            msg.x,
            msg.y,
            msg.z,
            msg.roll,
            msg.pitch,
            msg.yaw,
            covariance0=float(msg.covariance[0]),
        )
    w, x, y, z = (float(v) for v in msg.q)
    return ReceivedPose(
        now_s,
        "ODOMETRY",
        int(msg.time_usec),
        msg.x,
        msg.y,
        msg.z,
        *euler_from_quaternion_wxyz(w, x, y, z),
        (w, x, y, z),
        int(msg.frame_id),
        int(msg.child_frame_id),
        int(msg.estimator_type),
        (float(msg.vx), float(msg.vy), float(msg.vz)),
        float(msg.pose_covariance[0]),
    )


def _px4_mode_flags(mode: str) -> int:
    """HEARTBEAT.base_mode flags PX4 sets for ``mode`` (besides CUSTOM_MODE and ARMED).
    Recorded on PX4 v1.16: OFFBOARD 16 (stabilize), AUTO.* 28 (auto, guided, stabilize); the
    manual modes' flags follow PX4's mavlink module (not recorded)."""
    f = mavlink
    if mode.startswith("AUTO."):
        return int(
            f.MAV_MODE_FLAG_AUTO_ENABLED
            | f.MAV_MODE_FLAG_GUIDED_ENABLED
            | f.MAV_MODE_FLAG_STABILIZE_ENABLED
        )
    if mode == "POSCTL":
        return int(
            f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | f.MAV_MODE_FLAG_GUIDED_ENABLED
            | f.MAV_MODE_FLAG_STABILIZE_ENABLED
        )
    if mode in ("ALTCTL", "STABILIZED", "MANUAL"):
        return int(f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | f.MAV_MODE_FLAG_STABILIZE_ENABLED)
    if mode == "ACRO":
        return int(f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    return int(f.MAV_MODE_FLAG_STABILIZE_ENABLED)  # OFFBOARD
