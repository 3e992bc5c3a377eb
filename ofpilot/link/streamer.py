"""The setpoint streamer: drives the engage machine from the link at a fixed rate.

Guidance writes the latest-setpoint cell (``write``) at its own slow rate; ``run`` sends what
the engage machine decides at ``setpoint_rate_hz`` and, whatever ends it, sends an explicit
hold-here target as its last act (ArduPilot keeps flying to a position target forever).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence

import structlog

from ofpilot.link.config import LinkConfig
from ofpilot.link.engage import EngageEvent, EngageMachine, EngageSettings, GuidanceInput
from ofpilot.link.modes import failsafe_modes
from ofpilot.link.topic import Topic
from ofpilot.link.types import AutopilotLink, LinkError
from ofpilot.messages import FlowSample, Setpoint, VehicleState

log = structlog.get_logger("ofpilot.link.streamer")

_EVENT_LEVELS = {
    "takeover": "warning",
    "fault": "warning",
    "telemetry_late": "warning",
    "disarmed": "warning",
    "engage_refused": "warning",
    "auto_engage_failed": "error",
}

AUTO_ENGAGE_WAIT_S = 5.0
"""Auto policy: how long after arming the engage may take before the policy gives up, s."""


def engage_settings(
    config: LinkConfig, *, kind: str, offboard_mode: str, repeats_last_setpoint: bool = False
) -> EngageSettings:
    return EngageSettings(
        offboard_mode=offboard_mode,
        link_repeats_setpoint=repeats_last_setpoint,
        stream_while_waiting=kind == "px4",
        hold_only_in_offboard_airborne=kind == "ardupilot",
        engage_on_liftoff=kind == "ardupilot",
        failsafe_modes=failsafe_modes("px4" if kind == "px4" else "ardupilot"),
        failsafe_engage_block_s=config.failsafe_engage_block_s,
        autopilot_returns_to_offboard=kind == "px4",
        allow_ground_engage=config.engage == "auto",
        hold_after_takeover=config.hold_after_takeover,
        setpoint_frame=config.setpoint_frame,
        reproject_setpoint=config.reproject_setpoint,
        reproject_lookahead_s=config.reproject_lookahead_s,
        reproject_cruise_speed_m_s=config.reproject_cruise_speed_m_s,
        stale_setpoint_s=config.stale_setpoint_s,
        telemetry_timeout_s=config.telemetry_timeout_s,
        engage_min_stream_s=config.engage_min_stream_s,
        stream_gap_s=config.stream_gap_s,
        hold_leash_m=config.hold_leash_m,
        pose_jump_m=config.pose_jump_m,
    )


PHASE_LOCK_MARGIN_S = 0.003
"""Where the phase lock puts a slot: this long after guidance's decision, s (the decision's own
jitter from tick to tick is a few ms)."""
PHASE_LOCK_STEP_S = 0.002
"""The most one period is stretched or shortened while the slots drift into phase, s: the
stream's period stays within this of 1/rate (the jitter target)."""
PHASE_LOCK_QUANTILE = 0.75
"""Which of the recent decisions' phases the slots follow: a late one (the tick waits for a
flow sample, whose arrival jitters by ms to tens of ms)."""
PHASE_LOCK_DECISIONS = 8
"""How many recent decisions the lock follows (8 s at guidance's 1 Hz)."""


def phase_correction_s(
    *,
    next_slot_s: float,
    decided_s: Sequence[float],
    period_s: float,
    margin_s: float = PHASE_LOCK_MARGIN_S,
    max_step_s: float = PHASE_LOCK_STEP_S,
    quantile: float = PHASE_LOCK_QUANTILE,
) -> float:
    """How much to move the next slot (s, + later) toward ``margin_s`` after the recent
    decisions ``decided_s``: each one's phase error wrapped into (-period/2, period/2], their
    ``quantile`` (so that most decisions, late ones included, land before a slot), at most
    ``max_step_s`` either way; 0 with no decision yet. Decisions come at guidance's rate on the
    camera's cadence, so their phase is steady and the slots settle just after them."""
    if not decided_s:
        return 0.0
    errors = []
    for d in decided_s:
        e = (d + margin_s - next_slot_s) % period_s
        errors.append(e - period_s if e > period_s / 2 else e)
    error = _quantile(errors, quantile)
    return max(-max_step_s, min(max_step_s, error))


def _quantile(values: Sequence[float], q: float) -> float:
    """``numpy.quantile``'s default (linear) estimate, q in [0, 1], in plain Python: this runs
    for every setpoint (20 Hz) on a handful of values, where numpy's call costs ~40x more."""
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"quantile must be in [0, 1], got {q!r}")
    ordered = sorted(values)
    h = (len(ordered) - 1) * q
    i = int(h)
    upper = ordered[min(i + 1, len(ordered) - 1)]
    return ordered[i] + (h - i) * (upper - ordered[i])


class SetpointStreamer:
    """Streams setpoints to ``link`` and reports engage events.

    Parameters
    ----------
    link
        A connected ``AutopilotLink``.
    config
        The ``[link]`` section (rate, engage policy, switches, timeouts).
    clock
        Monotonic clock, s; must be the one the link stamps telemetry with.
    on_sent
        Called with every setpoint that went out, the final hold's included, as it goes
        out (the recorder's ``/setpoint``): the ``sent`` topic's subscribers are cancelled
        with the rest of the task tree before the final hold is sent.
    """

    def __init__(
        self,
        link: AutopilotLink,
        config: LinkConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        on_sent: Callable[[Setpoint], None] | None = None,
    ) -> None:
        self.link = link
        self.config = config
        self._clock = clock
        self._on_sent = on_sent
        self.machine = EngageMachine(
            engage_settings(
                config,
                kind=link.kind,
                offboard_mode=link.offboard_mode,
                repeats_last_setpoint=link.repeats_last_setpoint,
            )
        )
        self.events: Topic[EngageEvent] = Topic("engage_events", depth=256)
        self.sent: Topic[Setpoint] = Topic("setpoints_sent", depth=256)
        self.send_times_s: list[float] = []
        self.sent_counts = {"guidance": 0, "hold": 0}
        self._engaged = asyncio.Event()
        self._unsent = 0
        self._unsent_logged_s = -math.inf
        self._stream_up = asyncio.Event()
        self._refusal: str | None = None  # the last engage_refused message
        self._decided_loop_s: deque[float] = deque(maxlen=PHASE_LOCK_DECISIONS)
        """The event loop's times of guidance's recent decisions (the phase lock's reference)."""
        self.auto_engage_failed: LinkError | None = None
        """Why the auto policy gave up (None: it did not, or is not in use)."""
        self.auto_climbing = False
        """The auto policy is arming and flying its own take-off climb: guidance waits. Only
        the policy's own engage climbs; an operator's re-engage in the air guides at once."""

    # -- guidance side ---------------------------------------------------------------------

    def write(self, value: GuidanceInput) -> None:
        """Guidance's latest decision (Command, Hold or Setpoint, in the guidance frame)."""
        self.machine.on_guidance(value, time_s=self._clock())
        with contextlib.suppress(RuntimeError):  # no running loop: nothing to lock to
            self._decided_loop_s.append(asyncio.get_running_loop().time())

    def flow_sample(self, sample: FlowSample) -> None:
        """A flow sample arrived (its sideslip leads re-projected setpoints)."""
        self.machine.on_flow_sample(sample)

    def fault(self, reason: str, *, active: bool) -> None:
        """A fault the daemon found (``EngageMachine.on_fault``): holds from the next send."""
        self._handle(self.machine.on_fault(reason, active=active, time_s=self._clock()))

    def guidance_pose(self, state: VehicleState) -> VehicleState:
        """``state`` (local frame) as guidance must see it: relative to the pose at engage."""
        return self.machine.to_guidance_frame(state)

    async def set_mode(self, mode: str) -> None:
        """Ask the autopilot for ``mode``, noting that the change is ours (not a failsafe)."""
        self.machine.on_mode_requested(mode, time_s=self._clock())
        await self.link.set_mode(mode)

    async def wait_engaged(self) -> None:
        await self._engaged.wait()

    def subscribe_events(self) -> AsyncIterator[EngageEvent]:
        return self.events.subscribe()

    # -- the loop --------------------------------------------------------------------------

    def _handle(self, events: list[EngageEvent]) -> None:
        for e in events:
            level = _EVENT_LEVELS.get(e.name, "info")
            getattr(log, level)(e.name, engage_state=self.machine.state, **e.detail)
            if e.name == "engage_refused":
                self._refusal = str(e.detail.get("message", e.detail.get("reason", "")))
            if e.name == "engaged":
                self._engaged.set()
            elif e.name in ("takeover", "fault", "disarmed"):
                self._engaged.clear()
            self.events.publish(e)

    async def _send(self, now: float) -> None:
        # Decided here, from the engage state as it is at this slot, not when guidance wrote
        # the cell: a takeover seen in between turns the decision into hold-here. Both links
        # put the setpoint on the wire before their first await, so nothing can change the
        # state between this decision and the transmit.
        sp, events = self.machine.tick(time_s=now, input_pending=self.link.input_pending)
        self._handle(events)
        if sp is None:
            return
        try:
            await self.link.send_setpoint(sp)
        except LinkError as e:
            self._unsent += 1
            if now - self._unsent_logged_s >= 1.0:  # at most once a second: this can flood
                log.warning("setpoint_not_sent", result=e.result, count=self._unsent)
                self._unsent_logged_s = now
            return
        self.machine.on_sent(time_s=now)
        self.sent_counts[sp.kind] += 1
        self.send_times_s.append(now)
        if len(self.send_times_s) > 100_000:
            del self.send_times_s[:50_000]
        self._published(sp)
        self._stream_up.set()

    def _published(self, sp: Setpoint) -> None:
        self.sent.publish(sp)
        if self._on_sent is not None:
            self._on_sent(sp)

    async def _poses(self) -> None:
        async for s in self.link.vehicle_states():
            self._handle(self.machine.on_pose(s))

    async def _modes(self) -> None:
        async for m in self.link.mode_statuses():
            events = self.machine.on_mode(m)
            self._handle(events)
            if any(e.name in ("takeover", "disarmed") for e in events):
                # Replace the last guidance target at once (MAVSDK re-sends the latest one).
                await self._send(self._clock())

    async def _landed(self) -> None:
        async for s in self.link.landed_statuses():
            self._handle(self.machine.on_landed(s))

    async def _health(self) -> None:
        async for h in self.link.link_healths():
            self._handle(
                self.machine.on_link(
                    time_s=h.time_s, connected=h.connected, since_s=h.connected_since_s
                )
            )

    async def _ticks(self) -> None:
        period = 1.0 / self.config.setpoint_rate_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            await self._send(self._clock())
            next_t += period
            if self.config.setpoint_phase_lock:
                next_t += phase_correction_s(
                    next_slot_s=next_t, decided_s=self._decided_loop_s, period_s=period
                )
            delay = next_t - loop.time()
            if delay < -period:  # fell more than a period behind: re-phase, never burst
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(delay)

    async def run(self) -> None:
        """Stream until cancelled; the last act is an explicit hold-here target."""
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._poses(), name="streamer-poses")
                tg.create_task(self._modes(), name="streamer-modes")
                tg.create_task(self._health(), name="streamer-health")
                tg.create_task(self._landed(), name="streamer-landed")
                tg.create_task(self._ticks(), name="streamer-ticks")
                if self.config.engage == "auto":
                    tg.create_task(self._auto_engage(), name="streamer-auto-engage")
        finally:
            await self._final_hold()

    async def _final_hold(self) -> None:
        sp = self.machine.final_hold(time_s=self._clock())
        if sp is None:
            reason = "no pose" if self.machine.pose is None else "not wanted outside GUIDED flight"
            log.warning("final_hold_skipped", reason=reason, mode=self.machine.mode)
            return
        for _ in range(self.config.final_hold_count):
            try:
                await self.link.send_setpoint(sp)
            except (LinkError, OSError) as e:
                log.warning("final_hold_failed", error=str(e))
                return
            self.sent_counts["hold"] += 1
            self._published(sp)  # recorded like every other setpoint sent
        log.info(
            "final_hold_sent",
            north_m=sp.north_m,
            east_m=sp.east_m,
            down_m=sp.down_m,
            yaw_rad=sp.yaw_rad,
        )

    # -- auto policy (simulation) ----------------------------------------------------------

    async def _auto_engage(self) -> None:
        """Switch mode, arm, climb to the start altitude; or, if a step fails for good, give
        up: say why (``auto_engage_failed``, an engage event, logged as an error) and let the
        stream go on holding. The daemon keeps running; only the operator's switch engages
        after that. A vehicle armed, perhaps airborne, is not left to a failsafe because a
        request was refused."""
        self.auto_climbing = True
        try:
            await self._auto_engage_steps()
        except LinkError as e:
            self.auto_engage_failed = e
            self._handle(
                [
                    EngageEvent(
                        self._clock(),
                        "auto_engage_failed",
                        {
                            "step": e.origin,
                            "result": e.result,
                            "message": f"gave up: {e}; holding here (switch modes to fly "
                            "by hand, or stop ofpilot)",
                        },
                    )
                ]
            )
        finally:
            self.auto_climbing = False

    async def _retry(self, request: Callable[[], Awaitable[None]], *, deadline_s: float) -> None:
        """``request`` again each second while it fails (pre-flight checks not yet passed),
        until ``deadline_s`` on the clock; then its ``LinkError``."""
        while True:
            try:
                await request()
                return
            except LinkError as e:
                if self._clock() > deadline_s:
                    raise
                log.warning("auto_engage_retry", step=e.origin, result=e.result)
                await asyncio.sleep(1.0)

    async def _auto_engage_steps(self) -> None:
        cfg = self.config
        m = self.machine
        # Pose, a mode report and a link-health sample: the first health sample after our
        # subscription may come up to a second after the link came up, and mode reports
        # (CURRENT_MODE) sooner than that.
        while m.pose is None or not m.mode or not m.link_up:  # noqa: ASYNC110
            await asyncio.sleep(0.05)  # the machine is plain state, not awaitable
        # Setpoints must already be flowing before PX4 accepts OFFBOARD and arming.
        await asyncio.sleep(cfg.engage_min_stream_s + 0.2)
        link = self.link
        deadline = self._clock() + cfg.arm_timeout_s
        self._refusal = None  # only a refusal of this engage explains a wait for it
        await self._retry(lambda: self.set_mode(link.offboard_mode), deadline_s=deadline)
        await self._retry(link.arm, deadline_s=deadline)
        try:
            async with asyncio.timeout(AUTO_ENGAGE_WAIT_S):
                await self._engaged.wait()
        except TimeoutError:
            raise LinkError(
                "NOT_ENGAGED",
                "engage",
                f"not engaged {AUTO_ENGAGE_WAIT_S:g} s after arming: "
                + (self._refusal or "no engage_refused reason given"),
            ) from None
        if link.kind == "ardupilot":
            self.machine.set_quiet(True)  # ArduPilot flies its own takeoff
            try:
                await link.takeoff(altitude_m=cfg.start_altitude_m)
                await self._wait_altitude(cfg.start_altitude_m)
            finally:
                self.machine.set_quiet(False)
        else:
            o = self.machine.origin
            yaw = o.yaw_rad if o is not None else 0.0
            climb = Setpoint(self._clock(), 0.0, 0.0, -cfg.start_altitude_m, yaw)
            if cfg.setpoint_frame == "local" and o is not None:
                climb = Setpoint(
                    climb.time_s, o.north_m, o.east_m, o.down_m - cfg.start_altitude_m, yaw
                )
            self.write(climb)
            while True:
                await self._wait_altitude(cfg.start_altitude_m, timeout_s=1.0, fail=False)
                o2 = self.machine.origin
                p = self.machine.pose
                if (
                    o2 is not None
                    and p is not None
                    and o2.down_m - p.down_m > cfg.start_altitude_m - 0.15
                ):
                    break
                self.write(climb)  # keep the cell fresh during the climb
        log.info("auto_engage_done", altitude_m=cfg.start_altitude_m)

    async def _wait_altitude(
        self, altitude_m: float, *, timeout_s: float = 30.0, fail: bool = True
    ) -> None:
        t_end = self._clock() + timeout_s
        while self._clock() < t_end:
            o, p = self.machine.origin, self.machine.pose
            if o is not None and p is not None and o.down_m - p.down_m > altitude_m - 0.15:
                return
            await asyncio.sleep(0.05)
        if fail:
            raise LinkError("TIMEOUT", "takeoff", f"did not reach {altitude_m} m")


def period_stats_ms(times_s: list[float]) -> dict[str, float]:
    """p50 / p99 / max of the intervals between consecutive send times, ms."""
    import numpy as np

    if len(times_s) < 3:
        return {
            "n": float(len(times_s)),
            "p50_ms": math.nan,
            "p99_ms": math.nan,
            "max_ms": math.nan,
        }
    d = np.diff(np.asarray(times_s, dtype=np.float64)) * 1000.0
    return {
        "n": float(d.size),
        "p50_ms": float(np.percentile(d, 50)),
        "p99_ms": float(np.percentile(d, 99)),
        "max_ms": float(d.max()),
    }
