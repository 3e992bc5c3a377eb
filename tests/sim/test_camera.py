"""The rendered camera against the fake autopilot over real sockets: it renders from the pose
``camera.sim_pose`` names, and a ground truth that stops arriving is a stall."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np
import pytest
from structlog.testing import capture_logs

from ofpilot.camera.capture import Frame
from ofpilot.config import OfpilotConfig
from ofpilot.errors import ConfigError
from ofpilot.fakeap.autopilot import FakeAutopilot, FakeAutopilotConfig
from ofpilot.link import open_link
from ofpilot.sim.camera import RenderedCamera
from tests.link.conftest import free_udp_port

START = (0.5, 0.2, 0.3)  # north_m, east_m, yaw_rad: inside the L-shape's first leg
OFFSET = (0.5, -0.4, -0.3)  # the fake's estimate minus its truth, m


def _config(port: int, sim_pose: str) -> OfpilotConfig:
    return OfpilotConfig.model_validate(
        {
            "camera": {
                "source": "sim:l-shape",
                "width_px": 80,
                "height_px": 60,
                "hfov_deg": 90.0,
                "fps_hz": 10.0,
                "sim_pose": sim_pose,
            },
            "link": {
                "url": f"udpin://127.0.0.1:{port}",
                "autopilot": "px4",
                "backend": "pymavlink",
                "connect_timeout_s": 5.0,
            },
        }
    )


def _fake(port: int) -> FakeAutopilot:
    return FakeAutopilot(
        FakeAutopilotConfig(
            personality="px4",
            offboard_local=("127.0.0.1", 0),
            offboard_remote=("127.0.0.1", port),
            gcs_local=None,
            start_north_m=START[0],
            start_east_m=START[1],
            start_yaw_rad=START[2],
            estimate_offset_m=OFFSET,
            z_wander_m=0.0,
        )
    )


async def _frames(camera: RenderedCamera, n: int, timeout_s: float = 10.0) -> list[Frame]:
    out: list[Frame] = []

    async def take() -> None:
        async for f in camera.frames():
            out.append(f)
            if len(out) == n:
                return

    await asyncio.wait_for(take(), timeout_s)
    return out


def _difference(image: np.ndarray, camera: RenderedCamera, pose: tuple[float, ...]) -> float:
    n, e, d, yaw = pose
    ref = camera.renderer.render(
        north_m=n, east_m=e, down_m=d, roll_rad=0.0, pitch_rad=0.0, yaw_rad=yaw
    )
    return float(np.mean(np.abs(image.astype(np.float64) - ref.astype(np.float64))))


@pytest.mark.parametrize("sim_pose", ["estimate", "truth"])
async def test_renders_from_the_pose_it_is_told_while_the_link_reports_the_estimate(
    sim_pose: str,
) -> None:
    port = free_udp_port()
    config = _config(port, sim_pose)
    truth = (START[0], START[1], 0.0, START[2])
    estimate = (START[0] + OFFSET[0], START[1] + OFFSET[1], OFFSET[2], START[2])
    async with _fake(port), open_link(config.link, ground_truth=sim_pose == "truth") as link:
        loop = asyncio.get_running_loop()
        camera = RenderedCamera("l-shape", config=config, link=link, clock=loop.time)
        frames = await _frames(camera, 3)
        reported = camera.latest
    assert reported is not None
    assert (reported.north_m, reported.east_m) == pytest.approx(estimate[:2], abs=1e-5)
    image = frames[-1].image
    to_truth, to_estimate = _difference(image, camera, truth), _difference(image, camera, estimate)
    if sim_pose == "truth":
        assert to_truth < 0.1 * to_estimate, (to_truth, to_estimate)
        p = camera.last_pose
        assert p is not None
        assert math.dist((p.north_m, p.east_m, p.down_m), truth[:3]) < 0.01
    else:
        assert to_estimate < 0.1 * to_truth, (to_truth, to_estimate)
    # Half a metre apart, the two views differ by far more than the truth's 1 cm steps.
    assert max(to_truth, to_estimate) > 5.0


async def test_a_truth_that_stops_is_a_stall_and_frames_resume_with_it() -> None:
    port = free_udp_port()
    config = _config(port, "truth")
    async with _fake(port) as ap, open_link(config.link, ground_truth=True) as link:
        loop = asyncio.get_running_loop()
        camera = RenderedCamera(
            "l-shape", config=config, link=link, clock=loop.time, stall_timeout_s=0.5
        )
        stamps: list[float] = []

        async def take() -> None:
            async for _ in camera.frames():
                stamps.append(loop.time())
                if len(stamps) == 3:
                    ap.stall_ground_truth(1.5)
                if len(stamps) == 6:
                    return

        with capture_logs() as logs:
            await asyncio.wait_for(take(), 15.0)
    gaps = np.diff(stamps)
    assert gaps.max() > 1.2, "no frame while the truth was missing"
    assert camera.skipped >= 10
    stalls = [e for e in logs if e["event"] == "camera_stall"]
    assert len(stalls) == 1, "one stall, logged once"
    assert stalls[0]["pose"] == "truth"
    assert any(e["event"] == "camera_resumed" for e in logs)
    assert camera.stalls == 1


async def test_without_the_truth_asked_for_no_frame_is_rendered() -> None:
    """A link opened without ``ground_truth`` brings none: the camera renders nothing rather
    than fall back on the estimate."""
    port = free_udp_port()
    config = _config(port, "truth")
    async with _fake(port), open_link(config.link) as link:
        loop = asyncio.get_running_loop()
        camera = RenderedCamera(
            "l-shape", config=config, link=link, clock=loop.time, stall_timeout_s=0.3
        )
        with capture_logs() as logs, pytest.raises(TimeoutError):
            await _frames(camera, 1, timeout_s=1.0)
    assert camera.latest is not None, "the estimate was there"
    assert [e["reason"] for e in logs if e["event"] == "camera_stall"] == ["no pose yet"]


def test_sim_pose_truth_needs_a_rendered_source() -> None:
    with pytest.raises(ValueError, match="rendered camera"):
        OfpilotConfig.model_validate({"camera": {"source": "0", "sim_pose": "truth"}})


def test_sim_pose_is_estimate_or_truth(tmp_path: Any) -> None:
    from ofpilot.config import load_config

    path = tmp_path / "c.toml"
    path.write_text('[camera]\nsource = "sim:l-shape"\nsim_pose = "ekf"\n')
    with pytest.raises(ConfigError, match=r"camera\.sim_pose"):
        load_config(path, use_environment=False)
    path.write_text('[camera]\nsource = "sim:l-shape"\nsim_pose = "truth"\n')
    assert load_config(path, use_environment=False).camera.sim_pose == "truth"
    assert OfpilotConfig().camera.sim_pose == "estimate"
