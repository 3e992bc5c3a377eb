"""Recorder configuration."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class RecordConfig(BaseModel):
    """What goes into the MCAP log and where."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = Field(True, description="Write an MCAP log.")
    directory: str = Field("logs", description="Directory for MCAP files.")
    rotate_size_mib: float = Field(
        512.0, gt=0, description="Start a new file once the current one reaches this size, MiB."
    )
    rotate_time_s: float = Field(
        0.0, ge=0, description="Start a new file after this much log time, s (0 = never)."
    )
    jpeg_quality: int = Field(
        75, ge=1, le=100, description="JPEG quality of recorded camera frames (1-100)."
    )
    frame_decimation: int = Field(
        1, ge=1, description="Record every N-th camera frame (1 = every frame)."
    )
    prepared_frames: bool = Field(
        True,
        description="Record the exact processed gray frames the flow consumed (lossless PNG); "
        "replay needs them.",
    )
    chunk_size_kib: int = Field(
        128,
        ge=1,
        description="MCAP chunk size, KiB. A killed writer loses at most the open chunk.",
    )
    max_chunk_age_s: float = Field(
        2.0,
        ge=0,
        description="Close the open chunk once it holds this much log time, s (0 = by size "
        "only). Bounds what a power cut loses.",
    )
    fsync: bool = Field(
        True,
        description="fsync the file each time the age rule closes a chunk, so the data "
        "survives a power cut, not only a killed process (files only; costs one fsync per "
        "max_chunk_age_s).",
    )
    compression: Literal["zstd", "lz4", "none"] = Field("zstd", description="Chunk compression.")
    flow_overlay: bool = Field(
        True, description="Record the flow field as foxglove.ImageAnnotations line overlays."
    )
    flow_overlay_step_px: int = Field(
        16, ge=1, description="Grid step of the flow overlay arrows, processing-size pixels."
    )
    flow_overlay_scale: float = Field(
        4.0, gt=0, description="Arrow length per pixel of flow in the overlay (dimensionless)."
    )
    live: bool = Field(
        False,
        description="Serve what is recorded live to Foxglove over its WebSocket protocol "
        "(Open connection -> Foxglove WebSocket, ws://live_host:live_port), the same channels "
        "as the log; with recording off, served all the same. A port that cannot be had is "
        "said in one log line and the daemon flies on without it. `ofpilot run --live` too.",
    )
    live_host: str = Field(
        "127.0.0.1",
        min_length=1,
        description="Address the live view listens on: 127.0.0.1 this machine only; 0.0.0.0 "
        "every interface (anyone on that network can watch the flight).",
    )
    live_port: int = Field(
        8765, ge=0, le=65535, description="Port of the live view (0: any free one)."
    )
    queue_size: int = Field(
        512,
        ge=1,
        description="Threaded recorder: high-rate records (frames, flow samples, telemetry, "
        "setpoints, relayed poses) that may wait for the writer thread; beyond this new ones "
        "are dropped and counted. Events, guidance ticks and metadata are never dropped.",
    )
