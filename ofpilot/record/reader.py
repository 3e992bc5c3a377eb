"""Reading ofpilot MCAP logs back as typed records.

One linear pass with the ``mcap`` library's ``StreamReader`` (no summary or footer needed), so a
log whose writer was killed reads up to its last complete chunk when ``recover=True``. A record
size limit guards against a torn length field asking for gigabytes.
"""

from __future__ import annotations

import hashlib
import json
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_protobuf.decoder import DecoderFactory

from ofpilot.errors import OfpilotError
from ofpilot.messages import (
    Attitude,
    BodyRates,
    BodyVelocity,
    CameraIntrinsics,
    FlowSample,
    GuidanceOutput,
    RelayedPose,
    Setpoint,
    VehicleState,
    Waypoint,
)
from ofpilot.record import codec

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECORD_SIZE_LIMIT = 256 * 1024 * 1024
"""No record ofpilot writes comes near this; a larger length is a torn or foreign file."""


class LogError(OfpilotError, ValueError):
    """The file is not a readable ofpilot MCAP log; the message names the file and why."""


@dataclass(frozen=True, slots=True)
class Frame:
    """A recorded image (camera JPEG or prepared PNG), still compressed."""

    t_s: float
    topic: str
    format: str
    data: bytes

    def image(self) -> np.ndarray:
        """Decoded pixels: uint8 (H, W) for gray PNG, (H, W, 3) BGR for colour JPEG."""
        img = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise LogError(f"{self.topic} at {self.t_s:.3f} s: undecodable {self.format} image")
        out: np.ndarray = img
        return out


@dataclass(frozen=True, slots=True)
class GuidanceRecord:
    """A recorded guidance tick and, when the loop recorded them, the inputs it consumed."""

    output: GuidanceOutput
    sample_t_curr_s: tuple[float, ...] | None = None
    vehicle_time_s: float | None = None
    vehicle: VehicleState | None = None
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    veto: bool = False
    """A hold the daemon decided before guidance saw the tick (fence, stale telemetry)."""


@dataclass(frozen=True, slots=True)
class Event:
    time_s: float
    name: str
    fields: dict[str, Any]


@dataclass(frozen=True, slots=True)
class FlowInput:
    """The body rates and body velocity that were handed to the flow step with the prepared
    frame at ``t_s`` (None: not handed over)."""

    t_s: float
    body_rates: BodyRates | None
    body_velocity: BodyVelocity | None = None
    attitude: Attitude | None = None


@dataclass(frozen=True, slots=True)
class Waypoints:
    """The route (and altitude origin) a new ``Guidance`` was constructed with."""

    time_s: float
    waypoints: tuple[Waypoint, ...]
    origin_down_m: float = 0.0
    frame_origin_ned_m: tuple[float, float, float] | None = None
    """The local-frame point (north, east, down, m) the waypoints are relative to (the pose
    at engage); None: in the local frame, or not recorded (logs before it was)."""


@dataclass(frozen=True, slots=True)
class Entry:
    """One message: its topic, its two stamps (s) and its decoded value."""

    topic: str
    log_time_s: float
    publish_time_s: float
    value: Any


def _decode_json(topic: str, data: bytes) -> Any:
    d = codec.loads(data)
    if topic == codec.TOPIC_FLOW:
        return codec.from_dict(FlowSample, d)
    if topic in (codec.TOPIC_TELEMETRY, codec.TOPIC_TRUTH):
        return codec.from_dict(VehicleState, d)
    if topic == codec.TOPIC_SETPOINT:
        return codec.from_dict(Setpoint, d)
    if topic == codec.TOPIC_GUIDANCE:
        inputs = d.get("inputs")
        return GuidanceRecord(
            output=codec.guidance_from_dict(d),
            sample_t_curr_s=tuple(inputs["sample_t_curr_s"]) if inputs else None,
            vehicle_time_s=inputs.get("vehicle_time_s") if inputs else None,
            vehicle=(
                codec.from_dict(VehicleState, inputs["vehicle"])
                if inputs and inputs.get("vehicle")
                else None
            ),
            raw=d,
            veto=bool(d.get("veto", False)),
        )
    if topic == codec.TOPIC_RELAYED_POSE:
        return codec.from_dict(RelayedPose, d)
    if topic == codec.TOPIC_EVENT:
        return Event(float(d["time_s"]), str(d["name"]), dict(d.get("fields") or {}))
    if topic == codec.TOPIC_BODY_RATES:
        rates = d.get("body_rates")
        velocity = d.get("body_velocity")
        attitude = d.get("attitude")
        return FlowInput(
            float(d["t_s"]),
            codec.from_dict(BodyRates, rates) if rates is not None else None,
            codec.from_dict(BodyVelocity, velocity) if velocity is not None else None,
            codec.from_dict(Attitude, attitude) if attitude is not None else None,
        )
    if topic == codec.TOPIC_WAYPOINTS:
        wps = tuple(codec.from_dict(Waypoint, w) for w in d["waypoints"])
        fo = d.get("frame_origin")
        frame_origin = (
            (float(fo["north_m"]), float(fo["east_m"]), float(fo["down_m"]))
            if isinstance(fo, dict)
            else None
        )
        return Waypoints(float(d["time_s"]), wps, float(d.get("origin_down_m", 0.0)), frame_origin)
    return d


class LogReader:
    """An ofpilot MCAP log, opened for reading.

    Parameters
    ----------
    path
        The ``.mcap`` file.
    recover
        Read a file without footer (writer killed, disk full) up to its last complete chunk.
        Without it such a file raises ``LogError``.

    Raises
    ------
    LogError
        Missing, empty, not MCAP, or truncated without ``recover``.
    """

    def __init__(self, path: str | Path, *, recover: bool = False) -> None:
        self.path = Path(path)
        try:
            size = self.path.stat().st_size
            with self.path.open("rb") as f:
                head = f.read(len(MCAP_MAGIC))
                f.seek(max(0, size - len(MCAP_MAGIC)))
                tail = f.read(len(MCAP_MAGIC))
        except FileNotFoundError:
            raise LogError(f"{self.path}: no such file") from None
        except IsADirectoryError:
            raise LogError(f"{self.path}: is a directory, not an MCAP file") from None
        except OSError as e:
            raise LogError(f"{self.path}: cannot read: {e.strerror}") from None
        if size == 0:
            raise LogError(f"{self.path}: empty file, not an MCAP log")
        if head != MCAP_MAGIC:
            raise LogError(f"{self.path}: not an MCAP file (no MCAP magic at the start)")
        self.size_bytes = size
        self.complete = size >= 2 * len(MCAP_MAGIC) and tail == MCAP_MAGIC
        if not self.complete and not recover:
            raise LogError(
                f"{self.path}: truncated MCAP file (no footer: the writer was killed or the "
                "file is incomplete); use --recover to read it up to its last complete chunk"
            )
        self.truncated_at: int | None = None
        """Byte offset where reading stopped on a truncated file (after a pass)."""
        self.chunks = 0
        self._decoders = DecoderFactory()
        self._proto: dict[int, Callable[[bytes], Any] | None] = {}

    def _records(self) -> Iterator[Schema | Channel | Message | Metadata]:
        self.chunks = 0
        with self.path.open("rb") as f:
            reader = StreamReader(f, emit_chunks=True, record_size_limit=RECORD_SIZE_LIMIT)
            it = reader.records
            while True:
                try:
                    rec = next(it)
                    if isinstance(rec, Chunk):
                        inner = breakup_chunk(rec, validate_crc=True)
                except StopIteration:
                    return
                except (McapError, EOFError, struct.error, ValueError, OSError) as e:
                    # Includes mcap's EndOfFile and a torn chunk's CRC mismatch.
                    if self.complete:
                        raise LogError(f"{self.path}: corrupt MCAP file: {e}") from None
                    self.truncated_at = f.tell()
                    return
                if isinstance(rec, Chunk):
                    self.chunks += 1
                    yield from (r for r in inner if isinstance(r, Schema | Channel | Message))
                elif isinstance(rec, Schema | Channel | Message | Metadata):
                    yield rec
                elif isinstance(rec, Footer):
                    return

    def metadata(self) -> dict[str, dict[str, str]]:
        """Every MCAP metadata record by name (the last one wins)."""
        return {r.name: dict(r.metadata) for r in self._records() if isinstance(r, Metadata)}

    def messages(
        self, topics: Iterable[str] | None = None
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """Raw ``(schema, channel, message)`` records in file order (``mcap`` types)."""
        wanted = set(topics) if topics is not None else None
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in self._records():
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    raise LogError(f"{self.path}: message on unknown channel {rec.channel_id}")
                if wanted is not None and ch.topic not in wanted:
                    continue
                yield schemas.get(ch.schema_id), ch, rec

    def entries(
        self, topics: Iterable[str] | None = None, *, decode: bool = True
    ) -> Iterator[Entry]:
        """Messages in file order (= log-time order for ofpilot's writer), decoded.

        JSON channels decode to ofpilot's messages (``FlowSample``, ``VehicleState``,
        ``Setpoint``, ``GuidanceRecord``, ``Event``, ``FlowInput``, ``Waypoints``, the config
        dict); image channels to ``Frame``; other protobuf channels to protobuf messages.
        With ``decode=False`` every value is the raw payload bytes."""
        for schema, ch, rec in self.messages(topics):
            value: Any = self.decode(ch, schema, rec.data) if decode else rec.data
            yield Entry(ch.topic, rec.log_time * 1e-9, rec.publish_time * 1e-9, value)

    def decode(self, ch: Channel, schema: Schema | None, data: bytes) -> Any:
        """One payload of channel ``ch`` decoded as :meth:`entries` does."""
        if ch.message_encoding == "json":
            return _decode_json(ch.topic, data)
        if ch.message_encoding == "protobuf" and schema is not None:
            if schema.id not in self._proto:
                self._proto[schema.id] = self._decoders.decoder_for("protobuf", schema)
            dec = self._proto[schema.id]
            if dec is None:
                return data
            msg = dec(data)
            if schema.name == "foxglove.CompressedImage":
                t_s = msg.timestamp.seconds + msg.timestamp.nanos * 1e-9
                return Frame(t_s, ch.topic, msg.format, bytes(msg.data))
            return msg
        return data


def config_digest(config: dict[str, Any]) -> str:
    """SHA-256 (first 16 hex digits) of the canonical JSON of a resolved configuration."""
    canon = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()[:16]


def intrinsics_from_metadata(meta: dict[str, str]) -> CameraIntrinsics:
    """The ``"ofpilot.camera"`` metadata record back as ``CameraIntrinsics``."""
    return CameraIntrinsics(
        int(meta["width_px"]),
        int(meta["height_px"]),
        float(meta["fx_px"]),
        float(meta["fy_px"]),
        float(meta["cx_px"]),
        float(meta["cy_px"]),
    )
