"""The engage state machine: when ofpilot commands the vehicle, and what it streams.

Pure and clock-free: every input carries its time, ``tick(time_s=...)`` returns the setpoint to
send now (or ``None``) and the events to log. The streamer (``ofpilot.link.streamer``) drives it
from the link; tests step it by hand.

Rules (docs/design.md §4, SPEC §4 "what the engage rule must use"):

* **Engage** only on an *operator's* switch into the offboard mode (OFFBOARD / GUIDED) seen
  by this process -- or, with the ``auto`` policy, our own -- while armed and airborne, with
  the link and our setpoint stream up for ``engage_min_stream_s`` and no fault active.
  What counts as the operator's switch:

  - With CURRENT_MODE (``ModeStatus.intended_mode`` known, PX4): the intended mode going from
    another mode to the offboard mode between two reports. Only a user (or our own request)
    changes PX4's intended mode into OFFBOARD, so this holds whatever the time between the
    reports. A failsafe excursion (``mode`` leaves OFFBOARD while ``intended_mode`` stays
    OFFBOARD) and PX4's own return to OFFBOARD afterwards never count; an operator's Hold ->
    OFFBOARD (intended LOITER -> OFFBOARD) always does, with no time window. Whether the
    heartbeat or the CURRENT_MODE comes first does not matter: an OFFBOARD report whose
    intended mode still lags waits for the next one.
  - Without it (older PX4, ArduPilot): a change into the offboard mode between two
    *consecutive* reports at most ``mode_report_gap_s`` apart -- an engage is never inferred
    across a lost heartbeat -- and, where the autopilot returns to the offboard mode by itself
    (PX4: ``autopilot_returns_to_offboard``), only if the report before it was made while our
    stream had already been established (PX4 re-enters OFFBOARD within ~0.2 s of setpoints
    reaching it, so a vehicle still outside OFFBOARD by then is not about to return by itself)
    and did not report a failsafe (HEARTBEAT ``system_status`` CRITICAL). An engage within
    ``failsafe_engage_block_s`` of an unrequested offboard -> failsafe-mode change is refused
    too (after one-way packet loss our sends succeed but PX4 failsafed, and it re-enters
    OFFBOARD by itself once they reach it again).

  A refused engage is an ``engage_refused`` event with a ``reason`` code and a plain
  ``message`` for the operator (e.g. "PX4 returned to OFFBOARD by itself after a failsafe;
  switch away and back to engage"), said once per spell in the offboard mode.
* **Takeover**: the instant the mode leaves the offboard mode (or the vehicle disarms) no more
  guidance setpoints; then hold-here (the vehicle's current position, ``kind == "hold"``) if
  ``hold_after_takeover``, else silence.
* **Faults** (telemetry stale or not finite, link lost, and those the daemon reports with
  ``on_fault``, e.g. the external pose going stale) disengage and latch: hold until a fresh
  engage, i.e. an operator's switch whose both sides were seen after the fault.
* **Late telemetry** is no fault: a pose older than ``telemetry_timeout_s`` while the link
  still holds bytes it has not parsed (``tick(input_pending=True)``: a starved process, a
  garbage burst ahead of the poses) may be followed by fresh ones already received. Engaged,
  ofpilot holds until a fresh pose is in, then guides on (``telemetry_late``,
  ``telemetry_caught_up``); older than ``telemetry_late_max_s`` it is stale all the same.
* While engaged: the guidance cell's command (relative to the pose at engage, unless
  ``setpoint_frame == "local"``), optionally re-projected from the current pose
  (``guidance.reproject_command``); a stale cell or a ``Hold`` holds position at the point
  where the hold began.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

from ofpilot.guidance import FlowSideslip, reproject_command, wrap_angle_rad
from ofpilot.link.types import LandedStatus, ModeStatus
from ofpilot.messages import Command, FlowSample, Hold, Setpoint, VehicleState

EngageState = Literal["waiting", "engaged", "taken_over", "faulted"]
GuidanceInput = Command | Hold | Setpoint


@dataclass(frozen=True, slots=True)
class EngageEvent:
    """Something the log must show: ``engaged``, ``takeover``, ``disarmed``, ``fault``,
    ``fault_cleared``, ``engage_refused``, ``guidance_stale``, ``guidance_resumed``,
    ``telemetry_late``, ``telemetry_caught_up`` (and from the streamer's auto policy
    ``auto_engage_failed``).
    ``engage_refused`` carries ``reason`` (a short code) and ``message`` (plain words for the
    operator)."""

    time_s: float
    name: str
    detail: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class EngageSettings:
    """The knobs of ``EngageMachine`` (``ofpilot.link.streamer.engage_settings``): those named
    as a ``LinkConfig`` field mean what its description says; the others depend on the
    autopilot."""

    offboard_mode: str
    hold_after_takeover: bool = True
    setpoint_frame: Literal["engage", "local"] = "engage"
    reproject_setpoint: bool = True
    reproject_lookahead_s: float | None = None
    reproject_cruise_speed_m_s: float | None = None
    stale_setpoint_s: float = 2.5
    telemetry_timeout_s: float = 0.5
    telemetry_late_max_s: float = 3.0
    """How old the pose may grow, s, while the link still holds unparsed bytes, before it is
    stale whatever waits: a flood the parser never catches up with must not put the fault off
    for ever (the hold is the same; a fault latches it until a fresh engage)."""
    engage_min_stream_s: float = 1.5
    stream_gap_s: float = 0.5
    stream_while_waiting: bool = True
    """Stream hold-here before the first engage (PX4 needs setpoints flowing to accept
    OFFBOARD; ArduPilot does not, and a hold target there would cancel a GUIDED takeoff)."""
    link_repeats_setpoint: bool = False
    """The link re-sends the last setpoint by itself (MAVSDK): after a takeover without
    ``hold_after_takeover`` the last target on it must still be hold-here, kept at the
    vehicle's current position (within ``hold_leash_m``), because the link cannot fall
    silent."""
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
    """Applies without CURRENT_MODE only: with it the intended mode tells a failsafe from an
    operator's switch, and no time window applies."""
    autopilot_returns_to_offboard: bool = True
    """The autopilot re-enters the offboard mode by itself when setpoints resume after an
    offboard-loss failsafe and reports a failsafe as HEARTBEAT ``system_status`` CRITICAL
    (PX4). Without CURRENT_MODE a switch into the offboard mode then counts only if the
    report before it was made with our stream already established and reported no
    failsafe. ArduPilot: False."""
    mode_report_gap_s: float = 1.5
    """Without CURRENT_MODE: the longest time, s, between the last report outside the offboard
    mode and the first one in it for the change to count as a switch seen (heartbeats come at
    1 Hz: one lost heartbeat makes a 2 s gap, and the change then was not seen)."""
    allow_ground_engage: bool = False
    """Engage while the vehicle is on the ground (the ``auto`` policy only: otherwise guidance
    would take off on its own)."""
    hold_leash_m: float = 0.05
    """The heading half of the leash is ``HOLD_LEASH_YAW_RAD`` (``LinkConfig.hold_leash_m``
    says why the leash is short)."""
    pose_jump_m: float = 2.0
    """On top of the distance, what ``POSE_JUMP_SPEED_M_S`` covers between two poses."""


@dataclass(frozen=True, slots=True)
class _Excursion:
    """A failsafe excursion out of the offboard mode (or an exit that may have been one)."""

    mode: str
    time_s: float
    evidence: str  # "intended_<offboard mode>", "system_status_critical" or "unrequested"


HOLD_LEASH_YAW_RAD = 0.2
"""The heading half of the hold-here leash (``EngageSettings.hold_leash_m``), rad."""

POSE_JUMP_SPEED_M_S = 20.0
"""The fastest a small multirotor's pose may move between two reports, m/s: what the pose-jump
test (``EngageSettings.pose_jump_m``) allows on top of its distance."""

Refusal = tuple[str, str]  # (reason code, message for the operator)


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
        self.sideslip = FlowSideslip()
        """The flow's sideslip of the latest samples (``on_flow_sample``), for the lead."""
        self._hold_point: Setpoint | None = None
        self._link_up_since: float | None = None
        self._stream_since: float | None = None
        self._last_sent: float | None = None
        self._guidance_stale = False
        self._late_since: float | None = None  # a late-telemetry spell began (``tick``)
        self._nonfinite_reported = False
        self._switch_seen = False  # an operator's switch into the offboard mode, not yet void
        self._switch_refusal: Refusal | None = None  # why the last entry did not count
        self._refusal_said = False  # the no-switch refusal was said in this offboard spell
        self._requested: tuple[str, float] | None = None  # our last set_mode (mode, time)
        self._excursion: _Excursion | None = None  # the last failsafe exit out of offboard
        self._intended: str | None = None  # the last intended mode seen (CURRENT_MODE)
        self._last_report: ModeStatus | None = None

    # -- inputs ----------------------------------------------------------------------------

    @property
    def engaged(self) -> bool:
        return self.state == "engaged"

    @property
    def in_offboard(self) -> bool:
        return self.mode == self.settings.offboard_mode

    @property
    def link_up(self) -> bool:
        """Whether link health has said the link is up (and not lost since)."""
        return self._link_up_since is not None

    def on_pose(self, state: VehicleState) -> list[EngageEvent]:
        """A telemetry pose (local NED). A non-finite one is a fault and is not kept."""
        if not state.is_finite():
            return self._fault(state.time_s, "telemetry_nonfinite")
        previous, self.pose = self.pose, state
        events = self._clear(state.time_s, "telemetry_nonfinite")
        events += self._clear(state.time_s, "telemetry_stale")
        jump = self._jump_m(previous, state)
        if jump is not None:
            events += self._fault(state.time_s, "pose_jump", jump_m=round(jump, 3))
        else:
            # The next pose that follows on from the new one: holding there, the fault is over
            # (the engage it ended is not: only a fresh operator engage resumes).
            events += self._clear(state.time_s, "pose_jump")
        return events

    def _jump_m(self, previous: VehicleState | None, state: VehicleState) -> float | None:
        """How far the pose jumped from ``previous``, m; None where it did not."""
        limit = self.settings.pose_jump_m
        if previous is None or limit <= 0:
            return None
        moved = math.dist(
            (previous.north_m, previous.east_m, previous.down_m),
            (state.north_m, state.east_m, state.down_m),
        )
        dt = abs(state.time_s - previous.time_s)
        return moved if moved > limit + POSE_JUMP_SPEED_M_S * dt else None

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
        """A mode report (HEARTBEAT or CURRENT_MODE): mode, arming, and where known the
        intended mode and the failsafe status."""
        off = self.settings.offboard_mode
        now = status.time_s
        prev = self._last_report
        first = prev is None
        was_active = not first and self._active()
        was_offboard_armed = self.in_offboard and self.armed
        left_offboard = self.mode == off and status.mode != off
        entered_offboard = not first and status.mode == off and self.mode != off
        if left_offboard:
            self._switch_seen = False
        newly_seen = self._observe_switch(status, prev, entered_offboard)
        self.mode, self.armed = status.mode, status.armed
        self._last_report = status
        self._observe_excursion(status, left_offboard)
        events: list[EngageEvent] = []
        if left_offboard or (not status.armed):
            self._hold_point = None  # re-anchored at the vehicle on the next tick
        if not (self.in_offboard and self.armed):
            self._refusal_said = False
        if self.state == "engaged" and not (self.in_offboard and self.armed):
            self.state = "taken_over"
            self._switch_seen = False
            self._hold_point = None
            name = "takeover" if not self.in_offboard else "disarmed"
            detail: dict[str, object] = {"mode": status.mode, "armed": status.armed}
            ex = self._excursion
            if name == "takeover" and ex is not None and ex.time_s == now:
                detail["failsafe"] = ex.evidence
            events.append(EngageEvent(now, name, detail))
            return events
        if self.state == "engaged":
            return events
        if self._active():
            if self._switch_seen:
                if not was_active or newly_seen:
                    events += self._try_engage(now)
            elif not self._refusal_said and not self._intent_lags(status) and not self.faults:
                code, message = self._no_switch_reason()
                events.append(self._refused(now, code, message))
                self._refusal_said = True
        elif not first and not was_offboard_armed and self.in_offboard and self.armed:
            events.append(
                self._refused(
                    now,
                    f"landed:{self.landed}",
                    f"armed in {off} while {self.landed}: ofpilot engages only in the air; "
                    f"switch to {off} once airborne",
                )
            )
        return events

    def _observe_switch(
        self, status: ModeStatus, prev: ModeStatus | None, entered_offboard: bool
    ) -> bool:
        """Update whether an operator's switch into the offboard mode has been seen; True if
        this report is the one that shows it."""
        off = self.settings.offboard_mode
        if status.intended_mode is not None:
            before, self._intended = self._intended, status.intended_mode
            if status.intended_mode != off:
                # The operator asked for another mode: an earlier switch is void.
                self._switch_seen = False
                self._switch_refusal = None
                return False
            if before is not None and before != off and not self._switch_seen:
                self._switch_seen = True
                self._switch_refusal = None
                return True
            return False
        if entered_offboard:
            assert prev is not None
            refusal = self._heartbeat_switch_refusal(prev, status)
            self._switch_seen = refusal is None
            self._switch_refusal = refusal
            return self._switch_seen
        return False

    def _heartbeat_switch_refusal(self, prev: ModeStatus, status: ModeStatus) -> Refusal | None:
        """Without CURRENT_MODE: why the change ``prev`` -> ``status`` into the offboard mode
        is no operator's switch (None if it is one)."""
        s = self.settings
        off = s.offboard_mode
        now = status.time_s
        if self._was_requested(off, now):
            return None  # our own request (auto policy): it reached the autopilot
        if s.autopilot_returns_to_offboard and prev.failsafe:
            return f"unrequested_exit_to:{prev.mode}:system_status_critical", self._returned()
        ex = self._excursion
        if ex is not None and now - ex.time_s < s.failsafe_engage_block_s:
            code = f"unrequested_exit_to:{ex.mode}:{now - ex.time_s:.2f}s_ago"
            if ex.evidence != "unrequested":
                return code, self._returned()
            return (
                code,
                f"{off} re-entered {now - ex.time_s:.1f} s after a change to {ex.mode} that "
                f"ofpilot did not ask for and may have been a failsafe ({self._ap} returns to "
                f"{off} by itself after one); switch away and back to engage",
            )
        if s.autopilot_returns_to_offboard and not self._established_by(prev.time_s):
            return (
                "stream_not_established_before_switch",
                f"{off} was entered before ofpilot's setpoint stream had been up "
                f"{s.engage_min_stream_s:g} s ({self._ap} re-enters {off} by itself when "
                "setpoints resume); switch away and back to engage",
            )
        gap = now - prev.time_s
        if gap > s.mode_report_gap_s:
            return (
                f"switch_not_seen:{gap:.1f}s_between_reports",
                f"the switch into {off} was not seen: the mode reports before and after it "
                f"were {gap:.1f} s apart (a heartbeat lost); switch away and back to engage",
            )
        return None

    def _observe_excursion(self, status: ModeStatus, left_offboard: bool) -> None:
        """Note a failsafe excursion out of the offboard mode (for refusals and the window)."""
        s = self.settings
        off = s.offboard_mode
        if status.intended_mode is not None and status.intended_mode != off:
            self._excursion = None  # the operator asked for another mode: no failsafe
            return
        if status.mode == off:
            return
        evidence: str | None = None
        if status.intended_mode == off:
            evidence = f"intended_{off.lower()}"
        elif s.autopilot_returns_to_offboard and status.failsafe:
            evidence = "system_status_critical"
        elif (
            left_offboard
            and status.mode in s.failsafe_modes
            and not self._was_requested(status.mode, status.time_s)
        ):
            evidence = "unrequested"
        if evidence is not None and (self._excursion is None or left_offboard):
            self._excursion = _Excursion(status.mode, status.time_s, evidence)
        elif left_offboard and evidence is None:
            self._excursion = None  # requested by ofpilot, or no sign of a failsafe

    def _intent_lags(self, status: ModeStatus) -> bool:
        """In the offboard mode with an intended mode that still says otherwise: the
        CURRENT_MODE showing the operator's switch has not arrived yet (a failsafe never
        goes *into* the offboard mode)."""
        off = self.settings.offboard_mode
        return status.mode == off and status.intended_mode not in (None, off)

    @property
    def _ap(self) -> str:
        return "PX4" if self.settings.offboard_mode == "OFFBOARD" else "the autopilot"

    def _returned(self) -> str:
        off = self.settings.offboard_mode
        return (
            f"{self._ap} returned to {off} by itself after a failsafe; switch away and back "
            "to engage"
        )

    def _no_switch_reason(self) -> Refusal:
        """Why the vehicle is active in the offboard mode without an engage."""
        if self._switch_refusal is not None:
            return self._switch_refusal
        ex = self._excursion
        if ex is not None:
            return f"unrequested_exit_to:{ex.mode}:{ex.evidence}", self._returned()
        off = self.settings.offboard_mode
        return (
            "no_switch_seen",
            f"the vehicle is in {off} but ofpilot has seen no switch into it (it was already "
            f"in {off} when ofpilot started, or since a fault); switch away and back to engage",
        )

    def _refused(self, now: float, code: str, message: str) -> EngageEvent:
        return EngageEvent(
            now, "engage_refused", {"reason": code, "message": message, "mode": self.mode}
        )

    def on_mode_requested(self, mode: str, *, time_s: float) -> None:
        """ofpilot itself asked for ``mode`` at ``time_s`` (so a change into it is no
        failsafe)."""
        self._requested = (mode, time_s)

    def _was_requested(self, mode: str, now: float) -> bool:
        r = self._requested
        window = self.settings.failsafe_engage_block_s
        return r is not None and r[0] == mode and now - r[1] <= window

    def on_fault(self, reason: str, *, active: bool, time_s: float) -> list[EngageEvent]:
        """A fault of the daemon's that telemetry does not show (e.g. ``pose_stale``: the
        external pose the autopilot flies on stopped). Active: disengage and hold, as for the
        machine's own faults; cleared: the hold stays until a fresh engage."""
        return self._fault(time_s, reason) if active else self._clear(time_s, reason)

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

    def on_flow_sample(self, sample: FlowSample) -> None:
        """A flow sample arrived: its sideslip feeds the re-projection's lead
        (``guidance.lead_flow_sideslip``)."""
        self.sideslip.add(sample)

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

    def _fault(self, now: float, reason: str, **detail: object) -> list[EngageEvent]:
        if reason in self.faults:
            return []
        self.faults.add(reason)
        # After a fault only a fresh operator switch may engage: one whose both sides (the
        # intended mode outside and then in the offboard mode) are seen from now on.
        self._switch_seen = False
        self._switch_refusal = None
        self._intended = None
        events = [EngageEvent(now, "fault", {"reason": reason, "state": self.state, **detail})]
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

    def _established_by(self, t: float) -> bool:
        """Whether the link and (where streamed while waiting) the current unbroken setpoint
        stream had been up ``engage_min_stream_s`` at time ``t`` (up to now)."""
        need = self.settings.engage_min_stream_s
        if self._link_up_since is None or t - self._link_up_since < need:
            return False
        if not self.settings.stream_while_waiting:
            return True
        return self._stream_since is not None and t - self._stream_since >= need

    def _try_engage(self, now: float) -> list[EngageEvent]:
        off = self.settings.offboard_mode
        need = self.settings.engage_min_stream_s
        refusal: Refusal | None = None
        if self.faults:
            faults = ",".join(sorted(self.faults))
            refusal = (
                f"fault:{faults}",
                f"a fault is active ({faults}); switch away and back to engage once it clears",
            )
        elif self.pose is None or now - self.pose.time_s > self.settings.telemetry_timeout_s:
            refusal = ("no_pose", "no fresh pose from the autopilot; switch away and back")
        else:
            reason = self._established(now)
            if reason is not None:
                what = "the link" if reason == "link_not_established" else "the setpoint stream"
                refusal = (
                    reason,
                    f"{what} has not been up {need:g} s yet ({self._ap} may have entered {off} "
                    "by itself); switch away and back to engage",
                )
        if refusal is not None:
            return [self._refused(now, *refusal)]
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
        s = self.settings
        if s.reproject_setpoint and isinstance(value, Command):
            local = reproject_command(
                replace(value, setpoint=local),
                self.pose,
                written_at=cell.pose,
                t_s=now,
                lookahead_s=s.reproject_lookahead_s,
                cruise_speed_m_s=s.reproject_cruise_speed_m_s,
                sideslip_rad=self.sideslip.for_command(value, now),
            )
        return local, events

    def tick(
        self, *, time_s: float, input_pending: bool = False
    ) -> tuple[Setpoint | None, list[EngageEvent]]:
        """What to send at ``time_s`` (None: nothing) and the events of this step.
        ``input_pending``: the link holds bytes from the autopilot it has not parsed yet (an
        old pose then is late, not stale: module docstring)."""
        now = time_s
        events = self._telemetry_age(now, input_pending)
        if self.quiet:
            return None, events
        if self.state == "engaged":
            if self._late_since is not None:
                return self._hold(now, freeze=True), events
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
        # hold point is frozen so the vehicle stays put; elsewhere it follows the vehicle on a
        # leash, so a switch into the offboard mode holds near wherever the vehicle is then,
        # still while ofpilot has not heard of the switch yet.
        freeze = (self.in_offboard and self.armed) or bool(self.faults)
        if not freeze and not self._within_leash():
            self._hold_point = None
        return self._hold(now, freeze=True), events

    def _telemetry_age(self, now: float, input_pending: bool) -> list[EngageEvent]:
        """Judge the pose's age at ``now``: fresh, late (a spell begins or goes on) or stale
        (a fault)."""
        s = self.settings
        age = math.nan if self.pose is None else now - self.pose.time_s
        late = age > s.telemetry_timeout_s and input_pending and age <= s.telemetry_late_max_s
        events: list[EngageEvent] = []
        if late and self._late_since is None:
            self._late_since = now
            events.append(EngageEvent(now, "telemetry_late", {"age_s": round(age, 3)}))
        elif not late and self._late_since is not None:
            if not age > s.telemetry_timeout_s:
                events.append(
                    EngageEvent(
                        now, "telemetry_caught_up", {"late_for_s": round(now - self._late_since, 3)}
                    )
                )
            self._late_since = None
        if not late and age > s.telemetry_timeout_s:
            events += self._fault(now, "telemetry_stale")
        return events

    def _within_leash(self) -> bool:
        """Whether the vehicle is within the hold-here leash of the current hold point."""
        hp, p = self._hold_point, self.pose
        if hp is None or p is None or self.settings.hold_leash_m <= 0:
            return False
        dist = math.dist((hp.north_m, hp.east_m, hp.down_m), (p.north_m, p.east_m, p.down_m))
        dyaw = wrap_angle_rad(p.yaw_rad - hp.yaw_rad)
        return dist <= self.settings.hold_leash_m and abs(dyaw) <= HOLD_LEASH_YAW_RAD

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
