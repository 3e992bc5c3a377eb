"""The referee of a real flight: collisions and the goal, judged from the autopilot's reported
pose against the world, with the same boundary and the same goal test as ``sim table``.

The world sits at the autopilot's local origin (``camera.source = "sim:WORLD"`` renders it
there), so a reported local NED pose is a world pose. Pure: poses come in with their times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ofpilot.sim.metrics import u_turn_count
from ofpilot.sim.world import World


@dataclass
class Judge:
    """Feed every reported pose to ``update``; it says when the flight is decided.

    ``status`` is ``"flying"`` until the first pose within ``world.collision_radius_m`` of an
    obstacle (``"collision"``) or within the goal waypoint's acceptance radius
    (``"goal"``); the first verdict stands. ``min_distance_m`` is the smallest distance to any
    obstacle seen while judging.
    """

    world: World
    status: str = "flying"
    min_distance_m: float = math.inf
    decided_s: float = math.nan
    started_s: float = math.nan
    poses: int = 0
    _trajectory: list[tuple[float, float, float, float, float]] = field(default_factory=list)

    def update(
        self, t_s: float, *, north_m: float, east_m: float, down_m: float, yaw_rad: float
    ) -> str:
        """Judge one reported pose; returns the status after it."""
        if self.status != "flying":
            return self.status
        if not all(math.isfinite(v) for v in (t_s, north_m, east_m, down_m, yaw_rad)):
            return self.status  # a NaN pose proves nothing either way
        if math.isnan(self.started_s):
            self.started_s = t_s
        self.poses += 1
        self._trajectory.append((t_s, north_m, east_m, down_m, yaw_rad))
        d = self.world.distance_m(north_m, east_m, down_m)
        self.min_distance_m = min(self.min_distance_m, d)
        goal = self.world.waypoints[-1]
        if d < self.world.collision_radius_m:
            self.status, self.decided_s = "collision", t_s
        elif (
            math.dist((north_m, east_m, down_m), (goal.north_m, goal.east_m, goal.down_m))
            <= goal.acceptance_radius_m
        ):
            self.status, self.decided_s = "goal", t_s
        return self.status

    def time_out(self, t_s: float) -> None:
        """The flight's time is up without a verdict."""
        if self.status == "flying":
            self.status, self.decided_s = "timeout", t_s

    @property
    def flight_time_s(self) -> float:
        if math.isnan(self.started_s):
            return 0.0
        end = self.decided_s if math.isfinite(self.decided_s) else self._trajectory[-1][0]
        return end - self.started_s

    @property
    def u_turns(self) -> int:
        if len(self._trajectory) < 2:
            return 0
        tr = np.array(self._trajectory)
        return u_turn_count(tr[:, 0], tr[:, 4])

    @property
    def trajectory(self) -> list[tuple[float, float, float, float, float]]:
        """(t_s, north_m, east_m, down_m, yaw_rad) of every judged pose."""
        return list(self._trajectory)


def clock_slow_s(
    samples: list[tuple[float, float]], *, window_s: float = 0.5, min_rate: float = 0.8
) -> float:
    """Wall seconds in which the autopilot's clock ran slow: ``samples`` are (wall time s, the
    autopilot's boot time s) pairs as heard; over consecutive ``window_s`` windows of wall
    time, the total length of those in which the autopilot's clock advanced less than
    ``min_rate`` × the window (a starved simulator, or a ground station that heard it late).
    Fewer than two samples: 0."""
    if len(samples) < 2:
        return 0.0
    a = np.array(samples, dtype=float)
    a = a[np.argsort(a[:, 0], kind="stable")]
    wall, boot = a[:, 0], a[:, 1]
    edges = np.arange(wall[0], wall[-1], window_s)
    if edges.size < 2:
        return 0.0
    advanced = np.diff(np.interp(edges, wall, boot))
    return float(window_s * np.count_nonzero(advanced < min_rate * window_s))
