"""``ofpilot log truth``: the reported pose against the ground truth, on synthetic streams with
a known offset and jitter, and through a recorded log and the CLI."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ofpilot.cli import main
from ofpilot.messages import VehicleState
from ofpilot.record import Recorder
from ofpilot.record.config import RecordConfig
from ofpilot.record.pose_error import pose_errors

OFFSET = (0.3, -0.2, 0.1)


def _state(
    t: float, d: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw: float = 0.2
) -> VehicleState:
    """A vehicle swaying 0.3 m at ~0.4 m/s, displaced by ``d``."""
    return VehicleState(
        t,
        1.0 + 0.3 * math.sin(1.3 * t) + d[0],
        -2.0 + 0.3 * math.sin(0.9 * t) + d[1],
        -1.5 + d[2],
        0.39 * math.cos(1.3 * t),
        0.27 * math.cos(0.9 * t),
        0.0,
        0.0,
        0.0,
        yaw,
    )


def _streams(noise_m: float, seed: int = 0) -> tuple[list[VehicleState], list[VehicleState]]:
    rng = np.random.default_rng(seed)
    truth = [_state(k / 50.0) for k in range(50 * 30)]
    estimate = []
    for k in range(30 * 30):
        n = rng.normal(0.0, noise_m, 3) if noise_m > 0 else np.zeros(3)
        d = (OFFSET[0] + n[0], OFFSET[1] + n[1], OFFSET[2] + n[2])
        estimate.append(_state(k / 30.0 + 0.004, d, yaw=0.2 + math.radians(3.0)))
    return estimate, truth


def test_the_offset_and_the_jitter_of_a_known_estimate() -> None:
    p = pose_errors(*_streams(0.01))
    mean, sd = p["offset_mean_m"], p["offset_sd_m"]
    assert (mean.north, mean.east, mean.down) == pytest.approx(OFFSET, abs=0.002)
    assert (sd.north, sd.east, sd.down) == pytest.approx((0.01, 0.01, 0.01), abs=0.002)
    # White noise of 1 cm: a frame-to-frame increment is off by sqrt(2) cm rms.
    j = p["frame_jitter_rms_cm"]
    assert (j.north, j.east, j.down) == pytest.approx((1.41, 1.41, 1.41), abs=0.2)
    assert p["yaw_offset_deg"][0] == pytest.approx(3.0, abs=1e-6)
    assert p["estimate_rate_hz"] == pytest.approx(30.0, rel=0.01)
    assert p["truth_rate_hz"] == pytest.approx(50.0, rel=0.01)
    assert p["frames"] > 200


def test_an_estimate_that_is_only_offset_has_no_frame_jitter() -> None:
    p = pose_errors(*_streams(0.0))
    j = p["frame_jitter_rms_cm"]
    assert max(j.north, j.east, j.down) < 0.1  # the velocity carries it between samples
    assert p["offset_sd_m"].north < 0.001


def test_no_truth_gives_nans() -> None:
    estimate, _ = _streams(0.0)
    p = pose_errors(estimate, [])
    assert math.isnan(p["offset_mean_m"].north)
    assert p["frames"] == 0


def test_the_cli_reads_both_channels_from_a_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    estimate, truth = _streams(0.01)
    path = tmp_path / "flight.mcap"
    with Recorder.open(path, config=RecordConfig(), resolved_config={}) as rec:
        tagged = [(s.time_s, True, s) for s in truth] + [(s.time_s, False, s) for s in estimate]
        for _, is_truth, s in sorted(tagged, key=lambda x: x[0]):
            if is_truth:
                rec.truth(s)
            else:
                rec.telemetry(s)
    assert main(["log", "truth", str(path)]) == 0
    out = capsys.readouterr().out
    assert "estimate - truth mean" in out
    line = next(x for x in out.splitlines() if x.startswith("estimate - truth mean"))
    assert [float(v) for v in line.split()[-4:-1]] == pytest.approx(OFFSET, abs=0.01)


def test_the_cli_says_when_there_is_no_truth(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    estimate, _ = _streams(0.0)
    path = tmp_path / "flight.mcap"
    with Recorder.open(path, config=RecordConfig(), resolved_config={}) as rec:
        for s in estimate:
            rec.telemetry(s)
    assert main(["log", "truth", str(path)]) == 1
    assert "no /vehicle/truth" in capsys.readouterr().err
