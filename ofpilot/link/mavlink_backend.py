"""The pymavlink backend: ArduPilot GUIDED, and PX4 OFFBOARD over plain MAVLink.

Framing and CRCs are pymavlink's; this module converts units and scalings and keeps the
request/acknowledge bookkeeping. Nothing from pymavlink leaves it.

The dialect is pymavlink's ``all`` (ardupilotmega plus development): pymavlink 2.4 has
CURRENT_MODE (436) only there, and ``ardupilotmega`` would drop it as an unknown message.
With ``ground_truth=True`` the link asks for the simulator's ground truth (HIL_STATE_QUATERNION
at ``GROUND_TRUTH_RATE_HZ``, and the local frame's origin, GPS_GLOBAL_ORIGIN) and publishes it on
``ground_truths`` in the local frame (``ofpilot.link.truth``).

Each sender address gets its own parser, and only frames from the address the autopilot's
first heartbeat came from count (``SourceLatch``): a second sender claiming its system id is
dropped, counted (``spoofed_frames``) and never answered.

Parsing is pymavlink's pure Python, on the event loop: the bytes a transport delivers are
queued (stamped with their arrival: on UDP the kernel's, however late the loop read them)
and parsed ``PARSE_SLICE_BYTES`` at a time for ``PARSE_BUDGET_S`` per loop step, the loop
free between two steps. A 64 KiB read of garbage parsed in one go stalled the loop for a quarter of
a second on a busy machine (the setpoint stream, the watchdog pings and the telemetry stamps
with it); in slices the stream and the stale checks go on while it drains. While bytes wait
to be parsed (queued, or still in the socket behind a burst) the link says so
(``input_pending``): a pose that is old then is late, not stale (``EngageMachine.tick``).
Frames that fail to parse are counted (``bad_frames``) and said in one ``bad_frames`` line per
burst.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import structlog
from pymavlink.dialects.v20 import all as mavlink

from ofpilot.link.config import LinkConfig, parse_url
from ofpilot.link.modes import (
    PX4_MODES,
    AutopilotKind,
    copter_custom_mode,
    offboard_mode,
)
from ofpilot.link.timesync import RemoteClock
from ofpilot.link.topic import TelemetryTopics, check_setpoint_finite
from ofpilot.link.transport import ArrivalStamps, SourceLatch, Transport, make_transport
from ofpilot.link.truth import GROUND_TRUTH_RATE_HZ, GlobalOrigin, GroundTruthTrack
from ofpilot.link.types import (
    LandedKind,
    LandedStatus,
    LinkError,
    LinkHealth,
    ModeReports,
)
from ofpilot.messages import Attitude, ExternalPose, PoseMessage, Setpoint, VehicleState

log = structlog.get_logger("ofpilot.link.mavlink")

# SET_POSITION_TARGET_LOCAL_NED: use position and yaw, ignore velocity, acceleration and yaw
# rate (POSITION_TARGET_TYPEMASK bits 3-8 and 11). PX4 and ArduPilot both take it.
TYPE_MASK_POSITION_YAW = 0x9F8
FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED

MAV_RESULT_NAMES = {
    mavlink.MAV_RESULT_ACCEPTED: "ACCEPTED",
    mavlink.MAV_RESULT_TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED",
    mavlink.MAV_RESULT_DENIED: "DENIED",
    mavlink.MAV_RESULT_UNSUPPORTED: "UNSUPPORTED",
    mavlink.MAV_RESULT_FAILED: "FAILED",
    mavlink.MAV_RESULT_IN_PROGRESS: "IN_PROGRESS",
    6: "CANCELLED",
}
_LANDED: dict[int, LandedKind] = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: "undefined",
    mavlink.MAV_LANDED_STATE_ON_GROUND: "on_ground",
    mavlink.MAV_LANDED_STATE_IN_AIR: "in_air",
    mavlink.MAV_LANDED_STATE_TAKEOFF: "takeoff",
    mavlink.MAV_LANDED_STATE_LANDING: "landing",
}
# Heartbeats that are not an autopilot: other companions, ground stations.
_NOT_AUTOPILOT_TYPES = {
    mavlink.MAV_TYPE_GCS,
    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_CAMERA,
    mavlink.MAV_TYPE_ADSB,
}
# PX4 streams CURRENT_MODE at 0.5 Hz by default; the engage rule wants it sooner.
CURRENT_MODE_RATE_HZ = 5.0
# ArduPilot streams nothing unasked: GLOBAL_POSITION_INT shows when an origin sent took effect.
GLOBAL_POSITION_RATE_HZ = 2.0
PX4_UNUSED_STREAMS = (
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
    mavlink.MAVLINK_MSG_ID_ODOMETRY,
    mavlink.MAVLINK_MSG_ID_ALTITUDE,
    mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    mavlink.MAVLINK_MSG_ID_VFR_HUD,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
)
"""What PX4 v1.16's onboard link streams (measured on SIH: 49 + 49 + 30 + 10 + 10 + 10 + 10
+ 10 + 10 + 8 + 49 a second) that the daemon never reads: ``link.stop_unused_streams``
stops them (GLOBAL_POSITION_INT only where nothing asks for it)."""
# ODOMETRY of an external pose: an earth-fixed frame whose heading is the positioning system's
# own (MAV_FRAME_LOCAL_FRD: PX4 takes it as such, ArduPilot takes no other), body FRD.
ODOMETRY_FRAME = mavlink.MAV_FRAME_LOCAL_FRD
ODOMETRY_CHILD_FRAME = mavlink.MAV_FRAME_BODY_FRD
# Unknown covariance: NaN first (the autopilot then uses its own noise parameters).
UNKNOWN_COVARIANCE = (math.nan,) + (0.0,) * 20
# PX4 hands ODOMETRY to EKF2 only as VISION (or VIO): as MOCAP it goes to a topic EKF2 does
# not read (mavlink_receiver.cpp, v1.16). ArduPilot does not look at the field.
ODOMETRY_ESTIMATOR = mavlink.MAV_ESTIMATOR_TYPE_VISION
ORIGIN_REQUEST_PERIOD_S = 2.0
"""Ground truth without a known origin: ask for GPS_GLOBAL_ORIGIN again at most this often, s."""
_MAX_PARSERS = 8  # senders with a parser of their own (the autopilot's is never evicted)
_SPOOF_LOG_PERIOD_S = 5.0
PARSE_SLICE_BYTES = 2048
"""Received bytes are parsed this many at a time (about 0.2 ms of pymavlink on an idle core, a
few ms on a busy one)."""
PARSE_BUDGET_S = 0.005
"""Slices are parsed until this long has passed (and the slice under way is done) before the
event loop runs its other tasks. A fixed number
of bytes per loop step tied the parser's pace to the loop's: on a loaded machine (steps of 0.1
-0.3 s, the GIL shared with the renderer and the recorder) 2 KB a step fell behind PX4's
stream, and the backlog grew to 30 s of telemetry (measured: the truth relayed to PX4's
estimator up to 31 s after it came, PX4's failsafe landing it)."""
_budget_clock = time.perf_counter
MAX_BACKLOG_BYTES = 1 << 20
"""Received bytes waiting to be parsed beyond this are dropped, the oldest first (counted in
``bytes_dropped``): a flood the parser cannot keep up with must not grow without bound."""


def autopilot_kind_of(autopilot: int) -> AutopilotKind | None:
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return "px4"
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    return None


def unknown_frame_source(msg: Any) -> tuple[int, int, int] | None:
    """(system id, component id, message id) from the header of a frame whose message id
    pymavlink's dialect does not know (``MAVLink_unknown`` carries no parsed header)."""
    buf = bytes(msg.get_msgbuf())
    if len(buf) >= 10 and buf[0] == mavlink.PROTOCOL_MARKER_V2:
        return buf[5], buf[6], buf[7] | buf[8] << 8 | buf[9] << 16
    if len(buf) >= 6 and buf[0] == mavlink.PROTOCOL_MARKER_V1:
        return buf[3], buf[4], buf[5]
    return None


class MavlinkLink(TelemetryTopics):
    """An ``AutopilotLink`` over pymavlink on asyncio sockets.

    Parameters
    ----------
    config
        The ``[link]`` section.
    clock
        Monotonic clock, s; stamps every telemetry item.
    ground_truth
        Ask for the simulator's ground truth and publish it (module docstring).
    """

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
        self._endpoint = parse_url(config.url)
        self._mav = self._new_mav()  # for sending; each sender has a parser of its own
        self._parsers: dict[str | None, Any] = {}
        self._latch = SourceLatch()
        self._spoof_logged_s = -math.inf
        self._reports: ModeReports | None = None
        self._transport: Transport | None = None
        self._kind: AutopilotKind | None = None if config.autopilot == "auto" else config.autopilot
        self._target: tuple[int, int] | None = None
        self._heard = asyncio.Event()
        self._t0 = clock()
        self._last_heartbeat_s = -math.inf
        self._attitude: Any = None
        self._remote_clock = RemoteClock()
        self._acks: dict[int, asyncio.Future[tuple[int, int]]] = {}
        self.bad_frames = 0
        self.unknown_messages = 0
        """Frames from the autopilot whose message id this pymavlink does not know (PX4
        v1.16 sends ids 8, 380, 410 and 411, ~2 a second): not bad frames, ignored."""
        self._unknown_ids: set[int] = set()
        self._backlog: deque[tuple[float, str | None, bytes, int]] = deque()
        """Received, not yet parsed: (arrival time, sender, bytes, offset parsed up to)."""
        self._backlog_bytes = 0
        self._arrivals = ArrivalStamps(clock)
        self._bytes_waiting = asyncio.Event()
        self.bytes_dropped = 0
        """Received bytes dropped unparsed (``MAX_BACKLOG_BYTES``)."""
        self._streams_requested = False
        self._rerequest: asyncio.Task[None] | None = None
        self._want_global_position = False  # asked for GLOBAL_POSITION_INT (origin checks)
        self._global_known = False
        self.ground_truth = ground_truth
        self.truth_track = GroundTruthTrack()
        self._origin_asked_s = -math.inf
        self._origin_task: asyncio.Task[None] | None = None

    def _new_mav(self) -> Any:
        mav = mavlink.MAVLink(
            None, srcSystem=self.config.system_id, srcComponent=self.config.component_id
        )
        mav.robust_parsing = True
        return mav

    @property
    def spoofed_frames(self) -> int:
        """Frames claiming the autopilot's system id from another address (dropped)."""
        return self._latch.spoofed

    @property
    def input_pending(self) -> bool:
        """Bytes received and not yet parsed: queued for ``_parse_loop`` or still in the
        transport (``Transport.input_waiting``)."""
        if self._backlog:
            return True
        return self._transport is not None and self._transport.input_waiting()

    @property
    def autopilot_address(self) -> str | None:
        """The address the autopilot's frames are accepted from (None: the fixed peer)."""
        return self._latch.address

    # -- lifecycle -------------------------------------------------------------------------

    @property
    def kind(self) -> AutopilotKind:
        if self._kind is None:
            raise LinkError("NOT_CONNECTED", "kind")
        return self._kind

    @property
    def offboard_mode(self) -> str:
        return offboard_mode(self.kind)

    @property
    def repeats_last_setpoint(self) -> bool:
        return False  # every setpoint on the wire is one the streamer sent

    async def __aenter__(self) -> MavlinkLink:
        self._transport = make_transport(self._endpoint, self._on_bytes)
        try:
            await self._transport.start()
        except (OSError, ConnectionError) as e:
            raise LinkError("CONNECTION_ERROR", "connect", f"{self._endpoint}: {e}") from e
        self._spawn(self._parse_loop(), name="link-parse")
        self._spawn(self._heartbeat_loop(), name="link-heartbeat")
        self._spawn(self._health_loop(), name="link-health")
        try:
            async with asyncio.timeout(self.config.connect_timeout_s):
                await self._heard.wait()
        except TimeoutError:
            await self._shutdown()
            raise LinkError(
                "TIMEOUT",
                "connect",
                f"no autopilot heartbeat on {self._endpoint} "
                f"within {self.config.connect_timeout_s} s",
            ) from None
        log.info(
            "link_connected",
            autopilot=self._kind,
            target=self._target,
            url=self.config.url,
            address=self._latch.address,
        )
        if self.kind == "ardupilot":
            await self._request_streams()
        else:
            # PX4 streams by itself; CURRENT_MODE is asked for in the background (an older
            # PX4 may not know it: the engage rule then falls back on heartbeats).
            self._rerequest = self._spawn(self._rerequest_streams(), name="link-streams")
        self._streams_requested = True
        return self

    async def _shutdown(self) -> None:
        await super()._shutdown()
        if self._transport is not None:
            await self._transport.close()
            self._transport = None

    async def _rerequest_streams(self) -> None:
        try:
            await self._request_streams()
        finally:
            self._rerequest = None

    async def _request_streams(self) -> None:
        """ArduPilot streams nothing until asked (SET_MESSAGE_INTERVAL, acknowledged); PX4
        is asked for CURRENT_MODE at ``CURRENT_MODE_RATE_HZ``; with ``ground_truth`` both
        for HIL_STATE_QUATERNION and the local frame's origin."""
        rate = self.config.telemetry_rate_hz
        streams: tuple[tuple[int, float], ...] = (
            (
                (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate),
                (mavlink.MAVLINK_MSG_ID_ATTITUDE, rate),
                (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0),
                (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
            )
            if self.kind == "ardupilot"
            else ((mavlink.MAVLINK_MSG_ID_CURRENT_MODE, CURRENT_MODE_RATE_HZ),)
        )
        if self._want_global_position and self._global_position_asked:
            streams += ((mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, GLOBAL_POSITION_RATE_HZ),)
        if self.ground_truth:
            streams += ((mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, GROUND_TRUTH_RATE_HZ),)
            await self._request_origin()
        for msg_id, hz in streams:
            await self._request_stream(msg_id, hz)
        if self.config.stop_unused_streams and self.kind == "px4":
            asked = {msg_id for msg_id, _ in streams}  # GLOBAL_POSITION_INT, where wanted
            for msg_id in PX4_UNUSED_STREAMS:
                if msg_id not in asked:
                    await self._request_stream(msg_id, None)

    async def _request_stream(self, msg_id: int, hz: float | None) -> None:
        """SET_MESSAGE_INTERVAL: ``msg_id`` at ``hz`` (None: not at all); a refusal is
        logged, not raised."""
        try:
            await self._command_long(
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                (float(msg_id), -1.0 if hz is None else 1e6 / hz),
                origin=f"set_message_interval({msg_id})",
            )
        except LinkError as e:
            log.warning("stream_request_failed", msg_id=msg_id, result=e.result)

    @property
    def _global_position_asked(self) -> bool:
        """GLOBAL_POSITION_INT comes only when asked for: ArduPilot's streams, and PX4's
        with ``stop_unused_streams``."""
        return self.kind == "ardupilot" or self.config.stop_unused_streams

    async def _request_origin(self) -> None:
        """MAV_CMD_REQUEST_MESSAGE(GPS_GLOBAL_ORIGIN): PX4 sends it by itself only when the
        origin is set or moves, so a link that came up later has to ask."""
        self._origin_asked_s = self._clock()
        try:
            await self._command_long(
                mavlink.MAV_CMD_REQUEST_MESSAGE,
                (float(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN),),
                origin="request_message(GPS_GLOBAL_ORIGIN)",
            )
        except LinkError as e:  # no origin yet (no position fix): asked again later
            log.debug("origin_request_failed", result=e.result)

    def _on_ground_truth(self, msg: Any, now: float) -> None:
        track = self.truth_track
        if track.origin is None:
            busy = self._origin_task is not None and not self._origin_task.done()
            if not busy and now - self._origin_asked_s >= ORIGIN_REQUEST_PERIOD_S:
                self._origin_asked_s = now
                self._origin_task = self._spawn(self._request_origin(), name="link-origin-request")
            return
        state = track.update_from_fields(msg.to_dict(), received_s=now)
        if state is not None:
            self._truths.publish(state)

    # -- receive ---------------------------------------------------------------------------

    def _parser(self, sender: str | None) -> Any:
        """The parser for ``sender``'s bytes (a frame split across two senders' datagrams
        must not parse, nor one sender's garbage corrupt another's frames)."""
        p = self._parsers.get(sender)
        if p is None:
            if len(self._parsers) >= _MAX_PARSERS:
                for k in self._parsers:
                    if k != self._latch.address:
                        del self._parsers[k]
                        break
            p = self._parsers[sender] = self._new_mav()
        return p

    def _on_bytes(self, data: bytes) -> None:
        """The transport's callback: queue ``data`` for ``_parse_loop``, stamped with its
        arrival (now, less the age the transport knows it has: a datagram that waited in the
        kernel while the process was starved dates from when it came)."""
        if not data:
            return
        tr = self._transport
        sender, age_s = (tr.sender, tr.arrival_age_s) if tr is not None else (None, 0.0)
        self._backlog.append((self._arrivals(age_s), sender, data, 0))
        self._backlog_bytes += len(data)
        while self._backlog_bytes > MAX_BACKLOG_BYTES and len(self._backlog) > 1:
            _, _, old, done = self._backlog.popleft()
            self._backlog_bytes -= len(old) - done
            self.bytes_dropped += len(old) - done
        self._bytes_waiting.set()

    async def _parse_loop(self) -> None:
        """Parse the queued bytes a slice (``PARSE_SLICE_BYTES``) at a time, for at most
        ``PARSE_BUDGET_S`` per loop step."""
        while True:
            await self._bytes_waiting.wait()
            self._bytes_waiting.clear()
            step_end = _budget_clock() + PARSE_BUDGET_S
            while self._backlog:
                received_s, sender, data, done = self._backlog[0]
                end = min(len(data), done + PARSE_SLICE_BYTES)
                if end < len(data):
                    self._backlog[0] = (received_s, sender, data, end)
                else:
                    self._backlog.popleft()
                self._backlog_bytes -= end - done
                self._parse(data[done:end], sender, received_s)
                if self._backlog and _budget_clock() >= step_end:
                    await asyncio.sleep(0)  # the loop's other tasks run, then the next slices
                    step_end = _budget_clock() + PARSE_BUDGET_S

    def _parse(self, data: bytes, sender: str | None, received_s: float) -> None:
        try:
            msgs = self._parser(sender).parse_buffer(data) or []
        except Exception as e:  # a malformed frame pymavlink chokes on: count it, go on
            self.bad_frames += 1
            log.debug("mavlink_parse_error", error=str(e))
            return
        for msg in msgs:
            if isinstance(msg, mavlink.MAVLink_unknown) and self._autopilots_unknown(msg, sender):
                continue
            if isinstance(msg, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown):
                self.bad_frames += 1
                continue
            try:
                self._dispatch(msg, sender, received_s)
            except Exception as e:  # e.g. a field pymavlink decoded into something odd
                self.bad_frames += 1
                log.warning("mavlink_message_rejected", type=msg.get_type(), error=str(e))

    def _autopilots_unknown(self, msg: Any, sender: str | None) -> bool:
        """Whether ``msg`` (an id the dialect lacks) came whole from the autopilot: counted
        and said once per id. Its CRC cannot be checked, so a frame of another source (a
        burst of garbage reads as many) is a bad frame. Before the first heartbeat there is
        no autopilot to vouch for: ignored uncounted, as every other frame then is."""
        src = unknown_frame_source(msg)
        if self._target is None:
            return src is not None
        if src is None or src[:2] != self._target:
            return False
        if not self._latch.accepts(sender, src[0]):
            return False
        self.unknown_messages += 1
        if src[2] not in self._unknown_ids:
            self._unknown_ids.add(src[2])
            log.info(
                "mavlink_unknown_message",
                msg_id=src[2],
                said="the autopilot sends a message this pymavlink does not know: ignored",
            )
        return True

    def _spoofed(self, sender: str | None, msg: Any) -> None:
        now = self._clock()
        if now - self._spoof_logged_s >= _SPOOF_LOG_PERIOD_S:  # rate-limited: this can flood
            self._spoof_logged_s = now
            log.warning(
                "spoofed_frames",
                count=self._latch.spoofed,
                address=sender,
                autopilot_address=self._latch.address,
                system_id=msg.get_srcSystem(),
                component_id=msg.get_srcComponent(),
                type=msg.get_type(),
            )

    def _dispatch(
        self, msg: Any, sender: str | None = None, received_s: float | None = None
    ) -> None:
        """One parsed frame from ``sender``, which reached us at ``received_s`` (None: now)."""
        mtype = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._target is None:
            if mtype == "HEARTBEAT" and msg.type not in _NOT_AUTOPILOT_TYPES:
                kind = autopilot_kind_of(msg.autopilot)
                if kind is None and self._kind is None:
                    return
                if self._kind is not None and kind is not None and kind != self._kind:
                    log.warning("heartbeat_wrong_autopilot", expected=self._kind, got=kind)
                    return
                self._kind = resolved = self._kind or kind
                assert resolved is not None  # one of the two is known (checked above)
                self._target = src
                self._reports = ModeReports(resolved)
                self._latch.latch(sender, src[0])
                if self._transport is not None:
                    self._transport.adopt_sender(sender)  # udpin: answer the autopilot only
                self._heard.set()
            else:
                return
        if not self._latch.accepts(sender, src[0]):
            self._spoofed(sender, msg)
            return
        if src != self._target:
            return
        now = self._clock() if received_s is None else received_s
        reports = self._reports
        assert reports is not None
        if mtype == "HEARTBEAT":
            self._last_heartbeat_s = now
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self._modes.publish(
                reports.heartbeat(
                    now,
                    custom_mode=int(msg.custom_mode),
                    armed=armed,
                    system_status=int(msg.system_status),
                )
            )
        elif mtype == "CURRENT_MODE":
            if self.kind != "px4":
                return  # ArduPilot's intended mode was not measured: heartbeats only there
            item = reports.current_mode(
                now,
                custom_mode=int(msg.custom_mode),
                intended_custom_mode=int(msg.intended_custom_mode),
            )
            if item is not None:
                self._modes.publish(item)
        elif mtype == "ATTITUDE":
            self._attitude = msg
            self._attitudes.publish(
                Attitude(
                    self._remote_clock.to_local(msg.time_boot_ms / 1000.0, received_s=now),
                    float(msg.roll),
                    float(msg.pitch),
                    float(msg.yaw),
                    float(msg.rollspeed),
                    float(msg.pitchspeed),
                    float(msg.yawspeed),
                )
            )
        elif mtype == "LOCAL_POSITION_NED":
            att = self._attitude
            if att is None:
                return  # no pose without attitude: a VehicleState is all or nothing
            self._publish_state(
                VehicleState(
                    time_s=self._remote_clock.to_local(msg.time_boot_ms / 1000.0, received_s=now),
                    north_m=float(msg.x),
                    east_m=float(msg.y),
                    down_m=float(msg.z),
                    vn_m_s=float(msg.vx),
                    ve_m_s=float(msg.vy),
                    vd_m_s=float(msg.vz),
                    roll_rad=float(att.roll),
                    pitch_rad=float(att.pitch),
                    yaw_rad=float(att.yaw),
                    roll_rate_rad_s=float(att.rollspeed),
                    pitch_rate_rad_s=float(att.pitchspeed),
                    yaw_rate_rad_s=float(att.yawspeed),
                )
            )
        elif mtype == "GLOBAL_POSITION_INT":
            if msg.lat != 0 or msg.lon != 0:
                self._note_global_position()
        elif mtype == "GPS_GLOBAL_ORIGIN":
            self._note_global_position()
            origin = GlobalOrigin.from_mavlink(
                latitude_e7=int(msg.latitude),
                longitude_e7=int(msg.longitude),
                altitude_mm=int(msg.altitude),
            )
            if self.truth_track.set_origin(origin):
                log.info("local_origin", **asdict(origin))
        elif mtype == "TIMESYNC":
            self._answer_timesync(msg, self._clock())  # answered now, not when it came
        elif mtype == "HIL_STATE_QUATERNION":
            if self.ground_truth:
                self._on_ground_truth(msg, now)
        elif mtype == "EXTENDED_SYS_STATE":
            self._landed.publish(LandedStatus(now, _LANDED.get(msg.landed_state, "undefined")))
        elif mtype == "COMMAND_ACK":
            fut = self._acks.get(msg.command)
            if fut is not None and not fut.done() and msg.result != mavlink.MAV_RESULT_IN_PROGRESS:
                fut.set_result((msg.result, msg.result_param2))
            # A second ACK of the same command (PX4 acknowledges DO_SET_MODE twice) finds no
            # pending future and is dropped here.

    def _note_global_position(self) -> None:
        if not self._global_known:
            self._global_known = True
            log.info("global_position_known", autopilot=self._kind)

    def _answer_timesync(self, msg: Any, now: float) -> None:
        """Answer the autopilot's TIMESYNC request (``tc1`` 0) with the time now on *its*
        clock, as the link maps it (``RemoteClock``). PX4 asks at 10 Hz and, once its filter
        has converged, adds the offset it measures to every external-pose stamp; answered in
        its own time base that offset is about the one-way delay, so the capture times that
        ``send_external_pose`` maps onto its clock stay where they belong. Unanswered, PX4
        stamps the poses when they arrive."""
        if msg.tc1 != 0:
            return
        offset = self._remote_clock.offset_s
        if not math.isfinite(offset):
            return  # no sample from the autopilot yet: nothing to map with
        self._send(self._mav.timesync_encode(round((now - offset) * 1e9), int(msg.ts1)))

    # -- periodic --------------------------------------------------------------------------

    def _send(self, msg: Any) -> None:
        if self._transport is not None:
            self._transport.send(msg.pack(self._mav))

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.config.heartbeat_rate_hz
        while True:
            self._send(
                self._mav.heartbeat_encode(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                )
            )
            await asyncio.sleep(period)

    def _health_now(self) -> LinkHealth:
        now = self._clock()
        age = now - self._last_heartbeat_s
        return self._health_sample(
            now,
            connected=age <= self.config.link_timeout_s,
            heartbeat_age_s=age,
            bad_frames=self.bad_frames,
        )

    async def _health_loop(self) -> None:
        while True:
            h = self._health_now()
            came_up = self._publish_health(h) and h.connected
            if came_up:
                self._global_known = False  # a rebooted autopilot has lost its origin
            if came_up and self._streams_requested and self._rerequest is None:
                # A rebooted ArduPilot (or a new SITL) streams nothing until asked again.
                self._rerequest = self._spawn(self._rerequest_streams(), name="link-streams")
            await asyncio.sleep(0.1)

    # -- commands --------------------------------------------------------------------------

    async def send_setpoint(self, setpoint: Setpoint) -> None:
        check_setpoint_finite(setpoint)
        if self._target is None:
            raise LinkError("NOT_CONNECTED", "send_setpoint")
        ms = int((self._clock() - self._t0) * 1000.0) & 0xFFFFFFFF
        self._send(
            self._mav.set_position_target_local_ned_encode(
                ms,
                self._target[0],
                self._target[1],
                FRAME_LOCAL_NED,
                TYPE_MASK_POSITION_YAW,
                setpoint.north_m,
                setpoint.east_m,
                setpoint.down_m,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                setpoint.yaw_rad,
                0.0,
            )
        )

    @property
    def global_position_known(self) -> bool:
        return self._global_known

    def autopilot_time_us(self, t_s: float) -> int:
        """``t_s`` on the local clock as the autopilot's time since boot, us (``LinkError``
        before any sample from the autopilot has given the offset)."""
        offset = self._remote_clock.offset_s
        if not math.isfinite(offset):
            raise LinkError(
                "NOT_READY", "autopilot_time_us", "no timed sample from the autopilot yet"
            )
        return max(0, round((t_s - offset) * 1e6))

    async def send_external_pose(
        self, pose: ExternalPose, *, message: PoseMessage, north_aligned: bool = False
    ) -> int:
        if not pose.is_finite():
            raise ValueError(f"external pose must be finite, got {pose!r}")
        if self._target is None:
            raise LinkError("NOT_CONNECTED", "send_external_pose")
        stamp_us = self.autopilot_time_us(pose.time_s)
        if message == "ODOMETRY":
            nan = math.nan
            msg = self._mav.odometry_encode(
                stamp_us,
                mavlink.MAV_FRAME_LOCAL_NED if north_aligned else ODOMETRY_FRAME,
                ODOMETRY_CHILD_FRAME,
                pose.north_m,
                pose.east_m,
                pose.down_m,
                (pose.q_w, pose.q_x, pose.q_y, pose.q_z),
                nan,  # velocity and body rates: not measured (NaN: not fused)
                nan,
                nan,
                nan,
                nan,
                nan,
                UNKNOWN_COVARIANCE,
                UNKNOWN_COVARIANCE,
                0,
                ODOMETRY_ESTIMATOR,
                0,
            )
        elif message == "VISION_POSITION_ESTIMATE":
            roll, pitch, yaw = pose.euler_rad()
            msg = self._mav.vision_position_estimate_encode(
                stamp_us,
                pose.north_m,
                pose.east_m,
                pose.down_m,
                roll,
                pitch,
                yaw,
                UNKNOWN_COVARIANCE,
                0,
            )
        else:
            raise ValueError(f"unknown pose message {message!r}")
        self._send(msg)
        return stamp_us

    async def send_global_origin(
        self, *, latitude_deg: float, longitude_deg: float, altitude_m: float
    ) -> None:
        if not all(math.isfinite(v) for v in (latitude_deg, longitude_deg, altitude_m)):
            raise ValueError("origin must be finite")
        if self._target is None:
            raise LinkError("NOT_CONNECTED", "send_global_origin")
        self._send(
            self._mav.set_gps_global_origin_encode(
                self._target[0],
                round(latitude_deg * 1e7),
                round(longitude_deg * 1e7),
                round(altitude_m * 1000.0),
                0,
            )
        )
        if not self._want_global_position:
            # From now on GLOBAL_POSITION_INT is asked for with the other streams (again after
            # an autopilot reboot): it shows whether the origin took effect.
            self._want_global_position = True
            if self._global_position_asked:
                msg_id = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
                await self._request_stream(msg_id, GLOBAL_POSITION_RATE_HZ)

    async def _command_long(self, command: int, params: tuple[float, ...], *, origin: str) -> None:
        if self._target is None:
            raise LinkError("NOT_CONNECTED", origin)
        p = [*params, *([0.0] * (7 - len(params)))]
        loop = asyncio.get_running_loop()
        for attempt in range(self.config.command_retries):
            fut: asyncio.Future[tuple[int, int]] = loop.create_future()
            self._acks[command] = fut
            self._send(
                self._mav.command_long_encode(
                    self._target[0], self._target[1], command, attempt, *p
                )
            )
            try:
                async with asyncio.timeout(self.config.command_timeout_s):
                    result, _ = await fut
            except TimeoutError:
                continue
            finally:
                if self._acks.get(command) is fut:
                    del self._acks[command]
            if result == mavlink.MAV_RESULT_ACCEPTED:
                return
            raise LinkError(MAV_RESULT_NAMES.get(result, f"RESULT_{result}"), origin)
        raise LinkError(
            "TIMEOUT", origin, f"no COMMAND_ACK after {self.config.command_retries} tries"
        )

    async def set_mode(self, mode: str) -> None:
        origin = f"set_mode({mode})"
        if self.kind == "px4":
            if mode not in PX4_MODES:
                raise ValueError(f"unknown PX4 mode {mode!r} (known: {sorted(PX4_MODES)})")
            main, sub = PX4_MODES[mode]
            params: tuple[float, ...] = (
                float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                float(main),
                float(sub),
            )
        else:
            params = (
                float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                float(copter_custom_mode(mode)),
            )
        await self._command_long(mavlink.MAV_CMD_DO_SET_MODE, params, origin=origin)
        log.info("mode_requested", mode=mode)

    async def arm(self) -> None:
        await self._command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), origin="arm")

    async def takeoff(self, *, altitude_m: float) -> None:
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"altitude_m must be positive and finite, got {altitude_m!r}")
        if self.kind == "px4":
            raise LinkError(
                "UNSUPPORTED", "takeoff", "on PX4 ofpilot climbs with OFFBOARD setpoints instead"
            )
        await self._command_long(
            mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, altitude_m), origin="takeoff"
        )
