"""A scripted ground station: what an operator does before and during an ofpilot flight.

It talks to the autopilot's ground-station link (not the daemon's), as QGroundControl or
MAVProxy would: sets parameters, arms, takes off, switches into the offboard mode (the operator
engage) and out of it, and watches the reported pose -- and, for the referee, the simulator's
ground truth where the autopilot sends one (``request_ground_truth``: PX4 SIH's
HIL_STATE_QUATERNION, mapped onto the local frame by ``ofpilot.link.truth``). Blocking
pymavlink, one per flight, run in its own thread by the real-flight table.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from typing import Any, Literal

import structlog
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from ofpilot.link.modes import copter_mode_name, px4_custom_mode, px4_mode_name
from ofpilot.link.truth import GROUND_TRUTH_RATE_HZ, GlobalOrigin, GroundTruthTrack
from ofpilot.messages import VehicleState

log = structlog.get_logger("ofpilot.sitl")

Kind = Literal["px4", "ardupilot"]

TRUTH_TIMEOUT_S = 1.0
"""A ground truth older than this is not fresh (it comes at ``GROUND_TRUTH_RATE_HZ``), s."""


class GroundStationError(RuntimeError):
    """The autopilot did not do what the ground station asked."""


@dataclass
class Pose:
    """The latest LOCAL_POSITION_NED + ATTITUDE yaw the ground station heard."""

    time_s: float = math.nan
    north_m: float = math.nan
    east_m: float = math.nan
    down_m: float = math.nan
    vn_m_s: float = math.nan
    ve_m_s: float = math.nan
    vd_m_s: float = math.nan
    yaw_rad: float = math.nan
    boot_s: float = math.nan
    """The autopilot's own clock at that position (LOCAL_POSITION_NED ``time_boot_ms``), s."""


class GroundStation:
    """One ground-station connection (``url`` in pymavlink form, e.g. ``udpin:127.0.0.1:14550``
    or ``tcp:127.0.0.1:5762``) to the autopilot ``kind``.

    ``accept_port``: with a UDP link shared by several autopilots (PX4 SITL instances all send
    their ground-station link to 14550), only frames from this source port are taken.
    """

    def __init__(
        self,
        url: str,
        *,
        kind: Kind,
        target_system: int = 1,
        accept_port: int | None = None,
        clock: Any = time.monotonic,
    ) -> None:
        self.kind = kind
        self.target_system = target_system
        self.accept_port = accept_port
        self.clock = clock
        self.conn: Any = mavutil.mavlink_connection(
            url, source_system=255, source_component=190, autoreconnect=True
        )
        self.pose = Pose()
        self.custom_mode = -1
        self.armed = False
        self.system_status = -1
        self.landed_state = 0
        self.heartbeat_s = -math.inf
        self.statustexts: list[str] = []
        self._acks: dict[int, int] = {}
        self._params: dict[str, float] = {}
        self._global: tuple[float, float, float] | None = None
        self.position_target: tuple[float, float, float] | None = None
        """The last POSITION_TARGET_LOCAL_NED (north, east, down): the target the autopilot
        flies to (ArduCopter echoes what it accepted)."""
        self.on_pose: Any = None
        """Called with the new ``Pose`` on every LOCAL_POSITION_NED."""
        self.truth_track = GroundTruthTrack(smoothing_s=0.0)  # the referee takes it as sent
        self.truth: VehicleState | None = None
        """The latest ground truth in the local frame (``request_ground_truth``)."""
        self.truths = 0
        self.on_truth: Any = None
        """Called with the new truth (a ``VehicleState``) on every HIL_STATE_QUATERNION."""
        self._origin_asked_s = -math.inf

    # -- receiving ---------------------------------------------------------------------------

    @property
    def mode(self) -> str:
        if self.custom_mode < 0:
            return "UNKNOWN"
        if self.kind == "px4":
            return px4_mode_name(self.custom_mode)
        return copter_mode_name(self.custom_mode)

    def poll(self, duration_s: float = 0.0) -> None:
        """Read and handle every message that arrives within ``duration_s``."""
        end = self.clock() + duration_s
        while True:
            remaining = end - self.clock()
            msg = self.conn.recv_match(blocking=remaining > 0, timeout=max(remaining, 0.0))
            if msg is None:
                if remaining <= 0:
                    return
                continue
            self._handle(msg)

    def _handle(self, msg: Any) -> None:
        if msg.get_srcSystem() != self.target_system:
            return
        if self.accept_port is not None:
            addr = getattr(self.conn, "last_address", None)
            if addr is not None and addr[1] != self.accept_port:
                return
        mtype = msg.get_type()
        now = self.clock()
        if mtype == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.heartbeat_s = now
            self.custom_mode = int(msg.custom_mode)
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.system_status = int(msg.system_status)
        elif mtype == "LOCAL_POSITION_NED":
            p = self.pose
            p.time_s, p.north_m, p.east_m, p.down_m = now, msg.x, msg.y, msg.z
            p.vn_m_s, p.ve_m_s, p.vd_m_s = msg.vx, msg.vy, msg.vz
            p.boot_s = msg.time_boot_ms * 1e-3
            if self.on_pose is not None:
                self.on_pose(p)
        elif mtype == "ATTITUDE":
            self.pose.yaw_rad = float(msg.yaw)
        elif mtype == "HIL_STATE_QUATERNION":
            self._on_truth(msg, now)
        elif mtype == "GPS_GLOBAL_ORIGIN":
            self.truth_track.set_origin(
                GlobalOrigin.from_mavlink(
                    latitude_e7=int(msg.latitude),
                    longitude_e7=int(msg.longitude),
                    altitude_mm=int(msg.altitude),
                )
            )
        elif mtype == "GLOBAL_POSITION_INT":
            self._global = (msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        elif mtype == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif mtype == "COMMAND_ACK":
            self._acks[int(msg.command)] = int(msg.result)
        elif mtype == "PARAM_VALUE":
            self._params[str(msg.param_id)] = float(msg.param_value)
        elif mtype == "POSITION_TARGET_LOCAL_NED":
            self.position_target = (float(msg.x), float(msg.y), float(msg.z))
        elif mtype == "STATUSTEXT":
            self.statustexts.append(str(msg.text))

    def _on_truth(self, msg: Any, now: float) -> None:
        if self.truth_track.origin is None:
            if now - self._origin_asked_s > 2.0:  # PX4 sends it by itself only on a change
                self._origin_asked_s = now
                self.conn.mav.command_long_send(
                    self.target_system,
                    1,
                    mavlink.MAV_CMD_REQUEST_MESSAGE,
                    0,
                    float(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN),
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            return
        state = self.truth_track.update_from_fields(msg.to_dict(), received_s=now)
        if state is None:
            return
        self.truth = state
        self.truths += 1
        if self.on_truth is not None:
            self.on_truth(state)

    def global_known(self) -> bool:
        """Whether a GLOBAL_POSITION_INT with a position has come (the autopilot has an
        origin: PX4 without GPS only once it was sent one)."""
        return self._global is not None and (self._global[0] != 0.0 or self._global[1] != 0.0)

    def truth_fresh(self) -> bool:
        """Whether a ground truth came within ``TRUTH_TIMEOUT_S``."""
        t = self.truth
        return t is not None and self.clock() - t.time_s <= TRUTH_TIMEOUT_S

    def wait(self, what: str, cond: Any, timeout_s: float) -> None:
        """Poll until ``cond()``; ``GroundStationError`` naming ``what`` after ``timeout_s``."""
        end = self.clock() + timeout_s
        while not cond():
            if self.clock() > end:
                raise GroundStationError(f"timed out after {timeout_s:g} s waiting for {what}")
            self.poll(0.05)

    # -- sending -----------------------------------------------------------------------------

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0, retries: int = 3) -> int:
        """COMMAND_LONG, retried until acknowledged; returns the MAV_RESULT."""
        p = list(params) + [0.0] * (7 - len(params))
        for _ in range(retries):
            self._acks.pop(cmd, None)
            self.conn.mav.command_long_send(self.target_system, 1, cmd, 0, *p)
            end = self.clock() + timeout_s / retries
            while self.clock() < end:
                self.poll(0.05)
                if cmd in self._acks and self._acks[cmd] != mavlink.MAV_RESULT_IN_PROGRESS:
                    return self._acks[cmd]
        raise GroundStationError(f"command {cmd} was not acknowledged")

    def set_param(self, name: str, value: float, *, integer: bool) -> bool:
        """PARAM_SET; True when the autopilot echoed it (an unknown name stays silent)."""
        if integer and self.kind == "px4":
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            ptype = mavlink.MAV_PARAM_TYPE_INT32
        else:
            wire = float(value)
            ptype = mavlink.MAV_PARAM_TYPE_INT32 if integer else mavlink.MAV_PARAM_TYPE_REAL32
        self._params.pop(name, None)
        for _ in range(3):
            self.conn.mav.param_set_send(self.target_system, 1, name.encode(), wire, ptype)
            end = self.clock() + 0.5
            while self.clock() < end:
                self.poll(0.05)
                if name in self._params:
                    return True
        return False

    def set_mode(self, mode: str) -> int:
        """Ask for ``mode`` (PX4 name such as ``OFFBOARD``, ``AUTO.LOITER``; ArduCopter name
        such as ``GUIDED``, ``LOITER``) the way a ground station does (DO_SET_MODE)."""
        if self.kind == "px4":
            custom = px4_custom_mode(mode)
            main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
            return self.command(
                mavlink.MAV_CMD_DO_SET_MODE,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                float(main),
                float(sub),
            )
        from ofpilot.link.modes import COPTER_MODES

        return self.command(
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            float(COPTER_MODES[mode]),
        )

    def arm(self, *, timeout_s: float = 60.0) -> None:
        """Arm, retrying while pre-arm checks fail (SITL takes a while to be ready)."""
        end = self.clock() + timeout_s
        last = -1
        while self.clock() < end:
            last = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            if last == mavlink.MAV_RESULT_ACCEPTED:
                self.wait("armed", lambda: self.armed, 5.0)
                return
            self.poll(1.0)
        raise GroundStationError(f"arming refused for {timeout_s:g} s (last result {last})")

    def takeoff(self, altitude_m: float) -> int:
        """MAV_CMD_NAV_TAKEOFF: PX4 climbs to MIS_TAKEOFF_ALT (param 7 NaN), ArduCopter (in
        GUIDED) to param 7 metres above home."""
        if self.kind == "px4":
            nan = math.nan
            return self.command(mavlink.MAV_CMD_NAV_TAKEOFF, -1.0, 0, 0, nan, nan, nan, nan)
        return self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m)

    def goto_local(self, north_m: float, east_m: float, down_m: float, yaw_rad: float) -> None:
        """A position target in the local frame (ArduCopter GUIDED: a ground station's
        "fly to here")."""
        self.conn.mav.set_position_target_local_ned_send(
            0,
            self.target_system,
            1,
            mavlink.MAV_FRAME_LOCAL_NED,
            0x9F8,
            north_m,
            east_m,
            down_m,
            0,
            0,
            0,
            0,
            0,
            0,
            yaw_rad,
            0,
        )

    def global_reference(self, *, timeout_s: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m) of the local frame's origin, from one
        GLOBAL_POSITION_INT beside the local position (flat earth: the flights span metres)."""
        self._global = None
        self.wait("GLOBAL_POSITION_INT", lambda: self._global is not None, timeout_s)
        assert self._global is not None
        lat, lon, alt = self._global
        p = self.pose
        r = 6_378_137.0
        lat0 = lat - math.degrees(p.north_m / r)
        lon0 = lon - math.degrees(p.east_m / (r * math.cos(math.radians(lat))))
        return lat0, lon0, alt + p.down_m

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float, yaw_rad: float) -> int:
        """MAV_CMD_DO_REPOSITION (COMMAND_INT, global frame, AMSL): PX4 flies there in Hold, as
        a ground station's "go to location" does."""
        self._acks.pop(mavlink.MAV_CMD_DO_REPOSITION, None)
        for _ in range(3):
            self.conn.mav.command_int_send(
                self.target_system,
                1,
                mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_CMD_DO_REPOSITION,
                0,
                0,
                -1.0,  # default ground speed
                1.0,  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: into Hold if not already
                0.0,
                math.nan if not math.isfinite(yaw_rad) else math.degrees(yaw_rad),
                round(lat_deg * 1e7),
                round(lon_deg * 1e7),
                alt_amsl_m,  # NaN: keep the current altitude
            )
            end = self.clock() + 1.0
            while self.clock() < end:
                self.poll(0.05)
                if mavlink.MAV_CMD_DO_REPOSITION in self._acks:
                    return self._acks[mavlink.MAV_CMD_DO_REPOSITION]
        raise GroundStationError("DO_REPOSITION was not acknowledged")

    def request_interval(self, msg_id: int, hz: float) -> None:
        """SET_MESSAGE_INTERVAL (ArduPilot streams nothing until asked)."""
        self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / hz)

    def request_ground_truth(self) -> None:
        """Ask for HIL_STATE_QUATERNION (PX4 streams it on no link of ours by itself) and for
        the local frame's origin it is mapped with; ``GroundStationError`` if refused."""
        self.request_interval(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, GROUND_TRUTH_RATE_HZ)
        self._origin_asked_s = self.clock()
        result = self.command(
            mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        )
        if result != mavlink.MAV_RESULT_ACCEPTED:
            # No origin yet (no position fix): HIL_STATE_QUATERNION asks again later.
            log.info("origin_not_yet", result=result)

    def close(self) -> None:
        self.conn.close()
