"""The link's public interface: telemetry messages, the error type, and the link protocol.

Units in every name; no pymavlink or MAVSDK object crosses this boundary.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from types import TracebackType
from typing import Literal, Protocol

from ofpilot.errors import OfpilotError
from ofpilot.link.modes import AutopilotKind, mode_name
from ofpilot.messages import Attitude, ExternalPose, PoseMessage, Setpoint, VehicleState

LandedKind = Literal["undefined", "on_ground", "in_air", "takeoff", "landing"]


MAV_STATE_CRITICAL = 5
MAV_STATE_EMERGENCY = 6


@dataclass(frozen=True, slots=True)
class ModeStatus:
    """Flight mode and arming as the autopilot reports them: one item per HEARTBEAT and, on
    PX4, one per CURRENT_MODE (each carries the latest of the other message's fields).

    ``custom_mode`` is the raw MAVLink value, or -1 where the backend does not expose it.
    ``intended_mode`` is the mode the user last asked for (CURRENT_MODE
    ``intended_custom_mode``, PX4's ``nav_state_user_intention``): in a PX4 failsafe ``mode``
    changes and ``intended_mode`` stays; an operator's switch changes both. None where it is
    not known (no recent CURRENT_MODE: older PX4, ArduPilot, or an intended mode of 0).
    ``system_status`` is HEARTBEAT ``system_status`` (MAV_STATE), None where not known; PX4
    reports MAV_STATE_CRITICAL (5) while a failsafe is active, ACTIVE (4) otherwise.
    """

    time_s: float
    mode: str
    armed: bool
    custom_mode: int = -1
    intended_mode: str | None = None
    system_status: int | None = None

    @property
    def failsafe(self) -> bool | None:
        """Whether the heartbeat says a failsafe is active (CRITICAL / EMERGENCY); None if
        the status is not known."""
        if self.system_status is None:
            return None
        return self.system_status in (MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY)


class ModeReports:
    """Turns HEARTBEAT and CURRENT_MODE into ``ModeStatus`` items (both backends use it).

    A CURRENT_MODE item takes arming and ``system_status`` from the last heartbeat (none
    before the first one); a heartbeat item takes ``intended_mode`` from the last
    CURRENT_MODE, if that is at most ``intended_max_age_s`` old (PX4 sends it at 0.5 Hz by
    default, at the 5 Hz ofpilot asks for otherwise): an intended mode older than that is
    not known any more.
    """

    def __init__(self, kind: AutopilotKind, *, intended_max_age_s: float = 3.0) -> None:
        self.kind = kind
        self.intended_max_age_s = intended_max_age_s
        self._armed: bool | None = None
        self._status: int | None = None
        self._intended: tuple[str, float] | None = None  # (mode name, time)

    def _intended_now(self, now: float) -> str | None:
        i = self._intended
        if i is None or now - i[1] > self.intended_max_age_s:
            return None
        return i[0]

    def heartbeat(
        self, now: float, *, custom_mode: int, armed: bool, system_status: int | None
    ) -> ModeStatus:
        self._armed, self._status = armed, system_status
        return self._item(now, custom_mode, armed)

    def current_mode(
        self, now: float, *, custom_mode: int, intended_custom_mode: int
    ) -> ModeStatus | None:
        """The item for a CURRENT_MODE (None before the first heartbeat: arming unknown)."""
        if intended_custom_mode > 0:
            self._intended = (mode_name(self.kind, intended_custom_mode), now)
        else:  # 0: the autopilot does not say
            self._intended = None
        if self._armed is None:
            return None
        return self._item(now, custom_mode, self._armed)

    def _item(self, now: float, custom_mode: int, armed: bool) -> ModeStatus:
        mode, intended = mode_name(self.kind, custom_mode), self._intended_now(now)
        return ModeStatus(now, mode, armed, custom_mode, intended, self._status)


@dataclass(frozen=True, slots=True)
class LandedStatus:
    """Landed state (EXTENDED_SYS_STATE)."""

    time_s: float
    state: LandedKind


@dataclass(frozen=True, slots=True)
class LinkHealth:
    """Whether the autopilot is heard. ``heartbeat_age_s`` is inf before the first one;
    ``connected_since_s`` is when the current connected spell began (nan while down);
    ``bad_frames`` counts frames that failed to parse (CRC, length, unknown id)."""

    time_s: float
    connected: bool
    heartbeat_age_s: float
    connected_since_s: float = float("nan")
    bad_frames: int = 0


class LinkError(OfpilotError):
    """A link request failed. ``result`` names the outcome (``DENIED``, ``TIMEOUT``,
    ``NO_SETPOINT_SET``, ...), ``origin`` the request (``set_mode(OFFBOARD)``)."""

    def __init__(self, result: str, origin: str, detail: str = "") -> None:
        self.result = result
        self.origin = origin
        self.detail = detail
        super().__init__(f"{origin}: {result}" + (f" ({detail})" if detail else ""))


class AutopilotLink(Protocol):
    """One autopilot, whatever speaks to it. Use as ``async with``."""

    @property
    def kind(self) -> AutopilotKind: ...

    @property
    def offboard_mode(self) -> str:
        """``OFFBOARD`` (PX4) or ``GUIDED`` (ArduPilot)."""
        ...

    @property
    def repeats_last_setpoint(self) -> bool:
        """Whether the backend keeps re-sending the last setpoint by itself (MAVSDK's offboard
        plugin does, at 20 Hz): such a link can never fall silent, only be given a new one."""
        ...

    @property
    def input_pending(self) -> bool:
        """Whether bytes from the autopilot have reached the link and are not parsed yet (a
        busy machine, a burst of garbage ahead of them): the latest pose may be late, not
        stale. False where the backend cannot tell (MAVSDK parses in mavsdk_server)."""
        ...

    async def __aenter__(self) -> AutopilotLink: ...

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    def vehicle_states(self) -> AsyncIterator[VehicleState]:
        """Pose, velocity, attitude and body rates in local NED, as they arrive."""
        ...

    def attitudes(self) -> AsyncIterator[Attitude]:
        """Every attitude sample (~100 Hz on PX4), stamped with the time it was true (the
        autopilot's sample time on the local clock, ``ofpilot.link.timesync``)."""
        ...

    def ground_truths(self) -> AsyncIterator[VehicleState]:
        """The simulator's ground truth in the local frame (``ofpilot.link.truth``), stamped
        with its arrival time, when the link was opened with ``ground_truth=True`` and the
        autopilot sends it (PX4 SIH); nothing otherwise."""
        ...

    def mode_statuses(self) -> AsyncIterator[ModeStatus]:
        """One item per autopilot heartbeat and (PX4) per CURRENT_MODE (``ModeReports``)."""
        ...

    def landed_statuses(self) -> AsyncIterator[LandedStatus]: ...

    def link_healths(self) -> AsyncIterator[LinkHealth]:
        """On every change and at least once a second."""
        ...

    async def send_setpoint(self, setpoint: Setpoint) -> None:
        """Send one position + yaw target in local NED (``ValueError`` if not finite)."""
        ...

    async def send_external_pose(
        self, pose: ExternalPose, *, message: PoseMessage, north_aligned: bool = False
    ) -> int:
        """Relay one external pose to the autopilot's estimator as ``message`` (ODOMETRY or
        VISION_POSITION_ESTIMATE), stamped with its capture time on the autopilot's clock;
        returns that stamp, us (``ValueError`` if the pose is not finite, ``LinkError`` if it
        cannot go out yet). ``north_aligned``: the pose's frame is true north-east-down (a
        simulator's ground truth), sent as such (ODOMETRY in MAV_FRAME_LOCAL_NED: PX4 then
        takes its heading as aligned and, with an origin, has a global position); else its
        heading is the positioning system's own (MAV_FRAME_LOCAL_FRD)."""
        ...

    async def send_global_origin(
        self, *, latitude_deg: float, longitude_deg: float, altitude_m: float
    ) -> None:
        """SET_GPS_GLOBAL_ORIGIN: the EKF origin of an autopilot without GPS (ArduPilot)."""
        ...

    @property
    def global_position_known(self) -> bool:
        """Whether the autopilot reports a global position: a GLOBAL_POSITION_INT with a
        latitude or longitude, or its EKF origin (GPS_GLOBAL_ORIGIN), since the link last came
        up (an autopilot that rebooted has lost an origin it was sent)."""
        ...

    async def set_mode(self, mode: str) -> None: ...

    async def arm(self) -> None: ...

    async def takeoff(self, *, altitude_m: float) -> None:
        """Climb ``altitude_m`` above the current position (ArduPilot GUIDED takeoff)."""
        ...
