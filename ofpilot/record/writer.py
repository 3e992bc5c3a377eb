"""``Recorder``: one flight to MCAP, readable in Foxglove and by ``ofpilot log``: the file's
lifecycle (open, chunk, rotate, finish). How each record becomes bytes is
``ofpilot.record.encode``.

Written with the ``mcap`` library. Every message carries two ns stamps: ``publish_time`` is the
time the data was sampled (the message's own ``*_s`` field, on the injected clock),
``log_time`` the time the recorder received it (the injected ``clock`` if one is given, else the
sample time).

Crash safety: chunks are small (``chunk_size_kib``) and closed at least every
``max_chunk_age_s`` of log time, so a killed writer loses at most the open chunk; the file is
rotated by size/time, and each file repeats the configuration, metadata and waypoints so it
stands on its own.

Live view: with a ``LiveView`` every message written is also handed to it, the same bytes on
the same topic and schema (``ofpilot.record.live``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType, Writer

from ofpilot import __version__
from ofpilot.flow.arrows import FlowArrows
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
from ofpilot.record import codec, encode
from ofpilot.record.config import RecordConfig
from ofpilot.record.live import LiveView

PROFILE = ""  # no ROS profile: Foxglove reads the schema encodings directly
LIBRARY = f"ofpilot {__version__}"

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


class _Target:
    """Where the bytes go: one caller-owned stream, or rotating files in a directory."""

    def __init__(self, stream: IO[bytes] | None, path: Path | None) -> None:
        self._stream = stream
        self._path = path
        self.index = 0
        self.paths: list[Path] = []

    def next(self) -> IO[bytes]:
        if self._stream is not None:
            return self._stream
        assert self._path is not None
        path = self._path
        if self.index > 0:
            path = path.with_name(f"{path.stem}-{self.index:03d}{path.suffix}")
        self.index += 1
        self.paths.append(path)
        return open(path, "xb")  # closed by Recorder._finish_file

    @property
    def owns_streams(self) -> bool:
        """Files in a directory (rotated, closed here), not the caller's stream."""
        return self._path is not None


class Recorder:
    """Writes one flight to MCAP. Explicit lifecycle: construct (or ``open``), write, ``close``.

    Parameters
    ----------
    stream
        Binary stream to write to (e.g. ``io.BytesIO`` in tests); the caller closes it. No
        rotation. Use :meth:`open` to write files.
    config
        Recorder settings.
    resolved_config
        The whole resolved configuration (``OfpilotConfig.model_dump(mode="json")``); written
        as the first message of every file.
    clock
        Injected clock (s) stamping ``log_time``; ``None`` stamps log time = sample time.
    live
        A live view that gets every message as it is written (not closed here).

    Every writing method takes ``log_time_s`` (keyword) to override the log stamp; the threaded
    recorder uses it to stamp records when they are handed over, not when they are written.
    Times must be finite and non-negative (MCAP stamps are unsigned ns).
    """

    def __init__(
        self,
        stream: IO[bytes],
        *,
        config: RecordConfig,
        resolved_config: Mapping[str, Any] | None = None,
        clock: Callable[[], float] | None = None,
        live: LiveView | None = None,
    ) -> None:
        self._init(_Target(stream, None), config, resolved_config, clock, live)

    @classmethod
    def open(
        cls,
        target: str | Path,
        *,
        config: RecordConfig,
        resolved_config: Mapping[str, Any] | None = None,
        clock: Callable[[], float] | None = None,
        live: LiveView | None = None,
    ) -> Recorder:
        """Record to a file: ``target`` is a ``*.mcap`` path, or a directory in which a file
        named ``ofpilot-YYYYmmddTHHMMSSZ.mcap`` (UTC) is created. Rotated files get ``-001``,
        ``-002`` ... suffixes; a name already taken in the directory (a restart within the same
        second) gets ``-r2``, ``-r3`` .... An explicit ``*.mcap`` path is never overwritten
        (``FileExistsError``)."""
        p = Path(target)
        if p.suffix != ".mcap":
            p.mkdir(parents=True, exist_ok=True)
            stem = f"ofpilot-{datetime.now(UTC):%Y%m%dT%H%M%SZ}"
            p = p / f"{stem}.mcap"
            n = 1
            while p.exists() or p.with_name(f"{p.stem}-001.mcap").exists():
                n += 1  # a restart within the same second: never overwrite, never fail
                p = p.with_name(f"{stem}-r{n}.mcap")
        else:
            p.parent.mkdir(parents=True, exist_ok=True)
        self = cls.__new__(cls)
        self._init(_Target(None, p), config, resolved_config, clock, live)
        return self

    def _init(
        self,
        target: _Target,
        config: RecordConfig,
        resolved_config: Mapping[str, Any] | None,
        clock: Callable[[], float] | None,
        live: LiveView | None = None,
    ) -> None:
        self._target = target
        self._live = live
        self._cfg = config
        self._resolved = dict(resolved_config) if resolved_config is not None else {}
        self._clock = clock
        self._closed = False
        self._frame_count = 0
        self._metadata: dict[str, dict[str, str]] = {}
        self._waypoints: bytes | None = None
        self._start_file()

    # --- file lifecycle ---------------------------------------------------------------------

    def _start_file(self) -> None:
        self._stream = self._target.next()
        self._writer = Writer(
            self._stream,
            chunk_size=self._cfg.chunk_size_kib * 1024,
            compression=_COMPRESSION[self._cfg.compression],
        )
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._file_start_ns: int | None = None
        self._chunk_start_ns: int | None = None
        self._tf_written = False
        self._bytes_base = self._stream.tell()
        for name, data in self._metadata.items():
            self._writer.add_metadata(name, data)

    def _finish_file(self) -> None:
        self._writer.finish()
        self._stream.flush()
        if self._target.owns_streams:
            self._stream.close()

    @property
    def paths(self) -> list[Path]:
        """Files written so far (empty when writing to a caller's stream)."""
        return list(self._target.paths)

    @property
    def config(self) -> RecordConfig:
        return self._cfg

    def close(self) -> None:
        """Finish the file (summary, footer). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._finish_file()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- low level --------------------------------------------------------------------------

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        spec = encode.channel_spec(topic)
        sid = self._writer.register_schema(
            name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data
        )
        cid = self._writer.register_channel(
            topic=topic, message_encoding=spec.message_encoding, schema_id=sid
        )
        self._channels[topic] = cid
        self._sequence[cid] = 0
        return cid

    def _stamps(self, t_s: float, log_time_s: float | None) -> tuple[int, int]:
        """(publish, log) stamps, ns, of a record sampled at ``t_s``."""
        publish_ns = codec.time_ns(t_s)
        if log_time_s is not None:
            return publish_ns, codec.time_ns(log_time_s)
        if self._clock is not None:
            return publish_ns, codec.time_ns(self._clock())
        return publish_ns, publish_ns

    def _write(
        self, topic: str, data: bytes, stamps: tuple[int, int], *, latch: str | None = None
    ) -> None:
        if self._closed:
            raise RuntimeError("recorder is closed")
        publish_ns, log_ns = stamps
        self._maybe_rotate(log_ns)
        self._ensure_started(log_ns)
        self._add(topic, data, publish_ns, log_ns, latch=latch)

    def _ensure_started(self, log_ns: int) -> None:
        if self._file_start_ns is not None:
            return
        self._file_start_ns = log_ns
        # The whole resolved configuration is the first message of every file.
        self._add(codec.TOPIC_CONFIG, codec.dumps(self._resolved), log_ns, log_ns, latch="")
        if self._waypoints is not None:
            self._add(codec.TOPIC_WAYPOINTS, self._waypoints, log_ns, log_ns, latch="")

    def _add(
        self, topic: str, data: bytes, publish_ns: int, log_ns: int, *, latch: str | None = None
    ) -> None:
        """Write one message; ``latch``: a live viewer connecting later gets it too."""
        cid = self._channel(topic)
        seq = self._sequence[cid] + 1
        self._sequence[cid] = seq
        self._writer.add_message(cid, log_ns, data, publish_ns, seq)
        if self._live is not None:
            self._live.publish(encode.channel_spec(topic), data, log_ns=log_ns, latch=latch)
        if self._chunk_start_ns is None:
            self._chunk_start_ns = log_ns
        age_ns = self._cfg.max_chunk_age_s * 1e9
        if age_ns > 0 and log_ns - self._chunk_start_ns >= age_ns:
            # Close the chunk and push it to the OS so a kill loses at most this much time;
            # fsync so a power cut does too.
            self._writer.flush()
            if self._cfg.fsync and self._target.owns_streams:
                os.fsync(self._stream.fileno())
            self._chunk_start_ns = None

    def _maybe_rotate(self, log_ns: int) -> None:
        if not self._target.owns_streams or self._file_start_ns is None:
            return
        size = self._stream.tell() - self._bytes_base
        too_big = size >= self._cfg.rotate_size_mib * 1024 * 1024
        rt = self._cfg.rotate_time_s
        too_old = rt > 0 and log_ns - self._file_start_ns >= rt * 1e9
        if too_big or too_old:
            self._finish_file()
            self._start_file()

    # --- the public writing methods ---------------------------------------------------------

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        """An MCAP metadata record (e.g. ``"ofpilot.world"`` with ``{"toml": ...}``); repeated
        in every rotated file."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"metadata name must be a non-empty string, got {name!r}")
        bad = [k for k, v in data.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise ValueError(f"metadata {name!r}: keys and values must be strings, bad keys {bad}")
        if self._closed:
            raise RuntimeError("recorder is closed")
        self._metadata[name] = dict(data)
        self._writer.add_metadata(name, dict(data))

    def intrinsics(self, intrinsics: CameraIntrinsics) -> None:
        """The camera intrinsics the flow ran with (metadata ``"ofpilot.camera"``); replay uses
        them instead of re-deriving them from the configuration."""
        self.metadata("ofpilot.camera", encode.intrinsics_metadata(intrinsics))

    def waypoints(
        self,
        t_s: float,
        waypoints: Sequence[Waypoint],
        *,
        origin_down_m: float = 0.0,
        frame_origin_ned_m: tuple[float, float, float] | None = None,
    ) -> None:
        """The route a ``Guidance`` was constructed with, and its ``origin_down_m`` (m);
        record it whenever a new ``Guidance`` is made (replay does the same). Repeated at the
        start of every rotated file. ``frame_origin_ned_m``: the point of the autopilot's
        local frame (north, east, down, m) the waypoints are relative to -- the pose at
        engage; None: they are in the local frame."""
        data = encode.waypoints_record(
            t_s, waypoints, origin_down_m=origin_down_m, frame_origin_ned_m=frame_origin_ned_m
        )
        self._waypoints = data
        if self._closed:
            raise RuntimeError("recorder is closed")
        ns = codec.time_ns(t_s)
        self._maybe_rotate(ns)
        if self._file_start_ns is None:
            self._ensure_started(ns)  # writes the waypoints right after the configuration
        else:
            self._add(codec.TOPIC_WAYPOINTS, data, ns, ns, latch="")

    def frame(
        self,
        t_s: float,
        image: np.ndarray,
        *,
        log_time_s: float | None = None,
        decimate: bool = True,
    ) -> bool:
        """A camera frame (uint8 (H, W) gray or (H, W, 3) BGR) as JPEG ``foxglove.CompressedImage``
        on ``/camera/image``; only every ``frame_decimation``-th call is recorded (``decimate``
        False: this one is, the caller decimated). Returns whether this frame was recorded."""
        encode.check_image(image, name="frame")
        n = self._frame_count
        self._frame_count += 1
        if decimate and n % self._cfg.frame_decimation:
            return False
        data = encode.jpeg_image(image, t_ns=codec.time_ns(t_s), quality=self._cfg.jpeg_quality)
        self._write(codec.TOPIC_FRAME, data, self._stamps(t_s, log_time_s))
        return True

    def prepared_frame(
        self,
        t_s: float,
        gray: np.ndarray,
        *,
        body_rates: BodyRates | None = None,
        body_velocity: BodyVelocity | None = None,
        attitude: Attitude | None = None,
        log_time_s: float | None = None,
    ) -> None:
        """The exact processed frame the flow consumed (uint8 (H, W)), lossless PNG on
        ``/flow/prepared``, plus the body rates, body velocity and exposure attitude handed to
        the flow step with it on ``/flow/body_rates`` (replay feeds them back bit for bit)."""
        if not self._cfg.prepared_frames:
            return
        encode.check_image(gray, name="prepared frame", gray_only=True)
        data = encode.png_image(gray, t_ns=codec.time_ns(t_s))
        self._write(codec.TOPIC_PREPARED, data, self._stamps(t_s, log_time_s))
        inputs = encode.flow_inputs_record(
            t_s, body_rates=body_rates, body_velocity=body_velocity, attitude=attitude
        )
        if inputs is not None:
            self._write(codec.TOPIC_BODY_RATES, inputs, self._stamps(t_s, log_time_s))

    def flow_sample(
        self,
        sample: FlowSample,
        field: tuple[np.ndarray, np.ndarray] | None = None,
        *,
        log_time_s: float | None = None,
    ) -> None:
        """A ``FlowSample`` on ``/flow/sample`` (JSON), stamped with ``t_curr_s``; with
        ``field`` = (u, v) and ``flow_overlay`` on, the field as arrows on ``/flow/overlay``."""
        if not isinstance(sample, FlowSample):
            raise TypeError(f"flow_sample expects a FlowSample, got {type(sample).__name__}")
        stamps = self._stamps(sample.t_curr_s, log_time_s)
        self._write(codec.TOPIC_FLOW, codec.dumps(sample), stamps)
        if field is not None and self._cfg.flow_overlay:
            ann = encode.flow_overlay(
                field,
                t_ns=stamps[0],
                step_px=self._cfg.flow_overlay_step_px,
                scale=self._cfg.flow_overlay_scale,
            )
            self._write(codec.TOPIC_OVERLAY, ann.encode(), stamps)

    def overlay(self, t_s: float, arrows: FlowArrows, *, log_time_s: float | None = None) -> None:
        """The flow field of the sample at ``t_s`` as arrows on ``/flow/overlay`` (with
        ``flow_overlay`` on): what ``flow_sample`` draws from a whole field, from arrows
        already sampled (the daemon's flow worker sends only those)."""
        if not self._cfg.flow_overlay:
            return
        ns = codec.time_ns(t_s)
        ann = encode.arrows_overlay(arrows, t_ns=ns, scale=self._cfg.flow_overlay_scale)
        self._write(codec.TOPIC_OVERLAY, ann.encode(), self._stamps(t_s, log_time_s))

    def guidance(
        self,
        output: GuidanceOutput,
        *,
        samples: Iterable[FlowSample] | None = None,
        vehicle: VehicleState | None = None,
        veto: bool = False,
        log_time_s: float | None = None,
    ) -> None:
        """A guidance tick (``Command`` or ``Hold``, every term) on ``/guidance/output``.

        Pass the tick's inputs (the flow samples and the vehicle state it consumed) so replay
        feeds guidance exactly the same ones: the samples by their ``t_curr_s``, the vehicle
        state whole. ``veto``: a hold the daemon decided before guidance saw the tick (fence,
        stale telemetry); recorded as ``"veto": true``, and replay does not step guidance on
        it."""
        data = encode.guidance_record(output, samples=samples, vehicle=vehicle, veto=veto)
        self._write(codec.TOPIC_GUIDANCE, data, self._stamps(output.time_s, log_time_s))

    def telemetry(self, state: VehicleState, *, log_time_s: float | None = None) -> None:
        """Vehicle state on ``/vehicle/state`` (JSON), plus ``foxglove.PoseInFrame`` on
        ``/vehicle/pose`` and the ``local_ned -> base_link`` ``FrameTransform`` on ``/tf``."""
        if not isinstance(state, VehicleState):
            raise TypeError(f"telemetry expects a VehicleState, got {type(state).__name__}")
        stamps = self._stamps(state.time_s, log_time_s)
        self._write(codec.TOPIC_TELEMETRY, codec.dumps(state), stamps)
        pose, tf = encode.vehicle_pose(state, t_ns=stamps[0])
        self._write(codec.TOPIC_POSE, pose, stamps)
        if not self._tf_written:
            self._tf_written = True
            static = encode.ned_in_world(t_ns=stamps[0])
            self._write(codec.TOPIC_TF, static, stamps, latch="static")
        self._write(codec.TOPIC_TF, tf, stamps)

    def truth(self, state: VehicleState, *, log_time_s: float | None = None) -> None:
        """A simulator's ground truth in the local frame (``AutopilotLink.ground_truths``) on
        ``/vehicle/truth`` (JSON): what a flight is judged from afterwards."""
        if not isinstance(state, VehicleState):
            raise TypeError(f"truth expects a VehicleState, got {type(state).__name__}")
        self._write(codec.TOPIC_TRUTH, codec.dumps(state), self._stamps(state.time_s, log_time_s))

    def setpoint(self, sp: Setpoint, *, log_time_s: float | None = None) -> None:
        """A setpoint as sent to the autopilot, on ``/setpoint`` (``kind`` says guidance or
        hold-here)."""
        if not isinstance(sp, Setpoint):
            raise TypeError(f"setpoint expects a Setpoint, got {type(sp).__name__}")
        self._write(codec.TOPIC_SETPOINT, codec.dumps(sp), self._stamps(sp.time_s, log_time_s))

    def relayed_pose(self, pose: RelayedPose, *, log_time_s: float | None = None) -> None:
        """An external pose as relayed to the autopilot, on ``/pose/relayed`` (JSON, stamped
        with its capture time) and as ``foxglove.PoseInFrame`` on ``/pose/external`` in the
        local NED frame, beside the autopilot's own estimate on ``/vehicle/pose``."""
        if not isinstance(pose, RelayedPose):
            raise TypeError(f"relayed_pose expects a RelayedPose, got {type(pose).__name__}")
        stamps = self._stamps(pose.time_s, log_time_s)
        self._write(codec.TOPIC_RELAYED_POSE, codec.dumps(pose), stamps)
        self._write(codec.TOPIC_EXTERNAL_POSE, encode.external_pose(pose, t_ns=stamps[0]), stamps)

    def event(
        self, t_s: float, name: str, *, log_time_s: float | None = None, **fields: Any
    ) -> None:
        """A named event (mode change, fault, engage, drop report) with free-form fields, on
        ``/events``. Fault events are named ``fault.<what>`` by convention."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"event name must be a non-empty string, got {name!r}")
        data = encode.event_record(t_s, name, fields)
        self._write(codec.TOPIC_EVENT, data, self._stamps(t_s, log_time_s))
