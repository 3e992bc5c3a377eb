"""The fake autopilot's commander: arming, the flight mode and PX4's offboard-loss failsafe, as
the real ones decide them where ofpilot's engage rule depends on it (docs/design.md §4).

Pure: time is an argument and nothing here sends or receives. ``FakeAutopilot`` turns MAVLink
into these calls and their state into MAVLink; the vehicle (``ofpilot.fakeap.vehicle``) flies
whatever mode this is in. Every transition that changes the mode returns True, so its caller
can let the vehicle start the new mode (hold where it began).

PX4 (v1.16): OFFBOARD is accepted while disarmed with no setpoints, but arming in it (or
switching into it armed) needs setpoints within COM_OF_LOSS_T; every accepted setpoint counts
as offboard signal in any mode. COM_OF_LOSS_T (+ PX4's ~0.07 s) after the last one the
failsafe holds (AUTO.LOITER) and after COM_FAIL_ACT_T takes the COM_OBL_RC_ACT action (4 =
land, 5 = stay in hold, 0 = "Position", which descends with no RC: modelled as land). The
user's intention (``intended_mode``) stays OFFBOARD through it, and PX4 returns to OFFBOARD by
itself when setpoints resume; a commanded or operator's switch changes the intention and ends
the failsafe. vehicle_status is published at 2 Hz and on every change (``take_status``).

ArduCopter: no offboard failsafe; arming is refused (FAILED) while its pre-arm checks fail,
``arm_refused_for_s`` after start.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from enum import IntEnum
from typing import Literal

import structlog

from ofpilot.link.modes import COPTER_MODES, PX4_MODES

log = structlog.get_logger("ofpilot.fakeap")

Personality = Literal["px4", "ardupilot"]
SwitchBy = Literal["operator", "command", "takeoff_done", "failsafe", "offboard_resume"]

PX4_FAILSAFE_LATENCY_S = 0.07
"""PX4 declares offboard loss ~1.07 s after the last setpoint with COM_OF_LOSS_T = 1.0."""
PX4_STATUS_PERIOD_S = 0.5
"""PX4 publishes vehicle_status at 2 Hz (and on every change); CURRENT_MODE follows it."""
LANDING_MODES = ("AUTO.LAND", "LAND")


class Result(IntEnum):
    """A command's outcome, valued as MAV_RESULT."""

    ACCEPTED = 0
    DENIED = 2
    FAILED = 4


class Commander:
    """Arming, mode and failsafe of one autopilot.

    ``params``: the autopilot's parameters (name -> (value, MAV_PARAM_TYPE)), read live, so a
    PARAM_SET takes effect at once (COM_OF_LOSS_T, COM_OBL_RC_ACT, COM_FAIL_ACT_T,
    COM_DISARM_LAND).
    """

    def __init__(
        self,
        personality: Personality,
        params: Mapping[str, tuple[float, int]],
        *,
        arm_refused_for_s: float = 0.0,
    ) -> None:
        self.personality = personality
        self.params = params
        self.arm_refused_for_s = arm_refused_for_s
        self.armed = False
        self.mode = "POSCTL" if personality == "px4" else "STABILIZE"  # as it boots
        self.intended_mode = self.mode
        """The mode the user asked for (PX4's ``nav_state_user_intention``): a failsafe
        changes ``mode`` and leaves this."""
        self.mode_history: list[tuple[float, str]] = [(0.0, self.mode)]
        self.failsafe_since_s: float | None = None
        self.last_setpoint_s = -math.inf
        self.arm_refusals = 0
        self.reject_modes: dict[str, int] = {}
        """Injected refusals: the next this many requests into the mode are denied."""
        self.status_count = 1
        """vehicle_status publications so far (PX4 sends CURRENT_MODE on a fresh one only)."""
        self._next_status_s = 0.0

    @property
    def failsafe_active(self) -> bool:
        """An offboard-loss failsafe holds (or lands) the vehicle (PX4)."""
        return self.failsafe_since_s is not None

    def _param(self, name: str, default: float | None = None) -> float:
        if default is not None and name not in self.params:
            return default
        return float(self.params[name][0])

    def known_mode(self, mode: str) -> bool:
        return mode in (PX4_MODES if self.personality == "px4" else COPTER_MODES)

    def has_offboard_signal(self, now_s: float) -> bool:
        """An accepted setpoint within COM_OF_LOSS_T (PX4's offboard signal)."""
        return now_s - self.last_setpoint_s <= self._param("COM_OF_LOSS_T")

    # -- transitions -----------------------------------------------------------------------

    def set_mode(self, mode: str, *, now_s: float, by: SwitchBy) -> bool:
        """Switch to ``mode``; True if the mode changed. ``by``: operator / command /
        takeoff_done (the user's intention follows), failsafe / offboard_resume (it stays)."""
        if by in ("operator", "command", "takeoff_done") and mode != self.intended_mode:
            self.intended_mode = mode
            self.status_count += 1
        if mode == self.mode:
            return False
        if by in ("operator", "command") or (self.personality == "px4" and mode == "OFFBOARD"):
            self.failsafe_since_s = None
        self.status_count += 1
        self.mode = mode
        self.mode_history.append((now_s, mode))
        log.info("mode_changed", mode=mode, by=by)
        return True

    def request_mode(self, mode: str, *, now_s: float) -> tuple[Result, bool]:
        """A DO_SET_MODE / SET_MODE request: its result, and whether the mode changed."""
        if not self.known_mode(mode):
            return Result.DENIED, False
        left = self.reject_modes.get(mode, 0)
        if left > 0:
            self.reject_modes[mode] = left - 1
            log.warning("mode_rejected_injected", mode=mode)
            return Result.DENIED, False
        if (
            self.personality == "px4"
            and mode == "OFFBOARD"
            and self.armed
            and not self.has_offboard_signal(now_s)
        ):
            return Result.DENIED, False  # armed: OFFBOARD needs setpoints flowing
        return Result.ACCEPTED, self.set_mode(mode, now_s=now_s, by="command")

    def arm(self, *, now_s: float) -> Result:
        if self.armed:
            return Result.ACCEPTED
        if self.personality == "px4":
            if self.mode == "OFFBOARD" and not self.has_offboard_signal(now_s):
                return Result.DENIED
        elif now_s < self.arm_refused_for_s:
            self.arm_refusals += 1
            return Result.FAILED  # pre-arm checks still failing
        self.armed = True
        log.info("armed", mode=self.mode)
        return Result.ACCEPTED

    def disarm(self, *, on_ground: bool, force: bool) -> Result:
        """Refused in the air unless forced (MAV_CMD_COMPONENT_ARM_DISARM's magic 21196)."""
        if not (on_ground or force):
            return Result.DENIED
        self.armed = False
        self.failsafe_since_s = None
        return Result.ACCEPTED

    def offboard_setpoint(self, now_s: float) -> bool:
        """A position setpoint PX4 accepted: offboard signal. True if it ended a failsafe
        (PX4 goes back to OFFBOARD by itself: the user's intention never left it)."""
        self.last_setpoint_s = now_s
        if not (
            self.failsafe_since_s is not None
            and self.mode in ("AUTO.LOITER", "AUTO.LAND")
            and self.intended_mode == "OFFBOARD"
        ):
            return False
        self.set_mode("OFFBOARD", now_s=now_s, by="offboard_resume")
        log.warning("offboard_resumed_by_autopilot")
        return True

    def tick(self, now_s: float) -> bool:
        """The 2 Hz vehicle_status and PX4's offboard-loss failsafe at ``now_s``; True if
        the mode changed."""
        if now_s >= self._next_status_s:
            self._next_status_s = now_s + PX4_STATUS_PERIOD_S
            self.status_count += 1
        if self.personality != "px4":
            return False
        loss_t = self._param("COM_OF_LOSS_T") + PX4_FAILSAFE_LATENCY_S
        changed = False
        if self.mode == "OFFBOARD" and self.armed and now_s - self.last_setpoint_s > loss_t:
            changed = self.set_mode("AUTO.LOITER", now_s=now_s, by="failsafe")
            self.failsafe_since_s = now_s
            log.warning("offboard_loss_failsafe", after_s=now_s - self.last_setpoint_s)
        since = self.failsafe_since_s
        if since is not None and self.mode == "AUTO.LOITER":
            action = int(self._param("COM_OBL_RC_ACT"))
            if now_s - since > self._param("COM_FAIL_ACT_T") and action in (0, 4):
                changed = self.set_mode("AUTO.LAND", now_s=now_s, by="failsafe") or changed
                self.failsafe_since_s = now_s
        return changed

    def landed(self, *, now_s: float, land_detected_s: float | None) -> bool:
        """The land detector's verdict (when it said on-ground, None: not landed): in a
        landing mode the autopilot disarms COM_DISARM_LAND later. True if it disarmed."""
        if not self.armed or self.mode not in LANDING_MODES or land_detected_s is None:
            return False
        if now_s - land_detected_s <= self._param("COM_DISARM_LAND", 2.0):
            return False
        self.armed = False
        self.failsafe_since_s = None
        log.info("landed_disarmed")
        return True
