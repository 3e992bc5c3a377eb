"""Flight metrics for the compensator comparison: U-turns and heading-rate jitter."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

U_TURN_RAD = np.deg2rad(150.0)
"""A heading change at least this large within ``U_TURN_WINDOW_S`` counts as one U-turn."""
U_TURN_WINDOW_S = 10.0
JITTER_DEADBAND_RAD_S = 0.05
"""Commanded yaw rates smaller than this are "straight": they neither start nor end a sign run."""


def u_turn_count(
    time_s: np.ndarray,
    yaw_rad: np.ndarray,
    *,
    threshold_rad: float = float(U_TURN_RAD),
    window_s: float = U_TURN_WINDOW_S,
) -> int:
    """Count U-turns: times the (unwrapped) heading swings by ``threshold_rad`` or more within
    ``window_s``. After one is counted the search restarts from where it completed, so one
    reversal counts once. A 90 degree corner is not a U-turn; turning back is.

    Parameters
    ----------
    time_s, yaw_rad
        (T,) float arrays: sample times, s (increasing) and heading, rad.
    """
    t = np.asarray(time_s, dtype=np.float64)
    psi = np.unwrap(np.asarray(yaw_rad, dtype=np.float64))
    if t.shape != psi.shape:
        raise ValueError(f"time_s {t.shape} and yaw_rad {psi.shape} must have the same shape")
    count = 0
    start = 0
    n = len(t)
    j = 0
    while j < n:
        # Keep the window [start, j] no longer than window_s.
        while t[j] - t[start] > window_s:
            start += 1
        seg = psi[start : j + 1]
        if seg.max() - seg.min() >= threshold_rad:
            count += 1
            start = j
        j += 1
    return count


def yaw_rate_sign_changes_per_min(
    yaw_rate_cmd_rad_s: Sequence[float],
    flight_time_s: float,
    *,
    deadband_rad_s: float = JITTER_DEADBAND_RAD_S,
) -> float:
    """Heading-rate jitter: sign changes of the commanded yaw rate per minute of flight.

    Commands inside the deadband are ignored (flying straight is not jitter); a change is
    counted when a command's sign differs from the previous command outside the deadband.
    """
    signs = [1 if r > 0 else -1 for r in yaw_rate_cmd_rad_s if abs(r) > deadband_rad_s]
    changes = sum(1 for a, b in itertools.pairwise(signs) if a != b)
    if flight_time_s <= 0:
        return 0.0
    return changes / (flight_time_s / 60.0)
