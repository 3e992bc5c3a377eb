"""Transports on real sockets and a pseudo-terminal: a udpin link answers only the autopilot,
the TCP client leaves no task behind, an unplugged serial port is closed and reopened."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import socket
import struct
import sys
import time
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ofpilot.link import LinkConfig
from ofpilot.link.config import parse_url
from ofpilot.link.mavlink_backend import MavlinkLink
from ofpilot.link.transport import (
    SO_TIMESTAMPNS,
    SerialTransport,
    TcpClientTransport,
    UdpTransport,
    arrival_age_s,
)
from ofpilot.link.types import LinkError
from ofpilot.messages import Setpoint

from .conftest import free_udp_port, received_messages, udp_socket, wait_until


async def test_a_udp_burst_is_taken_off_the_socket_at_once_and_said_waiting_until() -> None:
    # Read one datagram per loop step (as asyncio does), behind a burst the rest waited in the
    # kernel, whose buffer overflowed and dropped the telemetry that came next. All that waits is
    # taken at the first wakeup, and until then the transport says bytes are waiting.
    port = free_udp_port()
    got: list[bytes] = []
    udp = UdpTransport(parse_url(f"udpin://127.0.0.1:{port}"), got.append)
    await udp.start()
    try:
        with contextlib.closing(udp_socket()) as sender:
            assert not udp.input_waiting()
            for k in range(50):  # in the kernel's buffer at once (loopback), nothing read yet
                sender.sendto(bytes([k]) * 1000, ("127.0.0.1", port))
            assert udp.input_waiting()
            await asyncio.sleep(0)  # this step resumes us before the loop reads the socket,
            await asyncio.sleep(0)  # the next one reads all that waits, in one callback
            assert [d[0] for d in got] == list(range(50))
            assert not udp.input_waiting()
    finally:
        await udp.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="kernel stamps: Linux only")
async def test_a_datagram_that_waited_in_the_kernel_is_delivered_with_its_age() -> None:
    # A process starved of CPU reads its socket late; the kernel stamped each datagram as it
    # came, and the transport says how long ago that was: what the link dates its messages by.
    port = free_udp_port()
    got: list[tuple[bytes, float, float]] = []  # (data, its age, read at)
    udp: UdpTransport

    def on_bytes(data: bytes) -> None:
        got.append((data, udp.arrival_age_s, time.monotonic()))

    udp = UdpTransport(parse_url(f"udpin://127.0.0.1:{port}"), on_bytes)
    await udp.start()
    try:
        if not udp.stamped:
            pytest.skip("this kernel does not stamp datagrams (SO_TIMESTAMPNS refused)")
        with contextlib.closing(udp_socket()) as sender:
            sent_old = time.monotonic()
            sender.sendto(b"old", ("127.0.0.1", port))
            time.sleep(0.3)  # noqa: ASYNC251 -- the stall under test: nothing reads
            sent_new = time.monotonic()
            sender.sendto(b"new", ("127.0.0.1", port))
            await wait_until(lambda: len(got) == 2, 2.0, "both datagrams")
        (old, old_age, old_read), (new, new_age, new_read) = got
        assert (old, new) == (b"old", b"new")
        # As old as it waited, however late the loop got to it (a busy machine): from before
        # the stall to the read, within the clocks' resolution.
        assert 0.3 <= old_age <= old_read - sent_old + 0.01
        assert 0.0 <= new_age <= new_read - sent_new + 0.01
        assert new_age < old_age - 0.25
        assert udp.arrival_age_s == 0.0, "an age only while its bytes are delivered"
    finally:
        await udp.close()


def test_an_arrival_stamp_is_bounded_by_how_long_the_socket_held_datagrams() -> None:
    def stamp(t_s: float) -> list[tuple[int, int, bytes]]:
        sec = math.floor(t_s)
        return [
            (socket.SOL_SOCKET, SO_TIMESTAMPNS, struct.pack("@ll", sec, round((t_s - sec) * 1e9)))
        ]

    assert arrival_age_s(stamp(1000.0), 1000.25) == pytest.approx(0.25, abs=1e-6)
    # The real-time clock stepped on by an hour between the arrival and the read (a time fix):
    # the datagram is no older than the socket has held datagrams.
    assert arrival_age_s(stamp(1000.0), 4600.0, max_age_s=0.4) == 0.4
    assert arrival_age_s(stamp(1000.0), 999.0) == 0.0  # stepped back
    assert arrival_age_s([], 1000.0) == 0.0


async def test_udpin_answers_the_autopilot_and_no_other_sender() -> None:
    port = free_udp_port()
    cfg = LinkConfig(url=f"udpin://127.0.0.1:{port}", autopilot="px4", connect_timeout_s=3.0)
    ap_mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs_mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    with contextlib.closing(udp_socket()) as ap, contextlib.closing(udp_socket()) as other:
        link = MavlinkLink(cfg)

        def autopilot_heartbeat() -> None:
            hb = ap_mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 393216, 4
            )
            ap.sendto(hb.pack(ap_mav), ("127.0.0.1", port))

        async def beat() -> None:
            while True:
                autopilot_heartbeat()
                await asyncio.sleep(0.1)

        beater = asyncio.create_task(beat())
        try:
            async with link:
                sp = Setpoint(0.0, 1.0, 2.0, -3.0, 0.5)
                await link.send_setpoint(sp)
                await asyncio.sleep(0.1)
                assert any(
                    m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in received_messages(ap)
                )
                # Another sender: garbage, then a valid heartbeat that is not the autopilot's.
                beater.cancel()
                other.sendto(os.urandom(300), ("127.0.0.1", port))
                gcs_hb = gcs_mav.heartbeat_encode(
                    mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                )
                other.sendto(gcs_hb.pack(gcs_mav), ("127.0.0.1", port))
                await asyncio.sleep(0.1)
                await link.send_setpoint(sp)
                await asyncio.sleep(0.1)
                assert received_messages(other) == []  # nothing redirected to the other sender
                assert any(
                    m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in received_messages(ap)
                )
        finally:
            beater.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await beater


def _pending_event_waits() -> list[asyncio.Task[object]]:
    return [
        t
        for t in asyncio.all_tasks()
        if not t.done() and getattr(t.get_coro(), "__qualname__", "") == "Event.wait"
    ]


async def test_tcp_client_start_leaves_no_waiter_task() -> None:
    server = await asyncio.start_server(lambda r, w: None, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    tr = TcpClientTransport(parse_url(f"tcp://127.0.0.1:{port}"), lambda b: None)
    try:
        await tr.start()
        await asyncio.sleep(0)  # let a cancelled waiter finish
        assert _pending_event_waits() == []
    finally:
        await tr.close()
        server.close()
        await server.wait_closed()
    # A refused first connection: the error, and still no waiter left behind.
    refused = TcpClientTransport(parse_url(f"tcp://127.0.0.1:{port}"), lambda b: None)
    with pytest.raises(ConnectionError):
        await refused.start()
    await asyncio.sleep(0)
    assert _pending_event_waits() == []


async def test_tcp_close_delivers_the_last_writes_to_a_streaming_busy_peer() -> None:
    # ArduCopter streams telemetry all the time and reads what we send in its own loop. The
    # final hold written just before close must reach it: closing with telemetry unread makes
    # the kernel reset the connection, and a peer that had not read our bytes yet loses them.
    got = bytearray()
    done = asyncio.Event()

    async def autopilot(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        async def stream() -> None:
            with contextlib.suppress(OSError):
                while not writer.is_closing():
                    writer.write(b"telemetry" * 10)
                    await asyncio.sleep(0.005)

        streamer = asyncio.create_task(stream())
        await asyncio.sleep(0.15)  # busy in its main loop for a moment: it reads nothing
        try:
            while chunk := await reader.read(65536):
                got.extend(chunk)
        except OSError:
            pass
        streamer.cancel()
        writer.close()
        done.set()

    server = await asyncio.start_server(autopilot, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    tr = TcpClientTransport(parse_url(f"tcp://127.0.0.1:{port}"), lambda b: None)
    await tr.start()
    await asyncio.sleep(0.05)  # telemetry is flowing in
    for i in range(5):
        tr.send(f"final-hold-{i};".encode())
    await tr.close()
    await asyncio.wait_for(done.wait(), 5.0)
    server.close()
    await server.wait_closed()
    assert got.decode() == "".join(f"final-hold-{i};" for i in range(5))


@contextlib.contextmanager
def _pty() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    name = os.ttyname(slave)
    os.close(slave)
    try:
        yield master, name
    finally:
        with contextlib.suppress(OSError):
            os.close(master)


async def test_unplugged_serial_port_is_closed_and_reopened(tmp_path: object) -> None:
    pytest.importorskip("serial")
    link_path = os.path.join(str(tmp_path), "ttyTEST")
    received: list[bytes] = []
    with _pty() as (master1, name1), _pty() as (master2, name2):
        os.symlink(name1, link_path)
        tr = SerialTransport(
            parse_url(f"serial://{link_path}:57600"), received.append, retry_s=0.05
        )
        await tr.start()
        try:
            os.write(master1, b"abc")
            await wait_until(lambda: b"".join(received) == b"abc", 2.0, "bytes through pty 1")
            os.close(master1)  # the cable comes out
            await wait_until(lambda: not tr.connected, 2.0, "port closed")
            await asyncio.sleep(0.3)
            assert tr.read_errors == 1  # closed once, not a readable-callback loop
            # The device comes back (under the same name).
            os.remove(link_path)
            os.symlink(name2, link_path)
            await wait_until(lambda: tr.connected, 3.0, "port reopened")
            os.write(master2, b"xyz")
            await wait_until(lambda: b"".join(received) == b"abcxyz", 2.0, "bytes through pty 2")
        finally:
            await tr.close()


async def test_udpout_to_a_host_name_resolves_it_once_and_sends_there(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    lookups: list[str] = []
    real = socket.getaddrinfo

    def counted(host: Any, *args: Any, **kwargs: Any) -> Any:
        lookups.append(str(host))
        return real(host, *args, **kwargs)

    monkeypatch.setattr(socket, "getaddrinfo", counted)
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_DGRAM)) as autopilot:
        autopilot.bind(("127.0.0.1", 0))
        autopilot.settimeout(5.0)
        port = autopilot.getsockname()[1]
        udp = UdpTransport(parse_url(f"udpout://localhost:{port}"), lambda _data: None)
        await udp.start()
        try:
            for k in range(20):
                udp.send(bytes([k]))
            got = [autopilot.recv(16)[0] for _ in range(20)]
        finally:
            await udp.close()
    assert got == list(range(20))
    assert lookups.count("localhost") == 1  # at the start, not per send


async def test_a_udpout_host_that_does_not_resolve_fails_the_connect_and_names_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real = socket.getaddrinfo

    def no_such_host(host: Any, *args: Any, **kwargs: Any) -> Any:
        if host == "autopilot.example":  # no name service here: its answer, as glibc gives it
            raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")
        return real(host, *args, **kwargs)

    monkeypatch.setattr(socket, "getaddrinfo", no_such_host)
    cfg = LinkConfig(url="udpout://autopilot.example:14580", backend="pymavlink")
    with pytest.raises(LinkError, match=r"autopilot\.example.*Name or service not known"):
        async with MavlinkLink(cfg):
            pass
