"""What every pose source gives the relay, and the one that the configuration names."""

from __future__ import annotations

import asyncio
import math
from collections import Counter, deque
from collections.abc import AsyncIterator, Callable
from typing import TYPE_CHECKING, Protocol

from ofpilot.errors import OfpilotError
from ofpilot.link.timesync import RemoteClock
from ofpilot.messages import ExternalPose
from ofpilot.pose.config import PoseConfig, PoseFrame
from ofpilot.pose.frames import Quat, to_ned

if TYPE_CHECKING:
    from ofpilot.pose.autopilot_truth import TruthLink

Clock = Callable[[], float]


class PoseError(OfpilotError):
    """The pose source cannot work at all (its port taken, its library missing): the
    daemon's flight ends (final hold, exit 1)."""


class PoseSource(Protocol):
    """Poses as they arrive, already in the autopilot's frame and stamped on the daemon's
    clock. Input that is no pose is dropped and counted in ``rejected`` by reason."""

    name: str
    rejected: Counter[str]

    def poses(self) -> AsyncIterator[ExternalPose]: ...


class Mailbox:
    """The few newest poses between a receiving callback and the relay: never a growing
    backlog (a stalled consumer loses the oldest, counted in ``dropped``)."""

    def __init__(self, depth: int = 8) -> None:
        self._items: deque[ExternalPose] = deque(maxlen=depth)
        self._ready = asyncio.Event()
        self.dropped = 0

    def put(self, pose: ExternalPose) -> None:
        if len(self._items) == self._items.maxlen:
            self.dropped += 1
        self._items.append(pose)
        self._ready.set()

    async def get_all(self) -> list[ExternalPose]:
        """Wait for at least one pose; return every pose waiting, oldest first."""
        while not self._items:
            self._ready.clear()
            await self._ready.wait()
        out = list(self._items)
        self._items.clear()
        return out


class Stamper:
    """A source reading -> ``ExternalPose``: the frame turned into the autopilot's, the
    sender's stamp mapped onto the daemon's clock from the least-delayed readings
    (``RemoteClock``: never later than arrival), or the arrival time without a stamp."""

    def __init__(self, *, frame: PoseFrame) -> None:
        self.frame = frame
        self._sender_clock = RemoteClock()

    def pose(
        self,
        *,
        x_m: float,
        y_m: float,
        z_m: float,
        q: Quat,
        received_s: float,
        source_time_s: float = math.nan,
    ) -> ExternalPose:
        (n, e, d), (w, qx, qy, qz) = to_ned(x_m=x_m, y_m=y_m, z_m=z_m, q=q, frame=self.frame)
        t = (
            self._sender_clock.to_local(source_time_s, received_s=received_s)
            if math.isfinite(source_time_s)
            else received_s
        )
        return ExternalPose(t, received_s, n, e, d, w, qx, qy, qz, source_time_s)


def make_source(config: PoseConfig, *, clock: Clock, link: TruthLink | None = None) -> PoseSource:
    """The source ``config`` names (``ValueError`` for ``none``); ``autopilot-truth`` reads
    the ground truth that ``link`` publishes."""
    if config.source == "autopilot-truth":
        from ofpilot.pose.autopilot_truth import AutopilotTruthSource

        if link is None:
            raise ValueError("pose.source 'autopilot-truth' needs the link")
        return AutopilotTruthSource(link)
    if config.source == "udp-json":
        from ofpilot.pose.udp_json import UdpJsonSource

        return UdpJsonSource(config.udp, frame=config.frame, clock=clock)
    if config.source == "motioncapture":
        from ofpilot.pose.mocap import MotionCaptureSource

        assert config.motioncapture is not None  # PoseConfig checks it
        return MotionCaptureSource(config.motioncapture, frame=config.frame, clock=clock)
    raise ValueError("pose.source is 'none': there is no pose source")
