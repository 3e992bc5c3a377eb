"""The MAVSDK backend for PX4 (offboard, telemetry and action plugins; mavsdk >= 4, the native
binding over ``libcmavsdk``).

MAVSDK calls back from its own thread; every callback is handed to the event loop with
``call_soon_threadsafe``. Blocking requests (offboard start, arm) run in the default executor.
Nothing from MAVSDK leaves this module; its errors become ``LinkError``.

Modes come from the raw HEARTBEAT (``custom_mode``, arming, ``system_status``) and CURRENT_MODE
(``intended_custom_mode``) through MAVSDK's MavlinkDirect plugin (libmav, with CURRENT_MODE in
its common.xml), CURRENT_MODE asked for at 5 Hz with MAV_CMD_SET_MESSAGE_INTERVAL; MAVSDK's
Telemetry ``flight_mode`` / ``armed`` carry neither, and are the fallback where MavlinkDirect
is missing. MavlinkDirect hands over no sender address: which UDP peer a frame came from, and
so a second sender claiming system id 1, is MAVSDK's own business on this backend (the
pymavlink backend latches the autopilot's address and drops such frames).

With ``ground_truth=True`` HIL_STATE_QUATERNION and GPS_GLOBAL_ORIGIN come through MavlinkDirect
too (asked for as the pymavlink backend asks; MAVSDK's Telemetry ``ground_truth`` carries the
position only), each stamped on MAVSDK's receiving thread, before the hand-over to the loop.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import structlog

from ofpilot.link.config import LinkConfig, parse_url
from ofpilot.link.modes import AutopilotKind
from ofpilot.link.timesync import RemoteClock
from ofpilot.link.topic import TelemetryTopics, check_setpoint_finite
from ofpilot.link.truth import GROUND_TRUTH_RATE_HZ, GlobalOrigin, GroundTruthTrack
from ofpilot.link.types import LandedKind, LandedStatus, LinkError, ModeReports, ModeStatus
from ofpilot.logs import RepeatLimiter
from ofpilot.messages import Attitude, ExternalPose, PoseMessage, Setpoint, VehicleState

log = structlog.get_logger("ofpilot.link.mavsdk")

# MAVSDK FlightMode names -> the PX4 names the rest of ofpilot uses.
_FLIGHT_MODES = {
    "READY": "AUTO.READY",
    "TAKEOFF": "AUTO.TAKEOFF",
    "HOLD": "AUTO.LOITER",
    "MISSION": "AUTO.MISSION",
    "RETURN_TO_LAUNCH": "AUTO.RTL",
    "LAND": "AUTO.LAND",
    "OFFBOARD": "OFFBOARD",
    "MANUAL": "MANUAL",
    "ALTCTL": "ALTCTL",
    "POSCTL": "POSCTL",
    "ACRO": "ACRO",
    "STABILIZED": "STABILIZED",
}
_LANDED: dict[str, LandedKind] = {
    "UNKNOWN": "undefined",
    "ON_GROUND": "on_ground",
    "IN_AIR": "in_air",
    "TAKING_OFF": "takeoff",
    "LANDING": "landing",
}
_mavsdk_log_routed = False
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAVLINK_MSG_ID_CURRENT_MODE = 436
MAV_FRAME_LOCAL_FRD = 20
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_ESTIMATOR_TYPE_VISION = 2  # PX4 hands ODOMETRY to EKF2 only as VISION / VIO
MAVLINK_MSG_ID_HIL_STATE_QUATERNION = 115
MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN = 49
CURRENT_MODE_RATE_HZ = 5.0
ORIGIN_REQUEST_PERIOD_S = 2.0
"""Ground truth without a known origin: ask for GPS_GLOBAL_ORIGIN again at most this often, s."""


MAVSDK_LOG_REPEAT_S = 10.0
"""A MAVSDK warning repeated within this long, s, of the same one logged is counted, not
logged (with the autopilot gone MAVSDK said "Sending message failed" 610 times in 25 s)."""


def mavsdk_log_handler(
    limiter: RepeatLimiter, *, clock: Callable[[], float]
) -> Callable[[Any, str, str | None, int], bool]:
    """MAVSDK's log lines as structlog events, its warnings rate-limited by ``limiter``."""
    from mavsdk import LogLevel

    mlog = structlog.get_logger("mavsdk")

    def handler(level: Any, message: str, file: str | None, line: int) -> bool:
        if level < LogLevel.WARN:
            mlog.debug("mavsdk", message=message)
            return True
        held = limiter.admit(message, now_s=clock())
        if held is not None:
            fields = {"repeated": held} if held else {}
            mlog.warning("mavsdk", message=message, **fields)
        return True

    return handler


def _route_mavsdk_log() -> None:
    """Send MAVSDK's own log lines to structlog instead of stdout (once per process)."""
    global _mavsdk_log_routed
    if _mavsdk_log_routed:
        return
    from mavsdk import log_subscribe

    handler = mavsdk_log_handler(RepeatLimiter(period_s=MAVSDK_LOG_REPEAT_S), clock=time.monotonic)
    log_subscribe(handler)
    _mavsdk_log_routed = True


class MavsdkLink(TelemetryTopics):
    """An ``AutopilotLink`` to PX4 through MAVSDK."""

    def __init__(
        self,
        config: LinkConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        ground_truth: bool = False,
    ) -> None:
        super().__init__()
        self.config = config
        self._use_position_velocity(config.velocity_source, config.velocity_window_s)
        self._clock = clock
        self.ground_truth = ground_truth
        self.truth_track = GroundTruthTrack()
        self._origin_asked_s = -math.inf
        self._url = str(parse_url(config.url))
        self._loop: asyncio.AbstractEventLoop | None = None
        self._mavsdk: Any = None
        self._system: Any = None
        self._telemetry: Any = None
        self._offboard: Any = None
        self._action: Any = None
        self._direct: Any = None  # MavlinkDirect, where available
        self._reports = ModeReports("px4")
        self._subs: list[tuple[Callable[[Any], None], Any]] = []
        self._attitude: Any = None
        self._remote_clock = RemoteClock()
        self._rates: Any = None
        self._armed = False
        self._mode = "UNKNOWN"
        self._last_mode_s = -math.inf
        self.bad_frames = 0  # MAVSDK drops bad frames itself and does not count them for us

    @property
    def kind(self) -> AutopilotKind:
        return "px4"

    @property
    def offboard_mode(self) -> str:
        return "OFFBOARD"

    @property
    def repeats_last_setpoint(self) -> bool:
        # MAVSDK's offboard plugin re-sends the last set_position_ned at 20 Hz from the first
        # call on, until Offboard.stop() -- which on PX4 also switches to Hold, and that is no
        # act for ofpilot after an operator takeover. So this link is never silent.
        return True

    # -- lifecycle -------------------------------------------------------------------------

    async def __aenter__(self) -> MavsdkLink:
        from mavsdk import ComponentType, Configuration, Mavsdk
        from mavsdk.autopilot import Autopilot
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import Telemetry

        _route_mavsdk_log()
        loop = self._loop = asyncio.get_running_loop()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        cfg.system_id = self.config.system_id
        cfg.component_id = self.config.component_id
        self._mavsdk = Mavsdk(cfg)
        try:
            self._mavsdk.add_any_connection_with_handle(self._url)
        except Exception as e:
            self._destroy()
            raise LinkError("CONNECTION_ERROR", "connect", f"{self._url}: {e}") from e
        fut: asyncio.Future[Any] = loop.create_future()

        def resolve(system: Any) -> None:
            if not fut.done():
                fut.set_result(system)

        def on_system(system: Any) -> None:
            loop.call_soon_threadsafe(resolve, system)

        handle = self._mavsdk.first_autopilot_async(self.config.connect_timeout_s, on_system)
        try:
            system = await fut
        finally:
            self._mavsdk.cancel_first_autopilot(handle)
        if system is None:
            self._destroy()
            raise LinkError(
                "TIMEOUT",
                "connect",
                f"no autopilot on {self._url} within {self.config.connect_timeout_s} s",
            )
        if system.autopilot_type() not in (Autopilot.PX4, Autopilot.UNKNOWN):
            self._destroy()
            raise LinkError("WRONG_AUTOPILOT", "connect", f"{system.autopilot_type()!r} is not PX4")
        self._system = system
        self._telemetry = Telemetry(system)
        self._offboard = Offboard(system)
        self._action = Action(system)
        self._direct = self._open_direct(system)
        self._subscribe()
        # The health loop also asks for CURRENT_MODE (and the ground truth), each time the
        # link comes up (a rebooted PX4 is back at its defaults).
        self._spawn(self._health_loop(), name="mavsdk-health")
        log.info(
            "link_connected",
            autopilot="px4",
            backend="mavsdk",
            url=self._url,
            raw_modes=self._direct is not None,
        )
        return self

    @staticmethod
    def _open_direct(system: Any) -> Any:
        try:
            from mavsdk.plugins.mavlink_direct import MavlinkDirect

            return MavlinkDirect(system)
        except Exception as e:  # an older MAVSDK without the plugin
            log.warning(
                "mavlink_direct_unavailable",
                error=str(e),
                effect="modes from Telemetry.flight_mode: no intended mode, no system_status",
            )
            return None

    async def _request_streams(self) -> None:
        """Ask PX4 for CURRENT_MODE at ``CURRENT_MODE_RATE_HZ`` (0.5 Hz by default) and, with
        ``ground_truth``, for HIL_STATE_QUATERNION and the local frame's origin."""
        await self._direct_command(
            MAV_CMD_SET_MESSAGE_INTERVAL,
            float(MAVLINK_MSG_ID_CURRENT_MODE),
            1e6 / CURRENT_MODE_RATE_HZ,
            what=MAVLINK_MSG_ID_CURRENT_MODE,
        )
        if self.ground_truth:
            await self._direct_command(
                MAV_CMD_SET_MESSAGE_INTERVAL,
                float(MAVLINK_MSG_ID_HIL_STATE_QUATERNION),
                1e6 / GROUND_TRUTH_RATE_HZ,
                what=MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
            )
            await self._request_origin()

    async def _request_origin(self) -> None:
        """GPS_GLOBAL_ORIGIN: PX4 sends it by itself only when the origin is set or moves."""
        self._origin_asked_s = self._clock()
        await self._direct_command(
            MAV_CMD_REQUEST_MESSAGE,
            float(MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN),
            0.0,
            what=MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
            quiet=True,  # refused while there is no origin yet: asked again later
        )

    async def _direct_command(
        self, command: int, param1: float, param2: float, *, what: int, quiet: bool = False
    ) -> None:
        """One COMMAND_LONG to the autopilot through MavlinkDirect; a refusal or no answer is
        logged (``stream_request_failed``, naming the message id ``what``), never raised."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirectResult

        system, direct = self._system, self._direct
        if system is None or direct is None:
            return
        fields = {
            "target_system": int(system.get_system_id()),
            "target_component": MAV_COMP_ID_AUTOPILOT1,
            "command": command,
            "confirmation": 0,
            "param1": param1,
            "param2": param2,
            **dict.fromkeys(("param3", "param4", "param5", "param6", "param7"), 0.0),
        }
        message = self._direct_message("COMMAND_LONG", fields)
        loop = asyncio.get_running_loop()
        done: asyncio.Future[tuple[Any, Any]] = loop.create_future()

        def resolve(outcome: tuple[Any, Any]) -> None:
            if not done.done():
                done.set_result(outcome)

        def on_ack(result: Any, ack: Any, _user: Any) -> None:  # on MAVSDK's thread
            loop.call_soon_threadsafe(resolve, (result, ack))

        warn = log.debug if quiet else log.warning
        # Asynchronous, so that closing the link never waits for (or races) a blocked call.
        direct.send_command_async(message, on_ack)
        try:
            async with asyncio.timeout(10.0):
                result, ack = await done
            ok = result == MavlinkDirectResult.SUCCESS  # a final COMMAND_ACK came
            mav_result = json.loads(ack.fields_json).get("result") if ok else None
        except (TimeoutError, ValueError, TypeError, AttributeError) as e:
            warn("stream_request_failed", msg_id=what, error=str(e))
            return
        if mav_result != 0:
            warn(
                "stream_request_failed",
                msg_id=what,
                result=getattr(result, "name", result),
                mav_result=mav_result,
            )

    def _direct_message(self, name: str, fields: dict[str, Any]) -> Any:
        """A MavlinkDirect message ``name`` from us to the autopilot."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        assert self._system is not None
        return MavlinkMessage(
            name,
            self.config.system_id,
            self.config.component_id,
            int(self._system.get_system_id()),
            MAV_COMP_ID_AUTOPILOT1,
            json.dumps(fields),
        )

    def _subscribe(self) -> None:
        assert self._loop is not None
        loop = self._loop
        tel = self._telemetry

        def threadsafe(fn: Callable[[Any], None]) -> Callable[[Any, Any], None]:
            def cb(data: Any, _user: Any) -> None:
                loop.call_soon_threadsafe(fn, data)

            return cb

        def stamped(fn: Callable[[Any, float], None]) -> Callable[[Any, Any], None]:
            def cb(data: Any, _user: Any) -> None:  # on MAVSDK's thread: stamp the arrival
                loop.call_soon_threadsafe(fn, data, self._clock())

            return cb

        # The pose is stamped where it arrives, on MAVSDK's thread: read from the loop's
        # backlog after a stall it is as old as it is, not as new as the read (MAVSDK's
        # position_velocity_ned carries no sample time of its own).
        pairs: list[tuple[str, Callable[[Any, Any], None]]] = [
            ("position_velocity_ned", stamped(self._on_pos_vel)),
            ("attitude_euler", stamped(self._on_attitude)),
            ("attitude_angular_velocity_body", threadsafe(self._on_rates)),
            ("landed_state", threadsafe(self._on_landed)),
        ]
        direct = self._direct
        if direct is None:
            pairs += [
                ("flight_mode", threadsafe(self._on_flight_mode)),
                ("armed", threadsafe(self._on_armed)),
            ]
            if self.ground_truth:
                log.warning("ground_truth_unavailable", reason="no MavlinkDirect in this MAVSDK")
        for name, cb in pairs:
            handle = getattr(tel, f"subscribe_{name}")(cb)
            self._subs.append((getattr(tel, f"unsubscribe_{name}"), handle))
        if direct is not None:
            raw: list[tuple[str, Callable[[Any, Any], None]]] = [
                ("HEARTBEAT", threadsafe(self._on_raw_heartbeat)),
                ("CURRENT_MODE", threadsafe(self._on_raw_current_mode)),
            ]
            if self.ground_truth:
                raw += [
                    ("HIL_STATE_QUATERNION", stamped(self._on_raw_ground_truth)),
                    ("GPS_GLOBAL_ORIGIN", threadsafe(self._on_raw_origin)),
                ]
            for message, cb in raw:
                handle = direct.subscribe_message(message, cb)
                self._subs.append((direct.unsubscribe_message, handle))

    async def _shutdown(self) -> None:
        await super()._shutdown()
        for unsubscribe, handle in self._subs:
            unsubscribe(handle)
        self._subs = []
        self._destroy()

    def _destroy(self) -> None:
        if self._mavsdk is not None:
            self._mavsdk.destroy()
        self._mavsdk = self._system = self._telemetry = self._offboard = self._action = None
        self._direct = None

    # -- telemetry callbacks (on the loop) -------------------------------------------------

    def _on_attitude(self, att: Any, received_s: float) -> None:
        self._attitude = att
        rates = self._rates
        if rates is None:
            return  # an Attitude carries its rates (extrapolation uses them)
        self._attitudes.publish(
            Attitude(
                self._remote_clock.to_local(att.timestamp_us / 1e6, received_s=received_s),
                math.radians(att.roll_deg),
                math.radians(att.pitch_deg),
                math.radians(att.yaw_deg),
                float(rates.roll_rad_s),
                float(rates.pitch_rad_s),
                float(rates.yaw_rad_s),
            )
        )

    def _on_rates(self, rates: Any) -> None:
        self._rates = rates

    def _on_pos_vel(self, pv: Any, received_s: float) -> None:
        """A position and velocity that reached MAVSDK's thread at ``received_s``."""
        att, rates = self._attitude, self._rates
        if att is None or rates is None:
            # A VehicleState is all or nothing: no pose before attitude *and* body rates have
            # arrived. Zero rates in their place would derotate the flow wrongly and silently.
            return
        p, v = pv.position, pv.velocity
        self._publish_state(
            VehicleState(
                time_s=received_s,
                north_m=float(p.north_m),
                east_m=float(p.east_m),
                down_m=float(p.down_m),
                vn_m_s=float(v.north_m_s),
                ve_m_s=float(v.east_m_s),
                vd_m_s=float(v.down_m_s),
                roll_rad=math.radians(att.roll_deg),
                pitch_rad=math.radians(att.pitch_deg),
                yaw_rad=math.radians(att.yaw_deg),
                roll_rate_rad_s=float(rates.roll_rad_s),
                pitch_rate_rad_s=float(rates.pitch_rad_s),
                yaw_rate_rad_s=float(rates.yaw_rad_s),
            )
        )

    def _publish_mode(self) -> None:
        self._last_mode_s = now = self._clock()
        self._modes.publish(ModeStatus(now, self._mode, self._armed))

    def _on_flight_mode(self, mode: Any) -> None:
        self._mode = _FLIGHT_MODES.get(mode.name, f"UNKNOWN({mode.name})")
        self._publish_mode()

    def _on_armed(self, armed: Any) -> None:
        if bool(armed) != self._armed:
            self._armed = bool(armed)
            self._publish_mode()

    def _raw_fields(self, msg: Any) -> dict[str, Any] | None:
        """The fields of a MavlinkDirect message from the autopilot (None: not from it, or
        not readable)."""
        system = self._system
        if msg.component_id != MAV_COMP_ID_AUTOPILOT1 or (
            system is not None and msg.system_id != system.get_system_id()
        ):
            return None
        try:
            fields = json.loads(msg.fields_json)
        except (TypeError, ValueError):
            self.bad_frames += 1
            return None
        return fields if isinstance(fields, dict) else None

    def _raw_ints(self, msg: Any, *names: str, **defaults: int) -> list[int] | None:
        """The integer fields ``names`` of a MavlinkDirect message from the autopilot, one
        missing taking its value in ``defaults``; None: not from it, or a field missing or no
        integer (counted in ``bad_frames``)."""
        f = self._raw_fields(msg)
        if f is None:
            return None
        try:
            return [int(f.get(n, defaults[n]) if n in defaults else f[n]) for n in names]
        except (KeyError, TypeError, ValueError):
            self.bad_frames += 1
            return None

    def _on_raw_heartbeat(self, msg: Any) -> None:
        read = self._raw_ints(msg, "custom_mode", "base_mode", "system_status")
        if read is None:
            return
        custom_mode, base_mode, status = read
        armed = bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        self._last_mode_s = now = self._clock()
        item = self._reports.heartbeat(
            now, custom_mode=custom_mode, armed=armed, system_status=status
        )
        self._mode, self._armed = item.mode, armed
        self._modes.publish(item)

    def _on_raw_current_mode(self, msg: Any) -> None:
        read = self._raw_ints(msg, "custom_mode", "intended_custom_mode", intended_custom_mode=0)
        if read is None:
            return
        custom_mode, intended = read
        item = self._reports.current_mode(
            self._clock(), custom_mode=custom_mode, intended_custom_mode=intended
        )
        if item is not None:
            self._modes.publish(item)

    def _on_raw_origin(self, msg: Any) -> None:
        read = self._raw_ints(msg, "latitude", "longitude", "altitude")
        if read is None:
            return
        lat, lon, alt = read
        origin = GlobalOrigin.from_mavlink(latitude_e7=lat, longitude_e7=lon, altitude_mm=alt)
        if self.truth_track.set_origin(origin):
            log.info("local_origin", **asdict(origin))

    def _on_raw_ground_truth(self, msg: Any, received_s: float) -> None:
        f = self._raw_fields(msg)
        if f is None:
            return
        track = self.truth_track
        if track.origin is None:
            if received_s - self._origin_asked_s >= ORIGIN_REQUEST_PERIOD_S:
                self._origin_asked_s = received_s
                self._spawn(self._request_origin(), name="mavsdk-origin-request")
            return
        try:
            state = track.update_from_fields(f, received_s=received_s)
        except (KeyError, TypeError, ValueError, IndexError):
            self.bad_frames += 1
            return
        if state is not None:
            self._truths.publish(state)

    def _on_landed(self, state: Any) -> None:
        self._landed.publish(LandedStatus(self._clock(), _LANDED.get(state.name, "undefined")))

    async def _health_loop(self) -> None:
        while True:
            now = self._clock()
            connected = bool(self._system is not None and self._system.is_connected())
            h = self._health_sample(
                now,
                connected=connected,
                heartbeat_age_s=now - self._last_mode_s,
                bad_frames=self.bad_frames,
            )
            came_up = self._publish_health(h) and h.connected
            if came_up and self._direct is not None:
                self._spawn(self._request_streams(), name="mavsdk-streams")
            await asyncio.sleep(0.1)

    # -- commands --------------------------------------------------------------------------

    async def send_setpoint(self, setpoint: Setpoint) -> None:
        from mavsdk.plugins.offboard import OffboardError, PositionNedYaw

        check_setpoint_finite(setpoint)
        if self._offboard is None:
            raise LinkError("NOT_CONNECTED", "send_setpoint")
        try:
            self._offboard.set_position_ned(
                PositionNedYaw(
                    setpoint.north_m,
                    setpoint.east_m,
                    setpoint.down_m,
                    math.degrees(setpoint.yaw_rad),
                )
            )
        except OffboardError as e:
            raise LinkError(e.result.name, "send_setpoint") from e

    async def send_external_pose(
        self, pose: ExternalPose, *, message: PoseMessage, north_aligned: bool = False
    ) -> int:
        """Through MavlinkDirect (libmav encodes it), stamped with the capture time on PX4's
        clock as this link maps it from the attitude stamps. Not MAVSDK's Mocap plugin: it
        sends ODOMETRY as estimator type MOCAP, which PX4 does not hand to EKF2. MAVSDK
        answers PX4's TIMESYNC in PX4's own time base once it has synchronised, so PX4 keeps
        these stamps (before that it stamps the poses on arrival)."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError

        if not pose.is_finite():
            raise ValueError(f"external pose must be finite, got {pose!r}")
        if self._system is None:
            raise LinkError("NOT_CONNECTED", "send_external_pose")
        if self._direct is None:
            raise LinkError(
                "UNSUPPORTED",
                "send_external_pose",
                "this MAVSDK has no MavlinkDirect plugin: use link.backend = 'pymavlink'",
            )
        offset = self._remote_clock.offset_s
        if not math.isfinite(offset):
            raise LinkError("NOT_READY", "send_external_pose", "no attitude from PX4 yet")
        stamp_us = max(0, round((pose.time_s - offset) * 1e6))
        unknown = [None] + [0.0] * 20  # null: NaN, unknown (PX4 uses its noise parameters)
        fields: dict[str, object]
        if message == "ODOMETRY":
            fields = {
                "time_usec": stamp_us,
                "frame_id": MAV_FRAME_LOCAL_NED if north_aligned else MAV_FRAME_LOCAL_FRD,
                "child_frame_id": MAV_FRAME_BODY_FRD,
                "x": pose.north_m,
                "y": pose.east_m,
                "z": pose.down_m,
                "q": [pose.q_w, pose.q_x, pose.q_y, pose.q_z],
                # velocity and body rates: not measured (null: NaN, not fused)
                **dict.fromkeys(("vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed")),
                "pose_covariance": unknown,
                "velocity_covariance": unknown,
                "reset_counter": 0,
                "estimator_type": MAV_ESTIMATOR_TYPE_VISION,
                "quality": 0,
            }
        elif message == "VISION_POSITION_ESTIMATE":
            roll, pitch, yaw = pose.euler_rad()
            fields = {
                "usec": stamp_us,
                "x": pose.north_m,
                "y": pose.east_m,
                "z": pose.down_m,
                "roll": roll,
                "pitch": pitch,
                "yaw": yaw,
                "covariance": unknown,
                "reset_counter": 0,
            }
        else:
            raise ValueError(f"unknown pose message {message!r}")
        try:
            self._direct.send_message(self._direct_message(message, fields))
        except MavlinkDirectError as e:
            raise LinkError(e.result.name, "send_external_pose") from e
        return stamp_us

    async def send_global_origin(
        self, *, latitude_deg: float, longitude_deg: float, altitude_m: float
    ) -> None:
        raise LinkError(
            "UNSUPPORTED", "send_global_origin", "PX4 flies on external pose without an origin"
        )

    @property
    def global_position_known(self) -> bool:
        return False  # not tracked: only ArduPilot (never on this backend) needs an origin

    async def _blocking(self, origin: str, fn: Callable[[], Any]) -> None:
        from mavsdk import MavsdkError

        loop = asyncio.get_running_loop()
        try:
            await loop.run_in_executor(None, fn)
        except MavsdkError as e:
            result = getattr(getattr(e, "result", None), "name", "FAILED")
            raise LinkError(result, origin, str(e)) from e

    async def set_mode(self, mode: str) -> None:
        if self._offboard is None or self._action is None:
            raise LinkError("NOT_CONNECTED", f"set_mode({mode})")
        if mode == "OFFBOARD":
            await self._blocking("set_mode(OFFBOARD)", self._offboard.start)
        elif mode == "AUTO.LOITER":
            await self._blocking("set_mode(AUTO.LOITER)", self._action.hold)
        elif mode == "AUTO.LAND":
            await self._blocking("set_mode(AUTO.LAND)", self._action.land)
        else:
            raise LinkError(
                "UNSUPPORTED",
                f"set_mode({mode})",
                "MAVSDK backend: OFFBOARD, AUTO.LOITER, AUTO.LAND",
            )
        log.info("mode_requested", mode=mode)

    async def arm(self) -> None:
        if self._action is None:
            raise LinkError("NOT_CONNECTED", "arm")
        await self._blocking("arm", self._action.arm)

    async def takeoff(self, *, altitude_m: float) -> None:
        raise LinkError("UNSUPPORTED", "takeoff", "on PX4 ofpilot climbs with OFFBOARD setpoints")
