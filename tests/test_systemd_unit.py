"""The shipped systemd unit and example config work with this version of ofpilot."""

from __future__ import annotations

import configparser
import shlex
from pathlib import Path

import pytest

from ofpilot.cli import build_parser
from ofpilot.config import load_config

ROOT = Path(__file__).resolve().parents[1]


def unit() -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read(ROOT / "systemd" / "ofpilot.service")
    return cp


def test_execstart_is_a_valid_ofpilot_run_command() -> None:
    argv = shlex.split(unit()["Service"]["ExecStart"])
    assert argv[0].endswith("/bin/ofpilot")
    args = build_parser().parse_args(argv[1:])
    assert args.command == "run"
    assert args.func.__module__ == "ofpilot.commands.run"
    assert args.config == Path("/etc/ofpilot/ofpilot.toml")


def test_unit_stops_with_sigterm_and_restarts_on_failure() -> None:
    service = unit()["Service"]
    assert service["KillSignal"] == "SIGTERM"
    assert service["Restart"] == "on-failure"
    assert "multi-user.target" in unit()["Install"]["WantedBy"]


def test_unit_waits_for_ready_and_watches_the_event_loop() -> None:
    """``ofpilot run`` speaks sd_notify (tests/daemon/test_notify.py): the unit must ask."""
    service = unit()["Service"]
    assert service["Type"] == "notify"
    assert service["NotifyAccess"] == "main"
    watchdog_s = float(service["WatchdogSec"])
    assert 0 < watchdog_s <= float(service["TimeoutStopSec"])
    # A stall that ends within TimeoutStopSec still gets the ordered shutdown (final hold):
    # systemd's default SIGABRT would end the process at once.
    assert service["WatchdogSignal"] == "SIGTERM"
    connect_s = load_config(ROOT / "systemd" / "ofpilot.toml", use_environment=False)
    assert float(service["TimeoutStartSec"]) > connect_s.link.connect_timeout_s


def test_example_vehicle_config_validates() -> None:
    cfg = load_config(ROOT / "systemd" / "ofpilot.toml", use_environment=False)
    assert cfg.link.url.startswith("serial://")
    assert cfg.camera.source == "/dev/video0"


@pytest.mark.parametrize(
    "example", sorted((ROOT / "examples").glob("*.toml")), ids=lambda p: p.name
)
def test_example_configs_validate(example: Path) -> None:
    cfg = load_config(example, use_environment=False)
    assert cfg.camera.source.startswith("sim:")
    assert cfg.daemon.waypoints
