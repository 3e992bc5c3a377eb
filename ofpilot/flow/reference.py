"""Plain-NumPy Horn-Schunck: the reference the fast kernel is tested and benchmarked against.

Same scheme as the kernel (see ``ofpilot.flow.hs``), with or without its second-order data term,
written the obvious way with whole array operations in float64, eqs 9-10 as printed.
"""

from __future__ import annotations

import numpy as np

from ofpilot.flow.validation import check_hs_inputs


def gradients_numpy(
    prev: np.ndarray, curr: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ix, Iy, It in float64 (intensity units per pixel / per frame).

    Fourth-order central differences (1/12)[1, -8, 0, 8, -1] of the mean frame
    0.5 (prev + curr), borders replicated; It = curr - prev.
    """
    p = np.asarray(prev, dtype=np.float64)
    c = np.asarray(curr, dtype=np.float64)
    m = np.pad(0.5 * (p + c), 2, mode="edge")
    ix = (8.0 * (m[2:-2, 3:-1] - m[2:-2, 1:-3]) - (m[2:-2, 4:] - m[2:-2, :-4])) / 12.0
    iy = (8.0 * (m[3:-1, 2:-2] - m[1:-3, 2:-2]) - (m[4:, 2:-2] - m[:-4, 2:-2])) / 12.0
    return ix, iy, c - p


def hs_average_numpy(f: np.ndarray) -> np.ndarray:
    """The HS neighbourhood average (ū of eqs 9-10) with replicated borders."""
    q = np.pad(f, 1, mode="edge")
    return (q[:-2, 1:-1] + q[2:, 1:-1] + q[1:-1, :-2] + q[1:-1, 2:]) / 6.0 + (
        q[:-2, :-2] + q[:-2, 2:] + q[2:, :-2] + q[2:, 2:]
    ) / 12.0


def second_order_it_numpy(it: np.ndarray, du: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """It + (r·∇)² It / 12, r the HS average of the displacement (du, dv): the temporal
    derivative corrected to second order in the displacement (``ofpilot.flow.hs``). 3-point
    second differences, borders replicated; float64."""
    q = np.pad(it, 1, mode="edge")
    txx = q[1:-1, 2:] + q[1:-1, :-2] - 2.0 * it
    tyy = q[2:, 1:-1] + q[:-2, 1:-1] - 2.0 * it
    txy = 0.25 * ((q[2:, 2:] - q[2:, :-2]) - (q[:-2, 2:] - q[:-2, :-2]))
    ru = hs_average_numpy(du)
    rv = hs_average_numpy(dv)
    return it + (ru * ru * txx + 2.0 * ru * rv * txy + rv * rv * tyy) / 12.0


def iterate_numpy(
    ix: np.ndarray,
    iy: np.ndarray,
    it: np.ndarray,
    *,
    alpha: float,
    iterations: int,
    u0: np.ndarray,
    v0: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Eqs 9-10 ``iterations`` times from (u0, v0); float64 in, float64 out."""
    denom = alpha * alpha + ix * ix + iy * iy
    u = np.array(u0, dtype=np.float64)
    v = np.array(v0, dtype=np.float64)
    for _ in range(iterations):
        ub = hs_average_numpy(u)
        vb = hs_average_numpy(v)
        t = (ix * ub + iy * vb + it) / denom
        u = ub - ix * t  # eq 9
        v = vb - iy * t  # eq 10
    return u, v


def horn_schunck_numpy(
    prev: np.ndarray,
    curr: np.ndarray,
    *,
    alpha: float,
    iterations: int,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
    second_order_data_term: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Horn-Schunck flow from ``prev`` to ``curr``, plain NumPy (reference implementation).

    Parameters and result as ``ofpilot.flow.hs.horn_schunck``.
    """
    p, c, u0, v0 = check_hs_inputs(prev, curr, alpha=alpha, iterations=iterations, initial=initial)
    ix, iy, it = gradients_numpy(p, c)
    first = iterations // 2 if second_order_data_term else iterations
    u, v = iterate_numpy(ix, iy, it, alpha=alpha, iterations=first, u0=u0, v0=v0)
    if first < iterations:
        it = second_order_it_numpy(it, u, v)  # linearised about zero: u is the displacement
        u, v = iterate_numpy(ix, iy, it, alpha=alpha, iterations=iterations - first, u0=u, v0=v)
    return u.astype(np.float32), v.astype(np.float32)
