"""Horn-Schunck optical flow (paper eqs 7-10), fast numba kernel, optional coarse-to-fine.

Scheme (shared with ``ofpilot.flow.reference``)
-----------------------------------------------
- Derivatives: Ix, Iy are fourth-order central differences (1/12)[1, -8, 0, 8, -1] of the mean
  frame ½ (prev + curr), so all three derivatives sit on the pixel centres; It = curr - prev.
  Borders replicate. (The 3-point difference underestimates the gradient of fine texture and
  so overestimates the flow: +17 % on the EOF of a 1 % zoom at 160x120; the 5-point one cuts
  that to a few per cent for the same cost, the derivatives being computed once per pair.)
- Average ū, v̄: the classic HS kernel, 1/6 on the four edge neighbours and 1/12 on the four
  corners, borders replicated (the zero-normal-derivative boundary condition of HS).
- Eqs 9-10, Jacobi iterations from the warm start (``initial``) or zero.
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One level: (optionally) warp curr by (u0, v0), linearise about it, iterate from it."""
    if warp:
        warped, inside = _kernels._warp_cubic(curr, u0, v0)
        ix, iy, it = _kernels._gradients(prev, warped)
        # linearised about (u0, v0): Ix (u - u0) + Iy (v - v0) + It_w = 0; samples from outside
        # the image carry no data (zero coefficients): smoothness alone fills them in
        coef = _kernels._coefficients_warped(ix, iy, it, u0, v0, inside, alpha * alpha)
    else:
        ix, iy, it = _kernels._gradients(prev, curr)
        coef = _kernels._coefficients(ix, iy, it, alpha * alpha)
    u, v = _kernels._iterate(coef, u0, v0, iterations, block)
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validated float32 inputs -> (u, v, Ix, Iy) at full size. No checks here."""
    h, w = prev.shape
    sizes = pyramid_sizes(w, h, levels)
    if len(sizes) == 1:
        return _level_solve(
            prev, curr, alpha, iterations, u0, v0, False, block or default_block(w, h)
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
        )
    return u, v, ix, iy


def horn_schunck(
    prev: np.ndarray,
    curr: np.ndarray,
    *,
    alpha: float,
    iterations: int,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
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

    Returns
    -------
    u, v : ndarray, shape (H, W), float32
        Flow in pixels per frame, x right and y down.

    Raises
    ------
    ValueError
        Mismatched or non-2-D shapes, empty or tiny images, NaN/inf, non-positive ``alpha`` or
        ``iterations``, a badly shaped warm start.
    """
    p, c, u0, v0 = check_hs_inputs(prev, curr, alpha=alpha, iterations=iterations, initial=initial)
    u, v, _, _ = solve(p, c, alpha=float(alpha), iterations=int(iterations), u0=u0, v0=v0)
    return u, v


def horn_schunck_pyramid(
    prev: np.ndarray,
    curr: np.ndarray,
    *,
    alpha: float,
    iterations: int,
    levels: int,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Coarse-to-fine Horn-Schunck: a Gaussian pyramid (``cv2.pyrDown``), ``iterations`` HS
    iterations per level; at each finer level the flow is doubled up, ``curr`` is warped back by
    it (cubic convolution) and HS solves for the total flow linearised about it.

    Parameters as ``horn_schunck``, plus ``levels`` (>= 1; 1 is ``horn_schunck``). The pyramid
    stops early when a side would drop below ``MIN_LEVEL_SIZE_PX``. Returns float32 (u, v) in
    pixels per frame at full size.
    """
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 1:
        raise ValueError(f"levels must be an integer >= 1, got {levels!r}")
    p, c, u0, v0 = check_hs_inputs(prev, curr, alpha=alpha, iterations=iterations, initial=initial)
    u, v, _, _ = solve(
        p, c, alpha=float(alpha), iterations=int(iterations), u0=u0, v0=v0, levels=int(levels)
    )
    return u, v
