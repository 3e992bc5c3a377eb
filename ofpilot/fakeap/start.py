"""Start poses for the fake autopilot: drawn from a world's own start distribution.

The fake starts on the ground, so only the horizontal position and the yaw of the draw are used;
``world="none"`` starts at the origin.
"""

from __future__ import annotations

import math

import numpy as np

from ofpilot.sim.world import WorldError, builtin_world_names, load_world


def world_choices() -> list[str]:
    """What ``--world`` accepts: ``none`` or a built-in world (a world file path works too)."""
    return ["none", *builtin_world_names()]


def start_pose(*, world: str, seed: int, yaw_rad: float = 0.0) -> tuple[float, float, float]:
    """(north_m, east_m, yaw_rad) of a seeded start in ``world`` (``ValueError`` if unknown).

    ``yaw_rad`` is added to the world's start yaw.
    """
    if not math.isfinite(yaw_rad):
        raise ValueError(f"yaw_rad must be finite, got {yaw_rad!r}")
    if world == "none":
        return 0.0, 0.0, yaw_rad
    try:
        w = load_world(world)
    except WorldError as e:
        raise ValueError(f"unknown world {world!r}: {e}") from None
    pose = w.sample_start(np.random.default_rng(seed))
    return pose.north_m, pose.east_m, pose.yaw_rad + yaw_rad
