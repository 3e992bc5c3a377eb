"""The fake autopilot's sockets: a PX4-style UDP link and an ArduPilot-style TCP server, and a
socket-free loopback for lockstep drivers.

Each endpoint hands parsed MAVLink messages to the autopilot and sends it bytes; every peer
has its own pymavlink parser so interleaved streams never mix partial frames.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any

import structlog
from pymavlink.dialects.v20 import all as mavlink  # ardupilotmega + CURRENT_MODE (436)

from ofpilot.link.transport import DatagramReader

log = structlog.get_logger("ofpilot.fakeap")

OnMessage = Callable[[Any, "Endpoint"], None]


def _parser() -> Any:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


class Endpoint:
    """Base: ``deliver`` bytes in, ``send`` bytes out. ``bad_frames`` counts what failed."""

    name = "endpoint"

    def __init__(self, on_message: OnMessage) -> None:
        self._on_message = on_message
        self.bad_frames = 0
        self.enabled = True  # False while a link drop is injected
        # What this link streams: PX4 and ArduPilot set a message's interval per link (the
        # MAVLink instance SET_MESSAGE_INTERVAL came in on).
        self.intervals: dict[int, float] = {}
        """Message id -> interval, s."""
        self.defaults: dict[int, float] = {}
        """What the link streams unasked: SET_MESSAGE_INTERVAL's "default rate" (0)."""
        self.next_send: dict[int, float] = {}
        self.status_sent = 0
        """The commander's ``status_count`` this link last sent CURRENT_MODE for."""

    def _parse(self, parser: Any, data: bytes) -> None:
        if not self.enabled:
            return
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:
            self.bad_frames += 1
            return
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data | mavlink.MAVLink_unknown):
                self.bad_frames += 1
                continue
            try:
                self._on_message(m, self)
            except Exception as e:  # one odd message must not stop the autopilot
                self.bad_frames += 1
                log.warning("fake_message_failed", type=m.get_type(), error=str(e))

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    async def start(self) -> None:
        raise NotImplementedError

    async def close(self) -> None:
        raise NotImplementedError


class LoopbackEndpoint(Endpoint):
    """No socket: ``deliver`` hands bytes to the autopilot's parser, what it sends collects in
    ``outbox`` (take it with ``drain``). Drives the fake in lockstep, faster than real time,
    with the same MAVLink bytes a socket would carry."""

    def __init__(self, on_message: OnMessage, *, name: str = "loopback") -> None:
        super().__init__(on_message)
        self.name = name
        self.local = ("loopback", 0)
        self.outbox: list[bytes] = []
        self._parser = _parser()

    def deliver(self, data: bytes) -> None:
        self._parse(self._parser, data)

    def drain(self) -> bytes:
        data = b"".join(self.outbox)
        self.outbox.clear()
        return data

    def send(self, data: bytes) -> None:
        if self.enabled:
            self.outbox.append(data)

    async def start(self) -> None:
        pass

    async def close(self) -> None:
        pass


class UdpEndpoint(Endpoint):
    """Like PX4's mavlink UDP instance: binds ``local``, sends to ``remote`` and, once it hears
    a peer, answers that peer's address instead. Every datagram waiting is read at each
    wakeup, as PX4's receiver thread reads them as they come: one per event-loop step (as
    asyncio's datagram transport reads) let a busy machine queue setpoints in the kernel, and
    the fake fly them late."""

    def __init__(
        self, on_message: OnMessage, *, local: tuple[str, int], remote: tuple[str, int], name: str
    ) -> None:
        super().__init__(on_message)
        self.local = local
        self.remote = remote
        self.name = name
        self._reader: DatagramReader | None = None
        self._parser = _parser()

    async def start(self) -> None:
        self._reader = DatagramReader.bound(*self.local, self._datagram)
        host, port = self._reader.sock.getsockname()[:2]
        self.local = (str(host), int(port))

    def _datagram(self, data: bytes, addr: tuple[str, int], _age_s: float) -> None:
        if not self.enabled:
            return
        self.remote = addr
        self._parse(self._parser, data)

    def send(self, data: bytes) -> None:
        if self._reader is None or not self.enabled:
            return
        with contextlib.suppress(OSError):
            # A full send buffer, or nobody listening at the remote port yet: PX4 keeps
            # sending too.
            self._reader.sock.sendto(data, self.remote)

    async def close(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()


class TcpServerEndpoint(Endpoint):
    """Like ArduPilot SITL's SERIAL0: a TCP server; every client sees every message."""

    def __init__(self, on_message: OnMessage, *, local: tuple[str, int], name: str) -> None:
        super().__init__(on_message)
        self.local = local
        self.name = name
        self._server: asyncio.Server | None = None
        self._writers: set[asyncio.StreamWriter] = set()

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._client, self.local[0], self.local[1])
        self.local = self._server.sockets[0].getsockname()[:2]

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        parser = _parser()
        self._writers.add(writer)
        try:
            while data := await reader.read(65536):
                self._parse(parser, data)
        except OSError:
            pass
        finally:
            self._writers.discard(writer)
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()

    def send(self, data: bytes) -> None:
        if not self.enabled:
            return
        for w in list(self._writers):
            if not w.is_closing():
                w.write(data)

    async def close(self) -> None:
        for w in list(self._writers):
            w.close()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
