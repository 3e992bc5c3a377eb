"""Byte transports on asyncio: UDP (listen or send), TCP (client with reconnect), serial.

They move bytes only; MAVLink framing is pymavlink's job (``ofpilot.link.mavlink_backend``).
While bytes are delivered, ``Transport.sender`` names where they came from (the UDP sender's
``host:port``, a ``tcpin`` client's; None on a link with one fixed peer). The backend keeps a
``SourceLatch``: the first address a heartbeat from the autopilot came from is the autopilot's
for the life of the link, frames claiming its system id from anywhere else are spoofed, and
the transport is told once which sender to answer (``adopt_sender``, naming it as ``sender``
did: the backend may parse the bytes after the delivery), never again.

Each delivery also says how long ago the bytes arrived (``Transport.arrival_age_s``). On UDP
(Linux) the kernel stamps every datagram as it arrives (``SO_TIMESTAMPNS``), so a datagram
that waited in the socket while the process was starved of CPU is known to be as old as it
is: the backend dates its messages from their arrival, not from when the loop got to them.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import math
import socket
import struct
import sys
import termios
import time
from collections.abc import Callable
from typing import Any

import structlog

from ofpilot.link.config import Endpoint
from ofpilot.logs import RepeatLimiter

log = structlog.get_logger("ofpilot.link.transport")

OnBytes = Callable[[bytes], None]


def _unread_bytes(sock: Any) -> int:
    """Bytes the kernel holds for ``sock`` that no read has taken yet (FIONREAD: on a UDP
    socket the size of the next datagram); 0 when it cannot tell."""
    if sock is None:
        return 0
    try:
        return int(struct.unpack("i", fcntl.ioctl(sock.fileno(), termios.FIONREAD, b"\0" * 4))[0])
    except (OSError, ValueError):  # closed meanwhile
        return 0


class SourceLatch:
    """Which address speaks for the autopilot (pure; one per link).

    ``latch`` names the address of the first heartbeat from the autopilot (its system id);
    from then on ``accepts`` is False for a frame claiming that system id from any other
    address -- a spoof (or a second vehicle misconfigured with the same id) -- and counts it
    in ``spoofed``. Frames of other system ids are the caller's to judge. Never re-latched:
    an autopilot that really moves to another address needs a new link.
    """

    def __init__(self) -> None:
        self.latched = False
        self.address: str | None = None
        self.system_id: int | None = None
        self.spoofed = 0

    def latch(self, address: str | None, system_id: int) -> bool:
        """Latch ``address`` for ``system_id`` unless already latched; True if it latched."""
        if self.latched:
            return False
        self.latched, self.address, self.system_id = True, address, system_id
        return True

    def accepts(self, address: str | None, system_id: int) -> bool:
        if not self.latched or system_id != self.system_id or address == self.address:
            return True
        self.spoofed += 1
        return False


class Transport:
    """A byte pipe to one autopilot. ``send`` never blocks; received bytes go to ``on_bytes``,
    with ``sender`` naming their origin and ``arrival_age_s`` their age during the call."""

    def __init__(self, endpoint: Endpoint, on_bytes: OnBytes) -> None:
        self.endpoint = endpoint
        self._on_bytes = on_bytes
        self.sender: str | None = None
        """Where the bytes being delivered come from (None: the link's one fixed peer)."""
        self.arrival_age_s = 0.0
        """How long before this delivery the bytes being delivered reached the machine, s (0:
        not known, i.e. just now)."""

    def _deliver(self, data: bytes, sender: str | None = None, age_s: float = 0.0) -> None:
        self.sender, self.arrival_age_s = sender, age_s
        try:
            self._on_bytes(data)
        finally:
            self.sender, self.arrival_age_s = None, 0.0

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def input_waiting(self) -> bool:
        """Whether bytes have reached this transport that it has not delivered yet (in the
        kernel's receive buffer: after an event-loop stall, or behind a burst)."""
        return False

    def adopt_sender(self, sender: str | None) -> None:
        """Called once bytes from ``sender`` (as ``sender`` named it while they were
        delivered) proved to come from the autopilot (the first valid heartbeat from it):
        reply to that sender from now on. Only ``udpin`` and ``tcpin`` have a peer to learn,
        once: a later call for another sender is ignored."""

    async def start(self) -> None:
        raise NotImplementedError

    async def close(self) -> None:
        raise NotImplementedError


UDP_READ_LIMIT = 256
"""The most datagrams one wakeup takes off a UDP socket (``read_waiting_datagrams``)."""


def udp_socket_bound(host: str, port: int) -> socket.socket:
    """A non-blocking IPv4 UDP socket bound to ``host:port`` (port 0: any free one)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setblocking(False)
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    return sock


SO_TIMESTAMPNS = 35
"""Linux's socket option (and control-message type) for the kernel's arrival stamp of each
datagram: the kernel's old ``struct timespec``, two C longs, on the real-time clock
(``asm-generic/socket.h``: x86, ARM, RISC-V alike; Python's ``socket`` does not name it)."""
_TIMESPEC = struct.Struct("@ll")
_ANCILLARY_BYTES = socket.CMSG_SPACE(_TIMESPEC.size)


def stamp_arrivals(sock: socket.socket) -> bool:
    """Ask the kernel to stamp each datagram ``sock`` receives with its arrival; False where
    it cannot (not Linux), and the arrivals then count as read."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


def arrival_age_s(
    ancillary: list[tuple[int, int, bytes]], now_s: float, *, max_age_s: float = math.inf
) -> float:
    """How long before ``now_s`` (real-time clock, s) a datagram arrived, by the kernel's stamp
    in ``ancillary`` (``recvmsg``'s control messages), within [0, ``max_age_s``]; 0 without a
    stamp. ``max_age_s`` is how long the socket has held datagrams (since a read last found
    it empty, on the monotonic clock): a real-time clock that stepped between the arrival and
    the read (an NTP or GPS time fix) cannot date a datagram before that."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return min(max(now_s - (sec + nsec * 1e-9), 0.0), max_age_s)
    return 0.0


def read_waiting_datagrams(
    sock: socket.socket,
    on_datagram: Callable[[bytes, tuple[str, int], float], None],
    *,
    max_age_s: float = math.inf,
) -> bool:
    """Hand ``on_datagram`` every datagram ``sock`` holds now (at most ``UDP_READ_LIMIT``), with
    its sender and how long ago it arrived (``arrival_age_s`` within ``max_age_s``; 0 on a
    socket not stamped). True if it read the socket empty.

    Reading one datagram per event-loop step (as asyncio's datagram transport does), behind a
    burst (a flood of garbage; a backlog after the process was starved of CPU) the rest wait in
    the kernel's receive buffer, one more per step however long a step takes on a busy
    machine, and once that buffer is full the kernel drops whatever comes next: the
    autopilot's telemetry with the garbage. This takes all that waits at once (``on_datagram``
    runs for each in this call: keep it short)."""
    for _ in range(UDP_READ_LIMIT):
        try:
            data, ancillary, _flags, addr = sock.recvmsg(65536, _ANCILLARY_BYTES)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError as e:  # an ICMP error on the socket, or it closed meanwhile
            log.debug("udp_error", error=str(e))
            return False
        age = arrival_age_s(ancillary, time.time(), max_age_s=max_age_s) if ancillary else 0.0
        on_datagram(data, (str(addr[0]), int(addr[1])), age)
    return False


class ArrivalStamps:
    """Arrival times on ``clock`` from the ages deliveries carry (``arrival_age_s``), never
    before the last one handed out: two clocks read apart (the kernel's real-time stamp, the
    loop's monotonic clock) can disagree by a thread switch, and stamps run forward as the
    datagrams came."""

    def __init__(self, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._last_s = -math.inf

    def __call__(self, age_s: float) -> float:
        self._last_s = max(self._clock() - age_s, self._last_s)
        return self._last_s


class DatagramReader:
    """Watches a bound UDP socket on the running loop (``add_reader``) and hands every
    datagram that waits to ``on_datagram(data, (host, port), age_s)`` at each wakeup, its age
    by the kernel's arrival stamp (``stamp_arrivals``; asyncio's datagram transport drops it),
    bounded by how long the socket has held datagrams. ``close`` closes the socket."""

    @classmethod
    def bound(
        cls,
        host: str,
        port: int,
        on_datagram: Callable[[bytes, tuple[str, int], float], None],
    ) -> DatagramReader:
        """A reader of a new socket bound to ``host:port`` (``OSError`` if it cannot bind)."""
        sock = udp_socket_bound(host, port)
        try:
            return cls(sock, on_datagram)
        except BaseException:
            sock.close()
            raise

    def __init__(
        self, sock: socket.socket, on_datagram: Callable[[bytes, tuple[str, int], float], None]
    ) -> None:
        self.sock = sock
        self.stamped = stamp_arrivals(sock)
        """Whether the kernel stamps the datagrams' arrivals."""
        self._on_datagram = on_datagram
        self._drained_at = time.monotonic()
        """When a read last found the socket empty: no datagram waiting is older."""
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(sock.fileno(), self._readable)
        self._open = True

    def _readable(self) -> None:
        if not self._open:
            return
        held_s = time.monotonic() - self._drained_at
        if read_waiting_datagrams(self.sock, self._deliver, max_age_s=held_s):
            self._drained_at = time.monotonic()

    def _deliver(self, data: bytes, addr: tuple[str, int], age_s: float) -> None:
        if self._open:  # not closed by a callback meanwhile
            self._on_datagram(data, addr, age_s)

    def close(self) -> None:
        if self._open:
            self._open = False
            self._loop.remove_reader(self.sock.fileno())
            self.sock.close()


SEND_DROPS_LOG_PERIOD_S = 1.0
"""Datagrams not sent (the send buffer full) are said at most this often."""


CLOSE_LINGER_S = 0.3
"""A TCP link's close: how long to wait for the last writes to drain, and then to keep the
connection up for the peer to act on them (s)."""


async def _ipv4_address(host: str, port: int) -> tuple[str, int]:
    """``host:port`` as the numeric IPv4 address a UDP socket sends to (``socket.gaierror``,
    an ``OSError``, when it does not resolve)."""
    infos = await asyncio.get_running_loop().getaddrinfo(
        host, port, family=socket.AF_INET, type=socket.SOCK_DGRAM
    )
    address = infos[0][4]
    return str(address[0]), int(address[1])


class UdpTransport(Transport):
    """``udpin``: bind and answer the autopilot once ``adopt_sender`` names it -- once: a
    datagram from anyone else, even a valid heartbeat claiming the autopilot's system id,
    never redirects our setpoints. ``udpout``: send to a fixed address. Read by a
    ``DatagramReader``: each delivery with its arrival's age."""

    def __init__(self, endpoint: Endpoint, on_bytes: OnBytes) -> None:
        super().__init__(endpoint, on_bytes)
        self._reader: DatagramReader | None = None
        self._peer: tuple[str, int] | None = None
        self.sends_dropped = 0
        """Datagrams not sent: the socket's send buffer was full (logged, ``udp_send_dropped``)."""
        self._drops_log = RepeatLimiter(period_s=SEND_DROPS_LOG_PERIOD_S)

    @property
    def stamped(self) -> bool:
        """Whether the kernel stamps the datagrams' arrivals (``arrival_age_s``)."""
        return self._reader is not None and self._reader.stamped

    @property
    def _sock(self) -> socket.socket | None:
        return self._reader.sock if self._reader is not None else None

    async def start(self) -> None:
        ep = self.endpoint
        host, port = (ep.host, ep.port) if ep.kind == "udpin" else ("0.0.0.0", 0)
        if ep.kind != "udpin":
            # Resolved once: a host name given to every sendto is looked up on every send (a
            # read of /etc/hosts at 70 setpoints and poses a second), and one that does not
            # resolve would fail each send, quietly, instead of the connect, loudly.
            self._peer = await _ipv4_address(ep.host, ep.port)
        self._reader = DatagramReader.bound(host, port, self._datagram)

    @property
    def local_port(self) -> int:
        assert self._sock is not None
        return int(self._sock.getsockname()[1])

    def _datagram(self, data: bytes, addr: tuple[str, int], age_s: float) -> None:
        self._deliver(data, f"{addr[0]}:{addr[1]}", age_s)

    def adopt_sender(self, sender: str | None) -> None:
        if self.endpoint.kind != "udpin" or sender is None:
            return
        host, _, port = sender.rpartition(":")
        addr = (host, int(port))
        if addr == self._peer:
            return
        if self._peer is not None:
            log.warning("udp_peer_kept", peer=f"{self._peer[0]}:{self._peer[1]}", ignored=sender)
            return
        log.info("udp_peer", address=sender)
        self._peer = addr

    def send(self, data: bytes) -> None:
        if self._sock is None or self._peer is None:
            return  # udpin with no peer heard yet: nobody to send to
        try:
            self._sock.sendto(data, self._peer)
        except (BlockingIOError, InterruptedError):
            self.sends_dropped += 1
            if self._drops_log.admit("send buffer full", now_s=time.monotonic()) is not None:
                log.warning(
                    "udp_send_dropped", dropped=self.sends_dropped, reason="send buffer full"
                )
        except OSError as e:  # ICMP port unreachable while the peer is down: a link drop
            log.debug("udp_error", error=str(e))

    def input_waiting(self) -> bool:
        return _unread_bytes(self._sock) > 0

    async def close(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()


class TcpClientTransport(Transport):
    """Connects to ``host:port`` and reconnects (every ``retry_s``) when the stream drops."""

    def __init__(self, endpoint: Endpoint, on_bytes: OnBytes, *, retry_s: float = 0.5) -> None:
        super().__init__(endpoint, on_bytes)
        self._retry_s = retry_s
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None
        self._connected = asyncio.Event()

    async def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name="tcp-client")
        # The first connection must work (a clear error, not a silent retry loop).
        waiter = asyncio.create_task(self._connected.wait(), name="tcp-connected")
        try:
            done, _ = await asyncio.wait(
                [waiter, self._task], timeout=5.0, return_when=asyncio.FIRST_COMPLETED
            )
        finally:
            waiter.cancel()
        if self._task in done:
            self._task.result()
        if not self._connected.is_set():
            await self.close()
            raise ConnectionError(f"could not connect to {self.endpoint}")

    async def _run(self) -> None:
        ep = self.endpoint
        first = True
        while True:
            try:
                reader, writer = await asyncio.open_connection(ep.host, ep.port)
            except OSError as e:
                if first:
                    raise ConnectionError(f"could not connect to {ep}: {e}") from e
                await asyncio.sleep(self._retry_s)
                continue
            first = False
            self._writer = writer
            self._connected.set()
            log.info("tcp_connected", endpoint=str(ep))
            try:
                while data := await reader.read(65536):
                    self._deliver(data)
            except OSError as e:
                log.warning("tcp_read_failed", error=str(e))
            finally:
                self._writer = None
                writer.close()
                with contextlib.suppress(OSError):
                    await writer.wait_closed()
            log.warning("tcp_disconnected", endpoint=str(ep))
            await asyncio.sleep(self._retry_s)

    def send(self, data: bytes) -> None:
        w = self._writer
        if w is None or w.is_closing():
            return
        w.write(data)

    def input_waiting(self) -> bool:
        w = self._writer
        return w is not None and _unread_bytes(w.get_extra_info("socket")) > 0

    async def close(self) -> None:
        w = self._writer
        if w is not None and not w.is_closing():
            # The last writes (a final hold) must be acted on before the connection ends:
            # flush them and keep the connection (and our reading) up for a moment. Closing at
            # once resets the connection (telemetry unread in our receive buffer), and a FIN
            # right behind the data lets ArduCopter's SITL drop the unread bytes with the
            # connection: either way it kept flying to its last guidance target.
            with contextlib.suppress(OSError, TimeoutError, RuntimeError):
                async with asyncio.timeout(CLOSE_LINGER_S):
                    await w.drain()
                await asyncio.sleep(CLOSE_LINGER_S)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await self._task
            self._task = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None


class TcpServerTransport(Transport):
    """``tcpin``: accept clients on ``host:port``; send to every connected client until
    ``adopt_sender`` names the autopilot's, then to that one only (an autopilot that
    reconnects comes from a new port: that needs a new link)."""

    def __init__(self, endpoint: Endpoint, on_bytes: OnBytes) -> None:
        super().__init__(endpoint, on_bytes)
        self._server: asyncio.Server | None = None
        self._writers: dict[str, asyncio.StreamWriter] = {}  # by the name ``sender`` gives
        self._adopted: asyncio.StreamWriter | None = None

    async def start(self) -> None:
        self._server = await asyncio.start_server(
            self._client, self.endpoint.host, self.endpoint.port
        )

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        name = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else str(peer)
        self._writers[name] = writer
        try:
            while data := await reader.read(65536):
                self._deliver(data, name)
        except OSError:
            pass
        finally:
            if self._writers.get(name) is writer:
                del self._writers[name]
            writer.close()

    def adopt_sender(self, sender: str | None) -> None:
        if self._adopted is None and sender is not None and sender in self._writers:
            self._adopted = self._writers[sender]

    def send(self, data: bytes) -> None:
        targets = list(self._writers.values()) if self._adopted is None else [self._adopted]
        for w in targets:
            if not w.is_closing():
                w.write(data)

    def input_waiting(self) -> bool:
        return any(_unread_bytes(w.get_extra_info("socket")) > 0 for w in self._writers.values())

    async def close(self) -> None:
        for w in list(self._writers.values()):
            w.close()
        if self._server is not None:
            self._server.close()
            self._server = None


class SerialTransport(Transport):
    """A serial port (pyserial) read through the event loop's reader callback.

    An unplugged port (a read error, or readable with no data: EOF) is closed at once and
    reopened with backoff (``retry_s`` doubling up to ``max_retry_s``), so it neither spins
    the CPU nor floods the log; ``read_errors`` counts the losses.
    """

    def __init__(
        self,
        endpoint: Endpoint,
        on_bytes: OnBytes,
        *,
        retry_s: float = 0.5,
        max_retry_s: float = 5.0,
    ) -> None:
        super().__init__(endpoint, on_bytes)
        self._port: Any = None
        self._retry_s = retry_s
        self._max_retry_s = max_retry_s
        self._reopen: asyncio.Task[None] | None = None
        self.read_errors = 0

    @property
    def connected(self) -> bool:
        return self._port is not None

    def _open(self) -> None:
        import serial  # type: ignore[import-untyped]  # pyserial, only for serial links

        try:
            self._port = serial.Serial(
                self.endpoint.device, self.endpoint.baud, timeout=0, write_timeout=0
            )
        except (serial.SerialException, OSError) as e:
            raise ConnectionError(f"could not open {self.endpoint}: {e}") from e
        asyncio.get_running_loop().add_reader(self._port.fileno(), self._readable)

    async def start(self) -> None:
        self._open()

    def _readable(self) -> None:
        try:
            data = self._port.read(self._port.in_waiting or 1)
        except OSError as e:  # pyserial's SerialException is an OSError
            self._lost(str(e))
            return
        if not data:  # readable yet nothing to read: the device went away
            self._lost("end of file")
            return
        self._deliver(bytes(data))

    def _lost(self, reason: str) -> None:
        self.read_errors += 1
        log.warning("serial_lost", endpoint=str(self.endpoint), error=reason)
        self._drop_port()
        if self._reopen is None or self._reopen.done():
            self._reopen = asyncio.get_running_loop().create_task(
                self._reopen_loop(), name="serial-reopen"
            )

    def _drop_port(self) -> None:
        port, self._port = self._port, None
        if port is None:
            return
        with contextlib.suppress(OSError, ValueError):
            asyncio.get_running_loop().remove_reader(port.fileno())
        with contextlib.suppress(OSError):
            port.close()

    async def _reopen_loop(self) -> None:
        delay = self._retry_s
        while self._port is None:
            await asyncio.sleep(delay)
            try:
                self._open()
            except ConnectionError as e:
                log.debug("serial_reopen_failed", error=str(e), retry_s=delay)
                delay = min(2.0 * delay, self._max_retry_s)
                continue
            log.info("serial_reopened", endpoint=str(self.endpoint))

    def input_waiting(self) -> bool:
        try:
            return self._port is not None and int(self._port.in_waiting) > 0
        except OSError:  # unplugged: the reader callback says so
            return False

    def send(self, data: bytes) -> None:
        if self._port is None:
            return
        try:
            self._port.write(data)
        except Exception as e:  # pyserial's write timeout when the buffer is full
            log.warning("serial_write_dropped", error=str(e), size=len(data))

    async def close(self) -> None:
        if self._reopen is not None:
            self._reopen.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reopen
            self._reopen = None
        self._drop_port()


def make_transport(endpoint: Endpoint, on_bytes: OnBytes) -> Transport:
    """The transport for ``endpoint`` (not started)."""
    if endpoint.kind in ("udpin", "udpout"):
        return UdpTransport(endpoint, on_bytes)
    if endpoint.kind == "tcpout":
        return TcpClientTransport(endpoint, on_bytes)
    if endpoint.kind == "tcpin":
        return TcpServerTransport(endpoint, on_bytes)
    return SerialTransport(endpoint, on_bytes)
