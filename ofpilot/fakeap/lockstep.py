"""The fake autopilot in lockstep: no sockets, no asyncio, its clock advanced by the caller.

The companion's messages go in as MAVLink bytes and everything the fake sends comes back parsed,
each with the (virtual) time it left, so a scripted flight runs faster than real time through the
same encode / parse path a socket would::

    fake = LockstepFake(FakeAutopilotConfig(seed=3))
    fake.send(fake.companion.set_position_target_local_ned_encode(...))
    fake.advance_to(5.0)
    modes = [m.custom_mode for t, m in fake.received if m.get_type() == "HEARTBEAT"]
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import all as mavlink

from ofpilot.fakeap.autopilot import FakeAutopilot, FakeAutopilotConfig
from ofpilot.fakeap.endpoints import LoopbackEndpoint

__all__ = ["LockstepFake"]


class LockstepFake:
    """A ``FakeAutopilot`` on a ``LoopbackEndpoint`` whose clock is ``now_s`` (from 0).

    ``companion`` encodes as the scripted companion would (sysid 1, component 191 by default);
    ``received`` holds ``(time_s, message)`` of everything the fake sent."""

    def __init__(
        self,
        config: FakeAutopilotConfig | None = None,
        *,
        src_system: int = 1,
        src_component: int = 191,
    ) -> None:
        self.now_s = 0.0
        self.ap = FakeAutopilot(config, clock=lambda: self.now_s)  # so ap.now_s == now_s
        self.endpoint = LoopbackEndpoint(self.ap.on_message, name="offboard")
        self.ap.attach(self.endpoint)
        self.companion = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.received: list[tuple[float, Any]] = []
        self.dt_s = 1.0 / self.ap.config.physics_rate_hz

    def send(self, msg: Any) -> None:
        """Deliver one companion message now (it is handled before the next tick)."""
        self.endpoint.deliver(msg.pack(self.companion))
        self._collect()

    def advance_to(self, t_s: float) -> None:
        """Tick the fake at its physics rate until ``now_s`` reaches ``t_s``."""
        while self.now_s + self.dt_s <= t_s + 1e-9:
            self.now_s += self.dt_s
            self.ap.tick(self.dt_s)
            self._collect()

    def _collect(self) -> None:
        data = self.endpoint.drain()
        if data:
            for m in self._parser.parse_buffer(data) or []:
                self.received.append((self.now_s, m))

    def of_type(self, name: str) -> list[tuple[float, Any]]:
        return [(t, m) for t, m in self.received if m.get_type() == name]
