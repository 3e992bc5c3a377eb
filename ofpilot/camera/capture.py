"""Frame sources: a real OpenCV capture (USB camera, video file, stream URL).

A source is an async iterator of ``Frame``. Blocking OpenCV reads run in a worker thread so the
event loop never waits on the camera. Every frame is stamped with the injected monotonic clock
at the moment the read returned (the capture time the flow and derotation use).

Faults (docs/design.md §6), each a log event:

* ``camera_frame_corrupt`` — a read returned an empty / wrongly shaped / non-uint8 image, or
  (a video file) a frame failed to decode: the frame is dropped and counted, the stream goes on.
* ``camera_stall`` — no frame for ``stall_timeout_s``: logged once per stall; nothing is
  yielded, so guidance sees no fresh flow and holds.
* ``camera_lost`` — the device stopped delivering (read failed): a live device is reopened with
  a bounded backoff; after ``reopen_attempts`` failures ``CameraError`` is raised.
* ``camera_ended`` — a video file has no more frames (``VIDEO_END_FAILED_READS`` reads in a row
  failed): ``CameraEnded`` is raised, which ends the daemon as a camera gone for good does.

A video file is delivered at its own frame rate, as a live camera delivers frames, not as fast
as it decodes: the daemon's flow worker would drop nearly all of them.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
import structlog

from ofpilot.errors import OfpilotError

log = structlog.get_logger("ofpilot.camera")

Clock = Callable[[], float]

VIDEO_END_FAILED_READS = 5
"""A video file has ended when this many reads in a row fail; fewer failed reads followed by a
good frame were frames that did not decode (dropped and counted)."""

MAX_VIDEO_RATE_HZ = 1000.0
"""A video's own frame rate above this (or none, or not finite) is not believed."""


class CameraError(OfpilotError):
    """The camera cannot deliver frames (could not open, or vanished for good)."""


class CameraEnded(CameraError):
    """A finite source (a video file) has no more frames."""


@dataclass(frozen=True, slots=True)
class Frame:
    """One captured image.

    ``image`` is H×W×3 BGR uint8 or H×W gray uint8; ``t_s`` the capture time on the injected
    monotonic clock; ``index`` counts frames delivered by this source (0, 1, 2, ...).
    """

    t_s: float
    image: np.ndarray
    index: int


class FrameSource(Protocol):
    """Anything that yields frames: the OpenCV capture, the simulator's renderer, a replay."""

    def frames(self) -> AsyncIterator[Frame]: ...


def _is_file_like(source: str) -> bool:
    return not source.isdigit() and not source.startswith("/dev/")


def _is_video_file(source: str) -> bool:
    return _is_file_like(source) and "://" not in source


def open_capture(source: str, width_px: int, height_px: int, fps_hz: float) -> cv2.VideoCapture:
    """An opened ``VideoCapture``; a device is asked for this size and rate (a file is not
    touched). Raises ``CameraError`` when it does not open."""
    cap = cv2.VideoCapture(int(source)) if source.isdigit() else cv2.VideoCapture(source)
    if not cap.isOpened():
        cap.release()
        raise CameraError(f"camera source {source!r} could not be opened")
    if not _is_file_like(source):
        # Devices honour these (or ignore them); files must not be touched.
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, width_px)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height_px)
        cap.set(cv2.CAP_PROP_FPS, fps_hz)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
    return cap


def valid_image(image: object) -> bool:
    """A usable frame: a non-empty uint8 gray (H×W) or colour (H×W×3) array."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.size == 0:
        return False
    return image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)


class OpenCVCamera:
    """An OpenCV ``VideoCapture`` as an async frame source.

    Parameters
    ----------
    source
        Device index (``"0"``), device path, video file or stream URL.
    clock
        Monotonic clock in seconds (the daemon passes ``time.monotonic``).
    paced
        For a video file: deliver frames at the file's own frame rate (``fps_hz`` where the file
        does not say), as a live camera delivers them. False: as fast as they decode.
    """

    def __init__(
        self,
        source: str,
        *,
        width_px: int,
        height_px: int,
        fps_hz: float,
        clock: Clock,
        stall_timeout_s: float = 1.0,
        reopen_attempts: int = 5,
        reopen_backoff_s: float = 0.5,
        paced: bool = True,
        release_timeout_s: float = 2.0,
    ) -> None:
        if stall_timeout_s <= 0:
            raise ValueError(f"stall_timeout_s must be positive, got {stall_timeout_s!r}")
        self.source = source
        self.width_px = width_px
        self.height_px = height_px
        self.fps_hz = fps_hz
        self.clock = clock
        self.stall_timeout_s = stall_timeout_s
        self.reopen_attempts = reopen_attempts
        self.reopen_backoff_s = reopen_backoff_s
        self.paced = paced
        self.release_timeout_s = release_timeout_s
        self.frames_delivered = 0
        self.frames_corrupt = 0
        self.stalls = 0

    async def _open(self) -> cv2.VideoCapture:
        return await asyncio.to_thread(
            open_capture, self.source, self.width_px, self.height_px, self.fps_hz
        )

    async def _reopen(self, cap: cv2.VideoCapture) -> cv2.VideoCapture:
        await asyncio.to_thread(cap.release)
        for attempt in range(1, self.reopen_attempts + 1):
            await asyncio.sleep(self.reopen_backoff_s * attempt)
            try:
                new = await self._open()
            except CameraError:
                log.warning("camera_reopen_failed", source=self.source, attempt=attempt)
                continue
            log.info("camera_reopened", source=self.source, attempt=attempt)
            return new
        raise CameraError(
            f"camera {self.source!r} vanished and did not come back after "
            f"{self.reopen_attempts} attempts"
        )

    def _video_rate_hz(self, cap: cv2.VideoCapture) -> float:
        """The video file's own frame rate, Hz; ``fps_hz`` where the file does not say."""
        rate = float(cap.get(cv2.CAP_PROP_FPS))
        if math.isfinite(rate) and 0.0 < rate <= MAX_VIDEO_RATE_HZ:
            return rate
        log.warning("video_rate_unknown", source=self.source, reported=rate, using_hz=self.fps_hz)
        return self.fps_hz

    async def frames(self) -> AsyncIterator[Frame]:
        cap = await self._open()
        is_file = _is_video_file(self.source)
        pace_hz = self._video_rate_hz(cap) if is_file and self.paced else None
        log.info("camera_opened", source=self.source, paced_hz=pace_hz)
        read: asyncio.Future[tuple[bool, np.ndarray]] | None = None
        failed_reads = 0  # in a row (video files)
        try:
            next_due = self.clock()
            while True:
                if pace_hz is not None:
                    # A frame that failed to decode keeps its slot, as on a live camera.
                    delay = next_due - self.clock()
                    if delay > 0:
                        await asyncio.sleep(delay)
                    next_due = max(next_due + 1.0 / pace_hz, self.clock())
                read = asyncio.ensure_future(asyncio.to_thread(cap.read))
                stalled = False
                while True:
                    done, _ = await asyncio.wait({read}, timeout=self.stall_timeout_s)
                    if done:
                        break
                    if not stalled:
                        stalled = True
                        self.stalls += 1
                        log.warning(
                            "camera_stall", source=self.source, timeout_s=self.stall_timeout_s
                        )
                ok, image = read.result()
                t_s = self.clock()
                if stalled:
                    log.info("camera_resumed", source=self.source)
                if not ok:
                    if not is_file:
                        log.warning("camera_lost", source=self.source)
                        cap = await self._reopen(cap)
                        continue
                    failed_reads += 1
                    if failed_reads < VIDEO_END_FAILED_READS:
                        continue  # a frame that did not decode, or the end: the next read says
                    log.info(
                        "camera_ended",
                        source=self.source,
                        frames=self.frames_delivered,
                        corrupt=self.frames_corrupt,
                    )
                    raise CameraEnded(
                        f"video {self.source!r} ended after {self.frames_delivered} frames "
                        f"({self.frames_corrupt} corrupt, dropped)"
                    )
                if failed_reads:
                    # Frames came after the failed reads: those frames were corrupt.
                    self.frames_corrupt += failed_reads
                    log.warning(
                        "camera_frame_corrupt",
                        source=self.source,
                        reason="did not decode",
                        frames=failed_reads,
                        dropped=self.frames_corrupt,
                    )
                    failed_reads = 0
                if not valid_image(image):
                    self.frames_corrupt += 1
                    log.warning(
                        "camera_frame_corrupt",
                        source=self.source,
                        shape=getattr(image, "shape", None),
                        dropped=self.frames_corrupt,
                    )
                    continue
                frame = Frame(t_s=t_s, image=image, index=self.frames_delivered)
                self.frames_delivered += 1
                yield frame
        finally:
            # VideoCapture is not thread-safe: never release it under a read still running in
            # its worker thread (a stalled device); wait for that read a little, else leave it.
            if read is not None and not read.done():
                await asyncio.wait({read}, timeout=self.release_timeout_s)
            if read is None or read.done():
                with contextlib.suppress(Exception):
                    cap.release()
            else:
                log.warning("camera_release_skipped", source=self.source, reason="read hung")
