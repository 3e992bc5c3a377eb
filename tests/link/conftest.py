"""Helpers for link tests: free ports, a fake autopilot per personality, and an operator that
switches modes over its own MAVLink connection (as a ground station would)."""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ofpilot.fakeap.autopilot import FakeAutopilot, FakeAutopilotConfig
from ofpilot.link.config import LinkConfig, parse_url
from ofpilot.link.modes import PX4_MODES, copter_custom_mode
from ofpilot.link.transport import make_transport


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def wait_until(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not cond():
        if loop.time() > end:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.02)


class Operator:
    """A ground station on its own MAVLink connection to the fake."""

    def __init__(self, url: str, personality: str) -> None:
        self.personality = personality
        self._mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self._mav.robust_parsing = True
        self.acks: list[tuple[int, int]] = []
        self.messages: list[tuple[float, Any]] = []
        self._transport = make_transport(parse_url(url), self._on_bytes)

    def _on_bytes(self, data: bytes) -> None:
        for m in self._mav.parse_buffer(data) or []:
            self.messages.append((asyncio.get_running_loop().time(), m))
            if m.get_type() == "COMMAND_ACK":
                self.acks.append((m.command, m.result))

    def of_type(self, name: str, since: float = 0.0) -> list[Any]:
        return [m for t, m in self.messages if t >= since and m.get_type() == name]

    def send(self, msg: Any) -> None:
        self._send(msg)

    @property
    def mav(self) -> Any:
        return self._mav

    async def __aenter__(self) -> Operator:
        await self._transport.start()
        self.heartbeat()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self._transport.close()

    def heartbeat(self) -> None:
        self._send(
            self._mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        )

    def _send(self, msg: Any) -> None:
        self._transport.send(msg.pack(self._mav))

    async def command(self, command: int, *params: float, timeout_s: float = 2.0) -> int:
        self.heartbeat()
        p = [*params, *([0.0] * (7 - len(params)))]
        n = len(self.acks)
        self._send(self._mav.command_long_encode(1, 1, command, 0, *p))
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout_s
        while loop.time() < end:
            for cmd, result in self.acks[n:]:
                if cmd == command:
                    return result
            await asyncio.sleep(0.01)
        raise AssertionError(f"no COMMAND_ACK for {command}")

    async def set_mode(self, mode: str) -> int:
        if self.personality == "px4":
            main, sub = PX4_MODES[mode]
            return await self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, main, sub)
        return await self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, copter_custom_mode(mode))

    async def arm(self) -> int:
        return await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    async def takeoff(self, altitude_m: float) -> int:
        return await self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, altitude_m)


class Rig:
    """A running fake autopilot plus the link config and operator URL that reach it."""

    def __init__(self, ap: FakeAutopilot, link_url: str, operator_url: str) -> None:
        self.ap = ap
        self.link_url = link_url
        self.operator_url = operator_url

    def link_config(self, **kw: Any) -> LinkConfig:
        base: dict[str, Any] = {
            "url": self.link_url,
            "autopilot": self.ap.personality,
            "connect_timeout_s": 5.0,
        }
        base.update(kw)
        return LinkConfig(**base)

    def operator(self) -> Operator:
        return Operator(self.operator_url, self.ap.personality)


async def start_rig(personality: str, **cfg: Any) -> tuple[FakeAutopilot, Rig]:
    if personality == "px4":
        link_port = free_udp_port()
        gcs_port = free_udp_port()
        ap = FakeAutopilot(
            FakeAutopilotConfig(
                personality="px4",
                offboard_local=("127.0.0.1", 0),
                offboard_remote=("127.0.0.1", link_port),
                gcs_local=("127.0.0.1", 0),
                gcs_remote=("127.0.0.1", gcs_port),
                **cfg,
            )
        )
        await ap.__aenter__()
        gcs_local = ap.addresses["gcs"]
        return ap, Rig(ap, f"udpin://127.0.0.1:{link_port}", f"udpout://127.0.0.1:{gcs_local[1]}")
    ap = FakeAutopilot(
        FakeAutopilotConfig(personality="ardupilot", tcp_local=("127.0.0.1", 0), **cfg)
    )
    await ap.__aenter__()
    port = ap.addresses["serial0"][1]
    return ap, Rig(ap, f"tcp://127.0.0.1:{port}", f"tcp://127.0.0.1:{port}")


@pytest.fixture
async def px4_rig() -> AsyncIterator[Rig]:
    ap, rig = await start_rig("px4")
    try:
        yield rig
    finally:
        await ap.__aexit__(None, None, None)


@pytest.fixture
async def ardupilot_rig() -> AsyncIterator[Rig]:
    ap, rig = await start_rig("ardupilot")
    try:
        yield rig
    finally:
        await ap.__aexit__(None, None, None)


FAST_VEHICLE = {
    "mpc_xy_p": 2.0,
    "mc_yaw_p": 4.0,
    "mpc_yawrauto_max_rad_s": math.radians(150),
}


class Flight:
    """A link, its streamer and an operator, with the vehicle airborne and engaged."""

    def __init__(self, rig: Rig, link: Any, streamer: Any, op: Operator) -> None:
        self.rig = rig
        self.ap = rig.ap
        self.link = link
        self.st = streamer
        self.op = op
        self.events: list[Any] = []
        self.sent: list[Any] = []

    def event_names(self) -> list[str]:
        return [e.name for e in self.events]


@contextlib.asynccontextmanager
async def flying(rig: Rig, cfg: LinkConfig, *, engage: bool = True) -> AsyncIterator[Flight]:
    from ofpilot.link import SetpointStreamer, open_link

    rig.ap.params["MIS_TAKEOFF_ALT"] = (1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    async with open_link(cfg) as link, rig.operator() as op:
        st = SetpointStreamer(link, cfg)
        f = Flight(rig, link, st, op)

        async def collect_events() -> None:
            async for e in st.subscribe_events():
                f.events.append(e)

        async def collect_sent() -> None:
            async for s in st.sent.subscribe():
                f.sent.append(s)

        tasks = [asyncio.create_task(c) for c in (st.run(), collect_events(), collect_sent())]
        try:
            # An engage is a mode change this process sees: let it see the mode before it.
            await wait_until(lambda: st.machine.mode is not None, 3.0, "first heartbeat")
            if engage:
                if rig.ap.personality == "px4":
                    assert await op.arm() == mavlink.MAV_RESULT_ACCEPTED
                    assert await op.takeoff(1.0) == mavlink.MAV_RESULT_ACCEPTED
                    await wait_until(lambda: rig.ap.mode == "AUTO.LOITER", 6.0, "takeoff")
                    # PX4 engages only on a switch made in the air (a lift-off never engages).
                    await wait_until(lambda: st.machine.landed == "in_air", 2.0, "in air seen")
                    await wait_until(
                        lambda: st.machine._established(st._clock()) is None, 3.0, "stream"
                    )
                    assert await op.set_mode("OFFBOARD") == mavlink.MAV_RESULT_ACCEPTED
                else:
                    assert await op.set_mode("GUIDED") == mavlink.MAV_RESULT_ACCEPTED
                    assert await op.arm() == mavlink.MAV_RESULT_ACCEPTED
                    assert await op.takeoff(1.0) == mavlink.MAV_RESULT_ACCEPTED
                await asyncio.wait_for(st.wait_engaged(), 8.0)
            yield f
        finally:
            for t in tasks:
                t.cancel()
            results = await asyncio.gather(*tasks, return_exceptions=True)
            f.run_result = results[0]  # type: ignore[attr-defined]


def udp_socket() -> socket.socket:
    """A non-blocking UDP socket on a free loopback port (a second sender, a listener)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def received_messages(sock: socket.socket) -> list[Any]:
    """Every MAVLink message waiting on ``sock``, parsed (CURRENT_MODE included)."""
    from pymavlink.dialects.v20 import all as dialect

    mav = dialect.MAVLink(None)
    mav.robust_parsing = True
    out: list[Any] = []
    while True:
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            return out
        out += mav.parse_buffer(data) or []
