"""The one-line status a person at a terminal sees while the daemon runs.

``format_status`` is pure: a ``Status`` snapshot in, one line out. ``TerminalStatus`` shows
that line on a terminal, redrawn in place (carriage return) about once a second, from a thread
of its own: a terminal that stalls (flow control, a slow SSH link) never stalls the event loop,
which only hands the newest line over. Log lines clear it first and it is drawn again under
them. ``status_wanted`` says whether there is a person's terminal to show it on: not under
systemd, not when stdout is not a terminal, not when switched off.
"""

from __future__ import annotations

import contextlib
import math
import shutil
import threading
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TextIO

LINK_OK_HEARTBEAT_AGE_S = 1.5
"""A heartbeat older than this, s, shows the link as late (heartbeats come at 1 Hz)."""

_CLEAR_TO_END = "\x1b[K"


@dataclass(frozen=True, slots=True)
class Status:
    """What the daemon is doing, for one status line.

    ``state`` is the engage machine's (``waiting``, ``engaged``, ``taken_over``,
    ``faulted``); ``hold_reason`` the reason of guidance's last decision while engaged (None:
    it commands); ``flow_hz`` the flow samples per second over the last status period;
    ``link_connected`` None before the first link-health report; ages in s (inf: never);
    ``altitude_m`` up in the autopilot's local frame (NaN: unknown); ``waypoint_index`` the
    active waypoint (0-based, -1: none left); ``waypoint_distance_m`` the 3-D distance to it
    (NaN: unknown)."""

    state: str
    offboard_mode: str
    mode: str | None
    armed: bool
    hold_reason: str | None
    faults: tuple[str, ...]
    flow_hz: float
    link_connected: bool | None
    heartbeat_age_s: float
    telemetry_age_s: float
    altitude_m: float
    waypoint_index: int
    waypoint_count: int
    waypoint_distance_m: float
    bad_frames: int = 0
    """Frames from the autopilot that failed to parse, since the link came up."""


def _state(s: Status) -> str:
    faults = ",".join(s.faults)
    if s.state == "engaged":
        return "ENGAGED guiding" if s.hold_reason is None else f"ENGAGED holding: {s.hold_reason}"
    if s.state == "faulted":
        return f"FAULT {faults or '?'}: holding until the operator engages again"
    if s.state == "taken_over":
        return f"TAKEN OVER ({s.mode or '?'}): not commanding"
    where = f"{s.mode or 'mode ?'}, {'armed' if s.armed else 'disarmed'}"
    if s.faults:
        return f"WAITING for {s.offboard_mode} ({where}; fault {faults})"
    return f"WAITING for {s.offboard_mode} ({where})"


def _age(age_s: float) -> str:
    return f"{age_s * 1000:.0f} ms" if age_s < 1.0 else f"{age_s:.1f} s"


def _link(s: Status) -> str:
    if s.link_connected is None:
        link = "link ?"
    elif not s.link_connected:
        link = "link LOST"
    elif not s.heartbeat_age_s <= LINK_OK_HEARTBEAT_AGE_S:
        link = f"link late {_age(s.heartbeat_age_s)}"
    else:
        link = "link ok"
    if s.bad_frames:
        link += f" ({s.bad_frames} bad frames)"
    if not math.isfinite(s.telemetry_age_s):
        return f"{link}, no pose"
    if s.telemetry_age_s > 0.5:
        return f"{link}, pose STALE {_age(s.telemetry_age_s)}"
    return f"{link}, pose {_age(s.telemetry_age_s)}"


def _waypoint(s: Status) -> str | None:
    if s.waypoint_count == 0:
        return None
    if s.waypoint_index < 0:
        return f"wp {s.waypoint_count}/{s.waypoint_count} reached"
    wp = f"wp {s.waypoint_index + 1}/{s.waypoint_count}"
    if math.isfinite(s.waypoint_distance_m):
        wp += f" {s.waypoint_distance_m:.1f} m"
    return wp


def format_status(s: Status) -> str:
    """One line: the state (and why it holds), the waypoint and the distance to it, the flow
    rate, the link and the pose's age, the altitude."""
    parts = [_state(s)]
    wp = _waypoint(s)
    if wp is not None:
        parts.append(wp)
    parts.append(f"flow {s.flow_hz:.1f} Hz")
    parts.append(_link(s))
    parts.append(f"alt {s.altitude_m:.2f} m" if math.isfinite(s.altitude_m) else "alt ?")
    return " | ".join(parts)


def status_wanted(stream: TextIO, environ: Mapping[str, str], *, enabled: bool) -> bool:
    """Whether to show the status line on ``stream``: switched on, ``stream`` a terminal that
    understands a line redrawn in place, and not run by systemd (which sets
    ``INVOCATION_ID`` and, for a journal on stdout, ``JOURNAL_STREAM``)."""
    if not enabled or environ.get("INVOCATION_ID") or environ.get("JOURNAL_STREAM"):
        return False
    if environ.get("TERM") == "dumb":
        return False
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty is not None and isatty())
    except ValueError:  # a closed stream
        return False


def _terminal_width() -> int:
    return shutil.get_terminal_size(fallback=(100, 24)).columns


class TerminalStatus:
    """Shows the newest status line on ``stream``, redrawn in place by a writer thread.

    ``show`` never waits for the terminal: it replaces the line waiting to be drawn. The line
    is cut to the terminal's width (a wrapped line cannot be redrawn in place). Use
    ``around_log_line`` around anything else written to the same terminal: it clears the line
    first (waiting at most ``LOG_WAIT_S`` for a draw in progress) and has it drawn again
    afterwards.
    """

    LOG_WAIT_S = 0.01

    def __init__(self, stream: TextIO, *, width: Callable[[], int] = _terminal_width) -> None:
        self._stream = stream
        self._width = width
        self._mail = threading.Condition()
        self._pending: str | None = None
        self._last: str | None = None
        self._closed = False
        self._term = threading.Lock()  # held while writing to the terminal
        self._visible = False
        self._thread = threading.Thread(target=self._run, name="ofpilot-status", daemon=True)
        self._thread.start()

    def show(self, text: str) -> None:
        """Draw ``text`` as the status line (soon, from the writer thread)."""
        with self._mail:
            self._pending = text
            self._mail.notify()

    @contextlib.contextmanager
    def around_log_line(self) -> Iterator[None]:
        """Clear the status line for a log line, and have it drawn again after it."""
        got = self._term.acquire(timeout=self.LOG_WAIT_S)
        try:
            if got and self._visible:
                self._write("\r" + _CLEAR_TO_END)
                self._visible = False
            yield
        finally:
            if got:
                self._term.release()
        with self._mail:
            if self._pending is None and self._last is not None and not self._closed:
                self._pending = self._last
                self._mail.notify()

    def close(self, *, timeout_s: float = 1.0) -> None:
        """Stop the writer thread and clear the line (each bounded by ``timeout_s``)."""
        with self._mail:
            self._closed = True
            self._mail.notify()
        self._thread.join(timeout_s)
        if self._term.acquire(timeout=timeout_s):
            try:
                if self._visible:
                    self._write("\r" + _CLEAR_TO_END)
                    self._visible = False
            finally:
                self._term.release()

    def _write(self, text: str) -> None:
        with contextlib.suppress(OSError, ValueError):  # a terminal gone is no reason to fail
            self._stream.write(text)
            self._stream.flush()

    def _run(self) -> None:
        while True:
            with self._mail:
                while self._pending is None and not self._closed:
                    self._mail.wait()
                text = self._pending
                if self._closed or text is None:
                    return
                self._pending = None
                self._last = text
            line = text[: max(1, self._width() - 1)]
            with self._term:
                self._write("\r" + line + _CLEAR_TO_END)
                self._visible = True
