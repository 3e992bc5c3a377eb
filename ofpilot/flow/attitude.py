"""Attitude over time: the rotation between two frames, and the attitude at a frame's exposure.

Derotation must remove the rotation the camera made *between the two exposures* of a frame
pair. One body-rate sample near the frame does not give it on a real multirotor: PX4's attitude
moves faster than the 8 Hz camera (hovering SIH: roll-rate SD 0.11 rad/s, 72 % of the
pitch-rate power above 4 Hz), so "instantaneous rate x dt" misses the real change by more than
the change itself. Here the rotation comes from the attitudes at the two exposure times:

* ``mean_body_rates`` -- the mean FRD body rate that carries one attitude into the next
  (log of the relative rotation over dt), what an integrating gyro would report;
* ``AttitudeHistory`` -- the autopilot's attitude stream (~100 Hz on PX4) kept for a few
  seconds, interpolated (slerp) at any time inside it, extrapolated with the reported rates a
  little past its newest sample, and None when the time is outside what it can vouch for.

Pure: time comes in with the data.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque

import numpy as np

from ofpilot.messages import Attitude, BodyRates


def rotation_ned_from_body(*, roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """(3, 3) NED-from-local rotation, ZYX Euler angles (the aerospace convention): a body's
    FRD axes, or a world solid's local axes."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _matrix(a: Attitude) -> np.ndarray:
    return rotation_ned_from_body(roll_rad=a.roll_rad, pitch_rad=a.pitch_rad, yaw_rad=a.yaw_rad)


def rotation_vector(rel: np.ndarray) -> np.ndarray:
    """The axis-angle vector (rad, shape (3,)) of a rotation matrix (the matrix logarithm)."""
    cos_a = max(-1.0, min(1.0, (float(np.trace(rel)) - 1.0) / 2.0))
    angle = math.acos(cos_a)
    w = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    return w * (angle / (2.0 * math.sin(angle)))


def _exp(vec: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation matrix of an axis-angle vector (rad)."""
    angle = float(np.linalg.norm(vec))
    k = np.array([[0.0, -vec[2], vec[1]], [vec[2], 0.0, -vec[0]], [-vec[1], vec[0], 0.0]])
    if angle < 1e-12:
        return np.eye(3) + k
    k /= angle
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def mean_body_rates_between(r_prev: np.ndarray, r_curr: np.ndarray, dt_s: float) -> BodyRates:
    """Mean FRD body rates (rad/s) over ``dt_s`` from two NED-from-body rotation matrices."""
    vec = rotation_vector(r_prev.T @ r_curr) / dt_s
    return BodyRates(float(vec[0]), float(vec[1]), float(vec[2]))


def mean_body_rates(prev: Attitude, curr: Attitude, dt_s: float) -> BodyRates:
    """Mean FRD body rates (rad/s) that carry attitude ``prev`` into ``curr`` over ``dt_s``."""
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    return mean_body_rates_between(_matrix(prev), _matrix(curr), dt_s)


def _euler(r: np.ndarray) -> tuple[float, float, float]:
    pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


def _lerp(a: float, b: float, s: float) -> float:
    return a + (b - a) * s


def interpolate(a: Attitude, b: Attitude, t_s: float) -> Attitude:
    """The attitude at ``t_s`` between (or, with ``s`` outside [0, 1], beyond) two samples:
    constant body rate from ``a`` to ``b`` (slerp); rates interpolated linearly."""
    dt = b.time_s - a.time_s
    s = 0.0 if dt <= 0.0 else (t_s - a.time_s) / dt
    ra = _matrix(a)
    r = ra @ _exp(rotation_vector(ra.T @ _matrix(b)) * s)
    roll, pitch, yaw = _euler(r)
    return Attitude(
        t_s,
        roll,
        pitch,
        yaw,
        _lerp(a.roll_rate_rad_s, b.roll_rate_rad_s, s),
        _lerp(a.pitch_rate_rad_s, b.pitch_rate_rad_s, s),
        _lerp(a.yaw_rate_rad_s, b.yaw_rate_rad_s, s),
    )


def extrapolate(a: Attitude, t_s: float) -> Attitude:
    """``a`` carried to ``t_s`` at its own body rates."""
    rates = np.array([a.roll_rate_rad_s, a.pitch_rate_rad_s, a.yaw_rate_rad_s])
    r = _matrix(a) @ _exp(rates * (t_s - a.time_s))
    roll, pitch, yaw = _euler(r)
    return Attitude(t_s, roll, pitch, yaw, *rates.tolist())


class AttitudeHistory:
    """The last ``span_s`` of attitude samples; ``at(t)`` is the attitude at time ``t``.

    ``at`` interpolates between the samples around ``t``; past the newest sample it carries
    that sample forward at its rates for at most ``max_extrapolation_s``; it returns None for
    a time older than the history, further ahead than that, inside a gap between samples wider
    than ``max_gap_s`` (telemetry was lost there), or when the history is empty. Samples must
    come in time order; one that does not (a reboot, a clock step) clears the history.
    """

    def __init__(
        self, *, span_s: float = 3.0, max_extrapolation_s: float = 0.05, max_gap_s: float = 0.1
    ) -> None:
        self.span_s = span_s
        self.max_extrapolation_s = max_extrapolation_s
        self.max_gap_s = max_gap_s
        self._samples: deque[Attitude] = deque()
        self._times: deque[float] = deque()

    def __len__(self) -> int:
        return len(self._samples)

    @property
    def newest(self) -> Attitude | None:
        return self._samples[-1] if self._samples else None

    def clear(self) -> None:
        self._samples.clear()
        self._times.clear()

    def add(self, a: Attitude) -> None:
        """Keep ``a`` (a non-finite sample is not kept: it vouches for nothing)."""
        if not a.is_finite():
            return
        if self._times and a.time_s <= self._times[-1]:
            if a.time_s == self._times[-1]:
                return  # a duplicate
            self.clear()
        self._samples.append(a)
        self._times.append(a.time_s)
        while self._times and self._times[0] < a.time_s - self.span_s:
            self._samples.popleft()
            self._times.popleft()

    def at(self, t_s: float) -> Attitude | None:
        """The attitude at ``t_s``, or None when the history cannot vouch for it."""
        if not self._samples or not math.isfinite(t_s):
            return None
        newest = self._samples[-1]
        if t_s >= newest.time_s:
            if t_s - newest.time_s > self.max_extrapolation_s:
                return None
            return extrapolate(newest, t_s)
        i = bisect_left(self._times, t_s)
        if i == 0:
            first = self._samples[0]
            return first if t_s == first.time_s else None
        a, b = self._samples[i - 1], self._samples[i]
        if b.time_s - a.time_s > self.max_gap_s:
            return None
        return interpolate(a, b, t_s)
