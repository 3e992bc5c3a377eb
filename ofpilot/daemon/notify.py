"""The service manager's view of the daemon: sd_notify(3) over ``$NOTIFY_SOCKET``.

Under systemd (``Type=notify``, ``WatchdogSec``) the daemon says READY once its link to the
autopilot is up, pings the watchdog from a task in its own task tree -- on the event loop, so a
stalled loop stops the pings and systemd restarts the daemon (safe: a restarted daemon only
holds until the operator engages again) -- and says STOPPING when its ordered shutdown begins.
Without ``$NOTIFY_SOCKET`` (a terminal, a test) there is no notifier and nothing is sent.

The protocol is one datagram of ``KEY=VALUE`` lines to a Unix socket; a path starting with
``@`` is in the abstract namespace. A lost datagram is not a fault of the flight: sending never
raises.
"""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Mapping

import structlog

log = structlog.get_logger("ofpilot.daemon.notify")

WATCHDOG_PINGS_PER_TIMEOUT = 2
"""Pings per ``WatchdogSec``, as sd_watchdog_enabled(3) advises (half the timeout)."""


class ServiceNotifier:
    """Sends sd_notify messages to ``socket_path``.

    Parameters
    ----------
    socket_path
        ``$NOTIFY_SOCKET``: a filesystem path, or ``@name`` in the abstract namespace.
    watchdog_s
        The service's watchdog timeout (``$WATCHDOG_USEC``), s; None: no watchdog.
    """

    def __init__(self, socket_path: str, *, watchdog_s: float | None = None) -> None:
        self.address = "\0" + socket_path[1:] if socket_path.startswith("@") else socket_path
        self.watchdog_s = watchdog_s
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self._sock.setblocking(False)
        self._failed_logged = False
        self._stopping_sent = False
        self.sent = 0

    @classmethod
    def from_environ(
        cls, environ: Mapping[str, str], *, pid: int | None = None
    ) -> ServiceNotifier | None:
        """The notifier systemd's environment asks for; None when not run by a service
        manager. The watchdog is ours only when ``$WATCHDOG_PID`` is unset or our pid."""
        path = environ.get("NOTIFY_SOCKET", "")
        if not path or not (path.startswith("/") or path.startswith("@")):
            return None
        watchdog_s: float | None = None
        usec = environ.get("WATCHDOG_USEC", "")
        owner = environ.get("WATCHDOG_PID", "")
        mine = not owner or owner == str(os.getpid() if pid is None else pid)
        if usec.isdigit() and int(usec) > 0 and mine:
            watchdog_s = int(usec) / 1e6
        return cls(path, watchdog_s=watchdog_s)

    @property
    def watchdog_period_s(self) -> float | None:
        """How often to ping, s (None: no watchdog)."""
        if self.watchdog_s is None:
            return None
        return self.watchdog_s / WATCHDOG_PINGS_PER_TIMEOUT

    def notify(self, *lines: str) -> bool:
        """Send one message of ``lines``; False (logged once) if it could not be sent."""
        try:
            self._sock.sendto("\n".join(lines).encode(), self.address)
        except OSError as e:
            if not self._failed_logged:
                self._failed_logged = True
                log.warning("service_notify_failed", error=str(e), socket=self.address)
            return False
        self.sent += 1
        return True

    def ready(self, status: str) -> None:
        self.notify("READY=1", f"STATUS={status}")

    def stopping(self) -> None:
        """The ordered shutdown has begun (said once)."""
        if not self._stopping_sent:
            self._stopping_sent = True
            self.notify("STOPPING=1", "STATUS=stopping: holding, finishing the log")

    async def watchdog_pings(self) -> None:
        """Ping the watchdog until cancelled, from the event loop that runs the flight: if the
        loop stalls, the pings stop with it."""
        period = self.watchdog_period_s
        if period is None:
            return
        while True:
            self.notify("WATCHDOG=1")
            await asyncio.sleep(period)

    def close(self) -> None:
        self._sock.close()
