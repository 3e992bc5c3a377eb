"""What the relay sends when, and when the pose input is stale (pure: time is an argument).

Each pose is relayed once, when it arrives, at most ``rate_hz`` times a second on average: a
token bucket (``rate_hz`` tokens a second, room for ``BURST``) lets a pose go at once while
there is a token, and a pose that finds none is skipped, never held back -- a held pose would
go out a source period old just as a fresher one arrives. A source at the rate itself,
arriving with jitter, is relayed whole; a faster one is thinned to the rate; the autopilot
never gets a backlog or a pose twice.
The input is stale when the newest pose was captured more than ``stale_s`` ago -- or, before
the first one, ``stale_s`` after the gate started -- and fresh again with the next pose
captured within ``stale_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ofpilot.messages import ExternalPose

BURST = 2.0
"""Tokens the bucket holds: one period of jitter slack (after a late pose the next may follow
it closely, the average staying at the rate)."""


@dataclass(frozen=True, slots=True)
class GateEvent:
    """``stale`` (no fresh pose: a fault) or ``fresh`` (poses are back), with details."""

    time_s: float
    name: str
    detail: dict[str, float | str] = field(default_factory=dict)


class PoseGate:
    """Latest-pose cell with the relay's rate cap and the staleness rule."""

    def __init__(self, *, rate_hz: float, stale_s: float, start_s: float) -> None:
        if not (rate_hz > 0 and stale_s > 0 and math.isfinite(start_s)):
            raise ValueError("rate_hz and stale_s must be positive, start_s finite")
        self.period_s = 1.0 / rate_hz
        self.stale_s = stale_s
        self.start_s = start_s
        self.rate_hz = rate_hz
        self.latest: ExternalPose | None = None
        self.stale = False
        self.stale_since_s: float | None = None
        self._last_sent: ExternalPose | None = None
        self._last_seen: ExternalPose | None = None
        self._tokens = 1.0
        self._tokens_s = start_s
        self.out_of_order = 0
        """Poses dropped for being no newer than the newest one (a sender's clock stepping
        back, or a datagram overtaken)."""
        self.skipped = 0
        """Poses not relayed: they found no token (the source is faster than the rate)."""

    def offer(self, pose: ExternalPose) -> bool:
        """A pose from the source; False (dropped) if it is not newer than the newest."""
        cur = self.latest
        if cur is not None and pose.time_s <= cur.time_s:
            self.out_of_order += 1
            return False
        if cur is not None and cur is not self._last_seen:
            self.skipped += 1  # replaced before the sender looked at it
        self.latest = pose
        return True

    def _age_s(self, now_s: float) -> float:
        p = self.latest
        return now_s - (p.time_s if p is not None else self.start_s)

    def check(self, now_s: float) -> list[GateEvent]:
        """The staleness transitions at ``now_s`` (at most one event)."""
        age = self._age_s(now_s)
        if not self.stale and age > self.stale_s:
            self.stale = True
            self.stale_since_s = now_s
            detail: dict[str, float | str] = {"age_s": age, "stale_s": self.stale_s}
            if self.latest is None:
                detail["reason"] = "no pose received yet"
            return [GateEvent(now_s, "stale", detail)]
        if self.stale and age <= self.stale_s:
            since = self.stale_since_s if self.stale_since_s is not None else now_s
            self.stale = False
            self.stale_since_s = None
            return [GateEvent(now_s, "fresh", {"stale_for_s": now_s - since, "age_s": age})]
        return []

    def _refill(self, now_s: float) -> None:
        if now_s > self._tokens_s:
            self._tokens = min(BURST, self._tokens + (now_s - self._tokens_s) * self.rate_hz)
            self._tokens_s = now_s

    def take(self, now_s: float) -> ExternalPose | None:
        """The pose to send at ``now_s`` (None: nothing new, or not yet its turn)."""
        p = self.latest
        if p is None or p is self._last_seen:
            return None
        self._last_seen = p
        self._refill(now_s)
        if self._tokens < 1.0:
            self.skipped += 1
            return None
        self._tokens -= 1.0
        self._last_sent = p
        return p

    def next_check_s(self, now_s: float) -> float:
        """When something may change with no new pose: the moment the input turns stale."""
        if self.stale:
            return math.inf
        p = self.latest
        base = p.time_s if p is not None else self.start_s
        return max(base + self.stale_s + 1e-6, now_s)
