"""FlowEstimator (the stream state) and prepare_frame."""

from __future__ import annotations

import numpy as np
import pytest

from ofpilot.flow.frames import prepare_frame
from ofpilot.flow.sample import FlowEstimator, flow_sample
from ofpilot.messages import BodyRates
from tests.flow._config import flow_config

from . import synth

CAPTURE = synth.intrinsics(320, 240)  # capture size; the estimator scales it


def frames(n: int, dx_px: float = 0.6) -> list[np.ndarray]:
    """n uint8 frames of a texture moving right by ``dx_px`` per frame."""
    base = synth.texture(160, 120, seed=4)
    return [np.rint(synth.translate(base, i * dx_px, 0.0)).astype(np.uint8) for i in range(n)]


def test_first_frame_gives_none_then_samples() -> None:
    est = FlowEstimator(flow_config(iterations=50), CAPTURE)
    fs = frames(3)
    assert est.update(fs[0], t_s=1.0) is None
    assert est.last_field is None
    s = est.update(fs[1], t_s=1.125)
    assert s is not None
    assert s.valid
    assert (s.t_prev_s, s.t_curr_s) == (1.0, 1.125)
    assert est.last_field is not None
    assert est.last_field[0].shape == (120, 160)
    est.reset()
    assert est.last_field is None
    assert est.update(fs[2], t_s=1.25) is None


def test_estimator_matches_flow_sample_with_scaled_intrinsics() -> None:
    cfg = flow_config(iterations=40)
    fs = frames(2)
    est = FlowEstimator(cfg, CAPTURE)
    est.update(fs[0], t_s=0.0)
    s = est.update(fs[1], t_s=0.125)
    ref, _, _ = flow_sample(
        fs[0],
        fs[1],
        t_prev_s=0.0,
        t_curr_s=0.125,
        config=cfg,
        intrinsics=CAPTURE.scaled(160, 120),
    )
    assert s == ref


@pytest.mark.parametrize("method", ["horn_schunck", "dis"])
def test_estimator_is_deterministic(method: str) -> None:
    cfg = flow_config(
        iterations=30, warm_start=True, derotate=True, pyramid_levels=2, method=method
    )
    fs = frames(5)
    outs = []
    for _ in range(2):
        est = FlowEstimator(cfg, CAPTURE, mount_pitch_rad=0.1)
        run = [
            est.update(f, t_s=0.125 * i, body_rates=BodyRates(0.01, 0.02, 0.03))
            for i, f in enumerate(fs)
        ]
        assert est.last_field is not None
        outs.append((run, est.last_field))
    assert outs[0][0] == outs[1][0]
    assert np.array_equal(outs[0][1][0], outs[1][1][0])
    assert np.array_equal(outs[0][1][1], outs[1][1][1])


def test_warm_start_switch_changes_the_result() -> None:
    fs = frames(3)
    res = {}
    for warm in (False, True):
        est = FlowEstimator(flow_config(iterations=5, warm_start=warm), CAPTURE)
        for i, f in enumerate(fs):
            s = est.update(f, t_s=0.125 * i)
        assert s is not None
        res[warm] = s.figures.m_left_rad_s
    # a warm start from the previous (equal) motion gets closer to the truth in 5 iterations
    truth = 0.6 * 8.0 / CAPTURE.scaled(160, 120).fx_px
    assert abs(res[True] - truth) < abs(res[False] - truth)


def test_recoverable_problems_give_invalid_samples() -> None:
    fs = frames(6)
    est = FlowEstimator(flow_config(iterations=20, derotate=True), CAPTURE)
    assert est.update(fs[0], t_s=0.0) is None
    # NaN frame: dropped, the state is kept
    bad = est.update(np.full((120, 160), np.nan, np.float32), t_s=0.125)
    assert bad is not None
    assert not bad.valid
    assert bad.reason == "frame contains NaN/inf"
    s = est.update(fs[1], t_s=0.25)
    assert s is not None
    assert s.valid
    assert s.t_prev_s == 0.0
    # non-finite time: dropped
    s = est.update(fs[2], t_s=float("nan"))
    assert s is not None
    assert not s.valid
    assert s.reason == "t_s not finite"
    # time going backwards: restart from this frame
    s = est.update(fs[2], t_s=0.2)
    assert s is not None
    assert not s.valid
    assert s.reason == "non-positive dt"
    s = est.update(fs[3], t_s=0.3)
    assert s is not None
    assert s.valid
    assert s.t_prev_s == 0.2
    # shape change: restart
    s = est.update(np.zeros((60, 80), np.uint8), t_s=0.4)
    assert s is not None
    assert not s.valid
    assert s.reason is not None
    assert "shape changed" in s.reason
    assert est.last_field is None
    s = est.update(np.zeros((60, 80), np.uint8), t_s=0.5)
    assert s is not None
    assert s.valid
    # non-finite body rates while derotating: flow computed, sample invalid
    s = est.update(
        np.zeros((60, 80), np.uint8), t_s=0.6, body_rates=BodyRates(float("nan"), 0.0, 0.0)
    )
    assert s is not None
    assert not s.valid
    assert s.reason is not None
    assert "body rates" in s.reason
    assert est.last_field is not None


def test_estimator_raises_for_caller_bugs() -> None:
    est = FlowEstimator(flow_config(), CAPTURE)
    with pytest.raises(ValueError, match="2-D"):
        est.update(np.zeros((120, 160, 3), np.uint8), t_s=0.0)
    with pytest.raises(ValueError, match="mount_pitch_rad"):
        FlowEstimator(flow_config(), CAPTURE, mount_pitch_rad=float("inf"))


def test_prepare_frame_bgr_any_size_to_uint8_processing_size() -> None:
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    cfg = flow_config()
    out = prepare_frame(bgr, config=cfg)
    assert out.dtype == np.uint8
    assert out.shape == (120, 160)
    # INTER_AREA averages 4x4 blocks of the gray image
    gray = 0.114 * bgr[..., 0] + 0.587 * bgr[..., 1] + 0.299 * bgr[..., 2]
    block = gray[:4, :4].mean()
    assert abs(int(out[0, 0]) - block) <= 1.5
    g = prepare_frame(np.ascontiguousarray(bgr[..., 1]), config=cfg)
    assert g.shape == (120, 160)
    same = prepare_frame(g, config=cfg)
    assert np.array_equal(same, g)
    bgra = np.dstack([bgr, np.full((480, 640), 255, np.uint8)])
    assert np.array_equal(prepare_frame(bgra, config=cfg), out)


def test_prepare_frame_blur_smooths_and_stays_uint8() -> None:
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (120, 160), dtype=np.uint8)
    sharp = prepare_frame(img, config=flow_config())
    soft = prepare_frame(img, config=flow_config(blur_px=1.0))
    assert soft.dtype == np.uint8
    assert (
        np.abs(np.diff(soft.astype(int), axis=1)).mean()
        < 0.6 * np.abs(np.diff(sharp.astype(int), axis=1)).mean()
    )


@pytest.mark.parametrize(
    ("frame", "match"),
    [
        (np.zeros((10, 10), np.float32), "uint8"),
        (np.zeros((10, 10, 2), np.uint8), "channels"),
        (np.zeros((0, 10), np.uint8), "non-empty"),
        (np.zeros((2, 2, 2, 2), np.uint8), "non-empty"),
        ("frame", "numpy array"),
    ],
)
def test_prepare_frame_bad_input(frame: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        prepare_frame(frame, config=flow_config())  # type: ignore[arg-type]


@pytest.mark.parametrize(("yaw_rate", "valid"), [(0.5, True), (3.0, False)])
def test_a_pair_that_turned_too_far_gives_an_invalid_sample(yaw_rate: float, valid: bool) -> None:
    # 0.5 rad/s x 0.125 s = 0.0625 rad, within the default 0.2; 3 rad/s turns 0.375 rad.
    est = FlowEstimator(flow_config(iterations=20, derotate=True), CAPTURE)
    fs = frames(3)
    rates = BodyRates(0.0, 0.0, yaw_rate)
    est.update(fs[0], t_s=0.0, body_rates=rates)
    s = est.update(fs[1], t_s=0.125, body_rates=rates)
    assert s is not None
    assert s.valid is valid
    if not valid:
        assert s.reason is not None
        assert "max_pair_rotation_rad" in s.reason
    # The stream goes on: the next pair is computed against this frame.
    calm = est.update(fs[2], t_s=0.25, body_rates=BodyRates(0.0, 0.0, 0.0))
    assert calm is not None
    assert calm.valid


def test_the_rotation_limit_is_off_at_zero() -> None:
    est = FlowEstimator(
        flow_config(iterations=20, derotate=True, max_pair_rotation_rad=0.0), CAPTURE
    )
    fs = frames(2)
    est.update(fs[0], t_s=0.0, body_rates=BodyRates(0.0, 0.0, 3.0))
    s = est.update(fs[1], t_s=0.125, body_rates=BodyRates(0.0, 0.0, 3.0))
    assert s is not None
    assert s.valid
