"""Mode tables: every ArduCopter mode a vehicle can report has its name (a failsafe into
SMART_RTL or AUTO_RTL must read as a mode change away from GUIDED, not as UNKNOWN)."""

from __future__ import annotations

import pytest

from ofpilot.link.modes import (
    COPTER_FAILSAFE_MODES,
    COPTER_MODES,
    copter_custom_mode,
    copter_mode_name,
    px4_custom_mode,
    px4_mode_name,
)


@pytest.mark.parametrize(
    ("number", "name"),
    [(4, "GUIDED"), (5, "LOITER"), (6, "RTL"), (21, "SMART_RTL"), (27, "AUTO_RTL")],
)
def test_copter_modes_by_number(number: int, name: str) -> None:
    assert copter_mode_name(number) == name
    assert copter_custom_mode(name) == number


def test_every_copter_number_is_named_once_and_unknown_ones_say_so() -> None:
    assert len(set(COPTER_MODES.values())) == len(COPTER_MODES)
    assert copter_mode_name(99) == "UNKNOWN(99)"
    assert {"SMART_RTL", "AUTO_RTL"} <= set(COPTER_FAILSAFE_MODES)


@pytest.mark.parametrize(
    ("name", "custom"),
    [("OFFBOARD", 393216), ("POSCTL", 196608), ("AUTO.LOITER", 50593792), ("AUTO.LAND", 100925440)],
)
def test_px4_custom_modes_as_recorded(name: str, custom: int) -> None:
    assert px4_custom_mode(name) == custom
    assert px4_mode_name(custom) == name
