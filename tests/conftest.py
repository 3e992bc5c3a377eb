"""Session set-up shared by every test."""

from __future__ import annotations

import math

import pytest

from ofpilot.cpu import prefer_512_bit_vectors


def pytest_configure() -> None:
    prefer_512_bit_vectors()  # as the ofpilot command does, before any kernel module loads


@pytest.fixture(scope="session", autouse=True)
def _numba_kernels_compiled() -> None:
    """Compile (or load from numba's on-disk cache) the render and flow kernels once, before
    any test runs, in this process: the caches they write are what every flow worker and
    daemon process of the tests then loads. On a clean checkout the first daemon test's flow
    worker otherwise spends 10 s or more compiling while the test's budget runs (the daemon's
    own cold start is measured by ``ofpilot bench daemon``, not by these tests)."""
    from ofpilot.camera.config import CameraConfig
    from ofpilot.flow.config import FlowConfig
    from ofpilot.flow.frames import prepare_frame
    from ofpilot.flow.sample import FlowEstimator
    from ofpilot.messages import Attitude, BodyRates, BodyVelocity
    from ofpilot.sim.render import Renderer
    from ofpilot.sim.world import load_world

    camera = CameraConfig(width_px=160, height_px=120)
    renderer = Renderer(load_world("l-shape"), intrinsics=camera.intrinsics(), mount_pitch_rad=0.0)
    config = FlowConfig()
    estimator = FlowEstimator(config, camera.intrinsics())
    for i in range(3):
        north = 0.1 * i
        image = renderer.render(
            north_m=north, east_m=0.0, down_m=-1.5, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0
        )
        estimator.update(
            prepare_frame(image, config=config),
            t_s=0.125 * i,
            body_rates=BodyRates(0.0, 0.0, 0.01),
            body_velocity=BodyVelocity(0.8, 0.0, 0.0),
            attitude=Attitude(0.125 * i, 0.0, 0.0, 0.01 * i),
        )
    assert math.isfinite(float(image.mean()))
