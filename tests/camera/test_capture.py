"""The OpenCV capture edge: replayed video through real OpenCV; device faults with a fake device."""

from __future__ import annotations

import asyncio
import itertools
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from ofpilot.camera import capture
from ofpilot.camera.capture import CameraEnded, CameraError, Frame, OpenCVCamera


def write_video(path: Path, frames: int, size: tuple[int, int] = (64, 48)) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 8.0, size)
    assert writer.isOpened()
    images = []
    for i in range(frames):
        img = cv2.GaussianBlur(rng.integers(0, 255, (size[1], size[0], 3), np.uint8), (5, 5), 0)
        cv2.putText(img, str(i), (5, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
        writer.write(img)
        images.append(img)
    writer.release()
    return images


def counter_clock() -> capture.Clock:
    ticks = itertools.count()
    return lambda: next(ticks) * 0.125


async def collect(cam: OpenCVCamera, limit: int = 1000) -> list[Frame]:
    out: list[Frame] = []
    async for f in cam.frames():
        out.append(f)
        if len(out) >= limit:
            break
    return out


async def test_replayed_video_delivers_every_frame_then_ends(tmp_path: Path) -> None:
    video = tmp_path / "flight.avi"
    originals = write_video(video, 12)
    cam = OpenCVCamera(str(video), width_px=64, height_px=48, fps_hz=8, clock=counter_clock())
    frames: list[Frame] = []

    async def drain() -> None:
        async for f in cam.frames():
            frames.append(f)

    with pytest.raises(CameraEnded):
        await drain()
    assert [f.index for f in frames] == list(range(12))
    assert all(f.image.shape == (48, 64, 3) and f.image.dtype == np.uint8 for f in frames)
    assert all(b.t_s > a.t_s for a, b in itertools.pairwise(frames))
    # MJPG is lossy, but each decoded frame must be the one written at that position.
    errors = [
        np.abs(f.image.astype(int) - o.astype(int)).mean()
        for f, o in zip(frames, originals, strict=True)
    ]
    shifted = np.abs(frames[0].image.astype(int) - originals[5].astype(int)).mean()
    assert max(errors) < 10 < shifted


def test_missing_source_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(CameraError, match="could not be opened"):
        capture.open_capture(str(tmp_path / "nope.avi"), 64, 48, 8)


class FakeDevice:
    """Stands in for a USB camera (none here): scripted read results."""

    def __init__(self, script: list[object]) -> None:
        self.script = list(script)
        self.released = False

    def read(self) -> tuple[bool, object]:
        item = self.script.pop(0) if self.script else "lost"
        if isinstance(item, str):
            return False, None
        if isinstance(item, float):
            time.sleep(item)
            return True, np.zeros((48, 64, 3), np.uint8)
        return True, item

    def release(self) -> None:
        self.released = True

    def isOpened(self) -> bool:
        return True


GOOD = np.full((48, 64, 3), 128, np.uint8)


def device_camera(monkeypatch: pytest.MonkeyPatch, devices: list[object]) -> OpenCVCamera:
    opened = iter(devices)

    def fake_open(*_: object) -> object:
        dev = next(opened, None)
        if dev is None:
            raise CameraError("camera source '/dev/video9' could not be opened")
        return dev

    monkeypatch.setattr(capture, "open_capture", fake_open)
    return OpenCVCamera(
        "/dev/video9",
        width_px=64,
        height_px=48,
        fps_hz=8,
        clock=counter_clock(),
        stall_timeout_s=0.05,
        reopen_attempts=2,
        reopen_backoff_s=0.001,
    )


async def test_corrupt_frames_are_dropped_and_counted(monkeypatch: pytest.MonkeyPatch) -> None:
    bad = [
        np.zeros((0, 0), np.uint8),
        np.zeros((48, 64), np.float32),
        np.zeros((4, 4, 2), np.uint8),
    ]
    cam = device_camera(monkeypatch, [FakeDevice([GOOD, *bad, GOOD])])
    frames = await collect(cam, limit=2)
    assert len(frames) == 2
    assert cam.frames_corrupt == 3
    assert [f.index for f in frames] == [0, 1]


async def test_vanished_device_is_reopened(monkeypatch: pytest.MonkeyPatch) -> None:
    first, second = FakeDevice([GOOD, "lost"]), FakeDevice([GOOD, GOOD])
    cam = device_camera(monkeypatch, [first, second])
    frames = await collect(cam, limit=3)
    assert len(frames) == 3
    assert first.released


async def test_device_that_never_returns_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    cam = device_camera(monkeypatch, [FakeDevice([GOOD, "lost"])])
    with pytest.raises(CameraError, match="did not come back after 2 attempts"):
        await collect(cam)


async def test_stall_is_counted_and_stream_resumes(monkeypatch: pytest.MonkeyPatch) -> None:
    cam = device_camera(monkeypatch, [FakeDevice([GOOD, 0.3, GOOD])])
    frames = await collect(cam, limit=3)
    assert len(frames) == 3
    assert cam.stalls == 1


class TrackingDevice(FakeDevice):
    """Records whether release() ran while a read was still in progress."""

    def __init__(self, script: list[object]) -> None:
        super().__init__(script)
        self.reading = False
        self.released_during_read = False

    def read(self) -> tuple[bool, object]:
        self.reading = True
        try:
            return super().read()
        finally:
            self.reading = False

    def release(self) -> None:
        self.released_during_read = self.reading
        super().release()


async def test_cancel_during_a_stalled_read_waits_before_releasing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    dev = TrackingDevice([GOOD, 0.4, GOOD])
    cam = device_camera(monkeypatch, [dev])
    task = asyncio.create_task(collect(cam, limit=10))
    await asyncio.sleep(0.15)  # the second read is now blocked in its thread
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert dev.released
    assert not dev.released_during_read
