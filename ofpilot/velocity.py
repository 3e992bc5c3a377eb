"""The vehicle's velocity from its reported positions (``link``/``sim.velocity_source``).

An autopilot's velocity estimate may disagree with its position estimate: PX4 SIH's EKF2
reports 0.2-0.5 m/s less sideways speed than its reported position shows for seconds at a time
(docs/realloop.md). Whatever uses the velocity to place the focus of expansion or lead the
setpoint then works on a motion the vehicle is not making. ``PositionVelocity`` replaces the
reported velocity by the least-squares slope of the reported positions over a short window.
"""

from __future__ import annotations

from collections import deque

from ofpilot.messages import VehicleState


class PositionVelocity:
    """The velocity of a stream of ``VehicleState`` from their positions: the slope of a
    straight-line fit over the last ``window_s`` seconds. Until the window holds ``min_samples``
    positions spanning half of it (at the start, after a gap of more than ``max_gap_s`` or a
    time step backwards) the reported velocity passes through unchanged."""

    def __init__(self, window_s: float, *, min_samples: int = 4, max_gap_s: float = 0.5) -> None:
        if not window_s > 0.0:
            raise ValueError(f"window_s must be > 0, got {window_s!r}")
        self._window_s = window_s
        self._min_samples = max(2, min_samples)
        self._max_gap_s = max_gap_s
        self._points: deque[tuple[float, float, float, float]] = deque()

    def update(self, state: VehicleState) -> VehicleState:
        """``state`` with its velocity replaced by the positions' slope (when known)."""
        if not state.is_finite():
            return state
        pts = self._points
        t = state.time_s
        if pts and not (0.0 < t - pts[-1][0] <= self._max_gap_s):
            pts.clear()
        pts.append((t, state.north_m, state.east_m, state.down_m))
        while t - pts[0][0] > self._window_s:
            pts.popleft()
        if len(pts) < self._min_samples or t - pts[0][0] < 0.5 * self._window_s:
            return state
        # Lists rather than generators (this runs at the physics rate); the same sums in the
        # same order.
        ts = [p[0] for p in pts]
        tm = sum(ts) / len(pts)
        dts = [ti - tm for ti in ts]
        stt = sum([d**2 for d in dts])
        vn, ve, vd = (
            sum([d * p[axis] for d, p in zip(dts, pts, strict=True)]) / stt for axis in (1, 2, 3)
        )
        return VehicleState(
            state.time_s,
            state.north_m,
            state.east_m,
            state.down_m,
            vn,
            ve,
            vd,
            state.roll_rad,
            state.pitch_rad,
            state.yaw_rad,
            state.roll_rate_rad_s,
            state.pitch_rate_rad_s,
            state.yaw_rate_rad_s,
        )
