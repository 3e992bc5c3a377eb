"""Guidance configuration, the paper presets and the documented term list."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pydantic import ValidationError

from ofpilot.config import load_config
from ofpilot.errors import ConfigError
from ofpilot.guidance import TERMS, Guidance, GuidanceConfig
from ofpilot.guidance.config import GuidanceConfig as Cfg
from ofpilot.messages import Command, Waypoint
from ofpilot.presets import guidance_preset, preset_names, preset_path
from ofpilot.sim.config import load_sim_config
from tests.guidance.helpers import samples, state


def test_every_field_documents_its_unit_or_meaning() -> None:
    for name, field in Cfg.model_fields.items():
        assert field.description, f"{name} has no description"


def test_defaults_are_the_values_tuned_against_px4s_model() -> None:
    cfg = GuidanceConfig()
    assert (cfg.eta_eta0_1_s, cfg.eta_wp0_1_s, cfg.k_eta, cfg.k_wp) == (0.35, 0.25, 20.0, 20.0)
    assert cfg.k_p_rl == 2.0
    assert (cfg.frontal_latch, cfg.frontal_tie_fraction, cfg.frontal_slowdown) == (True, 0.2, 0.3)
    assert (cfg.lead_cross_gain, cfg.lead_along_gain) == (3.0, 2.0)
    assert cfg.k_p_wp_h == 0.5
    assert (cfg.k_center_m, cfg.max_center_step_m, cfg.eta_per_speed) == (1.0, 0.5, False)
    assert cfg.k_p_eta == 1.5
    assert cfg.k_p_wp_psi == 0.1
    assert (cfg.track_hold, cfg.start_ramp_s, cfg.lead_max_m) == (True, 2.0, 0.5)
    assert (cfg.frontal_climb, cfg.k_p_eta_ud) == ("weighted", 2.0)
    assert (cfg.frontal_vertical_discount, cfg.frontal_vertical_deadband) == (1.0, 0.05)
    for kp, kd in ((cfg.k_p_rl, cfg.k_d_rl), (cfg.k_p_ud, cfg.k_d_ud), (cfg.k_p_eta, cfg.k_d_eta)):
        assert kd <= 0.3 * kp + 1e-12
    assert cfg.k_psi < 0.0


@pytest.mark.parametrize(
    ("update", "field"),
    [
        ({"k_psi": 0.5}, "k_psi"),
        ({"max_yaw_rate_rad_s": 0.0}, "max_yaw_rate_rad_s"),
        ({"k_p_rl": math.nan}, "k_p_rl"),
        ({"max_climb_rate_m_s": math.inf}, "max_climb_rate_m_s"),
        ({"min_texture_fraction": 1.5}, "min_texture_fraction"),
        ({"default_turn": "up"}, "default_turn"),
        ({"kp_rl": 1.0}, "kp_rl"),
    ],
)
def test_bad_values_name_the_field(update: dict[str, object], field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        GuidanceConfig.model_validate(update)


def test_altitude_band_must_be_ordered() -> None:
    with pytest.raises(ValidationError, match="min_altitude_m"):
        GuidanceConfig(min_altitude_m=2.0, max_altitude_m=1.0)


def test_guidance_section_through_the_config_file(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[guidance]\nk_p_rl = 2.5\nmax_yaw_rate_rad_s = 0.8\n")
    cfg = load_config(f, use_environment=False)
    assert cfg.guidance.k_p_rl == 2.5
    assert cfg.guidance.max_yaw_rate_rad_s == 0.8
    f.write_text("[guidance]\nmax_yaw_rate_rad_s = -1\n")
    with pytest.raises(ConfigError, match=r"guidance\.max_yaw_rate_rad_s"):
        load_config(f, use_environment=False)


def test_paper_presets_carry_the_paper_numbers() -> None:
    assert {"paper", "paper-flight"} <= set(preset_names())
    sim = guidance_preset("paper")
    assert (sim.k_p_rl, sim.k_d_rl, sim.k_p_ud, sim.k_d_ud) == (0.01, 0.01, 0.01, 0.01)
    assert (sim.k_p_m_s_m, sim.k_p_eta, sim.k_d_eta) == (1000.0, 0.8, 0.01)
    assert (sim.k_eta, sim.eta_eta0_1_s, sim.k_wp, sim.eta_wp0_1_s) == (20.0, 3.0, 20.0, 2.0)
    assert not sim.texture_gate
    flight = guidance_preset("paper-flight")
    kinematic = load_sim_config(preset="kinematic-tuned").guidance
    for preset in (sim, flight, kinematic):
        assert preset.frontal_climb == "off", "the paper's EOF steers the yaw only"
        assert preset.k_center_m == 0.0, "the paper's balance steers the yaw only"
        assert preset.frontal_vertical_discount == 0.0, "the paper's whole η_sum turns"
        assert not preset.eta_per_speed, "the paper's η"
        assert preset.frontal_slowdown == 0.0, "the paper's constant cruise"
    assert kinematic.k_p_wp_h == 0.3, "kinematic-tuned keeps the height gain it was tuned with"
    assert (flight.k_p_rl, flight.k_d_rl, flight.k_p_ud, flight.k_p_eta) == (
        0.007,
        0.001,
        0.03,
        1.2,
    )
    assert "NOT PORTABLE" in preset_path("paper").read_text(encoding="utf-8")


def test_unknown_preset_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match="paper"):
        preset_path("nope")


def test_a_command_carries_exactly_the_documented_terms() -> None:
    g = Guidance(GuidanceConfig(), [Waypoint(north_m=50.0, east_m=0.0, down_m=-1.5)])
    c = g.step(t_s=1.0, samples=samples(1.0), vehicle=state(1.0))
    assert isinstance(c, Command)
    assert set(c.terms) == set(TERMS)
    assert all(TERMS[name] for name in c.terms)


@pytest.mark.parametrize(
    ("waypoint", "match"),
    [
        (Waypoint(north_m=math.nan, east_m=0.0, down_m=0.0), r"waypoints\[0\]\.north_m"),
        (
            Waypoint(north_m=0.0, east_m=0.0, down_m=0.0, acceptance_radius_m=0.0),
            r"waypoints\[0\]\.acceptance_radius_m",
        ),
    ],
)
def test_bad_waypoints_are_refused_naming_which(waypoint: Waypoint, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Guidance(GuidanceConfig(), [waypoint])


def test_bad_origin_is_refused() -> None:
    with pytest.raises(ValueError, match="origin_down_m"):
        Guidance(GuidanceConfig(), [], origin_down_m=math.nan)
    g = Guidance(GuidanceConfig(), [])
    g.reset(origin_down_m=-2.0)
    assert g.origin_down_m == -2.0
