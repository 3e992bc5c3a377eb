"""Sim configuration: presets, files with [sim] sections, bad fields named."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ofpilot.errors import ConfigError
from ofpilot.guidance.config import GuidanceConfig
from ofpilot.sim.config import load_sim_config


def test_tuned_preset_is_the_default_and_paper_is_available() -> None:
    tuned = load_sim_config()
    assert tuned.flow.derotate is True
    assert tuned.flow.pyramid_levels == 3
    paper = load_sim_config(preset="paper")
    assert paper.guidance.k_p_rl == 0.01
    assert paper.flow.derotate is False
    plain = load_sim_config(preset=None)
    assert plain.guidance.k_p_rl == GuidanceConfig.model_fields["k_p_rl"].default


def test_file_sets_sim_and_vehicle_and_ignores_daemon_sections(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text(
        "[sim]\nnoise_sd = 0.0\nstream_hz = 10.0\n[sim.vehicle]\nmpc_yawrauto_max_deg_s = 30.0\n"
        "[guidance]\nk_p_eta = 2.0\n[link]\nurl = 'udp://:14540'\n"
    )
    cfg = load_sim_config(path=f)
    assert cfg.sim.noise_sd == 0.0
    assert cfg.sim.stream_hz == 10.0
    assert cfg.guidance.k_p_eta == 2.0
    assert cfg.flow.pyramid_levels == 3  # the preset underneath
    assert cfg.sim.vehicle.params().mpc_yawrauto_max_rad_s == pytest.approx(math.radians(30))


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[sim]\nnoise_sd = -1.0\n", r"sim\.noise_sd"),
        ("[sim.vehicle]\nmpc_xy_p = 0\n", r"sim\.vehicle\.mpc_xy_p"),
        ("[simm]\nnoise_sd = 1.0\n", r"simm"),
        ("[sim]\nstream_hz = 30.0\n", r"sim\.stream_hz"),
    ],
)
def test_bad_sim_config_names_the_field(tmp_path: Path, text: str, field: str) -> None:
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=field):
        load_sim_config(path=f)


def test_unknown_preset_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="unknown preset"):
        load_sim_config(preset="nope")
