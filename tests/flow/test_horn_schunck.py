"""Horn-Schunck: accuracy on warped textures, fast == reference, warm start, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from ofpilot.flow import _kernels
from ofpilot.flow.hs import horn_schunck, horn_schunck_pyramid, pyramid_sizes
from ofpilot.flow.reference import horn_schunck_numpy

from . import synth

INTERIOR = (slice(8, -8), slice(8, -8))


def epe(u: np.ndarray, v: np.ndarray, du: float, dv: float) -> float:
    return float(np.hypot(u - du, v - dv)[INTERIOR].mean())


@pytest.mark.parametrize(("w", "h"), [(64, 48), (160, 120)])
def test_identical_frames_give_exactly_zero_flow(w: int, h: int) -> None:
    img = synth.texture(w, h, seed=3)
    for fn in (horn_schunck, horn_schunck_numpy):
        u, v = fn(img, img, alpha=8.0, iterations=50)
        assert u.dtype == np.float32
        assert v.dtype == np.float32
        assert u.shape == (h, w)
        assert np.abs(u).max() == 0.0
        assert np.abs(v).max() == 0.0
    u, v = horn_schunck_pyramid(img, img, alpha=8.0, iterations=20, levels=3)
    assert np.abs(u).max() == 0.0
    assert np.abs(v).max() == 0.0


@pytest.mark.parametrize(
    ("dx", "dy", "bound"),
    [(0.5, 0.0, 0.03), (0.0, 0.5, 0.03), (0.5, -0.25, 0.04), (1.5, 0.0, 0.3), (1.5, 0.75, 0.35)],
)
def test_subpixel_translation_end_point_error(dx: float, dy: float, bound: float) -> None:
    prev, curr = synth.pair_translate(160, 120, dx, dy)
    u, v = horn_schunck(prev, curr, alpha=8.0, iterations=100)
    assert epe(u, v, dx, dy) < bound
    # the flow points the way the scene moved
    assert np.sign(np.median(u[INTERIOR])) == np.sign(dx) or dx == 0.0
    assert np.sign(np.median(v[INTERIOR])) == np.sign(dy) or dy == 0.0


@pytest.mark.parametrize(("dx", "dy"), [(1.5, 0.0), (1.5, 0.75), (3.0, -1.0)])
def test_pyramid_recovers_larger_translations(dx: float, dy: float) -> None:
    prev, curr = synth.pair_translate(160, 120, dx, dy)
    u, v = horn_schunck_pyramid(prev, curr, alpha=8.0, iterations=100, levels=3)
    single = horn_schunck(prev, curr, alpha=8.0, iterations=100)
    assert epe(u, v, dx, dy) < 0.05
    assert epe(u, v, dx, dy) < 0.5 * epe(*single, dx, dy)


@pytest.mark.parametrize(("w", "h", "iterations"), [(64, 48, 37), (160, 120, 100)])
def test_fast_kernel_matches_numpy_reference(w: int, h: int, iterations: int) -> None:
    prev, curr = synth.pair_translate(w, h, 0.8, -0.4, seed=5)
    rng = np.random.default_rng(1)
    init = (
        rng.normal(0, 0.5, (h, w)).astype(np.float32),
        rng.normal(0, 0.5, (h, w)).astype(np.float32),
    )
    for initial in (None, init):
        u, v = horn_schunck(prev, curr, alpha=6.0, iterations=iterations, initial=initial)
        ur, vr = horn_schunck_numpy(prev, curr, alpha=6.0, iterations=iterations, initial=initial)
        assert max(np.abs(u - ur).max(), np.abs(v - vr).max()) < 1e-4


def test_uint8_and_float_frames_give_the_same_flow() -> None:
    prev, curr = synth.pair_translate(64, 48, 0.5, 0.0)
    p8 = np.rint(prev).astype(np.uint8)
    c8 = np.rint(curr).astype(np.uint8)
    u8, v8 = horn_schunck(p8, c8, alpha=8.0, iterations=30)
    uf, vf = horn_schunck(p8.astype(np.float64), c8.astype(np.float64), alpha=8.0, iterations=30)
    assert np.array_equal(u8, uf)
    assert np.array_equal(v8, vf)


@pytest.mark.parametrize("iterations", [1, 7, 40])
def test_temporal_blocking_is_bit_identical_to_single_sweeps(iterations: int) -> None:
    prev, curr = synth.pair_translate(80, 60, 0.7, 0.3, seed=2)
    ix, iy, it = _kernels._gradients(prev, curr)
    coef = _kernels._coefficients(ix, iy, it, 64.0)
    z = np.zeros(prev.shape, np.float32)
    u1, v1 = _kernels._iterate(coef, z, z, iterations, 1)
    for block in (2, 3, 16, 64):
        ub, vb = _kernels._iterate(coef, z, z, iterations, block)
        assert np.array_equal(u1, ub)
        assert np.array_equal(v1, vb)


@pytest.mark.parametrize(("w", "h"), [(3, 3), (4, 3), (3, 5), (9, 8), (33, 17), (63, 9), (200, 7)])
def test_single_sweep_kernel_matches_blocked_kernel_on_small_and_odd_sizes(w: int, h: int) -> None:
    # block 1 runs the one-loop-per-image kernel, block > 1 the row wavefront: same bits
    rng = np.random.default_rng(w * 100 + h)
    prev = rng.uniform(0, 255, (h, w)).astype(np.float32)
    curr = rng.uniform(0, 255, (h, w)).astype(np.float32)
    ix, iy, it = _kernels._gradients(prev, curr)
    coef = _kernels._coefficients(ix, iy, it, 64.0)
    u0 = rng.normal(0, 0.5, (h, w)).astype(np.float32)
    v0 = rng.normal(0, 0.5, (h, w)).astype(np.float32)
    u1, v1 = _kernels._iterate(coef, u0, v0, 9, 1)
    ub, vb = _kernels._iterate(coef, u0, v0, 9, 4)
    assert np.abs(u1).max() > 0.0
    assert np.array_equal(u1, ub)
    assert np.array_equal(v1, vb)


def test_warped_coefficients_are_the_linearised_data_term_and_zero_outside() -> None:
    prev, curr = synth.pair_translate(48, 36, 0.7, 0.3, seed=4)
    rng = np.random.default_rng(7)
    u0 = rng.normal(0, 3.0, prev.shape).astype(np.float32)
    v0 = rng.normal(0, 3.0, prev.shape).astype(np.float32)
    warped, inside = _kernels._warp_cubic(curr, u0, v0)
    assert 0 < int((~inside).sum()) < inside.size
    ix, iy, it = _kernels._gradients(prev, warped)
    got = _kernels._coefficients_warped(ix, iy, it, u0, v0, inside, 36.0)
    want = _kernels._coefficients(ix, iy, it - ix * u0 - iy * v0, 36.0)
    want[:, ~inside] = 0.0
    assert np.array_equal(got, want)
    assert np.abs(got[:, inside]).max() > 0.0


def test_warm_start_from_the_answer_converges_faster() -> None:
    prev, curr = synth.pair_translate(96, 72, 0.6, 0.2)
    cold = horn_schunck(prev, curr, alpha=8.0, iterations=5)
    truth = (np.full(prev.shape, 0.6, np.float32), np.full(prev.shape, 0.2, np.float32))
    warm = horn_schunck(prev, curr, alpha=8.0, iterations=5, initial=truth)
    assert epe(*warm, 0.6, 0.2) < 0.5 * epe(*cold, 0.6, 0.2)


def test_more_smoothing_gives_a_smoother_field() -> None:
    prev, curr = synth.pair_translate(96, 72, 0.5, 0.0)
    rough, _ = horn_schunck(prev, curr, alpha=1.0, iterations=100)
    smooth, _ = horn_schunck(prev, curr, alpha=30.0, iterations=100)
    assert np.abs(np.diff(smooth, axis=1)).mean() < np.abs(np.diff(rough, axis=1)).mean()


def test_pyramid_sizes_follow_pyrdown_and_stop_at_min_size() -> None:
    assert pyramid_sizes(160, 120, 3) == [(160, 120), (80, 60), (40, 30)]
    assert pyramid_sizes(161, 121, 2) == [(161, 121), (81, 61)]
    assert pyramid_sizes(20, 16, 6) == [(20, 16), (10, 8)]


GOOD = np.zeros((12, 16), np.uint8)


@pytest.mark.parametrize(
    ("prev", "curr", "kwargs", "match"),
    [
        (GOOD, np.zeros((12, 15), np.uint8), {}, "shapes differ"),
        (np.zeros((12, 16, 3), np.uint8), GOOD, {}, "2-D grayscale"),
        (GOOD, np.zeros((0, 16), np.uint8), {}, "2-D grayscale|empty"),
        (np.zeros((0, 0), np.uint8), np.zeros((0, 0), np.uint8), {}, "empty"),
        (np.full((12, 16), np.nan), GOOD, {}, "NaN"),
        (GOOD, np.full((12, 16), np.inf, np.float32), {}, "NaN or inf"),
        (GOOD, GOOD, {"alpha": 0.0}, "alpha"),
        (GOOD, GOOD, {"alpha": -1.0}, "alpha"),
        (GOOD, GOOD, {"alpha": float("nan")}, "alpha"),
        (GOOD, GOOD, {"iterations": 0}, "iterations"),
        (GOOD, GOOD, {"iterations": -3}, "iterations"),
        (GOOD, GOOD, {"iterations": 2.5}, "iterations"),
        (GOOD, GOOD, {"initial": (np.zeros((3, 3)), np.zeros((3, 3)))}, "initial u0"),
        ([[1, 2], [3, 4]], GOOD, {}, "numpy array"),
        (np.zeros((12, 16), bool) > 1, GOOD, {}, "dtype"),
    ],
)
def test_bad_input_raises_value_error_naming_the_problem(
    prev: object, curr: object, kwargs: dict[str, object], match: str
) -> None:
    args: dict[str, object] = {"alpha": 8.0, "iterations": 10}
    args.update(kwargs)
    for fn in (horn_schunck, horn_schunck_numpy):
        with pytest.raises(ValueError, match=match):
            fn(prev, curr, **args)  # type: ignore[arg-type]


def test_pyramid_rejects_bad_levels() -> None:
    with pytest.raises(ValueError, match="levels"):
        horn_schunck_pyramid(GOOD, GOOD, alpha=8.0, iterations=5, levels=0)
