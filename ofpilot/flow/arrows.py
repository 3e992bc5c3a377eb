"""The flow field sampled on a grid, for drawing it as arrows (the recorder's overlay)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class FlowArrows:
    """Arrows on a grid of the processing image: tails ``x_px``, ``y_px`` (px) and the flow
    there ``u_px``, ``v_px`` (px/frame, NaN -> 0); four 1-D float64 arrays of one length."""

    x_px: np.ndarray
    y_px: np.ndarray
    u_px: np.ndarray
    v_px: np.ndarray


def flow_arrows(u: np.ndarray, v: np.ndarray, *, step_px: int) -> FlowArrows:
    """Sample the field ``(u, v)`` (px/frame, shape (H, W)) every ``step_px`` pixels, from
    ``step_px // 2`` in each direction. A few dozen arrows instead of the whole field: what
    crosses a process boundary or goes into a log at the frame rate."""
    if u.shape != v.shape or u.ndim != 2:
        raise ValueError(f"flow field must be two (H, W) arrays, got {u.shape} and {v.shape}")
    if step_px < 1:
        raise ValueError(f"step_px must be >= 1, got {step_px}")
    h, w = u.shape
    ys, xs = np.mgrid[step_px // 2 : h : step_px, step_px // 2 : w : step_px]
    return FlowArrows(
        x_px=xs.ravel().astype(np.float64),
        y_px=ys.ravel().astype(np.float64),
        u_px=np.nan_to_num(u[ys, xs]).ravel().astype(np.float64),
        v_px=np.nan_to_num(v[ys, xs]).ravel().astype(np.float64),
    )
