"""Flight-mode numbers of PX4 and ArduCopter (MAVLink ``custom_mode``).

PX4 packs its mode as ``main << 16 | sub << 24`` (px4_custom_mode.h); ArduCopter uses the plain
mode number. Names here are the ones ofpilot logs and accepts in ``set_mode``.
"""

from __future__ import annotations

from typing import Literal

AutopilotKind = Literal["px4", "ardupilot"]

# PX4 main modes and AUTO sub modes (src/modules/commander/px4_custom_mode.h).
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
PX4_OFFBOARD = "OFFBOARD"
# Where PX4's offboard-loss failsafe (COM_OBL_RC_ACT Hold / Land / RTL, Position's descent)
# takes the vehicle; PX4 returns from there to OFFBOARD by itself once setpoints resume.
PX4_FAILSAFE_MODES = ("AUTO.LOITER", "AUTO.LAND", "AUTO.RTL")

# ArduCopter flight modes (ArduCopter/mode.h).
COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
    "FLOWHOLD": 22,
    "FOLLOW": 23,
    "ZIGZAG": 24,
    "SYSTEMID": 25,
    "AUTOROTATE": 26,
    "AUTO_RTL": 27,
    "TURTLE": 28,
}
"""ArduCopter's flight modes (``Copter::Mode::Number``, ArduCopter 4.x)."""
COPTER_GUIDED = "GUIDED"
COPTER_FAILSAFE_MODES = ("LAND", "RTL", "SMART_RTL", "AUTO_RTL")
"""Modes ArduCopter's failsafes switch to (FS_THR_ENABLE / FS_GCS_ENABLE / battery actions)."""


def px4_custom_mode(name: str) -> int:
    """``custom_mode`` of a PX4 mode name (``OFFBOARD`` -> 393216)."""
    try:
        main, sub = PX4_MODES[name]
    except KeyError:
        raise ValueError(f"unknown PX4 mode {name!r} (known: {sorted(PX4_MODES)})") from None
    return (main << 16) | (sub << 24)


def px4_mode_of(main: int, sub: int) -> str | None:
    """Name of the PX4 mode with ``main`` / ``sub`` mode numbers (None if not a known one).
    A non-AUTO main mode ignores a zero sub mode."""
    for name, (m, s) in PX4_MODES.items():
        if m == main and (s == sub or (m != 4 and sub == 0)):
            return name
    return None


def px4_mode_name(custom_mode: int) -> str:
    """Name of a PX4 ``custom_mode`` (``UNKNOWN(n)`` if not a known one)."""
    name = px4_mode_of((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
    return name if name is not None else f"UNKNOWN({custom_mode})"


def copter_mode_name(custom_mode: int) -> str:
    for name, n in COPTER_MODES.items():
        if n == custom_mode:
            return name
    return f"UNKNOWN({custom_mode})"


def copter_custom_mode(name: str) -> int:
    try:
        return COPTER_MODES[name]
    except KeyError:
        raise ValueError(
            f"unknown ArduCopter mode {name!r} (known: {sorted(COPTER_MODES)})"
        ) from None


def mode_name(kind: AutopilotKind, custom_mode: int) -> str:
    return px4_mode_name(custom_mode) if kind == "px4" else copter_mode_name(custom_mode)


def failsafe_modes(kind: AutopilotKind) -> tuple[str, ...]:
    """Modes a failsafe takes the vehicle to out of the offboard mode."""
    return PX4_FAILSAFE_MODES if kind == "px4" else COPTER_FAILSAFE_MODES


def offboard_mode(kind: AutopilotKind) -> str:
    """The mode in which the autopilot follows our setpoints."""
    return PX4_OFFBOARD if kind == "px4" else COPTER_GUIDED
