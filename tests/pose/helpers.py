"""A motion-capture stand-in for the relay tests: a UDP JSON sender on its own clock."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import time
from dataclasses import dataclass, field
from typing import Any

from ofpilot.messages import RelayedPose


@dataclass
class Collected:
    """What the relay handed the recorder."""

    poses: list[RelayedPose] = field(default_factory=list)
    events: list[tuple[float, str, dict[str, Any]]] = field(default_factory=list)

    def relayed_pose(self, pose: RelayedPose) -> None:
        self.poses.append(pose)

    def event(self, t_s: float, name: str, **fields: Any) -> None:
        self.events.append((t_s, name, fields))

    def named(self, name: str) -> list[dict[str, Any]]:
        return [f for _, n, f in self.events if n == name]


def enu_pose(t: float) -> dict[str, float]:
    """The stand-in's trajectory, ENU/FLU: x swinging +-0.5 m about 1 m, y 2 m, 1.5 m up,
    facing +x (east) -- in NED: north 2, east 0.5..1.5, down -1.5, yaw +90 deg."""
    return {
        "x": 1.0 + 0.5 * math.sin(2.0 * math.pi * 0.5 * t),
        "y": 2.0,
        "z": 1.5,
        "qw": 1.0,
        "qx": 0.0,
        "qy": 0.0,
        "qz": 0.0,
    }


class Sender:
    """Sends ``enu_pose`` datagrams at ``rate_hz`` to ``port``, stamped ``t`` with the wall
    clock (another epoch than the daemon's monotonic clock: the relay learns the offset)."""

    def __init__(self, port: int, *, rate_hz: float = 80.0) -> None:
        self.port = port
        self.rate_hz = rate_hz
        self.sent = 0
        self.paused = False
        self.extra: list[bytes] = []
        """Datagrams to send between poses (bad input), one per pose period, in turn."""
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._t0 = time.time()

    def send_raw(self, data: bytes) -> None:
        self._sock.sendto(data, ("127.0.0.1", self.port))

    def send_one(self) -> None:
        t = time.time()
        self.send_raw(json.dumps({"t": t, **enu_pose(t - self._t0)}).encode())
        self.sent += 1

    async def run(self) -> None:
        i = 0
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        try:
            while True:
                if not self.paused:
                    self.send_one()
                    if self.extra:
                        self.send_raw(self.extra[i % len(self.extra)])
                        i += 1
                next_t += period
                await asyncio.sleep(max(0.0, next_t - time.monotonic()))
        finally:
            self._sock.close()
