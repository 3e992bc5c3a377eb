"""FlowSample: units, EOF against zoom ground truth, windows, texture, derotation, DIS."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ofpilot.flow.config import FlowConfig
from ofpilot.flow.derotation import camera_rates_rad_s, rotational_flow_px_s
from ofpilot.flow.sample import flow_sample
from ofpilot.flow.windows import band, windows_for
from ofpilot.messages import BodyRates, CameraIntrinsics, FlowSample
from tests.flow._config import flow_config

from . import synth

K160 = synth.intrinsics(160, 120)


def run(
    prev: np.ndarray,
    curr: np.ndarray,
    cfg: FlowConfig,
    k: CameraIntrinsics = K160,
    **kw: object,
) -> FlowSample:
    sample, _, _ = flow_sample(
        prev, curr, t_prev_s=10.0, t_curr_s=10.0 + synth.DT_S, config=cfg, intrinsics=k, **kw
    )  # type: ignore[arg-type]
    return sample


def test_windows_are_the_middle_bands() -> None:
    assert band(120, 5, 2) == (48, 72)
    assert band(160, 5, 2) == (64, 96)
    win = windows_for(flow_config(), 160, 120)
    assert (win.h_row_start, win.h_row_stop, win.v_col_start, win.v_col_stop) == (48, 72, 64, 96)
    win = windows_for(flow_config(horizontal_bands=3, horizontal_band_index=0), 160, 120)
    assert (win.h_row_start, win.h_row_stop) == (0, 40)


def test_band_index_must_exist() -> None:
    with pytest.raises(ValueError, match="horizontal_band_index"):
        flow_config(horizontal_bands=3, horizontal_band_index=3)
    with pytest.raises(ValueError, match="vertical_band_index"):
        flow_config(vertical_bands=2, vertical_band_index=5)


def test_translation_magnitudes_are_angular_rates() -> None:
    prev, curr = synth.pair_translate(160, 120, 0.5, 0.0)
    s = run(prev, curr, flow_config(iterations=100))
    expected = 0.5 * synth.FPS_HZ / K160.fx_px  # px/frame * frames/s / px = rad/s
    f = s.figures
    for m in (f.m_left_rad_s, f.m_right_rad_s, f.m_up_rad_s, f.m_down_rad_s):
        assert m == pytest.approx(expected, rel=0.1)
    assert s.valid
    assert s.reason is None
    assert s.method == "horn_schunck"
    assert s.dt_s == pytest.approx(synth.DT_S)
    assert s.compute_time_s == 0.0
    # a uniform translation has no net expansion
    assert abs(s.figures.eta_sum_1_s) < 0.02


def test_the_second_order_data_term_switch_reaches_the_solver() -> None:
    # single scale the plain data term reads a 1.5 px shift ~8 % fast; corrected, within 1 %
    prev, curr = synth.pair_translate(160, 120, 1.5, 0.0)
    expected = 1.5 * synth.FPS_HZ / K160.fx_px
    plain = run(prev, curr, flow_config(iterations=100))
    fixed = run(prev, curr, flow_config(iterations=100, second_order_data_term=True))
    assert plain.figures.m_left_rad_s > 1.05 * expected
    f = fixed.figures
    for m in (f.m_left_rad_s, f.m_right_rad_s, f.m_up_rad_s, f.m_down_rad_s):
        assert m == pytest.approx(expected, rel=0.02)


def test_identical_frames_give_zero_everything_but_texture() -> None:
    img = synth.texture(160, 120)
    s = run(img, img, flow_config())
    f = s.figures
    assert (f.m_left_rad_s, f.m_right_rad_s, f.m_up_rad_s, f.m_down_rad_s) == (0, 0, 0, 0)
    assert (f.eta_left_1_s, f.eta_right_1_s, f.eta_sum_1_s) == (0, 0, 0)
    assert f.quality > 0.5


@pytest.mark.parametrize("scale", [1.01, 1.02])
@pytest.mark.parametrize("second_order", [False, True])
def test_eof_recovers_the_zoom_rate_single_scale_160x120(scale: float, second_order: bool) -> None:
    prev, curr = synth.pair_zoom(160, 120, scale, cx_px=K160.cx_px, cy_px=K160.cy_px)
    s = run(prev, curr, flow_config(iterations=100, second_order_data_term=second_order))
    truth = (scale - 1.0) * synth.FPS_HZ  # 1/s
    assert s.figures.eta_sum_1_s == pytest.approx(truth, rel=0.10)
    assert s.figures.eta_left_1_s == pytest.approx(truth, rel=0.10)
    assert s.figures.eta_right_1_s == pytest.approx(truth, rel=0.10)


@pytest.mark.parametrize(("w", "h", "levels"), [(320, 240, 3), (640, 480, 4)])
def test_pyramid_eof_recovers_90_percent_of_a_2_percent_zoom(w: int, h: int, levels: int) -> None:
    k = synth.intrinsics(w, h)
    prev, curr = synth.pair_zoom(w, h, 1.02, cx_px=k.cx_px, cy_px=k.cy_px, up=2)
    cfg = flow_config(width_px=w, height_px=h, iterations=100, pyramid_levels=levels)
    s = run(prev, curr, cfg, k)
    truth = 0.02 * synth.FPS_HZ
    assert 0.9 * truth <= s.figures.eta_sum_1_s <= 1.1 * truth


def test_expansion_in_the_right_half_reads_on_the_right() -> None:
    prev, curr = synth.pair_zoom(
        160, 120, 1.015, cx_px=K160.cx_px, cy_px=K160.cy_px, right_half_only=True
    )
    s = run(prev, curr, flow_config(iterations=100))
    assert s.figures.eta_right_1_s > 0.1
    assert s.figures.eta_right_1_s > 5 * abs(s.figures.eta_left_1_s)
    assert s.figures.m_right_rad_s > 2 * s.figures.m_left_rad_s


def test_more_flow_on_the_left_reads_on_the_left_and_below_reads_below() -> None:
    prev, curr = synth.pair_translate(160, 120, 0.2, 0.0)
    faster, _ = synth.pair_translate(160, 120, 0.8, 0.0)
    _, faster_curr = synth.pair_translate(160, 120, 0.8, 0.0)
    left = curr.copy()
    left[:, :80] = faster_curr[:, :80]
    s = run(prev, left, flow_config(iterations=100))
    assert s.figures.m_left_rad_s > 2 * s.figures.m_right_rad_s
    low = curr.copy()
    low[60:, :] = faster_curr[60:, :]
    s = run(prev, low, flow_config(iterations=100))
    assert s.figures.m_down_rad_s > 2 * s.figures.m_up_rad_s
    assert faster.shape == prev.shape


def test_texture_and_quality_follow_the_gradient_threshold() -> None:
    img = synth.texture(160, 120)
    flat = np.full((120, 160), 128.0, np.float32)
    half = img.copy()
    half[:, :80] = 128.0  # left half featureless, like a white wall
    s_tex = run(img, img, flow_config())
    s_flat = run(flat, flat, flow_config())
    s_half = run(half, half, flow_config())
    assert s_tex.figures.texture_left > 0.8
    assert s_tex.figures.texture_right > 0.8
    f_flat = s_flat.figures
    assert (f_flat.texture_left, f_flat.texture_up, f_flat.quality) == (0.0, 0.0, 0.0)
    assert s_half.figures.texture_left < 0.05
    assert s_half.figures.texture_right > 0.8
    assert s_half.figures.quality == pytest.approx(s_half.figures.texture_left)
    strict = run(img, img, flow_config(texture_threshold=1e6))
    assert strict.figures.quality == 0.0


def test_rotational_field_matches_the_rendered_homography() -> None:
    """Sign proof without HS: the displacement a small rendered yaw/pitch/roll produces
    equals the predicted rotational flow x dt."""
    k = K160
    rates = BodyRates(roll_rate_rad_s=0.02, pitch_rate_rad_s=-0.03, yaw_rate_rad_s=0.04)
    dt = 0.08
    r_bc = synth.body_to_camera(0.3)
    rot = (
        synth.rot_z(rates.yaw_rate_rad_s * dt)
        @ synth.rot_y(rates.pitch_rate_rad_s * dt)
        @ synth.rot_x(rates.roll_rate_rad_s * dt)
    )
    kk = synth.k_matrix(k)
    # prev pixel x1 -> curr pixel x2 = K R_bc^T R^T R_bc K^-1 x1
    h12 = kk @ r_bc.T @ rot.T @ r_bc @ np.linalg.inv(kk)
    x, y = synth.grid(160, 120)
    pts = np.stack([x.ravel(), y.ravel(), np.ones(x.size)])
    q = h12 @ pts
    du = (q[0] / q[2]).reshape(x.shape) - x
    dv = (q[1] / q[2]).reshape(x.shape) - y
    u_rot, v_rot = rotational_flow_px_s(
        camera_rates_rad_s(rates, mount_pitch_rad=0.3), intrinsics=k
    )
    scale = np.abs(du).max()
    assert scale > 0.3  # the motion is large enough to see a sign error
    assert np.abs(u_rot * dt - du).max() < 0.02 * scale
    assert np.abs(v_rot * dt - dv).max() < 0.02 * scale


def test_camera_rates_for_a_level_and_a_pitched_camera() -> None:
    yaw = BodyRates(0.0, 0.0, 1.0)
    assert camera_rates_rad_s(yaw, mount_pitch_rad=0.0) == pytest.approx([0.0, 1.0, 0.0])
    th = math.radians(30)
    assert camera_rates_rad_s(yaw, mount_pitch_rad=th) == pytest.approx(
        [0.0, math.cos(th), -math.sin(th)]
    )
    assert camera_rates_rad_s(BodyRates(0.0, 1.0, 0.0), mount_pitch_rad=th) == pytest.approx(
        [1.0, 0.0, 0.0]
    )
    # yawing right moves the scene left in the image
    u, _ = rotational_flow_px_s(camera_rates_rad_s(yaw, mount_pitch_rad=0.0), intrinsics=K160)
    assert (u < 0).all()


def test_pure_yaw_is_removed_by_derotation_and_doubled_by_the_wrong_sign() -> None:
    r = 0.05  # rad/s: ~0.9 px/frame at 160x120, 60 deg, 8 Hz
    prev, curr = synth.pair_rotate(K160, yaw_rad=r * synth.DT_S)
    cfg = flow_config(iterations=100, derotate=True)
    raw = run(prev, curr, cfg)
    der = run(prev, curr, cfg, body_rates=BodyRates(0.0, 0.0, r))
    wrong = run(prev, curr, cfg, body_rates=BodyRates(0.0, 0.0, -r))
    assert not raw.derotated
    assert der.derotated
    assert raw.figures.m_left_rad_s == pytest.approx(r, rel=0.25)  # yaw flow ~ r near the axis
    for name in ("m_left_rad_s", "m_up_rad_s"):
        assert getattr(der.figures, name) < 0.1 * getattr(raw.figures, name)
    assert wrong.figures.m_left_rad_s > 1.8 * raw.figures.m_left_rad_s
    off = run(prev, curr, flow_config(iterations=100), body_rates=BodyRates(0.0, 0.0, r))
    assert not off.derotated
    assert off.figures.m_left_rad_s == raw.figures.m_left_rad_s


def test_yaw_while_approaching_unbalances_without_derotation_only() -> None:
    r = 0.05
    prev, curr = synth.pair_rotate(K160, yaw_rad=r * synth.DT_S, zoom_scale=1.01)
    cfg = flow_config(iterations=100, derotate=True)
    raw = run(prev, curr, cfg)
    der = run(prev, curr, cfg, body_rates=BodyRates(0.0, 0.0, r))
    e_raw = raw.figures.m_left_rad_s - raw.figures.m_right_rad_s
    e_der = der.figures.m_left_rad_s - der.figures.m_right_rad_s
    # turning right adds leftward flow: more on the left (docs/design.md §2: a positive feedback)
    assert e_raw > 0.5 * raw.figures.m_right_rad_s
    assert abs(e_der) < 0.2 * abs(e_raw)
    # and the expansion survives derotation
    assert der.figures.eta_sum_1_s == pytest.approx(0.01 * synth.FPS_HZ, rel=0.15)


def test_pitched_mount_needs_the_mount_pitch() -> None:
    th = math.radians(30)
    rates = BodyRates(0.0, 0.03, 0.05)
    prev, curr = synth.pair_rotate(
        K160,
        pitch_rad=rates.pitch_rate_rad_s * synth.DT_S,
        yaw_rad=rates.yaw_rate_rad_s * synth.DT_S,
        mount_pitch_rad=th,
    )
    cfg = flow_config(iterations=100, derotate=True)
    raw = run(prev, curr, cfg)
    right = run(prev, curr, cfg, body_rates=rates, mount_pitch_rad=th)
    level = run(prev, curr, cfg, body_rates=rates, mount_pitch_rad=0.0)
    assert right.figures.m_left_rad_s < 0.1 * raw.figures.m_left_rad_s
    assert right.figures.m_up_rad_s < 0.1 * raw.figures.m_up_rad_s
    assert level.figures.m_up_rad_s > 2 * right.figures.m_up_rad_s


def test_dis_method_behind_the_same_interface() -> None:
    prev, curr = synth.pair_translate(160, 120, 1.0, 0.0)
    p8, c8 = np.rint(prev).astype(np.uint8), np.rint(curr).astype(np.uint8)
    cfg = flow_config(method="dis")
    sample, u, v = flow_sample(
        p8, c8, t_prev_s=0.0, t_curr_s=synth.DT_S, config=cfg, intrinsics=K160
    )
    assert sample.method == "dis"
    assert sample.valid
    assert float(np.median(u)) == pytest.approx(1.0, abs=0.2)
    assert abs(float(np.median(v))) < 0.2
    assert sample.figures.m_left_rad_s == pytest.approx(synth.FPS_HZ / K160.fx_px, rel=0.25)
    zp, zc = synth.pair_zoom(160, 120, 1.03, cx_px=K160.cx_px, cy_px=K160.cy_px)
    z = run(np.rint(zp).astype(np.uint8), np.rint(zc).astype(np.uint8), cfg)
    assert z.figures.eta_sum_1_s > 0.5 * 0.03 * synth.FPS_HZ


def test_sample_is_frozen_and_compute_time_is_filled_by_the_caller() -> None:
    img = synth.texture(64, 48)
    k = synth.intrinsics(64, 48)
    s, _, _ = flow_sample(img, img, t_prev_s=0.0, t_curr_s=0.1, config=flow_config(), intrinsics=k)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.figures.quality = 1.0  # type: ignore[misc]
    assert dataclasses.replace(s, compute_time_s=0.002).compute_time_s == 0.002


IMG = synth.texture(64, 48)
K64 = synth.intrinsics(64, 48)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"t_curr_s": 0.0}, "dt must be > 0"),
        ({"t_curr_s": -1.0}, "dt must be > 0"),
        ({"t_prev_s": float("nan")}, "finite"),
        ({"intrinsics": K160}, "intrinsics are for 160x120"),
        ({"curr": np.full((48, 64), np.nan)}, "curr contains NaN"),
        ({"curr": IMG[:, :60]}, "shapes differ"),
        ({"prev": np.zeros((48, 64, 3), np.uint8)}, "2-D grayscale"),
        ({"body_rates": BodyRates(0.0, float("inf"), 0.0)}, "body_rates"),
        ({"initial": (np.zeros((48, 64)), np.zeros((4, 4)))}, "initial v0"),
        ({"mount_pitch_rad": float("nan")}, "mount_pitch_rad"),
    ],
)
def test_flow_sample_bad_input(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {
        "prev": IMG,
        "curr": IMG,
        "t_prev_s": 0.0,
        "t_curr_s": 0.125,
        "config": flow_config(),
        "intrinsics": K64,
    }
    args.update(kwargs)
    prev, curr = args.pop("prev"), args.pop("curr")
    with pytest.raises(ValueError, match=match):
        flow_sample(prev, curr, **args)  # type: ignore[arg-type]
