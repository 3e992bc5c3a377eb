"""Configuration: one frozen object, bad input named by field, environment over file."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from pydantic import ValidationError

from ofpilot.cli import main
from ofpilot.config import OfpilotConfig, load_config
from ofpilot.errors import ConfigError


def test_defaults_load_and_are_frozen() -> None:
    cfg = load_config(use_environment=False)
    assert isinstance(cfg, OfpilotConfig)
    assert cfg.flow.width_px == 80
    with pytest.raises(ValidationError):
        cfg.flow.alpha = 3.0  # type: ignore[misc]


def test_file_values_are_used(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[flow]\nalpha = 12.5\niterations = 30\n")
    cfg = load_config(f, use_environment=False)
    assert cfg.flow.alpha == 12.5
    assert cfg.flow.iterations == 30


def test_bad_value_names_the_field(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[flow]\nalpha = -1\n")
    with pytest.raises(ConfigError, match=r"flow\.alpha"):
        load_config(f, use_environment=False)


def test_unknown_key_names_the_field(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[flow]\nalpah = 3\n")
    with pytest.raises(ConfigError, match=r"flow\.alpah"):
        load_config(f, use_environment=False)


def test_not_toml_and_missing_file(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[flow\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(f)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")


def test_environment_overrides_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[flow]\nalpha = 12.5\n")
    monkeypatch.setenv("OFPILOT_FLOW__ALPHA", "3.5")
    assert load_config(f).flow.alpha == 3.5
    assert load_config(f, use_environment=False).flow.alpha == 12.5


def test_bad_environment_value_names_the_field(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OFPILOT_FLOW__ITERATIONS", "zero")
    with pytest.raises(ConfigError, match=r"flow\.iterations"):
        load_config()


def test_cli_config_reports_bad_field_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[flow]\niterations = 0\n")
    assert main(["config", str(f)]) == 2
    assert "flow.iterations" in capsys.readouterr().err


def test_cli_help_lists_commands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "config" in capsys.readouterr().out


def test_cli_config_prints_toml_that_reads_back(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    f = tmp_path / "c.toml"
    f.write_text(
        "[camera]\nfx_px = 250.0\ndistortion = [-0.3, 0.1, 0.0, 0.0]\n"
        "[flow]\nalpha = 12.5\n"
        "[daemon]\nwaypoints = [{north_m = 4.0, east_m = 1.0, up_m = 0.5}]\n"
    )
    monkeypatch.setenv("OFPILOT_FLOW__ITERATIONS", "33")
    assert main(["config", str(f)]) == 0
    out = capsys.readouterr().out
    printed = tmp_path / "printed.toml"
    printed.write_text(out)
    # what was printed is a config file: it loads to exactly the resolved configuration
    assert load_config(printed, use_environment=False) == load_config(f)
    data = tomllib.loads(out)
    assert data["flow"]["iterations"] == 33
    assert data["camera"]["distortion"] == [-0.3, 0.1, 0.0, 0.0]
    assert "# Processing width, pixels." in out  # every key described
    assert "# cx_px =" in out  # unset optional keys shown, commented out
    assert "cx_px" not in data["camera"]


def test_cli_config_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["flow"]["width_px"] == 80
