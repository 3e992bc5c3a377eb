"""The OpenCV capture edge: replayed video through real OpenCV; device faults with a fake device."""

from __future__ import annotations

import asyncio
import itertools
import re
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from structlog.testing import capture_logs

from ofpilot.camera import capture
from ofpilot.camera.capture import CameraEnded, CameraError, Frame, OpenCVCamera


def write_video(
    path: Path, frames: int, size: tuple[int, int] = (64, 48), *, fps_hz: float = 8.0
) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps_hz, size)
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


async def read_to_end(cam: OpenCVCamera) -> tuple[list[Frame], CameraEnded]:
    """Every frame ``cam`` delivers, and the ``CameraEnded`` it ends with."""
    frames: list[Frame] = []

    async def drain() -> None:
        async for f in cam.frames():
            frames.append(f)

    with pytest.raises(CameraEnded) as ended:
        await drain()
    return frames, ended.value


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


def matches(image: np.ndarray, original: np.ndarray) -> bool:
    """Whether a decoded MJPG frame is ``original`` (lossy: a small mean error)."""
    return bool(np.abs(image.astype(int) - original.astype(int)).mean() < 10)


@pytest.mark.parametrize(
    ("file_hz", "camera_hz", "n_frames"),
    [(8.0, 8.0, 17), (4.0, 30.0, 9)],
    ids=["file-at-the-camera-rate", "file-slower-than-camera-rate"],
)
async def test_video_is_delivered_at_its_own_frame_rate(
    tmp_path: Path, file_hz: float, camera_hz: float, n_frames: int
) -> None:
    video = tmp_path / "flight.avi"
    write_video(video, n_frames, fps_hz=file_hz)
    cam = OpenCVCamera(
        str(video), width_px=64, height_px=48, fps_hz=camera_hz, clock=time.monotonic
    )
    t0 = time.monotonic()
    frames, _ = await read_to_end(cam)
    wall_s = time.monotonic() - t0
    video_s = (n_frames - 1) / file_hz  # 2 s: first frame at 0, last at 2 s
    assert len(frames) == n_frames
    # Generous lower bounds only (a loaded machine is late, never early). Unpaced, the file
    # took milliseconds; paced at the camera's rate, the slower file would take 0.27 s.
    assert wall_s >= 0.75 * video_s
    assert frames[-1].t_s - frames[0].t_s >= 0.75 * video_s


async def test_unpaced_video_is_delivered_without_waiting(tmp_path: Path) -> None:
    video = tmp_path / "flight.avi"
    write_video(video, 17, fps_hz=2.0)  # 8 s of video
    cam = OpenCVCamera(
        str(video), width_px=64, height_px=48, fps_hz=8, clock=time.monotonic, paced=False
    )
    t0 = time.monotonic()
    frames, _ = await read_to_end(cam)
    assert len(frames) == 17
    assert time.monotonic() - t0 < 6.0  # paced it would take 8 s


def damage_frame(video: Path, index: int, n_frames: int) -> None:
    """Overwrite frame ``index`` of an MJPG video (one JPEG image per frame, SOI to EOI)
    with zeros, as a bad sector or a torn write would leave it."""
    data = bytearray(video.read_bytes())
    starts = [m.start() for m in re.finditer(rb"\xff\xd8\xff", data)]
    assert len(starts) == n_frames, "one JPEG start of image per frame"
    end = data.index(b"\xff\xd9", starts[index]) + 2
    data[starts[index] : end] = bytes(end - starts[index])
    video.write_bytes(bytes(data))


async def test_a_corrupt_frame_in_a_video_is_dropped_counted_and_logged(tmp_path: Path) -> None:
    video = tmp_path / "flight.avi"
    originals = write_video(video, 16)
    damage_frame(video, 5, 16)
    cam = OpenCVCamera(
        str(video), width_px=64, height_px=48, fps_hz=8, clock=counter_clock(), paced=False
    )
    with capture_logs() as logs:
        frames, ended = await read_to_end(cam)
    assert "15 frames (1 corrupt, dropped)" in str(ended)
    # Every frame but the damaged one, in order, and the video read to its end.
    assert len(frames) == 15
    assert cam.frames_corrupt == 1
    assert [f.index for f in frames] == list(range(15))
    expected = originals[:5] + originals[6:]
    assert all(matches(f.image, o) for f, o in zip(frames, expected, strict=True))
    corrupt = [e for e in logs if e["event"] == "camera_frame_corrupt"]
    assert [e["dropped"] for e in corrupt] == [1]
    (end,) = [e for e in logs if e["event"] == "camera_ended"]
    assert end["frames"] == 15
    assert end["corrupt"] == 1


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
