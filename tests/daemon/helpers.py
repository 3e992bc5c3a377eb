"""Shared pieces of the daemon's unit tests."""

from __future__ import annotations


class OfflineLink:
    """What constructing the daemon reads of a link (nothing here connects)."""

    kind = "px4"
    offboard_mode = "OFFBOARD"
    repeats_last_setpoint = False
