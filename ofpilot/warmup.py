"""``python -m ofpilot.warmup``: compile the numba flow kernels into numba's cache now.

Compiling takes 10-20 s once per install (the cache is kept beside the sources); without this
the first ``ofpilot sim run`` or flight pays it, silently, in its first flow step. ``make venv``
runs it after the install, with a line saying so.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ofpilot.flow.config import FlowConfig
from ofpilot.flow.hs import solve
from ofpilot.flow.windows import window_statistics
from ofpilot.messages import CameraIntrinsics


def compile_kernels() -> float:
    """Run every flow kernel once on a small frame pair; the seconds it took."""
    start = time.perf_counter()
    rng = np.random.default_rng(0)
    prev = rng.uniform(0.0, 255.0, (48, 64)).astype(np.float32)
    curr = np.roll(prev, 1, axis=1)
    zero = np.zeros_like(prev)
    for block in (1, 16):  # the single-sweep kernel and the blocked one
        u, v, ix, iy = solve(prev, curr, alpha=10.0, iterations=2, u0=zero, v0=zero, block=block)
    solve(prev, curr, alpha=10.0, iterations=2, u0=zero, v0=zero, levels=2)  # the warp
    intrinsics = CameraIntrinsics.from_hfov(width_px=64, height_px=48, hfov_rad=math.radians(60))
    window_statistics(
        u, v, ix, iy, dt_s=0.125, config=FlowConfig(), intrinsics=intrinsics, omega_cam_rad_s=None
    )
    return time.perf_counter() - start


def main() -> None:
    print(f"flow kernels compiled and cached in {compile_kernels():.1f} s")


if __name__ == "__main__":
    main()
