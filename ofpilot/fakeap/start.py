"""Start poses for the fake autopilot, scattered as SPEC §5's protocol scatters them."""

from __future__ import annotations

import math
import random

# world -> (sd north m, sd east m); the start is on the ground at the origin plus this scatter.
WORLD_SCATTER: dict[str, tuple[float, float]] = {
    "none": (0.0, 0.0),
    "l-shape": (1.0, 0.3),
    "t-shape": (1.0, 0.3),
    "ramp": (0.3, 0.0),
    "complex": (0.3, 0.3),
}


def start_pose(*, world: str, seed: int, yaw_rad: float = 0.0) -> tuple[float, float, float]:
    """(north_m, east_m, yaw_rad) of a seeded start for ``world`` (``ValueError`` if unknown)."""
    try:
        sd_n, sd_e = WORLD_SCATTER[world]
    except KeyError:
        raise ValueError(f"unknown world {world!r} (known: {sorted(WORLD_SCATTER)})") from None
    if not math.isfinite(yaw_rad):
        raise ValueError(f"yaw_rad must be finite, got {yaw_rad!r}")
    rng = random.Random(seed)
    return rng.gauss(0.0, sd_n) if sd_n else 0.0, rng.gauss(0.0, sd_e) if sd_e else 0.0, yaw_rad
