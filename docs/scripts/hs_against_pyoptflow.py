"""Horn-Schunck against an independent implementation (pyoptflow): the tables of docs/tuning.md.

A smooth periodic random texture (white noise low-passed by a Gaussian of ``--sigma`` px in the
Fourier domain, 128 ± 40; ``tests.flow.synth.exact_pair_translate``) is rendered exactly at the
moved sample points (its Fourier series evaluated there), so a sub-pixel translation or a zoom
has no interpolation error. 160x120, 100 iterations, end-point error averaged over the interior
(8 px border left out) and over ``--seeds``, each scheme at its best α of a grid. Then
controlled swaps, one thing changed at a time (float64 NumPy with ofpilot's HS average,
iterations and borders unless said), with the mean u of a converged solve (α 8, 2000
iterations) beside each: the bias each scheme leaves. Last, the EOF of a 1 % zoom at 160x120
(single scale, α 8, 100 iterations) over its truth.

Usage::

    .venv/bin/python docs/scripts/hs_against_pyoptflow.py            # about a minute
    .venv/bin/python docs/scripts/hs_against_pyoptflow.py --seeds 1  # a quick look
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pyoptflow import HornSchunck

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # this checkout's ofpilot and tests

from ofpilot.flow.config import FlowConfig
from ofpilot.flow.hs import horn_schunck
from ofpilot.flow.reference import (
    gradients_numpy,
    iterate_numpy,
    second_order_it_numpy,
)
from ofpilot.flow.windows import window_statistics
from ofpilot.messages import CameraIntrinsics
from tests.flow.synth import exact_pair_translate, exact_pair_zoom

W, H = 160, 120
BORDER = 8
ITERATIONS = 100
ALPHAS = (2.0, 4.0, 8.0, 12.0, 16.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0)
FPS_HZ = 8.0

Gradients = tuple[np.ndarray, np.ndarray, np.ndarray]
Solver = Callable[[np.ndarray, np.ndarray, float, int], tuple[np.ndarray, np.ndarray]]


def epe(u: np.ndarray, v: np.ndarray, dx: float, dy: float) -> float:
    b = slice(BORDER, -BORDER)
    return float(np.hypot(u - dx, v - dy)[b, b].mean())


def _pad(a: np.ndarray, k: int = 1) -> np.ndarray:
    return np.pad(a, k, mode="edge")


def _d3(a: np.ndarray, axis: int) -> np.ndarray:
    q = _pad(a)
    if axis == 1:
        return 0.5 * (q[1:-1, 2:] - q[1:-1, :-2])
    return 0.5 * (q[2:, 1:-1] - q[:-2, 1:-1])


def _smooth(a: np.ndarray, axis: int, side: float) -> np.ndarray:
    """[side, 1 - 2 side, side] along ``axis``, borders replicated."""
    q = _pad(a)
    if axis == 1:
        return side * (q[1:-1, :-2] + q[1:-1, 2:]) + (1.0 - 2.0 * side) * a
    return side * (q[:-2, 1:-1] + q[2:, 1:-1]) + (1.0 - 2.0 * side) * a


def five_point(p: np.ndarray, c: np.ndarray) -> Gradients:
    """ofpilot's: 5-point differences of the mean frame, It = curr - prev."""
    return gradients_numpy(p, c)


def each_frame(p: np.ndarray, c: np.ndarray) -> Gradients:
    """5-point differences of each frame, averaged (linear: the mean frame's, to rounding)."""
    ixp, iyp, _ = gradients_numpy(p, p)
    ixc, iyc, _ = gradients_numpy(c, c)
    return 0.5 * (ixp + ixc), 0.5 * (iyp + iyc), c - p


def prev_only(p: np.ndarray, c: np.ndarray) -> Gradients:
    """5-point differences of the first frame only."""
    ix, iy, _ = gradients_numpy(p, p)
    return ix, iy, c - p


def three_point(p: np.ndarray, c: np.ndarray) -> Gradients:
    m = 0.5 * (p + c)
    return _d3(m, 1), _d3(m, 0), c - p


def cube_staggered(p: np.ndarray, c: np.ndarray) -> Gradients:
    """HS's 2x2x2 cube (pyoptflow's derivatives), on the grid offset by half a pixel; the
    first row and column from replicated neighbours instead of pyoptflow's zeros."""
    pp = np.pad(p, ((1, 0), (1, 0)), mode="edge")
    cc = np.pad(c, ((1, 0), (1, 0)), mode="edge")

    def dx(a: np.ndarray) -> np.ndarray:
        return 0.5 * ((a[1:, 1:] - a[1:, :-1]) + (a[:-1, 1:] - a[:-1, :-1]))

    def dy(a: np.ndarray) -> np.ndarray:
        return 0.5 * ((a[1:, 1:] - a[:-1, 1:]) + (a[1:, :-1] - a[:-1, :-1]))

    def box(a: np.ndarray) -> np.ndarray:
        return 0.25 * (a[1:, 1:] + a[1:, :-1] + a[:-1, 1:] + a[:-1, :-1])

    return 0.5 * (dx(pp) + dx(cc)), 0.5 * (dy(pp) + dy(cc)), box(cc) - box(pp)


def cube_centred(p: np.ndarray, c: np.ndarray) -> Gradients:
    """The cube's stencils averaged over the four cubes round a pixel: 3-point differences
    smoothed [1, 2, 1]/4 across (Sobel), It smoothed [1, 2, 1]/4 both ways. The same ratio of
    spatial to temporal difference as the cube, on the pixel grid."""
    m = 0.5 * (p + c)
    it = _smooth(_smooth(c - p, 0, 0.25), 1, 0.25)
    return _smooth(_d3(m, 1), 0, 0.25), _smooth(_d3(m, 0), 1, 0.25), it


def five_point_smoothed_it(p: np.ndarray, c: np.ndarray) -> Gradients:
    """5-point differences smoothed [1, 10, 1]/12 across, It smoothed [1, 10, 1]/12 both ways:
    the cube's temporal averaging to second order, with the 5-point difference."""
    ix, iy, it = gradients_numpy(p, c)
    s = 1.0 / 12.0
    return _smooth(ix, 0, s), _smooth(iy, 1, s), _smooth(_smooth(it, 0, s), 1, s)


def solver_from(grads: Callable[[np.ndarray, np.ndarray], Gradients]) -> Solver:
    def solve(p: np.ndarray, c: np.ndarray, alpha: float, n: int) -> tuple[np.ndarray, ...]:
        ix, iy, it = grads(p, c)
        z = np.zeros_like(ix)
        return iterate_numpy(ix, iy, it, alpha=alpha, iterations=n, u0=z, v0=z)

    return solve  # type: ignore[return-value]


def second_order_numpy(p: np.ndarray, c: np.ndarray, alpha: float, n: int) -> tuple:
    ix, iy, it = gradients_numpy(p, c)
    z = np.zeros_like(ix)
    u, v = iterate_numpy(ix, iy, it, alpha=alpha, iterations=n // 2, u0=z, v0=z)
    it2 = second_order_it_numpy(it, u, v)
    return iterate_numpy(ix, iy, it2, alpha=alpha, iterations=n - n // 2, u0=u, v0=v)


def ours(p: np.ndarray, c: np.ndarray, alpha: float, n: int) -> tuple:
    return horn_schunck(p, c, alpha=alpha, iterations=n)


def ours_second_order(p: np.ndarray, c: np.ndarray, alpha: float, n: int) -> tuple:
    return horn_schunck(p, c, alpha=alpha, iterations=n, second_order_data_term=True)


def pyoptflow(p: np.ndarray, c: np.ndarray, alpha: float, n: int) -> tuple:
    return HornSchunck(p, c, alpha=alpha, Niter=n)


def best_alpha(
    solve: Solver, pairs: list[tuple[np.ndarray, np.ndarray]], dx: float, dy: float
) -> tuple[float, float]:
    """(mean EPE over the pairs, α) at the α of ``ALPHAS`` that gives the least."""
    scores = []
    for alpha in ALPHAS:
        e = np.mean([epe(*solve(p, c, alpha, ITERATIONS), dx, dy) for p, c in pairs])
        scores.append((float(e), alpha))
    return min(scores)


def eof_over_truth(solve: Solver, seed: int, sigma_px: float, scale: float) -> float:
    k = CameraIntrinsics.from_hfov(width_px=W, height_px=H, hfov_rad=math.radians(60.0))
    p, c = exact_pair_zoom(W, H, scale, cx_px=k.cx_px, cy_px=k.cy_px, seed=seed, sigma_px=sigma_px)
    u, v = solve(p, c, 8.0, ITERATIONS)
    z = np.zeros((H, W), np.float32)
    cfg = FlowConfig(width_px=W, height_px=H, blur_px=0.0, pyramid_levels=1, derotate=False)
    st = window_statistics(
        np.asarray(u, np.float32),
        np.asarray(v, np.float32),
        z,
        z,
        dt_s=1.0 / FPS_HZ,
        config=cfg,
        intrinsics=k,
        omega_cam_rad_s=None,
    )
    return st.eta_sum_1_s / ((scale - 1.0) * FPS_HZ)


def converged_mean_u(solve: Solver, p: np.ndarray, c: np.ndarray) -> float:
    b = slice(BORDER, -BORDER)
    u, _ = solve(p, c, 8.0, 2000)
    return float(np.asarray(u)[b, b].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=4, help="textures averaged (default 4)")
    ap.add_argument("--sigma", type=float, default=2.0, help="texture blur, px (default 2)")
    args = ap.parse_args()
    seeds = range(args.seeds)
    shifts = ((0.5, 0.0), (1.5, 0.0), (1.5, 0.75))
    pairs = {
        d: [exact_pair_translate(W, H, *d, seed=s, sigma_px=args.sigma) for s in seeds]
        for d in shifts
    }
    main_rows: list[tuple[str, Solver]] = [
        ("pyoptflow 1.5.0", pyoptflow),
        ("ofpilot, plain data term (default)", ours),
        ("ofpilot, second-order data term", ours_second_order),
    ]
    print(f"| {ITERATIONS} iterations, EPE px (best α) | " + " | ".join(map(str, shifts)) + " |")
    print("|---|" + "---|" * len(shifts))
    for name, solve in main_rows:
        cells = [best_alpha(solve, pairs[d], *d) for d in shifts]
        print(f"| {name} | " + " | ".join(f"{e:.4f} (α {a:g})" for e, a in cells) + " |")
    swaps: list[tuple[str, Solver]] = [
        ("5-point, mean frame, It plain (ofpilot), float32 kernel", ours),
        ("the same in float64 (the NumPy reference)", solver_from(five_point)),
        ("5-point of each frame, averaged", solver_from(each_frame)),
        ("5-point of the first frame only", solver_from(prev_only)),
        ("3-point, mean frame", solver_from(three_point)),
        ("2x2x2 cube, staggered, replicated border", solver_from(cube_staggered)),
        ("2x2x2 cube, staggered, zero border (pyoptflow)", pyoptflow),
        ("the cube's stencils centred on the pixel", solver_from(cube_centred)),
        (
            "5-point, It averaged [1, 10, 1]/12 (and Ix, Iy across)",
            solver_from(five_point_smoothed_it),
        ),
        ("5-point + second-order data term (float64)", second_order_numpy),
    ]
    print()
    print("| swap | 0.5 px EPE (α) | 1.5 px EPE (α) | mean u converged, 0.5 / 1.5 px |")
    print("|---|---|---|---|")
    for name, solve in swaps:
        e05 = best_alpha(solve, pairs[(0.5, 0.0)], 0.5, 0.0)
        e15 = best_alpha(solve, pairs[(1.5, 0.0)], 1.5, 0.0)
        m05 = converged_mean_u(solve, *pairs[(0.5, 0.0)][0])
        m15 = converged_mean_u(solve, *pairs[(1.5, 0.0)][0])
        print(
            f"| {name} | {e05[0]:.4f} ({e05[1]:g}) | {e15[0]:.4f} ({e15[1]:g}) "
            f"| {m05:.4f} / {m15:.4f} |"
        )
    print()
    print("| EOF of a 1 % zoom / truth (single scale, α 8) | mean over seeds |")
    print("|---|---|")
    zoom_rows: list[tuple[str, Solver]] = [
        ("5-point, plain data term (ofpilot default)", ours),
        ("5-point, second-order data term", ours_second_order),
        ("3-point, mean frame", solver_from(three_point)),
        ("2x2x2 cube, staggered, replicated border", solver_from(cube_staggered)),
    ]
    for name, solve in zoom_rows:
        r = np.mean([eof_over_truth(solve, s, args.sigma, 1.01) for s in seeds])
        print(f"| {name} | {r:.3f} |")


if __name__ == "__main__":
    main()
