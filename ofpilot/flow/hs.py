"""Horn-Schunck optical flow (paper eqs 7-10), fast numba kernel, optional coarse-to-fine.

Scheme (shared with ``ofpilot.flow.reference``)
-----------------------------------------------
- Derivatives: Ix, Iy are fourth-order central differences (1/12)[1, -8, 0, 8, -1] of the mean
  frame ½ (prev + curr), so all three derivatives sit on the pixel centres; It = curr - prev.
  Borders replicate. (The 3-point difference underestimates the gradient of fine texture and
  so overestimates the flow: +8 % on the EOF of a 1 % zoom at 160x120 on the test textures;
  the 5-point one cuts that to +2-3 % for the same cost, the derivatives being computed once
  per pair.)
- Average ū, v̄: the classic HS kernel, 1/6 on the four edge neighbours and 1/12 on the four
  corners, borders replicated (the zero-normal-derivative boundary condition of HS).
- Eqs 9-10, Jacobi iterations from the warm start (``initial``) or zero.
- Optional second-order data term (``second_order_data_term``, off by default). Linearised at
  the midpoint of the pair, the data term is exact only for vanishing displacements: for
  prev = I(x), curr = I(x - d) the Taylor expansions of the mean frame m and of It give
  ∇m·d + It = (d·∇)³I / 12, so the flow comes out too large by about (ω d)² / 12 of itself
  for texture of wavenumber ω (+9 % at 1.5 px on the test texture; HS's own 2x2x2-cube
  stencil underestimates the gradient by just as much at 1 px, so its error grows as d² - 1
  instead). With the option, after half the iterations It becomes It + (r·∇)² It / 12 (the
  same term, as It ≈ -(d·∇) m), r the HS average of the displacement found so far (of what
  is left after the warp where the pyramid warps), and the second half iterates on from
  there. Single scale, 100 iterations, 1.5 px: end-point error 0.074 -> 0.010 px at the best
  α of each (pyoptflow 0.048; ``docs/tuning.md``), for 3-10 % more time.
- Flow (u, v) is in pixels per frame, x to the right, y down: ``curr[y + v, x + u] ≈ prev[y, x]``.

The kernel works in float32 with fastmath off (IEEE arithmetic in a fixed order, so results are
reproducible bit for bit and match the float64 reference to well under 1e-4 px); ``block``
iterations run per sweep while the rows are in cache (temporal blocking, see ``_kernels``).
"""

from __future__ import annotations

import cv2
import numpy as np

from ofpilot.flow import _kernels
from ofpilot.flow.validation import check_hs_inputs

#: Smallest side of the coarsest pyramid level, pixels.
MIN_LEVEL_SIZE_PX = 8


#: Largest image (pixels) iterated one full sweep at a time; larger ones use temporal blocking.
SINGLE_SWEEP_MAX_PX = 320 * 240


def default_block(width_px: int, height_px: int) -> int:
    """Iterations per sweep. Up to ``SINGLE_SWEEP_MAX_PX`` the fields and coefficients
    (28 B/px) stay in L2 and the single-sweep kernel, one loop over the whole image, is the
    fastest (measured 1.3-1.5x the blocked kernel at 80x60 and 160x120, 1.1x at 320x240);
    beyond, a sweep streams from memory and 16 iterations per sweep win (1.4x at 640x480)."""
    return 1 if width_px * height_px <= SINGLE_SWEEP_MAX_PX else 16


def _level_solve(
    prev: np.ndarray,
    curr: np.ndarray,
    alpha: float,
    iterations: int,
    u0: np.ndarray,
    v0: np.ndarray,
    warp: bool,
    block: int,
    second_order_data_term: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One level: (optionally) warp curr by (u0, v0), linearise about it, iterate from it; with
    ``second_order_data_term`` the second half of the iterations on the corrected It."""
    alpha2 = alpha * alpha
    inside = None
    if warp:
        warped, inside = _kernels._warp_cubic(curr, u0, v0)
        ix, iy, it = _kernels._gradients(prev, warped)
        # linearised about (u0, v0): Ix (u - u0) + Iy (v - v0) + It_w = 0; samples from outside
        # the image carry no data (zero coefficients): smoothness alone fills them in
        coef = _kernels._coefficients_warped(ix, iy, it, u0, v0, inside, alpha2)
    else:
        ix, iy, it = _kernels._gradients(prev, curr)
        coef = _kernels._coefficients(ix, iy, it, alpha2)
    first = iterations // 2 if second_order_data_term else iterations
    u, v = _kernels._iterate(coef, u0, v0, first, block) if first > 0 else (u0, v0)
    if first == iterations:
        return u, v, ix, iy
    if inside is not None:
        # the pair (prev, warped) moved by what is left after the warp
        it = _kernels._second_order_it(it, u - u0, v - v0)
        coef = _kernels._coefficients_warped(ix, iy, it, u0, v0, inside, alpha2)
    else:
        it = _kernels._second_order_it(it, u, v)
        coef = _kernels._coefficients(ix, iy, it, alpha2)
    u, v = _kernels._iterate(coef, u, v, iterations - first, block)
    return u, v, ix, iy


def pyramid_sizes(width_px: int, height_px: int, levels: int) -> list[tuple[int, int]]:
    """(W, H) of each level, finest first, as ``cv2.pyrDown`` makes them; stops before a side
    would drop below ``MIN_LEVEL_SIZE_PX``."""
    sizes = [(width_px, height_px)]
    while len(sizes) < levels:
        w, h = sizes[-1]
        nw, nh = (w + 1) // 2, (h + 1) // 2
        if min(nw, nh) < MIN_LEVEL_SIZE_PX:
            break
        sizes.append((nw, nh))
    return sizes


def solve(
    prev: np.ndarray,
    curr: np.ndarray,
    *,
    alpha: float,
    iterations: int,
    u0: np.ndarray,
    v0: np.ndarray,
    levels: int = 1,
    block: int | None = None,
    second_order_data_term: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validated float32 inputs -> (u, v, Ix, Iy) at full size. No checks here."""
    h, w = prev.shape
    sizes = pyramid_sizes(w, h, levels)
    if len(sizes) == 1:
        return _level_solve(
            prev,
            curr,
            alpha,
            iterations,
            u0,
            v0,
            False,
            block or default_block(w, h),
            second_order_data_term,
        )
    pp, cc = [prev], [curr]
    for _ in sizes[1:]:
        pp.append(cv2.pyrDown(pp[-1]))
        cc.append(cv2.pyrDown(cc[-1]))
    cw, ch = sizes[-1]
    # the warm start, taken down to the coarsest level (flow scales with the image)
    u = cv2.resize(u0, (cw, ch), interpolation=cv2.INTER_AREA) * np.float32(cw / w)
    v = cv2.resize(v0, (cw, ch), interpolation=cv2.INTER_AREA) * np.float32(ch / h)
    ix = iy = u
    for lvl in range(len(sizes) - 1, -1, -1):
        lw, lh = sizes[lvl]
        if (u.shape[1], u.shape[0]) != (lw, lh):
            sx, sy = lw / u.shape[1], lh / u.shape[0]
            u = cv2.resize(u, (lw, lh), interpolation=cv2.INTER_LINEAR) * np.float32(sx)
            v = cv2.resize(v, (lw, lh), interpolation=cv2.INTER_LINEAR) * np.float32(sy)
        u, v, ix, iy = _level_solve(
            pp[lvl],
            cc[lvl],
            alpha,
            iterations,
            np.ascontiguousarray(u, np.float32),
            np.ascontiguousarray(v, np.float32),
            True,
            block or default_block(lw, lh),
            second_order_data_term,
        )
    return u, v, ix, iy


def horn_schunck(
    prev: np.ndarray,
    curr: np.ndarray,
    *,
    alpha: float,
    iterations: int,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
    second_order_data_term: bool = False,
    levels: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Horn-Schunck optical flow from ``prev`` to ``curr`` (eqs 9-10), fast kernel.

    Parameters
    ----------
    prev, curr : ndarray, shape (H, W), uint8 or float
        Grayscale frames of equal shape (at least 3x3), intensity 0-255 for uint8. Float frames
        must be finite.
    alpha : float
        Smoothness weight α of eqs 7-10 (> 0), in intensity units.
    iterations : int
        Jacobi iterations (> 0).
    initial : (ndarray, ndarray), optional
        Warm start (u0, v0), each (H, W), pixels/frame. Default: zero flow.
    second_order_data_term : bool, optional
        After half the iterations, correct It to second order in the flow found so far (module
        docstring): removes the overestimate that grows as the square of the displacement.
        Default: off, the plain linearised data term. Where the pyramid warps, each level
        corrects It for the flow left after its warp.
    levels : int, optional
        Coarse to fine (> 1): a Gaussian pyramid (``cv2.pyrDown``), ``iterations`` per level;
        at each finer level the flow is doubled up, ``curr`` is warped back by it (cubic
        convolution) and HS solves for the total flow linearised about it. The pyramid stops
        early when a side would drop below ``MIN_LEVEL_SIZE_PX``. Default 1: single scale.

    Returns
    -------
    u, v : ndarray, shape (H, W), float32
        Flow in pixels per frame, x right and y down.

    Raises
    ------
    ValueError
        Mismatched or non-2-D shapes, empty or tiny images, NaN/inf, non-positive ``alpha`` or
        ``iterations``, a badly shaped warm start, ``levels`` not an integer >= 1.
    """
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 1:
        raise ValueError(f"levels must be an integer >= 1, got {levels!r}")
    p, c, u0, v0 = check_hs_inputs(prev, curr, alpha=alpha, iterations=iterations, initial=initial)
    u, v, _, _ = solve(
        p,
        c,
        alpha=float(alpha),
        iterations=int(iterations),
        u0=u0,
        v0=v0,
        levels=int(levels),
        second_order_data_term=bool(second_order_data_term),
    )
    return u, v
