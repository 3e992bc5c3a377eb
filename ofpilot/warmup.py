"""``python -m ofpilot.warmup``: compile the numba flow, render and world kernels into numba's
cache now.

Compiling takes 10-20 s once per install (the cache is kept beside the sources); without this
the first ``ofpilot sim run`` or flight pays it, silently, in its first flow step (or its first
rendered frame). ``make venv`` runs it after the install, with a line saying so; ``ofpilot sitl``
runs it before its first flight.
"""

from __future__ import annotations

import math
import time

from ofpilot.cpu import prefer_512_bit_vectors


def compile_kernels() -> float:
    """Run every flow kernel once on small frame pairs; the seconds it took.

    A whole flow step of the shipped configuration (pyramid, derotation, the focus of
    expansion found in the flow, the windows) on a forward-moving pair, so that nothing is
    left to compile in a flight's flow step; then the single-sweep and blocked solvers and the
    second-order data term other settings choose."""
    import numpy as np

    from ofpilot.flow.config import FlowConfig
    from ofpilot.flow.hs import solve
    from ofpilot.flow.sample import FlowEstimator
    from ofpilot.messages import BodyRates, BodyVelocity, CameraIntrinsics

    start = time.perf_counter()
    rng = np.random.default_rng(0)
    prev = rng.uniform(0.0, 255.0, (48, 64)).astype(np.float32)
    curr = np.roll(prev, 1, axis=1)
    zero = np.zeros_like(prev)
    for block in (1, 16):
        solve(prev, curr, alpha=10.0, iterations=2, u0=zero, v0=zero, block=block)
    solve(prev, curr, alpha=10.0, iterations=2, u0=zero, v0=zero, second_order_data_term=True)
    intrinsics = CameraIntrinsics.from_hfov(width_px=64, height_px=48, hfov_rad=math.radians(60))
    estimator = FlowEstimator(FlowConfig(), intrinsics)
    rates, forward = BodyRates(0.0, 0.0, 0.01), BodyVelocity(1.0, 0.0, 0.0)
    for i, frame in enumerate((prev, curr)):  # as prepare_frame makes them: uint8 gray
        estimator.update(
            frame.astype(np.uint8), t_s=0.125 * i, body_rates=rates, body_velocity=forward
        )
    return time.perf_counter() - start


def compile_render_kernels() -> float:
    """Render one small frame of a shipped world and ask its distances (the kernels of the
    rendered camera, the simulator and the fake autopilot's referee); the seconds it took."""
    from ofpilot.messages import CameraIntrinsics
    from ofpilot.sim.render import Renderer
    from ofpilot.sim.world import load_world

    start = time.perf_counter()
    world = load_world("l-shape")
    intrinsics = CameraIntrinsics.from_hfov(width_px=32, height_px=24, hfov_rad=math.radians(60))
    Renderer(world, intrinsics=intrinsics).render(
        north_m=0.0, east_m=0.0, down_m=-1.5, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0
    )
    world.distance_m(0.0, 0.0, -1.5)
    return time.perf_counter() - start


def main() -> None:
    prefer_512_bit_vectors()  # as the ofpilot command does: the cache is keyed by the features
    flow_s = compile_kernels()
    render_s = compile_render_kernels()
    print(
        f"flow kernels compiled and cached in {flow_s:.1f} s, "
        f"render and world kernels in {render_s:.1f} s"
    )


if __name__ == "__main__":
    main()
