"""``source = "udp-json"``: poses as JSON objects, one per UDP datagram (schema in
``UdpJsonConfig``). A datagram that is no pose is dropped and counted by reason; it never
stops the source. Each is dated from its arrival (the kernel's stamp: ``DatagramReader``), and
all that wait are read at each wakeup."""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any

import structlog

from ofpilot.link.transport import ArrivalStamps, DatagramReader
from ofpilot.messages import ExternalPose
from ofpilot.pose.config import PoseFrame, UdpJsonConfig
from ofpilot.pose.frames import Quat, normalized
from ofpilot.pose.source import Mailbox, PoseError, Stamper

log = structlog.get_logger("ofpilot.pose")

MAX_DATAGRAM_BYTES = 4096
"""A pose is a few hundred bytes; anything much larger is not one (and is not parsed)."""


@dataclass(frozen=True, slots=True)
class ParsedPose:
    """One datagram's pose, still in the source frame and on the sender's clock."""

    source_time_s: float
    x_m: float
    y_m: float
    z_m: float
    q: Quat


def _lookup(obj: Any, path: str) -> tuple[bool, Any]:
    """``obj`` followed down the dotted ``path``: (found, value)."""
    for key in path.split("."):
        if not isinstance(obj, dict) or key not in obj:
            return False, None
        obj = obj[key]
    return True, obj


def _number(obj: Any, path: str) -> float | str:
    """The finite number at ``path``, or why there is none (a rejection reason)."""
    found, v = _lookup(obj, path)
    if not found:
        return f"missing:{path}"
    if isinstance(v, bool) or not isinstance(v, int | float):
        return f"not_a_number:{path}"
    f = float(v)
    if not math.isfinite(f):
        return f"not_finite:{path}"
    return f


def parse_pose_json(data: bytes, *, fields: UdpJsonConfig) -> ParsedPose | str:
    """A datagram as a pose, or the reason it is none: ``too_large``, ``not_json``,
    ``not_an_object``, ``missing:<field>``, ``not_a_number:<field>``, ``not_finite:<field>``
    (NaN and Infinity, which Python's JSON reader accepts), ``quaternion_not_unit``."""
    if len(data) > MAX_DATAGRAM_BYTES:
        return "too_large"
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, ValueError, RecursionError):
        return "not_json"
    if not isinstance(obj, dict):
        return "not_an_object"
    names = (
        fields.x_field,
        fields.y_field,
        fields.z_field,
        fields.qw_field,
        fields.qx_field,
        fields.qy_field,
        fields.qz_field,
    )
    values: list[float] = []
    for name in names:
        v = _number(obj, name)
        if isinstance(v, str):
            return v
        values.append(v)
    t = math.nan
    if fields.time_field:
        tv = _number(obj, fields.time_field)
        if isinstance(tv, str):
            return tv
        t = tv
    x, y, z, qw, qx, qy, qz = values
    q = normalized((qw, qx, qy, qz))
    if q is None:
        return "quaternion_not_unit"
    return ParsedPose(t, x, y, z, q)


class UdpJsonSource:
    """Binds ``config.host:config.port`` while ``poses()`` is iterated.

    ``rejected`` counts the datagrams dropped, by reason (``parse_pose_json``);
    ``received`` every datagram.
    """

    name = "udp-json"

    def __init__(self, config: UdpJsonConfig, *, frame: PoseFrame, clock: Callable[[], float]):
        self.config = config
        self._clock = clock
        self._stamper = Stamper(frame=frame)
        self._mailbox = Mailbox()
        self.rejected: Counter[str] = Counter()
        self.received = 0
        self._arrivals = ArrivalStamps(clock)
        self.local_port: int | None = None
        """The port bound (config.port; the one picked when that is 0)."""

    @property
    def dropped(self) -> int:
        return self._mailbox.dropped

    def _datagram(self, data: bytes, _addr: tuple[str, int], age_s: float) -> None:
        # Dated from its arrival (the kernel's stamp): a pose that waited in the socket while
        # the daemon was starved is as old as it is, not as new as the read.
        now = self._arrivals(age_s)
        self.received += 1
        parsed = parse_pose_json(data, fields=self.config)
        if isinstance(parsed, str):
            self.rejected[parsed] += 1
            return
        self._mailbox.put(
            self._stamper.pose(
                x_m=parsed.x_m,
                y_m=parsed.y_m,
                z_m=parsed.z_m,
                q=parsed.q,
                received_s=now,
                source_time_s=parsed.source_time_s,
            )
        )

    async def poses(self) -> AsyncIterator[ExternalPose]:
        try:
            reader = DatagramReader.bound(self.config.host, self.config.port, self._datagram)
        except OSError as e:
            raise PoseError(
                f"pose source udp-json: cannot bind {self.config.host}:{self.config.port}: "
                f"{e.strerror or e}"
            ) from e
        self.local_port = int(reader.sock.getsockname()[1])
        log.info(
            "pose_source_listening", source=self.name, host=self.config.host, port=self.local_port
        )
        try:
            while True:
                for pose in await self._mailbox.get_all():
                    yield pose
        finally:
            reader.close()
