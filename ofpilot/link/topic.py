"""Fan-out of telemetry to any number of async-iterator subscribers."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING, Generic, TypeVar

if TYPE_CHECKING:
    from ofpilot.link.types import LandedStatus, LinkHealth, ModeStatus
    from ofpilot.messages import VehicleState

T = TypeVar("T")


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

    async def subscribe(self) -> AsyncIterator[T]:
        """Items published from now on, until the topic closes."""
        q: asyncio.Queue[object] = asyncio.Queue(maxsize=self.depth)
        if self._closed:
            return
        self._queues.add(q)
        try:
            while True:
                item = await q.get()
                if item is self._END:
                    return
                yield item  # type: ignore[misc]
        finally:
            self._queues.discard(q)


class TelemetryTopics:
    """The four telemetry streams every backend publishes, and the subscriptions the
    ``AutopilotLink`` protocol promises on them (a base class of both backends)."""

    def __init__(self) -> None:
        self._states: Topic[VehicleState] = Topic("vehicle_state")
        self._modes: Topic[ModeStatus] = Topic("mode")
        self._landed: Topic[LandedStatus] = Topic("landed")
        self._health: Topic[LinkHealth] = Topic("link_health")

    def vehicle_states(self) -> AsyncIterator[VehicleState]:
        return self._states.subscribe()

    def mode_statuses(self) -> AsyncIterator[ModeStatus]:
        return self._modes.subscribe()

    def landed_statuses(self) -> AsyncIterator[LandedStatus]:
        return self._landed.subscribe()

    def link_healths(self) -> AsyncIterator[LinkHealth]:
        return self._health.subscribe()

    def _close_topics(self) -> None:
        """End every subscription (the backend is closing)."""
        for topic in (self._states, self._modes, self._landed, self._health):
            topic.close()
