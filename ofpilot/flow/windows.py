"""Calculation windows (paper Figs 3-4, docs/design.md §2) and per-window flow statistics.

Geometry
--------
Horizontal window: the image rows split into ``horizontal_bands`` equal bands (band k spans rows
floor(k H / n) .. floor((k + 1) H / n) - 1), band ``horizontal_band_index`` (default: the middle
of 5); its left half gives M_left, η_left, its right half M_right, η_right. Vertical window: the
columns split the same way into ``vertical_bands`` bands, band ``vertical_band_index``; its
upper and lower halves give M_up, M_down. Halves split at the image centre; with an odd size the
centre column (row) belongs to neither half.

With ``flow.foe_split`` the halves split instead at the column and row of the focus of
expansion predicted from the measured velocity (``ofpilot.flow.foe``), and the EOF r vectors
start from the FOE rather than the principal point: a ``WindowSplit`` carries both. A pixel
exactly on the split column (row) belongs to neither half.

Statistics
----------
With F the flow in px/s (pixel flow / dt, minus the rotational field when derotating):

- M = mean over the half-window of sqrt((Fx/fx)² + (Fy/fy)²): angular flow rate, rad/s.
- η_i = (F_i · r_i) / |r_i|² (eq 18), r_i from the principal point (or the FOE) in px: 1/s.
  η_left, η_right are the means over the halves of the horizontal window, η_sum the mean over
  the whole horizontal window; η_up, η_down the means over the vertical window's halves
  (an obstacle ahead above or below: a beam, a rising floor); pixels with
  |r| < ``eta_exclusion_radius_px`` are left out (r -> 0 is singular).
- texture = the fraction of the half-window's pixels whose gradient magnitude sqrt(Ix² + Iy²)
  (central differences, intensity units per pixel) exceeds ``texture_threshold``.
- quality = the smallest of the four texture fractions: the balance terms compare halves, so the
  least textured half bounds how far the comparison can be trusted (0 = no texture anywhere in
  some half, 1 = every pixel textured).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ofpilot.flow import _kernels
from ofpilot.flow.config import FlowConfig
from ofpilot.messages import CameraIntrinsics, WindowFigures


@dataclass(frozen=True, slots=True)
class Windows:
    """Pixel extents of the two calculation windows (half-open ranges)."""

    h_row_start: int
    h_row_stop: int
    v_col_start: int
    v_col_stop: int


def band(n_pixels: int, bands: int, index: int) -> tuple[int, int]:
    """Half-open pixel range of band ``index`` of ``bands`` equal bands over ``n_pixels``."""
    return (index * n_pixels) // bands, ((index + 1) * n_pixels) // bands


def windows_for(config: FlowConfig, width_px: int, height_px: int) -> Windows:
    """The calculation windows at an image size."""
    r0, r1 = band(height_px, config.horizontal_bands, config.horizontal_band_index)
    c0, c1 = band(width_px, config.vertical_bands, config.vertical_band_index)
    return Windows(r0, r1, c0, c1)


@dataclass(frozen=True, slots=True)
class WindowSplit:
    """Where the window halves split and where the EOF r vectors start, pixel coordinates at the
    flow's processing size (origin at the centre of the top-left pixel).

    ``split_x_px`` divides left from right in the horizontal window, ``split_y_px`` up from down
    in the vertical window; ``eof_x_px``, ``eof_y_px`` is the origin of r in eq 18. Each half
    reaches at most ``reach_x_px`` (``reach_y_px``) from its split column (row); pixels
    beyond are in neither half (they still count in η_sum). inf: to the image edge.
    """

    split_x_px: float
    split_y_px: float
    eof_x_px: float
    eof_y_px: float
    reach_x_px: float = math.inf
    reach_y_px: float = math.inf

    @classmethod
    def centred(cls, intrinsics: CameraIntrinsics) -> WindowSplit:
        """The paper's split: halves at the image centre, r from the principal point."""
        k = intrinsics
        return cls((k.width_px - 1) / 2.0, (k.height_px - 1) / 2.0, k.cx_px, k.cy_px)


def _mean(total: float, count: float) -> float:
    return total / count if count > 0 else 0.0


def window_statistics(
    u: np.ndarray,
    v: np.ndarray,
    ix: np.ndarray,
    iy: np.ndarray,
    *,
    dt_s: float,
    config: FlowConfig,
    intrinsics: CameraIntrinsics,
    omega_cam_rad_s: np.ndarray | None,
    split: WindowSplit | None = None,
) -> WindowFigures:
    """Balance means, EOF and texture of a flow field (u, v) in px/frame over ``dt_s`` seconds.

    ``ix``, ``iy`` are the image gradients (intensity/px) for the texture figure;
    ``omega_cam_rad_s`` the camera rate whose rotational flow is subtracted (None: none);
    ``split`` where the halves split and r starts (None: ``WindowSplit.centred``).
    No validation: callers check shapes and values.
    """
    h, w = u.shape
    win = windows_for(config, w, h)
    omega = np.zeros(3) if omega_cam_rad_s is None else np.asarray(omega_cam_rad_s, np.float64)
    k = intrinsics
    sp = split if split is not None else WindowSplit.centred(k)
    s = _kernels._window_sums(
        u,
        v,
        ix,
        iy,
        1.0 / dt_s,
        k.fx_px,
        k.fy_px,
        k.cx_px,
        k.cy_px,
        omega,
        (win.h_row_start, win.h_row_stop),
        (win.v_col_start, win.v_col_stop),
        config.eta_exclusion_radius_px**2,
        config.texture_threshold**2,
        np.array(
            [sp.split_x_px, sp.split_y_px, sp.eof_x_px, sp.eof_y_px, sp.reach_x_px, sp.reach_y_px],
            np.float64,
        ),
    )
    texture = (_mean(s[16], s[4]), _mean(s[17], s[5]), _mean(s[18], s[6]), _mean(s[19], s[7]))
    return WindowFigures(
        m_left_rad_s=_mean(s[0], s[4]),
        m_right_rad_s=_mean(s[1], s[5]),
        m_up_rad_s=_mean(s[2], s[6]),
        m_down_rad_s=_mean(s[3], s[7]),
        eta_left_1_s=_mean(s[8], s[11]),
        eta_right_1_s=_mean(s[9], s[12]),
        eta_sum_1_s=_mean(s[10], s[13]),
        texture_left=texture[0],
        texture_right=texture[1],
        texture_up=texture[2],
        texture_down=texture[3],
        quality=min(texture),
        eta_up_1_s=_mean(s[20], s[22]),
        eta_down_1_s=_mean(s[21], s[23]),
    )
