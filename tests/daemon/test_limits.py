"""The absolute altitude band: a command asking above the ceiling limit (or below the floor
limit) of the local frame is clamped into it, whatever the engage altitude."""

from __future__ import annotations

import math
from typing import Any

import pytest

from ofpilot.config import OfpilotConfig
from ofpilot.daemon.supervisor import Daemon
from ofpilot.errors import ConfigError
from ofpilot.messages import Command, Hold, Setpoint, VehicleState
from tests.daemon.helpers import OfflineLink


class _Recorder:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def event(self, t_s: float, name: str, **fields: Any) -> None:
        self.events.append((name, fields))


def _daemon(*, frame: str, **band: float) -> tuple[Daemon, _Recorder]:
    config = OfpilotConfig.model_validate({"link": {"setpoint_frame": frame}, "daemon": dict(band)})
    rec = _Recorder()
    d = Daemon(config, camera=None, link=OfflineLink(), recorder=rec, clock=lambda: 0.0)  # type: ignore[arg-type]
    return d, rec


def _command(down_m: float) -> Command:
    return Command(1.0, 0.0, 0.5, Setpoint(1.0, 1.0, 0.0, down_m, 0.0))


def _origin(down_m: float) -> VehicleState:
    return VehicleState(0.0, 0.0, 0.0, down_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_a_command_above_the_ceiling_limit_is_clamped_in_the_local_frame() -> None:
    d, rec = _daemon(frame="engage", altitude_min_m=0.5, altitude_max_m=2.5)
    d._engage_origin = _origin(-1.9)  # engaged at 1.9 m: the guidance frame starts there
    out = d._within_altitude_band(1.0, _command(-0.9))  # 0.9 m above the engage pose = 2.8 m
    assert isinstance(out, Command)
    assert -(out.setpoint.down_m + -1.9) == pytest.approx(2.5)
    assert rec.events[0][0] == "guidance.altitude_limited"
    low = d._within_altitude_band(1.0, _command(1.6))  # 0.3 m up: below the floor limit
    assert isinstance(low, Command)
    assert -(low.setpoint.down_m - 1.9) == pytest.approx(0.5)


def test_inside_the_band_and_holds_pass_unchanged() -> None:
    d, rec = _daemon(frame="local", altitude_max_m=2.5)
    inside = _command(-2.0)
    assert d._within_altitude_band(1.0, inside) is inside
    hold = Hold(1.0, "no flow samples")
    assert d._within_altitude_band(1.0, hold) is hold
    clamped = d._within_altitude_band(1.0, _command(-2.7))
    assert isinstance(clamped, Command)
    assert clamped.setpoint.down_m == pytest.approx(-2.5)
    assert len(rec.events) == 1


def test_no_band_is_no_limit() -> None:
    d, _ = _daemon(frame="local")
    c = _command(-math.pi)
    assert d._within_altitude_band(1.0, c) is c


def test_an_empty_band_is_a_configuration_error() -> None:
    with pytest.raises((ConfigError, ValueError), match="altitude_min_m"):
        OfpilotConfig.model_validate({"daemon": {"altitude_min_m": 2.0, "altitude_max_m": 1.0}})
