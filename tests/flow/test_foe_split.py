"""flow.foe_split: the windows split at (and the EOF r vectors start from) the focus of
expansion predicted from the measured velocity instead of the image centre."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pydantic import ValidationError

from ofpilot.flow.config import FlowConfig
from ofpilot.flow.foe import (
    camera_velocity_m_s,
    focus_of_expansion_from_flow_px,
    focus_of_expansion_px,
    foe_window_split,
    window_split_for,
)
from ofpilot.flow.sample import FlowEstimator, flow_sample
from ofpilot.flow.windows import WindowSplit, window_statistics
from ofpilot.messages import BodyVelocity, CameraIntrinsics, FlowSample, VehicleState
from tests.flow._config import flow_config

from . import synth

K160 = synth.intrinsics(160, 120)
FOE_OFFSET_PX = 30.0  # the zoom centre, right of the principal point


def run(
    prev: np.ndarray, curr: np.ndarray, cfg: FlowConfig, velocity: BodyVelocity | None
) -> FlowSample:
    sample, _, _ = flow_sample(
        prev,
        curr,
        t_prev_s=10.0,
        t_curr_s=10.0 + synth.DT_S,
        config=cfg,
        intrinsics=K160,
        body_velocity=velocity,
    )
    return sample


def towards(x_px: float, y_px: float, k: CameraIntrinsics, speed_m_s: float = 1.0) -> BodyVelocity:
    """The FRD velocity (camera level, no mount pitch) whose FOE is pixel (x, y)."""
    return BodyVelocity(
        speed_m_s, speed_m_s * (x_px - k.cx_px) / k.fx_px, speed_m_s * (y_px - k.cy_px) / k.fy_px
    )


def centre_key(s: FlowSample) -> FlowSample:
    """The sample with its (NaN: centre split) FOE fields zeroed, for equality."""
    return dataclasses.replace(s, foe_x_px=0.0, foe_y_px=0.0)


@pytest.fixture(scope="module")
def off_centre_zoom() -> tuple[np.ndarray, np.ndarray]:
    return synth.pair_zoom(160, 120, 1.02, cx_px=K160.cx_px + FOE_OFFSET_PX, cy_px=K160.cy_px)


@pytest.mark.parametrize(
    ("source", "tol_px", "tie"),
    # the flow's own FOE is a few px off the zoom centre: a smaller tie, not an exact one
    [("velocity", 1e-6, 0.1), ("flow", 3.0, 0.25)],
)
def test_an_off_centre_zoom_reads_as_a_turn_with_the_centre_split_but_not_at_the_foe(
    off_centre_zoom: tuple[np.ndarray, np.ndarray], source: str, tol_px: float, tie: float
) -> None:
    prev, curr = off_centre_zoom
    truth = 0.02 * synth.FPS_HZ  # 1/s: the zoom rate, the same at every pixel
    # The velocity of "flow" points at the centre: the FOE must come from the flow.
    velocity = (
        towards(K160.cx_px + FOE_OFFSET_PX, K160.cy_px, K160)
        if source == "velocity"
        else towards(K160.cx_px, K160.cy_px, K160)
    )
    centre = run(prev, curr, flow_config(iterations=100, foe_split=False), velocity)
    foe = run(prev, curr, flow_config(iterations=100, foe_split=True, foe_source=source), velocity)
    # r from the principal point: η = k (1 - d·r/|r|²) reads more expansion on the left
    assert centre.figures.eta_left_1_s - centre.figures.eta_right_1_s > 0.5 * truth
    assert math.isnan(centre.foe_x_px)
    # r from the FOE: the same expansion on both sides, as a frontal plane should give
    assert foe.foe_x_px == pytest.approx(K160.cx_px + FOE_OFFSET_PX, abs=tol_px)
    assert foe.foe_y_px == pytest.approx(K160.cy_px, abs=tol_px)
    assert abs(foe.figures.eta_left_1_s - foe.figures.eta_right_1_s) < tie * truth
    assert foe.figures.eta_left_1_s == pytest.approx(truth, rel=0.15)
    assert foe.figures.eta_right_1_s == pytest.approx(truth, rel=0.15)
    assert foe.valid
    # Where the flow says the vehicle goes: only from the flow's own FOE.
    assert math.isnan(centre.foe_sideslip_rad)
    if source == "flow":
        expected = math.atan(FOE_OFFSET_PX / K160.fx_px)
        assert foe.foe_sideslip_rad == pytest.approx(expected, abs=tol_px / K160.fx_px)
    else:
        assert math.isnan(foe.foe_sideslip_rad)


def test_an_exact_radial_field_about_the_foe_gives_its_rate_in_every_half() -> None:
    k = K160
    x0, y0, rate = k.cx_px + 25.0, k.cy_px + 12.0, 0.3  # 1/s
    xs, ys = synth.grid(160, 120)
    dt = 0.125
    u = (rate * dt * (xs - x0)).astype(np.float32)  # px/frame
    v = (rate * dt * (ys - y0)).astype(np.float32)
    g = np.ones_like(u)
    split = foe_window_split((x0, y0), intrinsics=k, min_half_fraction=0.25)

    def stats(sp: WindowSplit | None) -> tuple[float, float, float]:
        st = window_statistics(
            u,
            v,
            g,
            g,
            dt_s=dt,
            config=flow_config(foe_split=False),
            intrinsics=k,
            omega_cam_rad_s=None,
            split=sp,
        )
        return st.eta_left_1_s, st.eta_right_1_s, st.eta_sum_1_s

    for eta in stats(split):
        assert eta == pytest.approx(rate, rel=1e-6)  # float32 field
    left, right, _ = stats(None)
    assert left > 1.5 * rate > rate > right
    # The vertical window's halves too: r from the FOE gives the rate above and below it.
    st = window_statistics(
        u, v, g, g, dt_s=dt, config=flow_config(), intrinsics=k, omega_cam_rad_s=None, split=split
    )
    assert st.eta_up_1_s == pytest.approx(rate, rel=1e-6)
    assert st.eta_down_1_s == pytest.approx(rate, rel=1e-6)


def test_expansion_below_ahead_reads_in_the_lower_half_of_the_vertical_window() -> None:
    # A floor rising ahead (or a beam to pass over) looms in the lower half only: η_down
    # carries it, η_up does not, and the horizontal window's halves split it evenly.
    k = K160
    xs, ys = synth.grid(160, 120)
    dt, rate = 0.125, 0.8
    below = ys > k.cy_px
    u = np.where(below, rate * dt * (xs - k.cx_px), 0.0).astype(np.float32)
    v = np.where(below, rate * dt * (ys - k.cy_px), 0.0).astype(np.float32)
    g = np.ones_like(u)
    st = window_statistics(
        u, v, g, g, dt_s=dt, config=flow_config(), intrinsics=k, omega_cam_rad_s=None
    )
    assert st.eta_down_1_s == pytest.approx(rate, rel=1e-5)
    assert st.eta_up_1_s == 0.0
    assert st.eta_left_1_s == pytest.approx(st.eta_right_1_s, rel=1e-5)


def test_the_halves_split_at_the_given_column_and_row() -> None:
    k = K160
    u = np.zeros((120, 160), np.float32)
    v = np.zeros((120, 160), np.float32)
    u[48:72, :110] = 0.5  # in the horizontal window: flow only left of column 109.5
    v[:85, 64:96] = 0.5  # in the vertical window: only above row 84.5
    g = np.full_like(u, 10.0)
    cfg = flow_config(foe_split=False)
    at = WindowSplit(109.5, 84.5, 109.5, 84.5)
    st = window_statistics(
        u, v, g, g, dt_s=0.125, config=cfg, intrinsics=k, omega_cam_rad_s=None, split=at
    )
    assert st.m_right_rad_s == 0.0 < st.m_left_rad_s
    assert st.m_down_rad_s == 0.0 < st.m_up_rad_s
    # at the centre, columns 80-109 and rows 60-84 fall in the right and lower halves
    centred = window_statistics(
        u, v, g, g, dt_s=0.125, config=cfg, intrinsics=k, omega_cam_rad_s=None
    )
    assert centred.m_right_rad_s > 0.0
    assert centred.m_down_rad_s > 0.0


def test_the_foe_is_the_projection_of_the_camera_velocity() -> None:
    k = K160
    assert focus_of_expansion_px(
        np.array([0.2, -0.1, 1.0]), intrinsics=k, min_forward_speed_m_s=0.2
    ) == pytest.approx((k.cx_px + 0.2 * k.fx_px, k.cy_px - 0.1 * k.fy_px))
    # level flight, camera pitched up 10 degrees: the direction of travel is below the centre
    pitch = math.radians(10.0)
    v_cam = camera_velocity_m_s(BodyVelocity(1.0, 0.0, 0.0), mount_pitch_rad=pitch)
    np.testing.assert_allclose(v_cam, [0.0, math.sin(pitch), math.cos(pitch)], atol=1e-12)
    x, y = focus_of_expansion_px(v_cam, intrinsics=k, min_forward_speed_m_s=0.2) or (0.0, 0.0)
    assert x == pytest.approx(k.cx_px)
    assert y == pytest.approx(k.cy_px + k.fy_px * math.tan(pitch))
    # sliding right: the FOE moves right
    v_cam = camera_velocity_m_s(BodyVelocity(1.0, 0.3, 0.0), mount_pitch_rad=0.0)
    foe = focus_of_expansion_px(v_cam, intrinsics=k, min_forward_speed_m_s=0.2)
    assert foe is not None
    assert foe[0] > k.cx_px


@pytest.mark.parametrize("forward_m_s", [0.1, 0.0, -1.0])
def test_slow_or_backward_motion_falls_back_to_the_centre(
    off_centre_zoom: tuple[np.ndarray, np.ndarray], forward_m_s: float
) -> None:
    prev, curr = off_centre_zoom
    cfg = flow_config(foe_split=True)
    slow = BodyVelocity(forward_m_s, 0.5, 0.0)
    split, foe = window_split_for(slow, config=cfg, intrinsics=K160, mount_pitch_rad=0.0)
    assert foe is None
    assert split == WindowSplit.centred(K160)
    s = run(prev, curr, cfg, slow)
    assert math.isnan(s.foe_x_px)
    assert math.isnan(s.foe_y_px)
    assert centre_key(s) == centre_key(run(prev, curr, flow_config(foe_split=False), None))


def test_a_foe_far_off_the_image_is_clamped_and_both_halves_keep_pixels() -> None:
    k = K160
    cfg = flow_config(foe_split=True, foe_min_half_fraction=0.25)
    v = BodyVelocity(1.0, -5.0, 5.0)  # far to the left and below
    split, foe = window_split_for(v, config=cfg, intrinsics=k, mount_pitch_rad=0.0)
    assert foe == (0.0, 119.0)  # r starts from the image point nearest the FOE
    assert split.split_x_px == 0.25 * 160 - 0.5
    assert split.split_y_px == 0.75 * 120 - 0.5
    prev, curr = synth.pair_translate(160, 120, 0.5, 0.3)
    s = run(prev, curr, cfg, v)
    assert s.valid
    f = s.figures
    assert min(f.texture_left, f.texture_right, f.texture_up, f.texture_down) > 0.5
    assert min(f.m_left_rad_s, f.m_right_rad_s, f.m_up_rad_s, f.m_down_rad_s) > 0.0


def test_without_the_switch_the_velocity_changes_nothing(
    off_centre_zoom: tuple[np.ndarray, np.ndarray],
) -> None:
    prev, curr = off_centre_zoom
    velocity = towards(K160.cx_px + FOE_OFFSET_PX, K160.cy_px, K160)
    with_velocity = run(prev, curr, flow_config(foe_split=False), velocity)
    assert math.isnan(with_velocity.foe_x_px)
    assert centre_key(with_velocity) == centre_key(
        run(prev, curr, flow_config(foe_split=False), None)
    )


def test_non_finite_velocity_is_an_invalid_sample_with_the_switch_on() -> None:
    frames = [synth.texture(80, 60, seed=s).astype(np.uint8) for s in (1, 1, 1)]
    k = synth.intrinsics(80, 60)
    nan = BodyVelocity(math.nan, 0.0, 0.0)
    on = FlowEstimator(flow_config(width_px=80, height_px=60, foe_split=True), k)
    assert on.update(frames[0], t_s=0.0, body_velocity=BodyVelocity(1.0, 0.0, 0.0)) is None
    s = on.update(frames[1], t_s=0.125, body_velocity=nan)
    assert s is not None
    assert not s.valid
    assert s.reason is not None
    assert "velocity" in s.reason
    # the stream carries on: the next pair with a good velocity is valid again
    s = on.update(frames[2], t_s=0.25, body_velocity=BodyVelocity(1.0, 0.0, 0.0))
    assert s is not None
    assert s.valid
    assert s.foe_x_px == pytest.approx(k.cx_px)
    off = FlowEstimator(flow_config(width_px=80, height_px=60, foe_split=False), k)
    off.update(frames[0], t_s=0.0, body_velocity=nan)
    s = off.update(frames[1], t_s=0.125, body_velocity=nan)
    assert s is not None
    assert s.valid


def test_flow_sample_rejects_a_non_finite_velocity() -> None:
    img = synth.texture(160, 120)
    with pytest.raises(ValueError, match="body_velocity must be finite"):
        run(img, img, flow_config(foe_split=True), BodyVelocity(1.0, math.inf, 0.0))


def test_min_half_fraction_must_be_in_range() -> None:
    with pytest.raises(ValidationError, match="foe_min_half_fraction"):
        flow_config(foe_min_half_fraction=0.6)
    with pytest.raises(ValidationError, match="foe_min_forward_speed_m_s"):
        flow_config(foe_min_forward_speed_m_s=0.0)


@pytest.mark.parametrize(
    ("yaw_deg", "vn", "ve", "forward", "right"),
    [(0.0, 1.0, 0.0, 1.0, 0.0), (90.0, 0.0, 1.0, 1.0, 0.0), (90.0, 1.0, 0.0, 0.0, -1.0)],
)
def test_vehicle_state_velocity_in_body_axes(
    yaw_deg: float, vn: float, ve: float, forward: float, right: float
) -> None:
    s = VehicleState(0.0, 0.0, 0.0, 0.0, vn, ve, 0.0, 0.0, 0.0, math.radians(yaw_deg))
    b = s.body_velocity
    assert (b.forward_m_s, b.right_m_s, b.down_m_s) == pytest.approx((forward, right, 0.0))
    # pitched nose-down 10 degrees while flying level: the velocity points up in the body
    tilted = dataclasses.replace(s, pitch_rad=math.radians(-10.0)).body_velocity
    if forward:
        assert tilted.down_m_s == pytest.approx(-math.sin(math.radians(10.0)))


@pytest.mark.parametrize("symmetric", [False, True])
def test_symmetric_halves_reach_equally_far_from_the_foe(symmetric: bool) -> None:
    # translational flow grows with the distance from the FOE: halves of unequal width about an
    # off-centre FOE see different mean flow from the geometry alone
    k = K160
    x0, y0 = 100.0, 40.0  # pixel centres: the split column and row belong to neither half
    xs, ys = synth.grid(160, 120)
    u = (0.02 * (xs - x0)).astype(np.float32)
    v = (0.02 * (ys - y0)).astype(np.float32)
    g = np.ones_like(u)
    split = foe_window_split((x0, y0), intrinsics=k, min_half_fraction=0.25, symmetric=symmetric)
    st = window_statistics(
        u,
        v,
        g,
        g,
        dt_s=0.125,
        config=flow_config(foe_split=False),
        intrinsics=k,
        omega_cam_rad_s=None,
        split=split,
    )
    if symmetric:
        assert (split.reach_x_px, split.reach_y_px) == (59.0, 40.0)
        assert st.m_left_rad_s == pytest.approx(st.m_right_rad_s, rel=1e-6)
        assert st.m_up_rad_s == pytest.approx(st.m_down_rad_s, rel=1e-6)
    else:
        assert st.m_left_rad_s > 1.3 * st.m_right_rad_s
        assert st.m_down_rad_s > 1.3 * st.m_up_rad_s


def test_eof_origin_off_moves_only_the_halves(
    off_centre_zoom: tuple[np.ndarray, np.ndarray],
) -> None:
    prev, curr = off_centre_zoom
    velocity = towards(K160.cx_px + FOE_OFFSET_PX, K160.cy_px, K160)
    cfg = flow_config(iterations=100, foe_split=True, foe_eof_origin=False)
    split, foe = window_split_for(velocity, config=cfg, intrinsics=K160, mount_pitch_rad=0.0)
    assert foe == pytest.approx((K160.cx_px + FOE_OFFSET_PX, K160.cy_px))
    assert split.split_x_px == pytest.approx(K160.cx_px + FOE_OFFSET_PX)
    assert (split.eof_x_px, split.eof_y_px) == (K160.cx_px, K160.cy_px)
    s = run(prev, curr, cfg, velocity)
    # r from the principal point: the halves at the FOE still read the spurious imbalance
    assert s.figures.eta_left_1_s - s.figures.eta_right_1_s > 0.25 * 0.02 * synth.FPS_HZ


def _radial(x0: float, y0: float, *, scale: float = 0.05, w: int = 80, h: int = 60):  # type: ignore[no-untyped-def]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = scale * (xs - x0), scale * (ys - y0)
    grad = np.full((h, w), 10.0)
    return u.astype(np.float32), v.astype(np.float32), grad, grad


def test_the_focus_of_expansion_is_found_in_the_flow_itself() -> None:
    k = CameraIntrinsics.from_hfov(width_px=80, height_px=60, hfov_rad=math.radians(60.0))
    u, v, ix, iy = _radial(52.0, 27.0)
    foe = focus_of_expansion_from_flow_px(
        u, v, ix, iy, dt_s=0.125, intrinsics=k, omega_cam_rad_s=None, texture_threshold=4.0
    )
    assert foe == pytest.approx((52.0, 27.0), abs=1e-6)


def test_the_flows_focus_ignores_the_rotation_it_is_told_of() -> None:
    from ofpilot.flow.derotation import rotational_flow_px_s

    k = CameraIntrinsics.from_hfov(width_px=80, height_px=60, hfov_rad=math.radians(60.0))
    u, v, ix, iy = _radial(30.0, 33.0)
    omega = np.array([0.0, 0.2, 0.1])
    ru, rv = rotational_flow_px_s(omega, intrinsics=k)
    dt = 0.125
    turned_u = (u + ru * dt).astype(np.float32)
    turned_v = (v + rv * dt).astype(np.float32)
    foe = focus_of_expansion_from_flow_px(
        turned_u, turned_v, ix, iy, dt_s=dt, intrinsics=k, omega_cam_rad_s=omega,
        texture_threshold=4.0,
    )  # fmt: skip
    assert foe == pytest.approx((30.0, 33.0), abs=0.05)


def _foe_reference_px(
    u: np.ndarray,
    v: np.ndarray,
    ix: np.ndarray,
    iy: np.ndarray,
    *,
    dt_s: float,
    intrinsics: CameraIntrinsics,
    omega_cam_rad_s: np.ndarray | None,
    texture_threshold: float,
    min_flow_px_s: float = 1.0,
) -> tuple[float, float] | None:
    """``focus_of_expansion_from_flow_px`` by whole-image NumPy passes: the reference the
    kernel must match to the bit."""
    from ofpilot.flow.derotation import rotational_flow_px_s

    fu = u.astype(np.float64) / dt_s
    fv = v.astype(np.float64) / dt_s
    if omega_cam_rad_s is not None:
        ru, rv = rotational_flow_px_s(omega_cam_rad_s, intrinsics=intrinsics)
        fu, fv = fu - ru, fv - rv
    ys, xs = np.mgrid[0 : fu.shape[0], 0 : fu.shape[1]].astype(np.float64)
    mask = (ix * ix + iy * iy >= texture_threshold**2) & (fu * fu + fv * fv >= min_flow_px_s**2)
    if mask.sum() < 0.05 * mask.size:
        return None
    a, b = fv[mask], -fu[mask]
    c = a * xs[mask] + b * ys[mask]
    m = np.array([[a @ a, a @ b], [a @ b, b @ b]])
    eig = np.linalg.eigvalsh(m)
    if not eig[0] > 1e-3 * eig[1]:
        return None
    x0, y0 = np.linalg.solve(m, np.array([a @ c, b @ c]))
    outward = fu[mask] * (xs[mask] - x0) + fv[mask] * (ys[mask] - y0)
    if not float(outward.sum()) > 0.0 or not (math.isfinite(x0) and math.isfinite(y0)):
        return None
    return float(x0), float(y0)


@pytest.mark.parametrize("derotate", [False, True])
@pytest.mark.parametrize("threshold", [4.0, 4.1, 9.0])
def test_the_flows_focus_equals_the_numpy_reference_to_the_bit(
    derotate: bool, threshold: float
) -> None:
    k = CameraIntrinsics.from_hfov(width_px=80, height_px=60, hfov_rad=math.radians(60.0))
    rng = np.random.default_rng(int(threshold * 10) + derotate)
    for _ in range(5):
        u, v, _, _ = _radial(rng.uniform(20, 60), rng.uniform(15, 45), scale=rng.uniform(0.01, 0.1))
        u = (u + rng.normal(0, 0.05, u.shape)).astype(np.float32)
        v = (v + rng.normal(0, 0.05, v.shape)).astype(np.float32)
        ix = rng.normal(0, 6, u.shape).astype(np.float32)
        iy = rng.normal(0, 6, u.shape).astype(np.float32)
        omega = rng.normal(0, 0.2, 3) if derotate else None
        kw = dict(dt_s=0.125, intrinsics=k, omega_cam_rad_s=omega, texture_threshold=threshold)
        fast = focus_of_expansion_from_flow_px(u, v, ix, iy, **kw)  # type: ignore[arg-type]
        ref = _foe_reference_px(u, v, ix, iy, **kw)  # type: ignore[arg-type]
        assert fast == ref


@pytest.mark.parametrize("case", ["parallel", "contracting", "still", "untextured"])
def test_no_focus_where_the_flow_pins_none_down(case: str) -> None:
    k = CameraIntrinsics.from_hfov(width_px=80, height_px=60, hfov_rad=math.radians(60.0))
    u, v, ix, iy = _radial(40.0, 30.0)
    if case == "parallel":
        u, v = np.full_like(u, 0.5), np.zeros_like(v)
    elif case == "contracting":
        u, v = -u, -v
    elif case == "still":
        u, v = u * 0.0, v * 0.0
    else:
        ix, iy = ix * 0.0, iy * 0.0
    assert (
        focus_of_expansion_from_flow_px(
            u, v, ix, iy, dt_s=0.125, intrinsics=k, omega_cam_rad_s=None, texture_threshold=4.0
        )
        is None
    )


def test_the_split_takes_the_flows_focus_only_when_told_to_and_moving_forward() -> None:
    k = CameraIntrinsics.from_hfov(width_px=80, height_px=60, hfov_rad=math.radians(60.0))
    forward = BodyVelocity(1.0, 0.0, 0.0)
    flow_foe = (55.0, 30.0)
    _by_velocity, at_v = window_split_for(
        forward, config=FlowConfig(foe_source="velocity"), intrinsics=k, mount_pitch_rad=0.0,
        flow_foe_px=flow_foe,
    )  # fmt: skip
    _by_flow, at_f = window_split_for(
        forward, config=FlowConfig(foe_source="flow"), intrinsics=k, mount_pitch_rad=0.0,
        flow_foe_px=flow_foe,
    )  # fmt: skip
    _hovering, at_h = window_split_for(
        BodyVelocity(0.0, 0.0, 0.0), config=FlowConfig(foe_source="flow"), intrinsics=k,
        mount_pitch_rad=0.0, flow_foe_px=flow_foe,
    )  # fmt: skip
    assert at_v == pytest.approx((k.cx_px, k.cy_px))
    assert at_f == pytest.approx(flow_foe)
    assert at_h is None
