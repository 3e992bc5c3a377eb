"""The live view: what the recorder writes, served as it is written to Foxglove.

``LiveView`` runs foxglove-sdk's WebSocket server (the Foxglove app: *Open connection* ->
*Foxglove WebSocket*, ``ws://HOST:PORT``) on a context of its own, and the recorder hands it
every message it writes to MCAP -- the same topics, schemas and bytes, stamped with the same
log time -- so a layout made for a log works live and the other way round. Nothing is encoded
twice. Messages that are written once (the configuration, the waypoints, the static
``world -> local_ned`` transform) are sent again every ``latch_period_s`` of log time, so a
viewer that connects mid-flight gets them too.

Never in the way of flying: ``publish`` is called from the recorder's writer thread, never
from the event loop; the server queues at most ``backlog`` messages per viewer and drops the
oldest for a slow one; a failure to publish is counted and logged once, never raised. A server
that cannot start (the port taken) raises ``LiveViewError`` from ``start``: the daemon says so
in one line and flies on without it.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable
from dataclasses import dataclass

import foxglove
import structlog
from foxglove.websocket import WebSocketServer

from ofpilot.errors import OfpilotError

log = structlog.get_logger("ofpilot.record.live")

DEFAULT_PORT = 8765
"""Foxglove's usual WebSocket port."""


class LiveViewError(OfpilotError):
    """The live view's server could not start (address in use, no such address)."""


def parse_address(text: str, *, host: str, port: int) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST``, ``:PORT`` or ``PORT`` (``[::1]:PORT`` for IPv6) -> (host,
    port), the missing part from ``host`` / ``port``. ``ValueError`` if the port is no port."""
    text = text.strip()
    if not text:
        return host, port
    if text.startswith("["):
        addr, sep, rest = text[1:].partition("]")
        if not sep or (rest and not rest.startswith(":")):
            raise ValueError(f"not HOST:PORT: {text!r}")
        h, p = addr, rest[1:]
    elif text.count(":") == 1:
        h, p = text.split(":")
    elif text.isdigit():
        h, p = "", text
    else:
        h, p = text, ""
    if p:
        if not p.isdigit() or not 0 <= int(p) <= 65535:
            raise ValueError(f"not a port (0-65535): {p!r}")
        port = int(p)
    return h or host, port


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """A channel as the recorder writes it: topic, message encoding and schema."""

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


def _channel(spec: ChannelSpec, context: foxglove.Context) -> foxglove.Channel:
    return foxglove.Channel(
        spec.topic,
        schema=foxglove.Schema(
            name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data
        ),
        message_encoding=spec.message_encoding,
        context=context,
    )


class LiveView:
    """A Foxglove WebSocket server that serves the recorder's channels.

    Build with :meth:`start`; ``close`` stops it. Thread-safe.
    """

    def __init__(
        self,
        server: WebSocketServer,
        context: foxglove.Context,
        *,
        host: str,
        latch_period_s: float = 1.0,
    ) -> None:
        self._server = server
        self._context = context
        self.host = host
        self._latch_period_ns = round(latch_period_s * 1e9)
        self._channels: dict[str, foxglove.Channel] = {}
        self._latched: dict[tuple[str, str], tuple[ChannelSpec, bytes]] = {}
        self._latched_sent_ns: int | None = None
        self._lock = threading.Lock()
        self._closed = False
        self.published = 0
        self.failures = 0

    @classmethod
    def start(
        cls,
        *,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        name: str = "ofpilot",
        backlog: int = 256,
        latch_period_s: float = 1.0,
        channels: Iterable[ChannelSpec] = (),
    ) -> LiveView:
        """Start the server on ``host:port`` (port 0: any free one; ``port`` says which).

        ``channels`` are advertised from the start, before any viewer can connect. Give every
        channel the recorder may write: foxglove-sdk (0.30) refuses a viewer's subscription to
        a channel created while it is connected if it comes right after the advertisement
        ("Unknown channel ID"), and the Foxglove app subscribes at once and does not ask again,
        so its panels stayed empty for the flight.
        """
        context = foxglove.Context()
        declared = {spec.topic: _channel(spec, context) for spec in channels}
        try:
            server = foxglove.start_server(
                name=name, host=host, port=port, context=context, message_backlog_size=backlog
            )
        except Exception as e:  # the SDK raises RuntimeError("FoxgloveError: ...")
            for ch in declared.values():
                ch.close()
            raise LiveViewError(f"live view on {host}:{port}: {e}") from None
        view = cls(server, context, host=host, latch_period_s=latch_period_s)
        view._channels.update(declared)
        return view

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def publish(
        self, spec: ChannelSpec, data: bytes, *, log_ns: int, latch: str | None = None
    ) -> None:
        """Send one message as the recorder wrote it. ``latch``: a key under which it is kept
        and sent again every ``latch_period_s`` of log time (one per topic and key)."""
        with self._lock:
            if self._closed:
                return
            try:
                if latch is not None:
                    self._latched[(spec.topic, latch)] = (spec, data)
                self._log(spec, data, log_ns)
                last = self._latched_sent_ns
                if last is None or log_ns - last >= self._latch_period_ns or log_ns < last:
                    self._latched_sent_ns = log_ns
                    if last is not None:
                        for s, d in self._latched.values():
                            self._log(s, d, log_ns)
            except Exception as e:
                self.failures += 1
                if self.failures == 1:
                    log.warning("live_view_publish_failed", error=repr(e), topic=spec.topic)

    def _log(self, spec: ChannelSpec, data: bytes, log_ns: int) -> None:
        ch = self._channels.get(spec.topic)
        if ch is None:
            ch = _channel(spec, self._context)
            self._channels[spec.topic] = ch
        ch.log(data, log_time=log_ns)
        self.published += 1

    def close(self) -> None:
        """Stop the server. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._server.stop()
