"""Horn-Schunck: accuracy on warped textures and against pyoptflow, fast == reference, warm
start, bad input."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from ofpilot.flow import _kernels
from ofpilot.flow.hs import horn_schunck, pyramid_sizes
from ofpilot.flow.reference import horn_schunck_numpy, second_order_it_numpy

from . import synth

INTERIOR = (slice(8, -8), slice(8, -8))


def epe(u: np.ndarray, v: np.ndarray, du: float, dv: float) -> float:
    return float(np.hypot(u - du, v - dv)[INTERIOR].mean())


@pytest.mark.parametrize(("w", "h"), [(64, 48), (160, 120)])
def test_identical_frames_give_exactly_zero_flow(w: int, h: int) -> None:
    img = synth.texture(w, h, seed=3)
    for fn in (horn_schunck, horn_schunck_numpy):
        for second_order in (False, True):
            u, v = fn(img, img, alpha=8.0, iterations=50, second_order_data_term=second_order)
            assert u.dtype == np.float32
            assert v.dtype == np.float32
            assert u.shape == (h, w)
            assert np.abs(u).max() == 0.0
            assert np.abs(v).max() == 0.0
    for second_order in (False, True):
        u, v = horn_schunck(
            img, img, alpha=8.0, iterations=20, levels=3, second_order_data_term=second_order
        )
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
@pytest.mark.parametrize("second_order", [False, True])
def test_pyramid_recovers_larger_translations(dx: float, dy: float, second_order: bool) -> None:
    prev, curr = synth.pair_translate(160, 120, dx, dy)
    u, v = horn_schunck(
        prev, curr, alpha=8.0, iterations=100, levels=3, second_order_data_term=second_order
    )
    single = horn_schunck(prev, curr, alpha=8.0, iterations=100)
    assert epe(u, v, dx, dy) < 0.05
    assert epe(u, v, dx, dy) < 0.5 * epe(*single, dx, dy)


def test_second_order_data_term_removes_the_overestimate_of_a_larger_shift() -> None:
    # the plain data term, linearised at the midpoint, reads 1.5 px as ~1.63 px (about
    # (ω d)^2 / 12 too much); corrected halfway through, the flow is within a few hundredths
    prev, curr = synth.pair_translate(160, 120, 1.5, 0.0)
    plain = horn_schunck(prev, curr, alpha=8.0, iterations=100)
    fixed = horn_schunck(prev, curr, alpha=8.0, iterations=100, second_order_data_term=True)
    assert float(np.median(plain[0][INTERIOR])) > 1.58
    assert abs(float(np.median(fixed[0][INTERIOR])) - 1.5) < 0.02
    assert epe(*fixed, 1.5, 0.0) < 0.2 * epe(*plain, 1.5, 0.0)
    # at 0.5 px the correction is (1/3)^2 as large and still helps
    prev, curr = synth.pair_translate(160, 120, 0.5, 0.0)
    plain = horn_schunck(prev, curr, alpha=8.0, iterations=100)
    fixed = horn_schunck(prev, curr, alpha=8.0, iterations=100, second_order_data_term=True)
    assert epe(*fixed, 0.5, 0.0) < epe(*plain, 0.5, 0.0)


PYOPTFLOW_ALPHAS = (8.0, 16.0, 25.0, 40.0)


@pytest.mark.parametrize("shift_px", [0.5, 1.5])
def test_at_least_as_accurate_as_pyoptflow_at_each_ones_best_alpha(shift_px: float) -> None:
    """pyoptflow is an independent Horn-Schunck (HS's own 2x2x2-cube derivatives, on a grid
    offset by half a pixel). Exactly shifted band-limited texture at 160x120, 100 iterations;
    each at its best α of a grid (pyoptflow's: 16 at 0.5 px, 40 at 1.5 px)."""
    pyoptflow = pytest.importorskip(
        "pyoptflow", reason="pyoptflow (a dev dependency) is not installed"
    )
    prev, curr = synth.exact_pair_translate(160, 120, shift_px, 0.0)

    def best(solve: Callable[[float], tuple[np.ndarray, np.ndarray]]) -> float:
        return min(epe(*solve(a), shift_px, 0.0) for a in PYOPTFLOW_ALPHAS)

    theirs = best(lambda a: pyoptflow.HornSchunck(prev, curr, alpha=a, Niter=100))
    ours = best(
        lambda a: horn_schunck(prev, curr, alpha=a, iterations=100, second_order_data_term=True)
    )
    assert ours <= theirs + 0.002
    if shift_px < 1.0:  # the plain data term too, where its overestimate (see above) is small
        assert best(lambda a: horn_schunck(prev, curr, alpha=a, iterations=100)) <= theirs


@pytest.mark.parametrize(("w", "h", "iterations"), [(64, 48, 37), (160, 120, 100)])
@pytest.mark.parametrize("second_order", [False, True])
def test_fast_kernel_matches_numpy_reference(
    w: int, h: int, iterations: int, second_order: bool
) -> None:
    prev, curr = synth.pair_translate(w, h, 0.8, -0.4, seed=5)
    rng = np.random.default_rng(1)
    init = (
        rng.normal(0, 0.5, (h, w)).astype(np.float32),
        rng.normal(0, 0.5, (h, w)).astype(np.float32),
    )
    for initial in (None, init):
        (u, v), (ur, vr) = (
            fn(
                prev,
                curr,
                alpha=6.0,
                iterations=iterations,
                initial=initial,
                second_order_data_term=second_order,
            )
            for fn in (horn_schunck, horn_schunck_numpy)
        )
        assert max(np.abs(u - ur).max(), np.abs(v - vr).max()) < 1e-4


def test_second_order_it_kernel_matches_the_reference_at_the_borders() -> None:
    rng = np.random.default_rng(3)
    it = rng.normal(0, 20, (7, 9)).astype(np.float32)
    du = rng.normal(0, 1, (7, 9)).astype(np.float32)
    dv = rng.normal(0, 1, (7, 9)).astype(np.float32)
    got = _kernels._second_order_it(it, du, dv)
    want = second_order_it_numpy(it.astype(np.float64), du, dv)
    assert got.dtype == np.float32
    assert np.abs(got - want).max() < 1e-4
    assert np.abs(got - it).max() > 1.0  # it does correct something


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
        horn_schunck(GOOD, GOOD, alpha=8.0, iterations=5, levels=0)
