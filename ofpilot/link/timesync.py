"""The autopilot's sample times on the daemon's clock.

A message's arrival time is its sample time plus a delay that a loaded machine makes long and
uneven: an event-loop stall delivers 50 ms of ATTITUDE messages at one instant. The autopilot
stamps each sample with its own boot time (``time_boot_ms``, MAVSDK's ``timestamp_us``), so
``local = remote + offset`` with the offset estimated from the *least-delayed* arrivals: each
arrival bounds the offset from above (``received - remote``); the estimate is the lowest bound,
allowed to creep up by ``max_drift`` seconds per second so a remote clock that runs a little slow
(a simulator below real time) is still followed. Pure: arrival times come in as arguments.
"""

from __future__ import annotations

import math


class RemoteClock:
    """Maps the autopilot's sample times (s since its boot) onto the local clock (s)."""

    def __init__(self, *, max_drift: float = 0.01, reset_after_s: float = 5.0) -> None:
        self.max_drift = max_drift
        self.reset_after_s = reset_after_s
        self._offset_s = math.nan
        self._last_remote_s = math.nan
        self._last_received_s = math.nan
        self.resets = 0

    @property
    def offset_s(self) -> float:
        """local - remote, s (NaN before the first sample)."""
        return self._offset_s

    def to_local(self, remote_s: float, *, received_s: float) -> float:
        """The local time at which a sample stamped ``remote_s`` was taken; never later than
        ``received_s``. Streams may interleave samples a little out of order (one remote clock
        for ATTITUDE and LOCAL_POSITION_NED); a remote clock that steps back by more than a
        second (reboot) or a silence longer than ``reset_after_s`` starts the estimate over."""
        if not (math.isfinite(remote_s) and math.isfinite(received_s)):
            return received_s
        bound = received_s - remote_s
        stale = (
            math.isnan(self._offset_s)
            or remote_s < self._last_remote_s - 1.0
            or received_s - self._last_received_s > self.reset_after_s
        )
        if stale:
            if not math.isnan(self._offset_s):
                self.resets += 1
            self._offset_s = bound
        else:
            crept = self._offset_s + self.max_drift * max(0.0, received_s - self._last_received_s)
            self._offset_s = min(bound, crept)
        self._last_remote_s = remote_s if stale else max(remote_s, self._last_remote_s)
        self._last_received_s = received_s
        return min(remote_s + self._offset_s, received_s)
