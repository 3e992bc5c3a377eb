"""Fan-out of telemetry to any number of async-iterator subscribers."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Coroutine
from types import TracebackType
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import structlog

from ofpilot.velocity import PositionVelocity

if TYPE_CHECKING:
    from ofpilot.link.types import LandedStatus, LinkHealth, ModeStatus
    from ofpilot.messages import Attitude, Setpoint, VehicleState

log = structlog.get_logger("ofpilot.link")

T = TypeVar("T")

BAD_FRAMES_LOG_PERIOD_S = 5.0
"""Frames that fail to parse are said in one ``bad_frames`` line when their burst ends, and
during a longer one at most once per this long, s (garbage on the wire comes by the
thousand)."""


class Topic(Generic[T]):
    """Each subscriber gets its own bounded queue; when a slow one falls ``depth`` behind, its
    oldest items are dropped (and counted): telemetry is worth its latest value, never a
    growing backlog. ``close`` ends every subscription."""

    _END: object = object()

    def __init__(self, name: str, *, depth: int = 64) -> None:
        self.name = name
        self.depth = depth
        self.latest: T | None = None
        self.dropped = 0
        self._queues: set[asyncio.Queue[object]] = set()
        self._closed = False
        self._failure: BaseException | None = None

    def publish(self, item: T) -> None:
        self.latest = item
        for q in self._queues:
            if q.full():
                q.get_nowait()
                self.dropped += 1
            q.put_nowait(item)

    def close(self) -> None:
        self._closed = True
        for q in self._queues:
            if q.full():
                q.get_nowait()
            q.put_nowait(self._END)

    def fail(self, error: BaseException) -> None:
        """End every subscription, now and later, by raising ``error`` in it: the source
        of the items has died (a subscriber waiting for more would wait forever)."""
        if self._failure is None:
            self._failure = error
        self.close()

    async def subscribe(self) -> AsyncIterator[T]:
        """Items published from now on, until the topic closes (or ``fail``s: its error)."""
        q: asyncio.Queue[object] = asyncio.Queue(maxsize=self.depth)
        if self._closed:
            if self._failure is not None:
                raise self._failure
            return
        self._queues.add(q)
        try:
            while True:
                item = await q.get()
                if item is self._END:
                    if self._failure is not None:
                        raise self._failure
                    return
                yield item  # type: ignore[misc]
        finally:
            self._queues.discard(q)


class TelemetryTopics:
    """The telemetry streams every backend publishes, the subscriptions the ``AutopilotLink``
    protocol promises on them, and the backend's own tasks with their teardown (a base class
    of both backends)."""

    def __init__(self) -> None:
        self._link_connected = False
        self._link_since_s = math.nan
        self._health_published_s = -math.inf
        self._states: Topic[VehicleState] = Topic("vehicle_state")
        self._modes: Topic[ModeStatus] = Topic("mode")
        self._landed: Topic[LandedStatus] = Topic("landed")
        self._health: Topic[LinkHealth] = Topic("link_health")
        self._attitudes: Topic[Attitude] = Topic("attitude", depth=256)
        self._truths: Topic[VehicleState] = Topic("ground_truth", depth=128)
        self._velocity: PositionVelocity | None = None
        self._velocity_source = "autopilot"
        self._bad_frames_seen = 0
        self._bad_frames_logged = 0
        self._bad_frames_logged_s = -math.inf
        self._bad_burst_since_s: float | None = None
        self._tasks: list[asyncio.Task[None]] = []

    @property
    def kind(self) -> str:
        """The autopilot's family (``px4`` / ``ardupilot``); each backend says."""
        raise NotImplementedError

    @property
    def input_pending(self) -> bool:
        """Whether telemetry has reached the link that it has not parsed yet (a backend that
        cannot tell says False)."""
        return False

    def _use_position_velocity(self, source: str, window_s: float) -> None:
        """With ``source == "position"`` (or ``"auto"`` on PX4) publish states whose velocity
        is their positions' slope (``link.velocity_source``)."""
        self._velocity = PositionVelocity(window_s) if source in ("position", "auto") else None
        self._velocity_source = source

    def _publish_state(self, state: VehicleState) -> None:
        v = self._velocity
        if v is not None and (self._velocity_source == "position" or self.kind == "px4"):
            state = v.update(state)  # "auto" takes the positions' velocity on PX4 only
        self._states.publish(state)

    def vehicle_states(self) -> AsyncIterator[VehicleState]:
        return self._states.subscribe()

    def attitudes(self) -> AsyncIterator[Attitude]:
        return self._attitudes.subscribe()

    def ground_truths(self) -> AsyncIterator[VehicleState]:
        return self._truths.subscribe()

    def mode_statuses(self) -> AsyncIterator[ModeStatus]:
        return self._modes.subscribe()

    def landed_statuses(self) -> AsyncIterator[LandedStatus]:
        return self._landed.subscribe()

    def link_healths(self) -> AsyncIterator[LinkHealth]:
        return self._health.subscribe()

    def _health_sample(
        self, now: float, *, connected: bool, heartbeat_age_s: float, bad_frames: int
    ) -> LinkHealth:
        """A ``LinkHealth`` at ``now``; a connected spell's start is remembered across samples."""
        from ofpilot.link.types import LinkHealth

        self._note_bad_frames(now, bad_frames)
        if connected and not self._link_connected:
            self._link_since_s = now
        since = self._link_since_s if connected else math.nan
        return LinkHealth(now, connected, heartbeat_age_s, since, bad_frames)

    def _note_bad_frames(self, now: float, total: int) -> None:
        """Say the frames that failed to parse, ``total`` of them so far at ``now``: one
        ``bad_frames`` line with the count once a burst is over (no new ones since the last
        call), and at most one per ``BAD_FRAMES_LOG_PERIOD_S`` while it lasts."""
        growing = total > self._bad_frames_seen
        self._bad_frames_seen = total
        if growing:
            if self._bad_burst_since_s is None:
                self._bad_burst_since_s = now
            since = max(self._bad_burst_since_s, self._bad_frames_logged_s)
            if now - since < BAD_FRAMES_LOG_PERIOD_S:
                return
        elif total <= self._bad_frames_logged:
            return
        log.warning("bad_frames", count=total - self._bad_frames_logged, total=total)
        self._bad_frames_logged, self._bad_frames_logged_s = total, now
        self._bad_burst_since_s = now if growing else None

    def _publish_health(self, h: LinkHealth) -> bool:
        """Publish ``h`` when the link comes up or goes down, else at most once a second;
        True when connectedness changed."""
        changed = h.connected != self._link_connected
        if changed:
            age = h.heartbeat_age_s if math.isfinite(h.heartbeat_age_s) else None
            if h.connected:
                log.info("link_up", heartbeat_age_s=age)  # news, not a problem
            else:
                log.warning("link_lost", heartbeat_age_s=age)
        if changed or h.time_s - self._health_published_s >= 1.0:
            self._link_connected = h.connected
            self._health.publish(h)
            self._health_published_s = h.time_s
        return changed

    def _topics(self) -> tuple[Topic[Any], ...]:
        """Every topic the backend publishes on."""
        return (
            self._states,
            self._attitudes,
            self._truths,
            self._modes,
            self._landed,
            self._health,
        )

    def _close_topics(self) -> None:
        """End every subscription (the backend is closing)."""
        for topic in self._topics():
            topic.close()

    def _spawn(self, coro: Coroutine[Any, Any, None], *, name: str) -> asyncio.Task[None]:
        """One of the backend's own tasks (heartbeats out, link health, stream requests).
        They run beside the daemon's task tree, not in it, so a crash in one is made seen:
        it fails every subscription with a ``LinkError`` naming the task, and the daemon's
        stages reading them end the flight in order (final hold, exit 1). A link whose
        heartbeats or health stopped silently would fly on, unwatched."""
        task = asyncio.create_task(coro, name=name)
        task.add_done_callback(self._background_done)
        self._tasks = [t for t in self._tasks if not t.done()]
        self._tasks.append(task)
        return task

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self._shutdown()

    async def _shutdown(self) -> None:
        """Cancel the backend's own tasks and wait them out, then end every subscription;
        a backend extends it to let go of its connection."""
        tasks, self._tasks = self._tasks, []
        for t in tasks:
            t.cancel()
        # A task that crashed has said so (``_spawn``): the link closes all the same.
        await asyncio.gather(*tasks, return_exceptions=True)
        self._close_topics()

    def _background_done(self, task: asyncio.Task[None]) -> None:
        if task.cancelled():
            return
        exc = task.exception()
        if exc is None:
            return
        from ofpilot.link.types import LinkError

        log.error("link_task_failed", task=task.get_name(), error=repr(exc))
        error = LinkError("TASK_FAILED", task.get_name(), f"{type(exc).__name__}: {exc}")
        for topic in self._topics():
            topic.fail(error)


def check_setpoint_finite(setpoint: Setpoint) -> None:
    """``ValueError`` unless every coordinate and the yaw of ``setpoint`` are finite."""
    values = (setpoint.north_m, setpoint.east_m, setpoint.down_m, setpoint.yaw_rad)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"setpoint must be finite, got {setpoint!r}")
