"""The derivative of a PD term: measured time step, first-order low-pass, no kick on start."""

from __future__ import annotations

from dataclasses import dataclass, field

from ofpilot.guidance.law import wrap_angle_rad


@dataclass(slots=True)
class FilteredDerivative:
    """d(value)/dt between guidance ticks, low-passed.

    Each update takes the raw finite difference (value - previous) / dt over the *measured*
    time between ticks, then a first-order low-pass (exponential smoothing, exact for a step
    hold of the input): ``y += dt / (tau + dt) · (raw - y)``. With ``tau = 0`` the raw
    difference passes unfiltered.

    The first update after construction or :meth:`reset` has no previous value: it stores the
    value and returns 0 (no derivative kick). The filter state starts at 0, so the second
    update returns ``dt / (tau + dt)`` of the raw difference and the rest follows gradually.
    With ``wrap_angle`` the difference is wrapped to (-pi, pi] first (for heading errors,
    whose value jumps by 2·pi across ±pi).
    """

    time_constant_s: float
    wrap_angle: bool = False
    _previous: float | None = field(default=None, init=False)
    _filtered: float = field(default=0.0, init=False)

    def reset(self) -> None:
        """Forget the history: the next update returns 0."""
        self._previous = None
        self._filtered = 0.0

    def update(self, *, value: float, dt_s: float | None) -> float:
        """Take this tick's value; return the filtered derivative (value units per second).

        ``dt_s`` is the measured time since the previous tick, s; ``None`` starts afresh
        (returns 0, like the first update).
        """
        if dt_s is None or self._previous is None:
            self._previous = value
            self._filtered = 0.0
            return 0.0
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        diff = value - self._previous
        if self.wrap_angle:
            diff = wrap_angle_rad(diff)
        raw = diff / dt_s
        self._filtered += dt_s / (self.time_constant_s + dt_s) * (raw - self._filtered)
        self._previous = value
        return self._filtered
