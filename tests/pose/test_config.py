"""``[pose]``: bad values fail validation with the field named, before anything connects."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import pytest

from ofpilot.config import OfpilotConfig, load_config
from ofpilot.errors import ConfigError

ORIGIN = {"origin_latitude_deg": 47.4, "origin_longitude_deg": 8.5}


def write(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "c.toml"
    f.write_text(text)
    return f


def test_off_by_default() -> None:
    c = load_config(use_environment=False)
    assert c.pose.source == "none"
    assert not c.pose.enabled


def test_a_udp_json_source_for_px4(tmp_path: Path) -> None:
    c = load_config(
        write(
            tmp_path,
            '[link]\nautopilot = "px4"\n[pose]\nsource = "udp-json"\nrate_hz = 40\n'
            '[pose.udp]\nport = 15000\nx_field = "pos.x"\n',
        ),
        use_environment=False,
    )
    assert c.pose.rate_hz == 40
    assert c.pose.udp.port == 15000
    assert c.pose.udp.x_field == "pos.x"
    assert c.pose.frame == "enu"


@pytest.mark.parametrize(
    ("pose", "field"),
    [
        ({"rate_hz": 20}, "pose.rate_hz"),
        ({"rate_hz": 150}, "pose.rate_hz"),
        ({"stale_s": 0}, "pose.stale_s"),
        ({"source": "gps"}, "pose.source"),
        ({"frame": "nwu"}, "pose.frame"),
        ({"message": "att_pos_mocap"}, "pose.message"),
        ({"udp": {"port": 70000}}, "pose.udp.port"),
        ({"udp": {"x_field": ""}}, "pose.udp.x_field"),
        ({"udp": {"qz": "w"}}, "pose.udp.qz"),
        ({"origin_latitude_deg": 91.0, "origin_longitude_deg": 0.5}, "pose.origin_latitude_deg"),
        ({"origin_latitude_deg": 47.0}, "set both"),
        ({"origin_latitude_deg": 0.0, "origin_longitude_deg": 0.0}, "exactly 0, 0"),
        ({"source": "motioncapture"}, "needs a .pose.motioncapture. table"),
        ({"source": "motioncapture", "motioncapture": {"type": "vicon"}}, "rigid_body"),
        (
            {"source": "motioncapture", "motioncapture": {"type": "phasespace", "rigid_body": "a"}},
            "pose.motioncapture.type",
        ),
    ],
)
def test_bad_values_name_the_field(pose: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        _validate({"link": {"autopilot": "px4"}, "pose": {"source": "udp-json", **pose}})


def _validate(data: dict[str, Any]) -> OfpilotConfig:
    from pydantic import ValidationError

    from ofpilot.config import format_validation_error

    try:
        return OfpilotConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, origin="test")) from None


@pytest.mark.parametrize("autopilot", ["ardupilot", "auto"])
def test_ardupilot_needs_an_origin(autopilot: str) -> None:
    with pytest.raises(ConfigError, match="origin_latitude_deg"):
        _validate({"link": {"autopilot": autopilot}, "pose": {"source": "udp-json"}})
    c = _validate({"link": {"autopilot": autopilot}, "pose": {"source": "udp-json", **ORIGIN}})
    assert c.pose.origin == (47.4, 8.5, 0.0)


def test_odometry_to_ardupilot_is_refused() -> None:
    with pytest.raises(ConfigError, match="vision_position_estimate"):
        _validate(
            {
                "link": {"autopilot": "ardupilot"},
                "pose": {"source": "udp-json", "message": "odometry", **ORIGIN},
            }
        )


def test_motioncapture_without_the_package_fails_before_connecting(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = importlib.util.find_spec

    def find_spec(name: str, *a: Any) -> Any:
        return None if name == "motioncapture" else real(name, *a)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    f = write(
        tmp_path,
        '[link]\nautopilot = "px4"\n[pose]\nsource = "motioncapture"\n'
        '[pose.motioncapture]\ntype = "vicon"\nhostname = "10.0.0.5"\nrigid_body = "cf1"\n',
    )
    with pytest.raises(ConfigError, match=r"pose\.source: .*pip install 'ofpilot\[mocap\]'"):
        load_config(f, use_environment=False)


def test_environment_reaches_the_pose_section(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OFPILOT_LINK__AUTOPILOT", "px4")
    monkeypatch.setenv("OFPILOT_POSE__SOURCE", "udp-json")
    monkeypatch.setenv("OFPILOT_POSE__UDP__PORT", "15123")
    c = load_config()
    assert c.pose.udp.port == 15123


def test_a_check_across_sections_names_its_field_in_one_line(tmp_path: Path) -> None:
    f = write(tmp_path, '[pose]\nsource = "udp-json"\n')
    with pytest.raises(ConfigError) as err:
        load_config(f, use_environment=False)
    [line] = str(err.value).splitlines()
    assert line.startswith(f"{f}: pose.origin_latitude_deg: ArduPilot")
    assert "(root)" not in line
