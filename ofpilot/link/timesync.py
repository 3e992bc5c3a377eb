"""The autopilot's sample times on the daemon's clock.

A message's arrival time is its sample time plus a delay that a loaded machine makes long and
uneven: an event-loop stall delivers 50 ms of ATTITUDE messages at one instant. The autopilot
stamps each sample with its own boot time (``time_boot_ms``, MAVSDK's ``timestamp_us``), so
``local = remote + offset`` with the offset estimated from the *least-delayed* arrivals: each
arrival bounds the offset from above (``received - remote``); the estimate is the lowest bound
of the last ``window_s`` of arrivals. The window lets the estimate follow a remote clock that
does not run at the local rate (PX4 SITL's ran ~1 % slow: 0.55 s behind after a minute) with an
error of at most ``window_s`` times the rate difference, while a stall shorter than the window
does not move it. Pure: arrival times come in as arguments.
"""

from __future__ import annotations

import math
from collections import deque


class RemoteClock:
    """Maps the autopilot's sample times (s since its boot) onto the local clock (s)."""

    def __init__(self, *, window_s: float = 1.0, reset_after_s: float = 5.0) -> None:
        self.window_s = window_s
        self.reset_after_s = reset_after_s
        self._bounds: deque[tuple[float, float]] = deque()  # (received_s, bound), bound rising
        self._last_remote_s = math.nan
        self._last_received_s = math.nan
        self.resets = 0

    @property
    def offset_s(self) -> float:
        """local - remote, s (NaN before the first sample)."""
        return self._bounds[0][1] if self._bounds else math.nan

    def to_local(self, remote_s: float, *, received_s: float) -> float:
        """The local time at which a sample stamped ``remote_s`` was taken; never later than
        ``received_s``. Streams may interleave samples a little out of order (one remote clock
        for ATTITUDE and LOCAL_POSITION_NED); a remote clock that steps back by more than a
        second (reboot) or a silence longer than ``reset_after_s`` starts the estimate over."""
        if not (math.isfinite(remote_s) and math.isfinite(received_s)):
            return received_s
        stale = (
            not self._bounds
            or remote_s < self._last_remote_s - 1.0
            or received_s - self._last_received_s > self.reset_after_s
        )
        if stale:
            if self._bounds:
                self.resets += 1
            self._bounds.clear()
            self._last_remote_s = remote_s
        bound = received_s - remote_s
        # A monotonic deque: the window's minimum is at the front.
        while self._bounds and self._bounds[-1][1] >= bound:
            self._bounds.pop()
        self._bounds.append((received_s, bound))
        while self._bounds[0][0] < received_s - self.window_s:
            self._bounds.popleft()
        self._last_remote_s = max(remote_s, self._last_remote_s)
        self._last_received_s = received_s
        return min(remote_s + self._bounds[0][1], received_s)
