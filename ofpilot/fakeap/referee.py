"""The referee: the fake's true pose against a world's obstacles (``judge_world``).

A flight is judged from when it is first clear of every obstacle, armed (the takeoff leaves the
floor), until it lands or disarms: standing on the floor is no collision. Each contact counts
once, until the vehicle is clear again; those that begin in the offboard mode (OFFBOARD /
GUIDED: where ofpilot may be flying it) are counted apart too, as a real-flight table judges
from the engage on, not the operator's takeoff and hover (as PX4 flies them; ArduCopter's
GUIDED is also its takeoff's mode, so there the offboard count includes the takeoff). Pure:
the caller hands it the truth.
"""

from __future__ import annotations

import math

from ofpilot.sim.vehicle import TruthState
from ofpilot.sim.world import World


class Referee:
    """Counts contacts with ``world`` (None: judges nothing)."""

    def __init__(self, world: World | None) -> None:
        self.world = world
        self.collisions = 0
        """Contacts with the world (each counted once, until the vehicle is clear)."""
        self.min_distance_m = math.inf
        """Smallest distance of the true pose to the world's obstacles while judged, m."""
        self.collisions_offboard = 0
        """Of ``collisions``, those that began in the offboard mode."""
        self.min_distance_offboard_m = math.inf
        """``min_distance_m`` over the judged poses in the offboard mode, m."""
        self._judging = False
        self._in_contact = False

    def judge(self, truth: TruthState, *, flying: bool, offboard: bool = False) -> float | None:
        """The distance to the obstacles, m, when ``truth`` begins a contact (else None);
        ``flying``: armed and not landing; ``offboard``: in the offboard mode."""
        w = self.world
        if w is None:
            return None
        d = w.distance_m(truth.north_m, truth.east_m, truth.down_m)
        if not flying:
            self._judging = False
            return None
        if not self._judging:
            self._judging = d >= w.collision_radius_m
            if not self._judging:
                return None
        self.min_distance_m = min(self.min_distance_m, d)
        if offboard:
            self.min_distance_offboard_m = min(self.min_distance_offboard_m, d)
        touching = d < w.collision_radius_m
        new = touching and not self._in_contact
        self._in_contact = touching
        if new:
            self.collisions += 1
            self.collisions_offboard += int(offboard)
            return d
        return None
