"""Connection strings as users write them (MAVSDK style)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

TransportKind = Literal["udpin", "udpout", "tcpout", "tcpin", "serial"]

_SCHEMES: dict[str, TransportKind] = {
    "udp": "udpin",
    "udpin": "udpin",
    "udpout": "udpout",
    "tcp": "tcpout",
    "tcpout": "tcpout",
    "tcpin": "tcpin",
    "serial": "serial",
}


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed connection string.

    ``udpin`` listens on ``host:port`` and answers whoever sent last; ``udpout`` sends to
    ``host:port``; ``tcpout`` connects to ``host:port``; ``tcpin`` accepts on it; ``serial``
    opens ``device`` at ``baud``.
    """

    kind: TransportKind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    """Parse ``udp://:14540``, ``udpout://host:port``, ``tcp://host:5760``,
    ``serial:///dev/ttyACM0:921600``; raise ``ValueError`` naming what is wrong."""
    if not isinstance(url, str) or "://" not in url:
        raise ValueError(f"connection string {url!r} must look like scheme://address")
    scheme, rest = url.split("://", 1)
    kind = _SCHEMES.get(scheme.lower())
    if kind is None:
        raise ValueError(
            f"connection string {url!r}: unknown scheme {scheme!r} (use one of {sorted(_SCHEMES)})"
        )
    if kind == "serial":
        device, sep, baud_s = rest.rpartition(":")
        if not sep or not device.startswith("/"):
            raise ValueError(f"connection string {url!r}: expected serial:///dev/NAME:BAUD")
        try:
            baud = int(baud_s)
        except ValueError:
            raise ValueError(
                f"connection string {url!r}: baud {baud_s!r} is not an integer"
            ) from None
        if baud <= 0:
            raise ValueError(f"connection string {url!r}: baud must be positive")
        return Endpoint(kind, device=device, baud=baud)
    host, sep, port_s = rest.rpartition(":")
    if not sep:
        raise ValueError(f"connection string {url!r}: expected {scheme}://[host]:port")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"connection string {url!r}: port {port_s!r} is not an integer") from None
    if not 0 < port < 65536:
        raise ValueError(f"connection string {url!r}: port {port} out of range 1..65535")
    if kind in ("udpout", "tcpout") and not host:
        raise ValueError(f"connection string {url!r}: {scheme} needs a host")
    return Endpoint(kind, host=host or "0.0.0.0", port=port)


def mavsdk_url(endpoint: Endpoint) -> str:
    """The same endpoint as MAVSDK (v2+) spells it."""
    if endpoint.kind == "serial":
        return f"serial://{endpoint.device}:{endpoint.baud}"
    return f"{endpoint.kind}://{endpoint.host}:{endpoint.port}"
