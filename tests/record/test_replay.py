"""Replay: a recorded flight through the same flow and guidance code gives the same commands."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ofpilot.errors import ConfigError
from ofpilot.flow.config import FlowConfig
from ofpilot.flow.sample import FlowEstimator
from ofpilot.guidance import Guidance, GuidanceConfig
from ofpilot.messages import Command, Hold
from ofpilot.record import LogReader, Recorder, codec
from ofpilot.record.config import RecordConfig
from ofpilot.record.replay import ReplayConfig, ReplayError, replay_log
from tests.record._flight import CONFIG, INTRINSICS, WAYPOINTS, estimator, fly, record_flight


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Any]]:
    path = tmp_path_factory.mktemp("replay") / "flight.mcap"
    return path, record_flight(path)


def test_replay_with_the_recorded_config_is_identical(flight: tuple[Path, list[Any]]) -> None:
    path, outputs = flight
    report = replay_log(LogReader(path))
    assert report.identical, report.summary()
    assert report.frames == 33
    assert report.flow_compared == 32  # the first frame has no predecessor
    assert report.guidance_ticks == 4
    assert list(report.outputs) == outputs
    assert any(isinstance(o, Command) for o in outputs)


def test_replay_with_a_new_config_reports_what_changes(flight: tuple[Path, list[Any]]) -> None:
    path, _ = flight
    new = ReplayConfig(
        camera=CONFIG.camera,
        flow=CONFIG.flow,
        guidance=GuidanceConfig(k_p_rl=0.5, cruise_speed_m_s=0.5),
    )
    report = replay_log(LogReader(path), config=new)
    assert report.flow_mismatches == 0  # the flow section did not change
    assert report.guidance_mismatches > 0
    assert not report.identical
    assert any("yaw_rate_rad_s" in d.detail for d in report.differences)


def test_overrides_are_laid_over_the_recorded_config(flight: tuple[Path, list[Any]]) -> None:
    path, _ = flight
    report = replay_log(LogReader(path), overrides={"guidance": {"k_p_rl": 0.25}})
    assert report.config_changes == (f"guidance.k_p_rl {CONFIG.guidance.k_p_rl!r} -> 0.25",)
    assert report.flow_mismatches == 0
    assert report.guidance_mismatches > 0
    assert report.yaw_rate_delta_rad_s is not None
    assert report.yaw_rate_delta_rad_s[1] > 0
    same = replay_log(LogReader(path), overrides={"guidance": {"k_p_rl": CONFIG.guidance.k_p_rl}})
    assert same.identical
    assert same.config_changes == ()


def test_invalid_overrides_name_the_field(flight: tuple[Path, list[Any]]) -> None:
    path, _ = flight
    with pytest.raises(ConfigError, match=r"guidance\.k_p_rl"):
        replay_log(LogReader(path), overrides={"guidance": {"k_p_rl": -1.0}})


def test_replay_with_a_new_flow_config_changes_the_samples(flight: tuple[Path, list[Any]]) -> None:
    path, _ = flight
    new = ReplayConfig(camera=CONFIG.camera, flow=FlowConfig(alpha=2.0), guidance=CONFIG.guidance)
    report = replay_log(LogReader(path), config=new)
    assert report.flow_mismatches > 0
    assert report.differences[0].channel == "flow"


def test_replay_detects_a_recorded_command_that_the_code_does_not_give(tmp_path: Path) -> None:
    outputs = record_flight(tmp_path / "tampered.mcap", tamper=True)
    report = replay_log(LogReader(tmp_path / "tampered.mcap"))
    n_commands = sum(isinstance(o, Command) for o in outputs)
    assert n_commands > 0
    assert report.flow_mismatches == 0
    assert report.guidance_mismatches == n_commands


def test_a_hold_recorded_with_other_figures_is_a_difference_not_a_crash(tmp_path: Path) -> None:
    """Same decision (hold, same reason), other terms: reported, with no rates to compare."""
    # No sample is good enough: every tick holds.
    holding = CONFIG.model_copy(update={"guidance": GuidanceConfig(min_quality=1.0)})
    outputs = record_flight(tmp_path / "holds.mcap", tamper_holds=True, config=holding)
    n_holds = sum(isinstance(o, Hold) for o in outputs)
    assert n_holds > 0
    report = replay_log(LogReader(tmp_path / "holds.mcap"))
    assert report.guidance_mismatches == n_holds
    assert report.decision_changes == 0


def test_replay_without_recorded_inputs_matches_by_time(tmp_path: Path) -> None:
    record_flight(tmp_path / "plain.mcap", inputs=False)
    report = replay_log(LogReader(tmp_path / "plain.mcap"))
    assert report.identical, report.summary()
    assert report.guidance_ticks == 4


def test_replay_feeds_the_recorded_body_rates_and_velocity_to_the_estimator(
    flight: tuple[Path, list[Any]],
) -> None:
    # The flow derotates with the body rates and splits at the focus of expansion with the
    # velocity: a replay that lost either would differ.
    path, _ = flight

    def without(dropped: str) -> Any:
        class Blind(FlowEstimator):
            def update(self, prepared: Any, *, t_s: float, **inputs: Any) -> Any:
                inputs.pop(dropped)
                return super().update(prepared, t_s=t_s, **inputs)

        return Blind

    for dropped in ("body_rates", "body_velocity"):
        blind = replay_log(LogReader(path), estimator_factory=without(dropped))
        assert blind.flow_mismatches == blind.flow_compared > 0, dropped


def test_a_flow_reset_event_restarts_the_replayed_estimator(tmp_path: Path) -> None:
    class Restarting:
        """The loop makes a new estimator at t = 12 s and says so in the log."""

        def __init__(self, rec: Recorder) -> None:
            self.rec, self.est = rec, estimator()

        def update(self, prepared: Any, *, t_s: float, **inputs: Any) -> Any:
            if t_s == 12.0:
                self.est = estimator()
                self.rec.event(t_s, "flow.reset")
            return self.est.update(prepared, t_s=t_s, **inputs)

    path = tmp_path / "restart.mcap"
    rec = Recorder.open(path, config=RecordConfig(), resolved_config=CONFIG.model_dump(mode="json"))
    rec.intrinsics(INTRINSICS)
    fly(rec, estimator=Restarting(rec), guidance=Guidance(CONFIG.guidance, WAYPOINTS))
    rec.close()
    report = replay_log(LogReader(path))
    assert report.identical, report.summary()
    assert report.flow_compared == 31  # 33 frames, two of them first frames


def test_a_log_without_configuration_cannot_be_replayed(tmp_path: Path) -> None:
    with Recorder.open(tmp_path / "n.mcap", config=RecordConfig()) as rec:
        rec.event(1.0, "x")
    with pytest.raises(ReplayError, match="no recorded configuration"):
        replay_log(LogReader(tmp_path / "n.mcap"))
    with pytest.raises(ReplayError, match="nothing to replay"):
        replay_log(
            LogReader(tmp_path / "n.mcap"),
            config=ReplayConfig(CONFIG.camera, CONFIG.flow, CONFIG.guidance),
        )


@pytest.mark.parametrize(
    ("mount_pitch_deg", "foe_split"), [(0.0, False), (15.0, False), (10.0, True)]
)
def test_a_simulated_flight_replays_identically(
    tmp_path: Path, mount_pitch_deg: float, foe_split: bool
) -> None:
    from ofpilot.sim.config import load_sim_config
    from ofpilot.sim.loop import run_flight
    from ofpilot.sim.world import load_world

    world = load_world("l-shape")
    # Derotation and the FOE depend on the mount pitch: replay must use the recorded camera's.
    cfg = load_sim_config().with_overrides(
        {
            "camera": {"mount_pitch_deg": mount_pitch_deg},
            "flow": {"derotate": True, "foe_split": foe_split},
        }
    )
    path = tmp_path / "sim.mcap"
    rec = Recorder.open(
        path,
        config=cfg.record,
        resolved_config=cfg.ofpilot_config().model_dump(mode="json"),
    )
    rec.metadata("ofpilot.world", {"toml": world.source_text})
    rec.intrinsics(cfg.intrinsics())
    rec.waypoints(0.0, world.waypoints)
    # Seed 0 flies the whole 6 s on every camera here (seed 3 collides at 4.4 s pitched up 10°).
    run_flight(world, seed=0, config=cfg, time_limit_s=6.0, recorder=rec)
    rec.close()
    report = replay_log(LogReader(path))
    assert report.identical, report.summary()
    assert report.guidance_ticks >= 5
    assert report.flow_compared >= 40
    samples = [e.value for e in LogReader(path).entries([codec.TOPIC_FLOW])]
    split = [s for s in samples if not math.isnan(s.foe_x_px)]
    if foe_split:
        # at cruise the FOE sits below the centre of a camera pitched up 10 degrees
        assert len(split) > len(samples) // 2
        assert (
            np.median([s.foe_y_px for s in split])
            > cfg.intrinsics().scaled(cfg.flow.width_px, cfg.flow.height_px).cy_px
        )
        # replayed with the paper's centre split instead, the samples change
        centre = ReplayConfig(
            camera=cfg.camera,
            flow=cfg.flow.model_copy(update={"foe_split": False}),
            guidance=cfg.guidance,
        )
        assert replay_log(LogReader(path), config=centre).flow_mismatches > 0
    else:
        assert not split
    # The same log without the horizontal balance term (eq 14) changes the commands.
    new = ReplayConfig(
        camera=cfg.camera, flow=cfg.flow, guidance=cfg.guidance.model_copy(update={"k_p_rl": 0.0})
    )
    assert replay_log(LogReader(path), config=new).guidance_mismatches > 0
