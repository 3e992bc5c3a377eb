"""Frames from the autopilot that failed to parse are shown where the link is: the status
line, the exit line, and the log (``link.bad_frames`` events, which ``log info`` counts)."""

from __future__ import annotations

import math
from collections.abc import AsyncIterator
from dataclasses import replace
from typing import Any

from ofpilot.config import OfpilotConfig
from ofpilot.daemon.status import format_status
from ofpilot.daemon.supervisor import Daemon
from ofpilot.link.types import LinkHealth
from tests.daemon.helpers import OfflineLink
from tests.daemon.test_status import BASE


class _Recorder:
    def __init__(self) -> None:
        self.events: list[tuple[float, str, dict[str, Any]]] = []

    def event(self, t_s: float, name: str, **fields: Any) -> None:
        self.events.append((t_s, name, fields))


class _Link(OfflineLink):
    def __init__(self, healths: list[LinkHealth]) -> None:
        self.healths = healths

    async def link_healths(self) -> AsyncIterator[LinkHealth]:
        for h in self.healths:
            yield h


def test_the_status_line_says_the_bad_frames() -> None:
    assert "link ok (12 bad frames), pose 21 ms" in format_status(replace(BASE, bad_frames=12))
    assert "bad frames" not in format_status(BASE)


async def test_bad_frames_are_recorded_as_events_at_most_every_few_seconds() -> None:
    totals = [0, 0, 300, 310, 310, 310, 310, 310, 400, 400]  # a report a second
    healths = [LinkHealth(float(t), True, 0.2, 0.0, n) for t, n in enumerate(totals)]
    rec = _Recorder()
    d = Daemon(OfpilotConfig(), camera=None, link=_Link(healths), recorder=rec, clock=lambda: 9.0)  # type: ignore[arg-type]
    await d._link_health()
    said = [(t, f["count"], f["total"]) for t, name, f in rec.events if name == "link.bad_frames"]
    # The first burst at once; what came after within 5 s of it, 5 s later; the last 90
    # within 5 s of that are in the totals (status, exit line).
    assert said == [(2.0, 300, 300), (7.0, 10, 310)]
    status = d.status(9.0, flow_hz=0.0)
    assert status.bad_frames == 400
    assert not math.isnan(status.heartbeat_age_s)
