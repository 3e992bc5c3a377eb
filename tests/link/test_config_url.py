"""Connection strings, the [link] config section, and the fake-autopilot CLI's inputs."""

from __future__ import annotations

import pytest

from ofpilot.commands.fake_autopilot import apply_fault
from ofpilot.config import load_config
from ofpilot.errors import ConfigError
from ofpilot.fakeap.autopilot import FakeAutopilot
from ofpilot.fakeap.start import start_pose
from ofpilot.link.config import Endpoint, LinkConfig, parse_url


@pytest.mark.parametrize(
    ("url", "endpoint"),
    [
        ("udp://:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udpin://127.0.0.1:14540", Endpoint("udpin", "127.0.0.1", 14540)),
        ("udpout://10.0.0.2:14580", Endpoint("udpout", "10.0.0.2", 14580)),
        ("tcp://127.0.0.1:5760", Endpoint("tcpout", "127.0.0.1", 5760)),
        ("serial:///dev/ttyACM0:921600", Endpoint("serial", device="/dev/ttyACM0", baud=921600)),
    ],
)
def test_connection_strings_as_users_write_them(url: str, endpoint: Endpoint) -> None:
    assert parse_url(url) == endpoint


@pytest.mark.parametrize(
    ("url", "complaint"),
    [
        ("14540", "scheme://"),
        ("http://x:1", "unknown scheme"),
        ("udp://:notaport", "not an integer"),
        ("udp://:70000", "out of range"),
        ("udpout://:14540", "needs a host"),
        ("serial://ttyACM0:57600", "serial:///dev/NAME:BAUD"),
        ("serial:///dev/ttyACM0:fast", "not an integer"),
    ],
)
def test_bad_connection_strings_say_what_is_wrong(url: str, complaint: str) -> None:
    with pytest.raises(ValueError, match=complaint):
        parse_url(url)


def test_mavsdk_spelling() -> None:
    assert str(parse_url("udp://:14540")) == "udpin://0.0.0.0:14540"
    assert str(parse_url("serial:///dev/ttyUSB0:57600")) == "serial:///dev/ttyUSB0:57600"


def test_link_config_defaults_and_validation(tmp_path: object) -> None:
    c = LinkConfig()
    assert (c.url, c.setpoint_rate_hz, c.engage, c.hold_after_takeover) == (
        "udp://:14540",
        20.0,
        "operator",
        True,
    )
    assert c.component_id == 191
    with pytest.raises(ValueError, match="setpoint_rate_hz"):
        LinkConfig(setpoint_rate_hz=5)
    with pytest.raises(ValueError, match="mavsdk"):
        LinkConfig(backend="mavsdk", autopilot="ardupilot")
    with pytest.raises(ValueError, match="unknown scheme"):
        LinkConfig(url="ftp://x:1")


def test_bad_link_section_names_the_field(tmp_path: pytest.TempPathFactory) -> None:
    from pathlib import Path

    p = Path(str(tmp_path)) / "bad.toml"
    p.write_text('[link]\nengage = "sometimes"\n', encoding="utf-8")
    with pytest.raises(ConfigError, match=r"link\.engage"):
        load_config(p, use_environment=False)


def test_start_pose_is_seeded_and_scattered() -> None:
    assert start_pose(world="l-shape", seed=4) == start_pose(world="l-shape", seed=4)
    assert start_pose(world="l-shape", seed=4) != start_pose(world="l-shape", seed=5)
    assert start_pose(world="none", seed=9)[:2] == (0.0, 0.0)
    with pytest.raises(ValueError, match="unknown world"):
        start_pose(world="moon", seed=1)


def test_fault_console_commands() -> None:
    ap = FakeAutopilot()  # not started: the fault methods only set state
    apply_fault(ap, "reject OFFBOARD 2")
    assert ap.commander.reject_modes["OFFBOARD"] == 2
    apply_fault(ap, "mode AUTO.LOITER")
    assert ap.mode == "AUTO.LOITER"
    with pytest.raises(ValueError, match="unknown fault"):
        apply_fault(ap, "explode")
    with pytest.raises(ValueError, match="missing argument"):
        apply_fault(ap, "drop")
    with pytest.raises(ValueError, match="unknown px4 mode"):
        apply_fault(ap, "mode WARP")
