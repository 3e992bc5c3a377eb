"""The pose relay: external poses from the source to the autopilot's estimator.

One task in the daemon's tree (its own small task group: receive, send, and for ArduPilot
the EKF origin). Each pose goes out once, as it arrives, at most ``rate_hz`` a second on
average (``PoseGate``: a faster source is thinned, never delayed), stamped with its capture
time on the autopilot's clock (the link maps it), and is logged as sent (``/pose/relayed``).

Faults: no fresh pose for ``stale_s`` -> ``pose.stale`` (logged, an MCAP event) and the
``on_fault`` callback, which the daemon wires to the engage machine: it disengages and holds
here; ``pose.fresh`` when poses are back, the hold staying until the operator engages again
(the estimate may have jumped). Input that is no pose is dropped, counted and reported
(``pose.rejected``, at most once a second); it never stops the relay.

ArduPilot without GPS needs an EKF origin: SET_GPS_GLOBAL_ORIGIN every ``origin_resend_s``
until GLOBAL_POSITION_INT shows a position (one sent before EKF3 has started is lost), and
again if the autopilot comes back without one (a reboot). PX4 is sent it only with
``source = "autopilot-truth"``, which needs it: the truth maps onto the local frame of the
autopilot's origin, which PX4 without GPS has only when given one (PX4 v1.16 then takes the
vision height as the altitude: the origin's altitude must be the ground's, README
"Motion-capture pose").
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections import Counter, deque
from collections.abc import Callable
from typing import Any, Protocol

import structlog

from ofpilot.link.types import AutopilotLink, LinkError
from ofpilot.messages import ExternalPose, PoseMessage, RelayedPose
from ofpilot.pose.config import PoseConfig
from ofpilot.pose.gate import GateEvent, PoseGate
from ofpilot.pose.source import PoseError, PoseSource, make_source

log = structlog.get_logger("ofpilot.pose")

Clock = Callable[[], float]
FaultCallback = Callable[[bool, float, dict[str, Any]], None]
"""``(active, time_s, detail)``: the staleness fault began (True) or ended (False)."""

REPORT_PERIOD_S = 1.0
"""Rejected input and unsent poses are reported at most this often."""
_POLL_S = 0.2


class PoseRecorder(Protocol):
    def relayed_pose(self, pose: RelayedPose) -> None: ...
    def event(self, t_s: float, name: str, **fields: Any) -> None: ...


def resolve_message(config: PoseConfig, kind: str) -> PoseMessage:
    """The message to relay as with this autopilot kind (``auto``: ODOMETRY for PX4,
    VISION_POSITION_ESTIMATE for ArduPilot); ``PoseError`` for ODOMETRY to ArduPilot, which
    fuses ODOMETRY's velocity as well and would get none."""
    if config.message == "auto":
        return "ODOMETRY" if kind == "px4" else "VISION_POSITION_ESTIMATE"
    if config.message == "odometry":
        if kind == "ardupilot":
            raise PoseError(
                "pose.message: ArduPilot fuses ODOMETRY's velocity as well and the relay "
                "sends none: use 'vision_position_estimate' (or 'auto')"
            )
        return "ODOMETRY"
    return "VISION_POSITION_ESTIMATE"


def relayed(
    pose: ExternalPose, *, sent_s: float, message: PoseMessage, stamp_us: int
) -> RelayedPose:
    """The log's record of ``pose`` as sent at ``sent_s`` with stamp ``stamp_us``."""
    roll, pitch, yaw = pose.euler_rad()
    return RelayedPose(
        time_s=pose.time_s,
        received_s=pose.received_s,
        sent_s=sent_s,
        message=message,
        stamp_us=stamp_us,
        north_m=pose.north_m,
        east_m=pose.east_m,
        down_m=pose.down_m,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        q_w=pose.q_w,
        q_x=pose.q_x,
        q_y=pose.q_y,
        q_z=pose.q_z,
    )


class PoseRelay:
    """Relays ``config``'s pose source to ``link``; ``run`` until cancelled.

    Parameters
    ----------
    config
        The ``[pose]`` section (source, rate, staleness, origin).
    link
        The connected autopilot link.
    clock
        The daemon's monotonic clock, s (the one the link stamps telemetry with).
    recorder
        Where relayed poses and the relay's events go (None: nowhere).
    on_fault
        Called when the staleness fault begins and ends.
    source
        The pose source (default: the one ``config`` names).
    """

    def __init__(
        self,
        config: PoseConfig,
        *,
        link: AutopilotLink,
        clock: Clock,
        recorder: PoseRecorder | None = None,
        on_fault: FaultCallback | None = None,
        source: PoseSource | None = None,
    ) -> None:
        self.config = config
        self.link = link
        self._clock = clock
        self.recorder = recorder
        self.on_fault = on_fault
        self.source = source if source is not None else make_source(config, clock=clock, link=link)
        self._misfit: PoseError | None = None
        self.message: PoseMessage = "ODOMETRY"
        try:
            self.message = resolve_message(config, link.kind)
        except PoseError as e:
            self._misfit = e  # raised by run(): a fault of the flight, not of construction
        self.gate = PoseGate(rate_hz=config.rate_hz, stale_s=config.stale_s, start_s=clock())
        self.sent = 0
        self.not_sent = 0
        self.origin_sends = 0
        self.north_aligned = config.source == "autopilot-truth"
        """The poses' frame is true NED (a simulator's ground truth), not the positioning
        system's own heading."""
        self.send_times_s: deque[float] = deque(maxlen=10_000)
        self.latencies_s: deque[float] = deque(maxlen=10_000)
        """Capture to hand-over to the link, s, of the recent poses sent."""
        self.faults = 0
        self._wake = asyncio.Event()
        self._reported: Counter[str] = Counter()
        self._last_report_s = -math.inf
        self._not_sent_logged_s = -math.inf

    @property
    def stale(self) -> bool:
        return self.gate.stale

    def rejected(self) -> Counter[str]:
        """Every input dropped so far, by reason: the source's own reasons, ``out_of_order``
        (no newer than the newest pose) and ``backlog`` (the source's mailbox overflowed)."""
        c = Counter(self.source.rejected)
        if self.gate.out_of_order:
            c["out_of_order"] = self.gate.out_of_order
        dropped = int(getattr(self.source, "dropped", 0))
        if dropped:
            c["backlog"] = dropped
        return c

    async def run(self) -> None:
        if self._misfit is not None:
            raise self._misfit
        self.gate = PoseGate(
            rate_hz=self.config.rate_hz, stale_s=self.config.stale_s, start_s=self._clock()
        )
        log.info(
            "pose_relay_started",
            source=self.source.name,
            message=self.message,
            rate_hz=self.config.rate_hz,
            stale_s=self.config.stale_s,
            autopilot=self.link.kind,
        )
        self._event(
            self._clock(), "pose.relay_started", source=self.source.name, message=self.message
        )
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._receive(), name="pose-receive")
                tg.create_task(self._send_loop(), name="pose-send")
                if self.link.kind == "ardupilot" or self.north_aligned:
                    tg.create_task(self._origin(), name="pose-origin")
        finally:
            log.info(
                "pose_relay_stopped",
                sent=self.sent,
                not_sent=self.not_sent,
                rejected=dict(self.rejected()),
                skipped=self.gate.skipped,
                faults=self.faults,
            )

    # -- tasks ---------------------------------------------------------------------------

    async def _receive(self) -> None:
        async for pose in self.source.poses():
            if self.gate.offer(pose):
                self._wake.set()

    async def _send_loop(self) -> None:
        while True:
            now = self._clock()
            for e in self.gate.check(now):
                self._staleness(e)
            pose = self.gate.take(now)
            if pose is not None:
                await self._send(pose, now)
            self._report(now)
            # Cleared before the wait is computed: a pose offered while the send above awaited
            # is in the gate, and next_check_s counts it.
            self._wake.clear()
            wait = min(self.gate.next_check_s(self._clock()) - self._clock(), _POLL_S)
            if wait > 0:
                # asyncio.timeout, not wait_for: on 3.11 wait_for swallows a cancellation
                # that lands as the awaited event fires (it is set at the source's rate).
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(wait):
                        await self._wake.wait()

    async def _send(self, pose: ExternalPose, now: float) -> None:
        try:
            stamp_us = await self.link.send_external_pose(
                pose, message=self.message, north_aligned=self.north_aligned
            )
        except (LinkError, ValueError) as e:
            self.not_sent += 1
            if now - self._not_sent_logged_s >= REPORT_PERIOD_S:  # can flood: rate-limited
                self._not_sent_logged_s = now
                log.warning("pose_not_sent", error=str(e), count=self.not_sent)
            return
        self.sent += 1
        self.send_times_s.append(now)
        self.latencies_s.append(now - pose.time_s)
        if self.recorder is not None:
            self.recorder.relayed_pose(
                relayed(pose, sent_s=now, message=self.message, stamp_us=stamp_us)
            )

    async def _origin(self) -> None:
        """ArduPilot, and PX4 on a simulator's truth: SET_GPS_GLOBAL_ORIGIN until
        GLOBAL_POSITION_INT (or GPS_GLOBAL_ORIGIN) shows a position, and again whenever the
        autopilot has none (a reboot loses it)."""
        origin = self.config.origin
        if origin is None:
            raise PoseError(
                "pose.origin_latitude_deg / origin_longitude_deg: ArduPilot needs an EKF "
                "origin to fly on external pose"
            )
        lat, lon, alt = origin
        while True:
            sends = 0
            while not self.link.global_position_known:
                try:
                    await self.link.send_global_origin(
                        latitude_deg=lat, longitude_deg=lon, altitude_m=alt
                    )
                except LinkError as e:
                    log.warning("origin_not_sent", error=str(e))
                else:
                    sends += 1
                    self.origin_sends += 1
                    if sends == 1 or sends % 10 == 0:
                        log.info("origin_sent", latitude_deg=lat, longitude_deg=lon, sends=sends)
                        self._event(
                            self._clock(),
                            "pose.origin_sent",
                            sends=sends,
                            latitude_deg=lat,
                            longitude_deg=lon,
                            altitude_m=alt,
                        )
                await self._sleep_unless(
                    lambda: self.link.global_position_known, self.config.origin_resend_s
                )
            log.info("origin_set", sends=sends)
            self._event(self._clock(), "pose.origin_set", sends=sends)
            while self.link.global_position_known:  # noqa: ASYNC110 (link state is plain)
                await asyncio.sleep(_POLL_S)

    async def _sleep_unless(self, done: Callable[[], bool], duration_s: float) -> None:
        end = self._clock() + duration_s
        while not done():
            left = end - self._clock()
            if left <= 0:
                return
            await asyncio.sleep(min(left, _POLL_S))

    # -- reporting -----------------------------------------------------------------------

    def _event(self, t_s: float, name: str, **fields: Any) -> None:
        if self.recorder is not None:
            self.recorder.event(t_s, name, **fields)

    def _staleness(self, e: GateEvent) -> None:
        if e.name == "stale":
            self.faults += 1
            log.warning("pose_stale", **e.detail)
            self._event(e.time_s, "pose.stale", **e.detail)
            if self.on_fault is not None:
                self.on_fault(True, e.time_s, dict(e.detail))
        else:
            log.info("pose_fresh", **e.detail)
            self._event(e.time_s, "pose.fresh", **e.detail)
            if self.on_fault is not None:
                self.on_fault(False, e.time_s, dict(e.detail))

    def _report(self, now: float) -> None:
        """Input dropped since the last report, by reason (at most once a second)."""
        if now - self._last_report_s < REPORT_PERIOD_S:
            return
        total = self.rejected()
        new = total - self._reported
        if not new:
            return
        self._reported = total
        self._last_report_s = now
        log.warning("pose_rejected", new=dict(new), total=sum(total.values()))
        self._event(now, "pose.rejected", **{k: int(v) for k, v in new.items()})
