"""The focus of expansion (FOE) predicted from the measured velocity, and the window split at it.

A camera translating with velocity v (camera axes x right, y down, z forward) sees every static
point flow radially away from the image of its direction of travel, the FOE::

    x_foe = cx + fx v_x / v_z,    y_foe = cy + fy v_y / v_z

(the translational field of Longuet-Higgins & Prazdny 1980 is (x - x_foe, y - y_foe) v_z / Z).
The paper splits its windows at the image centre and measures the EOF r vectors of eq 18 from
the principal point, which is the FOE only when the camera moves along its optical axis. A
crabbing vehicle, a pitched camera mount or a forward tilt move the FOE off the centre: a zoom
about a point right of the centre reads, with r from the centre, as more expansion on the left
(η = k (1 - (p_foe - c)·r / |r|²) instead of k), i.e. a spurious turn. Measured from the FOE,
η of a frontal plane is the same everywhere again.

With ``flow.foe_source = "flow"`` the FOE is found in the flow itself instead
(``focus_of_expansion_from_flow_px``): after derotation every flow vector lies on a line
through the FOE, and the point nearest all those lines (least squares) is where the camera is
going -- whatever the autopilot's velocity estimate says. PX4 SIH's estimate misses 0.2-0.5 m/s
of sideways motion for seconds; a split at the FOE it predicts then puts the halves off by
~10 px, and the flow the vehicle's own drift adds on the far side reads as a wall there, so the
balance steers into the drift.

Where the FOE is not trusted it falls back to the paper's split: at or below
``foe_min_forward_speed_m_s`` along the optical axis (hover, backing up: v_z -> 0 sends the FOE
to infinity). The FOE is clamped to the image, and the split column (row) further to
[f W - 0.5, (1 - f) W - 0.5] with f = ``foe_min_half_fraction``, so both halves keep pixels.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ofpilot.flow import _kernels
from ofpilot.flow.config import FlowConfig
from ofpilot.flow.derotation import body_to_camera
from ofpilot.flow.windows import WindowSplit
from ofpilot.messages import BodyVelocity, CameraIntrinsics


def camera_velocity_m_s(velocity: BodyVelocity, *, mount_pitch_rad: float) -> np.ndarray:
    """Body velocity (FRD) -> camera axes (x right, y down, z forward), m/s, shape (3,)."""
    return body_to_camera(
        velocity.forward_m_s,
        velocity.right_m_s,
        velocity.down_m_s,
        mount_pitch_rad=mount_pitch_rad,
    )


def focus_of_expansion_px(
    v_cam_m_s: np.ndarray, *, intrinsics: CameraIntrinsics, min_forward_speed_m_s: float
) -> tuple[float, float] | None:
    """The FOE pixel (x, y) of camera velocity ``v_cam_m_s`` (3,), unclamped, or None when the
    speed along the optical axis is at or below ``min_forward_speed_m_s`` (m/s)."""
    vx, vy, vz = (float(c) for c in v_cam_m_s)
    if not vz > min_forward_speed_m_s:
        return None
    k = intrinsics
    return k.cx_px + k.fx_px * vx / vz, k.cy_px + k.fy_px * vy / vz


_NO_ROTATION = np.zeros(3)


def focus_of_expansion_from_flow_px(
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
    """The FOE pixel (x, y) of a flow field (u, v, px/frame over ``dt_s``): the least-squares
    point nearest the lines of the derotated flow vectors of textured pixels, each weighted by
    its flow (a vector of F px/s at p says F x (p - p_foe) = 0). None when too few vectors
    (under 5 % of the pixels move ``min_flow_px_s`` or more), when they are nearly parallel (no
    point is pinned down), or when the field contracts toward the point (moving backwards)."""
    k = intrinsics
    fu_m, fv_m, xs_m, ys_m = _kernels._foe_line_pixels(
        u,
        v,
        ix,
        iy,
        float(dt_s),
        k.fx_px,
        k.fy_px,
        k.cx_px,
        k.cy_px,
        _NO_ROTATION if omega_cam_rad_s is None else np.asarray(omega_cam_rad_s, np.float64),
        omega_cam_rad_s is not None,
        # NumPy compares ix * ix + iy * iy with the threshold in the gradients' own dtype.
        np.full(1, texture_threshold**2, dtype=ix.dtype),
        float(min_flow_px_s**2),
    )
    if fu_m.size < 0.05 * u.size:
        return None
    a, b = fv_m, -fu_m  # (F_y, -F_x) . p_foe = F_y x - F_x y
    c = a * xs_m + b * ys_m
    m = np.array([[a @ a, a @ b], [a @ b, b @ b]])
    eig = np.linalg.eigvalsh(m)
    if not eig[0] > 1e-3 * eig[1]:
        return None
    x0, y0 = np.linalg.solve(m, np.array([a @ c, b @ c]))
    outward = fu_m * (xs_m - x0) + fv_m * (ys_m - y0)
    if not float(outward.sum()) > 0.0 or not (math.isfinite(x0) and math.isfinite(y0)):
        return None
    return float(x0), float(y0)


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def foe_window_split(
    foe_px: tuple[float, float],
    *,
    intrinsics: CameraIntrinsics,
    min_half_fraction: float,
    symmetric: bool = False,
) -> WindowSplit:
    """The split at an FOE (x, y) px: r from the FOE clamped to the image, halves at it clamped
    so that each keeps ``min_half_fraction`` of the width (height); ``symmetric``: each half
    reaches only as far from the split as the narrower one does."""
    w, h = intrinsics.width_px, intrinsics.height_px
    f = min_half_fraction
    x = _clamp(foe_px[0], 0.0, w - 1.0)
    y = _clamp(foe_px[1], 0.0, h - 1.0)
    sx = _clamp(x, f * w - 0.5, (1.0 - f) * w - 0.5)
    sy = _clamp(y, f * h - 0.5, (1.0 - f) * h - 0.5)
    return WindowSplit(
        split_x_px=sx,
        split_y_px=sy,
        eof_x_px=x,
        eof_y_px=y,
        reach_x_px=min(sx, w - 1.0 - sx) if symmetric else math.inf,
        reach_y_px=min(sy, h - 1.0 - sy) if symmetric else math.inf,
    )


def window_split_for(
    velocity: BodyVelocity | None,
    *,
    config: FlowConfig,
    intrinsics: CameraIntrinsics,
    mount_pitch_rad: float,
    flow_foe_px: tuple[float, float] | None = None,
) -> tuple[WindowSplit, tuple[float, float] | None]:
    """The split the flow step uses, and the (clamped) FOE it split at (None: centre split).

    The centre split (``WindowSplit.centred``) unless ``config.foe_split`` is on, a finite
    velocity is given and it moves forward along the optical axis fast enough. The FOE is the
    velocity's, or with ``config.foe_source = "flow"`` ``flow_foe_px`` (the flow's own, when it
    has one). With ``config.foe_eof_origin`` off the r vectors still start from the principal
    point.
    """
    centred = WindowSplit.centred(intrinsics)
    if not config.foe_split or velocity is None or not velocity.is_finite():
        return centred, None
    foe = focus_of_expansion_px(
        camera_velocity_m_s(velocity, mount_pitch_rad=mount_pitch_rad),
        intrinsics=intrinsics,
        min_forward_speed_m_s=config.foe_min_forward_speed_m_s,
    )
    if foe is not None and config.foe_source == "flow" and flow_foe_px is not None:
        foe = flow_foe_px  # moving forward, and the flow says where to
    if foe is None:
        return centred, None
    split = foe_window_split(
        foe,
        intrinsics=intrinsics,
        min_half_fraction=config.foe_min_half_fraction,
        symmetric=config.foe_symmetric_halves,
    )
    at = (split.eof_x_px, split.eof_y_px)
    if not config.foe_eof_origin:
        split = dataclasses.replace(split, eof_x_px=intrinsics.cx_px, eof_y_px=intrinsics.cy_px)
    return split, at
