"""The engage state machine: when ofpilot commands the vehicle, and what it streams.

Pure and clock-free: every input carries its time, ``tick(time_s=...)`` returns the setpoint to
send now (or ``None``) and the events to log. The streamer (``ofpilot.link.streamer``) drives it
from the link; tests step it by hand.

Rules (docs/design.md §4):

* **Engage** only on a change seen by this process that puts the vehicle into the offboard
  mode (OFFBOARD / GUIDED) while armed — the operator's switch (or, with the ``auto`` policy,
  our own). It counts only if the link and our setpoint stream have been up for
  ``engage_min_stream_s`` and no fault is active: PX4 re-enters OFFBOARD by itself ~20 ms after
  setpoints resume, and after a restart or failsafe that must never resume guidance.
* **Failsafe return**: an engage within ``failsafe_engage_block_s`` of an offboard -> failsafe
  mode change (AUTO.LOITER, AUTO.LAND, ...) that ofpilot did not request is refused: after
  one-way packet loss our sends succeed but PX4 failsafed, and it re-enters OFFBOARD by itself
  once they reach it again.
* **Takeover**: the instant the mode leaves the offboard mode (or the vehicle disarms) no more
  guidance setpoints; then hold-here (the vehicle's current position, ``kind == "hold"``) if
  ``hold_after_takeover``, else silence.
* **Faults** (telemetry stale or not finite, link lost) disengage and latch: hold until a fresh
  engage.
* While engaged: the guidance cell's command (relative to the pose at engage, unless
  ``setpoint_frame == "local"``), optionally re-projected from the current pose; a stale cell or
  a ``Hold`` holds position at the point where the hold began.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

from ofpilot.guidance import project_setpoint
from ofpilot.link.types import LandedStatus, ModeStatus
from ofpilot.messages import Command, Hold, Setpoint, VehicleState

EngageState = Literal["waiting", "engaged", "taken_over", "faulted"]
GuidanceInput = Command | Hold | Setpoint


@dataclass(frozen=True, slots=True)
class EngageEvent:
    """Something the log must show: ``engaged``, ``takeover``, ``disarmed``, ``fault``,
    ``fault_cleared``, ``engage_refused``, ``guidance_stale``, ``guidance_resumed``."""

    time_s: float
    name: str
    detail: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class EngageSettings:
    """The knobs of ``EngageMachine`` (from ``LinkConfig``)."""

    offboard_mode: str
    hold_after_takeover: bool = True
    setpoint_frame: Literal["engage", "local"] = "engage"
    reproject_setpoint: bool = False
    reproject_lookahead_s: float | None = None
    """Re-projection look-ahead, s; None: the guidance period of the command."""
    reproject_cruise_speed_m_s: float | None = None
    """Re-projection forward speed, m/s; None: the command's own lead over its period."""
    stale_setpoint_s: float = 2.5
    telemetry_timeout_s: float = 0.5
    engage_min_stream_s: float = 1.5
    stream_gap_s: float = 0.5
    stream_while_waiting: bool = True
    """Stream hold-here before the first engage (PX4 needs setpoints flowing to accept
    OFFBOARD; ArduPilot does not, and a hold target there would cancel a GUIDED takeoff)."""
    link_repeats_setpoint: bool = False
    """The link re-sends the last setpoint by itself (MAVSDK): after a takeover without
    ``hold_after_takeover`` the last target on it must still be hold-here, kept at the
    vehicle's current position, because the link cannot fall silent."""
    engage_on_liftoff: bool = False
    """ArduPilot only: a lift-off in GUIDED engages -- the operator switched to GUIDED on the
    ground and the takeoff is the operator's command -- if this process saw that switch
    since the last fault or takeover. PX4: never (a lift-off is no operator switch)."""
    hold_only_in_offboard_airborne: bool = False
    """ArduPilot: when not engaged, stream hold-here only while the vehicle is in GUIDED and
    not on the ground or taking off. Outside GUIDED ArduPilot ignores targets; in GUIDED on
    the ground a hold target would cancel the operator's takeoff."""
    failsafe_modes: tuple[str, ...] = ()
    """Modes a failsafe leaves the offboard mode for (``modes.failsafe_modes``)."""
    failsafe_engage_block_s: float = 3.0
    """An engage within this long, s, of an offboard -> failsafe-mode change ofpilot did not
    request is refused: PX4 re-enters OFFBOARD by itself once setpoints reach it again, and
    our own sends succeeding does not show they reached it (one-way packet loss)."""
    allow_ground_engage: bool = False
    """Engage while the vehicle is on the ground (the ``auto`` policy only: otherwise guidance
    would take off on its own)."""


@dataclass(frozen=True, slots=True)
class _Cell:
    value: GuidanceInput
    written_s: float
    pose: VehicleState | None  # local-frame pose when it was written (for re-projection)


class EngageMachine:
    """Decides, from telemetry and the guidance cell, what ofpilot streams."""

    def __init__(self, settings: EngageSettings) -> None:
        self.settings = settings
        self.state: EngageState = "waiting"
        self.origin: VehicleState | None = None
        self.pose: VehicleState | None = None
        self.mode: str | None = None
        self.armed = False
        self.faults: set[str] = set()
        self.landed: str | None = None
        self.quiet = False
        self._cell: _Cell | None = None
        self._hold_point: Setpoint | None = None
        self._link_up_since: float | None = None
        self._stream_since: float | None = None
        self._last_sent: float | None = None
        self._guidance_stale = False
        self._nonfinite_reported = False
        self._switch_seen = False  # a change into the offboard mode seen since a fault/takeover
        self._requested: tuple[str, float] | None = None  # our last set_mode (mode, time)
        self._failsafe_exit: tuple[str, float] | None = None  # unrequested exit (mode, time)

    # -- inputs ----------------------------------------------------------------------------

    @property
    def engaged(self) -> bool:
        return self.state == "engaged"

    @property
    def in_offboard(self) -> bool:
        return self.mode == self.settings.offboard_mode

    def on_pose(self, state: VehicleState) -> list[EngageEvent]:
        """A telemetry pose (local NED). A non-finite one is a fault and is not kept."""
        if not state.is_finite():
            return self._fault(state.time_s, "telemetry_nonfinite")
        self.pose = state
        events = self._clear(state.time_s, "telemetry_nonfinite")
        events += self._clear(state.time_s, "telemetry_stale")
        return events

    def _active(self) -> bool:
        """Offboard mode, armed, and airborne (unless ground engage is allowed). An unknown
        landed state (no EXTENDED_SYS_STATE) does not block."""
        airborne = self.landed not in ("on_ground", "takeoff", "landing")
        return self.in_offboard and self.armed and (airborne or self.settings.allow_ground_engage)

    def on_landed(self, status: LandedStatus) -> list[EngageEvent]:
        """EXTENDED_SYS_STATE's landed state. Lifting off engages only where
        ``engage_on_liftoff`` (ArduPilot GUIDED takeoff) and only after an operator switch
        into the offboard mode seen by this process since the last fault or takeover."""
        was_active = self.mode is not None and self._active()
        self.landed = status.state
        if (
            self.settings.engage_on_liftoff
            and self._switch_seen
            and self.state != "engaged"
            and not was_active
            and self.mode is not None
            and self._active()
        ):
            return self._try_engage(status.time_s)
        return []

    def on_mode(self, status: ModeStatus) -> list[EngageEvent]:
        """A heartbeat's mode and arming."""
        was_active = self.mode is not None and self._active()
        was_offboard_armed = self.in_offboard and self.armed
        first = self.mode is None
        left_offboard = self.mode == self.settings.offboard_mode and status.mode != self.mode
        entered_offboard = (
            not first and status.mode == self.settings.offboard_mode and self.mode != status.mode
        )
        self.mode, self.armed = status.mode, status.armed
        now = status.time_s
        events: list[EngageEvent] = []
        if entered_offboard:
            self._switch_seen = True
        elif left_offboard:
            self._switch_seen = False
            if status.mode in self.settings.failsafe_modes and not self._was_requested(
                status.mode, now
            ):
                self._failsafe_exit = (status.mode, now)
        if left_offboard or (not status.armed):
            self._hold_point = None  # outside the offboard mode hold-here follows the vehicle
        if self.state == "engaged" and not (self.in_offboard and self.armed):
            self.state = "taken_over"
            self._switch_seen = False
            self._hold_point = None
            name = "takeover" if not self.in_offboard else "disarmed"
            events.append(EngageEvent(now, name, {"mode": status.mode, "armed": status.armed}))
            return events
        if not first and not was_active and self._active():
            events += self._try_engage(now)
        elif not first and not was_offboard_armed and self.in_offboard and self.armed:
            events.append(EngageEvent(now, "engage_refused", {"reason": f"landed:{self.landed}"}))
        return events

    def on_mode_requested(self, mode: str, *, time_s: float) -> None:
        """ofpilot itself asked for ``mode`` at ``time_s`` (so a change into it is no
        failsafe)."""
        self._requested = (mode, time_s)

    def _was_requested(self, mode: str, now: float) -> bool:
        r = self._requested
        window = self.settings.failsafe_engage_block_s
        return r is not None and r[0] == mode and now - r[1] <= window

    def on_link(
        self, *, time_s: float, connected: bool, since_s: float | None = None
    ) -> list[EngageEvent]:
        """Link health; ``since_s`` is when the link came up (default: ``time_s``)."""
        if connected:
            if self._link_up_since is None:
                up = time_s if since_s is None or not math.isfinite(since_s) else since_s
                self._link_up_since = up
            return self._clear(time_s, "link_lost")
        self._link_up_since = None
        return self._fault(time_s, "link_lost")

    def on_guidance(self, value: GuidanceInput, *, time_s: float) -> None:
        """Guidance wrote the latest-setpoint cell at ``time_s`` (streamer clock)."""
        self._cell = _Cell(value, time_s, self.pose)

    def on_sent(self, *, time_s: float) -> None:
        """A setpoint went out at ``time_s``: tracks whether our stream is established."""
        if self._last_sent is None or time_s - self._last_sent > self.settings.stream_gap_s:
            self._stream_since = time_s
        self._last_sent = time_s

    def set_quiet(self, quiet: bool) -> None:
        """Send nothing while set (ArduPilot's own takeover of the climb in the auto policy)."""
        self.quiet = quiet
        self._hold_point = None

    # -- decisions -------------------------------------------------------------------------

    def _fault(self, now: float, reason: str) -> list[EngageEvent]:
        if reason in self.faults:
            return []
        self.faults.add(reason)
        self._switch_seen = False  # after a fault only a fresh operator switch may engage
        events = [EngageEvent(now, "fault", {"reason": reason, "state": self.state})]
        if self.state == "engaged":
            self.state = "faulted"
        self._hold_point = None
        return events

    def _clear(self, now: float, reason: str) -> list[EngageEvent]:
        if reason not in self.faults:
            return []
        self.faults.discard(reason)
        # Hold where the vehicle is now, not where it was when the pose went away (after a
        # failsafe PX4 may have flown on and then loitered elsewhere).
        self._hold_point = None
        return [EngageEvent(now, "fault_cleared", {"reason": reason, "state": self.state})]

    def _established(self, now: float) -> str | None:
        """Why the stream does not count as established yet (None if it does)."""
        need = self.settings.engage_min_stream_s
        if self._link_up_since is None or now - self._link_up_since < need:
            return "link_not_established"
        if self.settings.stream_while_waiting and (
            self._stream_since is None
            or self._last_sent is None
            or now - self._last_sent > self.settings.stream_gap_s
            or now - self._stream_since < need
        ):
            return "stream_not_established"
        return None

    def _try_engage(self, now: float) -> list[EngageEvent]:
        reason: str | None
        if self.faults:
            reason = "fault:" + ",".join(sorted(self.faults))
        elif self.pose is None or now - self.pose.time_s > self.settings.telemetry_timeout_s:
            reason = "no_pose"
        elif (
            self._failsafe_exit is not None
            and now - self._failsafe_exit[1] < self.settings.failsafe_engage_block_s
        ):
            mode, t = self._failsafe_exit
            reason = f"unrequested_exit_to:{mode}:{now - t:.2f}s_ago"
        else:
            reason = self._established(now)
        if reason is not None:
            return [EngageEvent(now, "engage_refused", {"reason": reason, "mode": self.mode})]
        assert self.pose is not None
        self.state = "engaged"
        self.origin = self.pose
        self._cell = None  # a command from before this engage is not a decision for it
        self._hold_point = None
        self._guidance_stale = False
        p = self.pose
        return [
            EngageEvent(
                now,
                "engaged",
                {
                    "origin_north_m": p.north_m,
                    "origin_east_m": p.east_m,
                    "origin_down_m": p.down_m,
                    "origin_yaw_rad": p.yaw_rad,
                },
            )
        ]

    def _hold(self, now: float, *, freeze: bool) -> Setpoint | None:
        if self._hold_point is not None:
            return replace(self._hold_point, time_s=now)
        p = self.pose
        if p is None:
            return None
        sp = Setpoint(now, p.north_m, p.east_m, p.down_m, p.yaw_rad, "hold")
        if freeze:
            self._hold_point = sp
        return sp

    def to_local(self, sp: Setpoint) -> Setpoint:
        """A guidance-frame setpoint in the autopilot's local frame."""
        if self.settings.setpoint_frame == "local" or self.origin is None:
            return sp
        o = self.origin
        return replace(
            sp,
            north_m=sp.north_m + o.north_m,
            east_m=sp.east_m + o.east_m,
            down_m=sp.down_m + o.down_m,
        )

    def to_guidance_frame(self, state: VehicleState) -> VehicleState:
        """A local-frame pose as guidance sees it (relative to the pose at engage)."""
        if self.settings.setpoint_frame == "local" or self.origin is None:
            return state
        o = self.origin
        return replace(
            state,
            north_m=state.north_m - o.north_m,
            east_m=state.east_m - o.east_m,
            down_m=state.down_m - o.down_m,
        )

    def _guidance_setpoint(self, now: float) -> tuple[Setpoint | None, list[EngageEvent]]:
        cell = self._cell
        events: list[EngageEvent] = []
        stale = cell is None or now - cell.written_s > self.settings.stale_setpoint_s
        if stale and cell is not None and not self._guidance_stale:
            events.append(EngageEvent(now, "guidance_stale", {"age_s": now - cell.written_s}))
        if not stale and self._guidance_stale:
            events.append(EngageEvent(now, "guidance_resumed"))
        self._guidance_stale = stale and cell is not None
        if cell is None or stale:
            return self._hold(now, freeze=True), events
        value = cell.value
        if isinstance(value, Hold):
            return self._hold(now, freeze=True), events
        target = value.setpoint if isinstance(value, Command) else value
        if target.kind == "hold":
            return self._hold(now, freeze=True), events
        if not all(
            math.isfinite(v) for v in (target.north_m, target.east_m, target.down_m, target.yaw_rad)
        ):
            # A non-finite decision is no decision: hold, and say so once per bad write.
            if not self._nonfinite_reported:
                events.append(EngageEvent(now, "guidance_nonfinite", {"written_s": cell.written_s}))
                self._nonfinite_reported = True
            return self._hold(now, freeze=True), events
        self._nonfinite_reported = False
        self._hold_point = None
        local = self.to_local(replace(target, time_s=now, kind="guidance"))
        if self.settings.reproject_setpoint and isinstance(value, Command):
            local = self._reproject(value, local, cell, now)
        return local, events

    def _reproject(self, command: Command, local: Setpoint, cell: _Cell, now: float) -> Setpoint:
        """The command re-anchored at the current pose (``project_setpoint``, docs/design.md
        §2 "re-projecting the setpoint"): the decided heading, a point ``cruise × lookahead``
        ahead of the current position, the height capped at the decided one. Nothing is
        accumulated from tick to tick, so the heading and height cannot drift.

        ``lookahead`` is ``reproject_lookahead_s`` or else the guidance period the command
        was decided for (``terms["period_s"]``); ``cruise`` is ``reproject_cruise_speed_m_s``
        or else the command's own lead (horizontal distance from the pose at the write to its
        point) divided by that period. Without the numbers it needs, or on any non-finite
        input, the command is sent unchanged.
        """
        p = self.pose
        period = command.terms.get("period_s", math.nan)
        lookahead = self.settings.reproject_lookahead_s or period
        cruise = self.settings.reproject_cruise_speed_m_s
        if cruise is None:
            p0 = cell.pose
            if p0 is None or not (math.isfinite(period) and period > 0.0):
                return local
            cruise = math.hypot(local.north_m - p0.north_m, local.east_m - p0.east_m) / period
        if p is None or not (math.isfinite(lookahead) and lookahead > 0.0):
            return local
        try:
            return project_setpoint(
                replace(command, setpoint=local),
                p,
                t_s=now,
                lookahead_s=lookahead,
                cruise_speed_m_s=cruise,
            )
        except ValueError:
            return local

    def tick(self, *, time_s: float) -> tuple[Setpoint | None, list[EngageEvent]]:
        """What to send at ``time_s`` (None: nothing) and the events of this step."""
        now = time_s
        events: list[EngageEvent] = []
        if self.pose is not None and now - self.pose.time_s > self.settings.telemetry_timeout_s:
            events += self._fault(now, "telemetry_stale")
        if self.quiet:
            return None, events
        if self.state == "engaged":
            sp, ev = self._guidance_setpoint(now)
            return sp, events + ev
        if (
            self.state == "taken_over"
            and not self.settings.hold_after_takeover
            and not self.settings.link_repeats_setpoint
        ):
            return None, events
        if self.state == "waiting" and not self.settings.stream_while_waiting:
            return None, events
        if not self._hold_wanted():
            return None, events
        # Not engaged: hold-here. In the offboard mode (e.g. PX4 re-entered it by itself) the
        # hold point is frozen so the vehicle stays put; elsewhere it follows the vehicle, so
        # a switch into the offboard mode holds wherever the vehicle is then.
        freeze = (self.in_offboard and self.armed) or bool(self.faults)
        if not freeze:
            self._hold_point = None
        return self._hold(now, freeze=freeze), events

    def _hold_wanted(self) -> bool:
        """Whether a hold-here target may go out now that guidance is not engaged."""
        if not self.settings.hold_only_in_offboard_airborne:
            return True
        # An unknown landed state (no EXTENDED_SYS_STATE) counts as airborne: a guidance
        # target left in force (ArduPilot never expires one) is the greater risk.
        return self.in_offboard and self.landed not in ("on_ground", "takeoff")

    def final_hold(self, *, time_s: float) -> Setpoint | None:
        """The explicit hold-here target that is ofpilot's last act on exit or fault (None:
        no pose, or a hold there is not wanted, see ``hold_only_in_offboard_airborne``)."""
        if self.state != "engaged" and not self._hold_wanted():
            return None
        return self._hold(time_s, freeze=False)
