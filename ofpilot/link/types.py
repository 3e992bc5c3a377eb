"""The link's public interface: telemetry messages, the error type, and the link protocol.

Units in every name; no pymavlink or MAVSDK object crosses this boundary.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from types import TracebackType
from typing import Literal, Protocol

from ofpilot.errors import OfpilotError
from ofpilot.link.modes import AutopilotKind
from ofpilot.messages import Setpoint, VehicleState

LandedKind = Literal["undefined", "on_ground", "in_air", "takeoff", "landing"]


@dataclass(frozen=True, slots=True)
class ModeStatus:
    """Flight mode and arming as the autopilot's heartbeat reports them.

    ``custom_mode`` is the raw MAVLink value, or -1 where the backend does not expose it.
    """

    time_s: float
    mode: str
    armed: bool
    custom_mode: int = -1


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

    def mode_statuses(self) -> AsyncIterator[ModeStatus]:
        """One item per heartbeat."""
        ...

    def landed_statuses(self) -> AsyncIterator[LandedStatus]: ...

    def link_healths(self) -> AsyncIterator[LinkHealth]:
        """On every change and at least once a second."""
        ...

    async def send_setpoint(self, setpoint: Setpoint) -> None:
        """Send one position + yaw target in local NED (``ValueError`` if not finite)."""
        ...

    async def set_mode(self, mode: str) -> None: ...

    async def arm(self) -> None: ...

    async def takeoff(self, *, altitude_m: float) -> None:
        """Climb ``altitude_m`` above the current position (ArduPilot GUIDED takeoff)."""
        ...
