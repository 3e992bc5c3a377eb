"""systemd's ``Type=notify`` and watchdog, against a fake ``NOTIFY_SOCKET``."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import tempfile
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest

from ofpilot.daemon.notify import ServiceNotifier
from ofpilot.daemon.supervisor import run_daemon
from ofpilot.link import AutopilotLink, open_link
from tests.daemon.conftest import fake_px4
from tests.daemon.test_daemon import daemon_config
from tests.link.conftest import free_udp_port


@pytest.fixture
def notify_socket() -> Iterator[tuple[str, socket.socket]]:
    """A service manager's socket: its path (short, as AF_UNIX wants) and the bound end."""
    with tempfile.TemporaryDirectory(dir="/tmp") as d:
        path = str(Path(d) / "notify")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(path)
        sock.setblocking(False)
        try:
            yield path, sock
        finally:
            sock.close()


def _received(sock: socket.socket) -> list[str]:
    out: list[str] = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


def test_the_environment_names_the_socket_and_the_watchdog() -> None:
    assert ServiceNotifier.from_environ({}) is None
    assert ServiceNotifier.from_environ({"NOTIFY_SOCKET": "relative/path"}) is None
    n = ServiceNotifier.from_environ({"NOTIFY_SOCKET": "@ofpilot-test", "WATCHDOG_USEC": "5000000"})
    assert n is not None
    assert n.address == "\0ofpilot-test"
    assert n.watchdog_s == 5.0
    assert n.watchdog_period_s == 2.5
    env = {"NOTIFY_SOCKET": "/run/x", "WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "1"}
    other = ServiceNotifier.from_environ(env, pid=4242)
    assert other is not None
    assert other.watchdog_period_s is None, "the watchdog is another process's"
    mine = ServiceNotifier.from_environ({**env, "WATCHDOG_PID": "4242"}, pid=4242)
    assert mine is not None
    assert mine.watchdog_s == 5.0
    for each in (n, other, mine):
        each.close()


def test_a_socket_that_is_gone_is_one_warning_not_a_fault(tmp_path: Path) -> None:
    n = ServiceNotifier(str(tmp_path / "nobody"), watchdog_s=1.0)
    assert not n.notify("WATCHDOG=1")
    assert not n.notify("WATCHDOG=1")
    n.close()


async def test_a_stalled_event_loop_sends_no_watchdog_pings(
    notify_socket: tuple[str, socket.socket],
) -> None:
    path, sock = notify_socket
    n = ServiceNotifier(path, watchdog_s=0.04)
    loop = asyncio.get_running_loop()
    pings = asyncio.create_task(n.watchdog_pings())
    try:
        assert await asyncio.wait_for(loop.sock_recv(sock, 4096), 5) == b"WATCHDOG=1"
        _received(sock)
        # The loop stalls for 10 ping periods: a ping from anywhere but the loop would land.
        time.sleep(0.2)  # noqa: ASYNC251 -- the stall under test
        assert _received(sock) == []
        # The loop runs again: so do the pings.
        assert await asyncio.wait_for(loop.sock_recv(sock, 4096), 5) == b"WATCHDOG=1"
    finally:
        pings.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await pings
        n.close()


async def test_ready_once_the_link_is_up_then_watchdog_pings_then_stopping(
    notify_socket: tuple[str, socket.socket],
) -> None:
    """Against the fake autopilot: nothing before the link is up, READY=1 when it is, the
    watchdog pinged while the daemon flies, STOPPING=1 when the shutdown trigger fires."""
    path, sock = notify_socket
    port = free_udp_port()
    config = daemon_config(port)
    ap = fake_px4(port)
    loop = asyncio.get_running_loop()
    gate = asyncio.Event()
    linked = asyncio.Event()

    @contextlib.asynccontextmanager
    async def gated_link() -> AsyncIterator[AutopilotLink]:
        await gate.wait()
        async with open_link(config.link, clock=loop.time) as link:
            linked.set()
            yield link

    notifier = ServiceNotifier(path, watchdog_s=0.1)
    stop = asyncio.Event()
    async with ap:
        task = asyncio.create_task(
            run_daemon(
                config,
                shutdown=stop.wait(),
                clock=loop.time,
                link_factory=gated_link,
                notifier=notifier,
            )
        )
        try:
            await asyncio.sleep(0.3)
            assert _received(sock) == [], "not ready before the link is up"
            gate.set()
            messages: list[str] = []
            async with asyncio.timeout(20):  # a bound on a hang, not a rate
                while sum(m == "WATCHDOG=1" for m in messages) < 3:
                    assert not task.done(), "the daemon ended before three pings"
                    messages += _received(sock)
                    await asyncio.sleep(0.02)
            assert linked.is_set()
            assert messages[0].splitlines()[0] == "READY=1"
            assert "STATUS=link up (px4)" in messages[0]
            stop.set()
            rc = await asyncio.wait_for(task, 30)
        finally:
            stop.set()
            if not task.done():
                task.cancel()
    notifier.close()
    assert rc == 0
    after = _received(sock)
    assert [m.splitlines()[0] for m in after if m.startswith("STOPPING")] == ["STOPPING=1"]
