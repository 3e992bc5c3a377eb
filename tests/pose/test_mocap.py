"""The motioncapture source: the library's blocking calls in a thread of their own, frames
converted and stamped, a server that is not there or goes away retried. A stand-in library
runs everywhere; the real package's mock system where it is installed."""

from __future__ import annotations

import asyncio
import importlib.util
import math
import threading
import time
from types import SimpleNamespace
from typing import Any

import pytest

from ofpilot.messages import ExternalPose
from ofpilot.pose.config import MotionCaptureConfig
from ofpilot.pose.mocap import MotionCaptureSource
from ofpilot.pose.source import PoseError


def rotation(w: float, x: float, y: float, z: float) -> SimpleNamespace:
    return SimpleNamespace(w=w, x=x, y=y, z=z)


class StandInServer:
    """What ``motioncapture.connect`` returns: frames at 100 Hz; the vehicle's body is
    missing from every 5th; after ``lose_after`` frames the connection drops once."""

    def __init__(self, lib: StandInLibrary) -> None:
        self.lib = lib
        self.frame = 0
        self.rigidBodies: dict[str, Any] = {}

    def waitForNextFrame(self) -> None:
        time.sleep(0.01)
        self.frame += 1
        lib = self.lib
        lib.frames += 1
        if lib.lose_after is not None and lib.frames == lib.lose_after:
            raise RuntimeError("connection reset by peer")
        body = SimpleNamespace(
            position=[1.0, 2.0, 0.5 + 0.001 * lib.frames],
            rotation=rotation(math.cos(0.25), 0.0, 0.0, math.sin(0.25)),  # yaw 0.5 rad (ENU)
        )
        self.rigidBodies = {"other": body} if self.frame % 5 == 0 else {"cf1": body}


class StandInLibrary:
    def __init__(self, *, refuse: int = 0, lose_after: int | None = None) -> None:
        self.refuse = refuse
        self.lose_after = lose_after
        self.connects: list[tuple[str, dict[str, str]]] = []
        self.frames = 0
        self.threads: set[str] = set()

    def connect(self, kind: str, cfg: dict[str, str]) -> StandInServer:
        self.threads.add(threading.current_thread().name)
        self.connects.append((kind, dict(cfg)))
        if len(self.connects) <= self.refuse:
            raise RuntimeError("Error connecting")
        return StandInServer(self)


async def collect(source: MotionCaptureSource, n: int, timeout_s: float) -> list[ExternalPose]:
    out: list[ExternalPose] = []

    async def run() -> None:
        async for p in source.poses():
            out.append(p)
            if len(out) >= n:
                return

    await asyncio.wait_for(run(), timeout_s)
    return out


def config(**kw: Any) -> MotionCaptureConfig:
    base: dict[str, Any] = {
        "type": "vicon",
        "hostname": "10.0.0.5",
        "rigid_body": "cf1",
        "reconnect_s": 0.05,
        "options": {"enable_objects": "true"},
    }
    return MotionCaptureConfig.model_validate({**base, **kw})


async def test_frames_become_ned_poses_stamped_on_the_daemon_clock() -> None:
    lib = StandInLibrary(refuse=2)
    src = MotionCaptureSource(config(), frame="enu", clock=time.monotonic, library=lib)
    t0 = time.monotonic()
    poses = await collect(src, 20, 10.0)
    assert lib.connects[0] == ("vicon", {"hostname": "10.0.0.5", "enable_objects": "true"})
    assert len(lib.connects) == 3  # refused twice, retried
    assert src.rejected["connect_failed"] == 2
    assert lib.threads == {"ofpilot-motioncapture"}  # never on the event loop
    for p in poses:
        assert (p.north_m, p.east_m) == (2.0, 1.0)
        assert -0.6 < p.down_m < -0.5
        assert p.euler_rad()[2] == pytest.approx(math.pi / 2 - 0.5)
        assert t0 <= p.time_s == p.received_s <= time.monotonic()
    assert src.rejected["rigid_body_missing"] >= 3  # every 5th frame lacked the body


async def test_a_lost_connection_is_reconnected() -> None:
    lib = StandInLibrary(lose_after=10)
    src = MotionCaptureSource(config(), frame="enu", clock=time.monotonic, library=lib)
    poses = await collect(src, 25, 10.0)
    assert len(poses) == 25
    assert len(lib.connects) == 2
    assert src.rejected["connection_lost"] == 1


async def test_without_the_package_the_source_says_how_to_install_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import builtins

    real_import = builtins.__import__

    def no_motioncapture(name: str, *a: Any, **k: Any) -> Any:
        if name == "motioncapture":
            raise ImportError("No module named 'motioncapture'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_motioncapture)
    src = MotionCaptureSource(config(), frame="enu", clock=time.monotonic)
    with pytest.raises(PoseError, match=r"pip install 'ofpilot\[mocap\]'"):
        await collect(src, 1, 2.0)


@pytest.mark.skipif(
    importlib.util.find_spec("motioncapture") is None,
    reason="the motioncapture package is not installed (pip install 'ofpilot[mocap]')",
)
async def test_the_real_library_mock_system() -> None:
    cfg = config(
        type="mock",
        hostname="localhost",
        options={"rigid_bodies": "cf1(1.0,2.0,3.0,1.0,0.0,0.0,0.0)"},
    )
    src = MotionCaptureSource(cfg, frame="enu", clock=time.monotonic)
    poses = await collect(src, 10, 10.0)
    for p in poses:
        assert (p.north_m, p.east_m, p.down_m) == (2.0, 1.0, -3.0)
        assert p.euler_rad()[2] == pytest.approx(math.pi / 2)
    t = [p.time_s for p in poses]
    assert t == sorted(t)
