"""Derotation: the image flow a pure camera rotation causes, from the measured body rates.

Frames
------
Body rates are FRD (x forward, y right, z down; ``BodyRates``). The camera looks forward along
body x, pitched nose-up by ``mount_pitch_rad`` about body y. Camera axes are x right, y down,
z forward (the optical axis), so in body coordinates::

    x_cam = (0, 1, 0),  y_cam = (sin θ, 0, cos θ),  z_cam = (cos θ, 0, -sin θ)   (θ = mount pitch)

and the camera angular rate is ω_cam = (q, p sin θ + r cos θ, p cos θ - r sin θ) for body rates
(p, q, r) = (roll, pitch, yaw).

Rotational flow (Longuet-Higgins & Prazdny 1980)
------------------------------------------------
A static point seen by a camera turning at ω moves, in normalised image coordinates
x̂ = (x - cx)/fx, ŷ = (y - cy)/fy, at::

    dx̂/dt = x̂ŷ ωx - (1 + x̂²) ωy + ŷ ωz
    dŷ/dt = (1 + ŷ²) ωx - x̂ŷ ωy - x̂ ωz

(derived from dP/dt = -ω × P); times fx, fy this is px/s. It does not depend on depth, so it is
subtracted from the measured flow before the balance means and the EOF. Yawing right (r > 0)
gives dx̂/dt < 0: the scene slides left, as it should.
"""

from __future__ import annotations

import math

import numpy as np

from ofpilot.messages import BodyRates, CameraIntrinsics


def body_to_camera(
    x_body: float, y_body: float, z_body: float, *, mount_pitch_rad: float
) -> np.ndarray:
    """An FRD body vector in camera axes (x right, y down, z forward), shape (3,) float64: the
    projections on x_cam, y_cam, z_cam of the module docstring."""
    s, c = math.sin(mount_pitch_rad), math.cos(mount_pitch_rad)
    return np.array([y_body, x_body * s + z_body * c, x_body * c - z_body * s], dtype=np.float64)


def camera_rates_rad_s(body_rates: BodyRates, *, mount_pitch_rad: float) -> np.ndarray:
    """Body rates (FRD) -> camera angular rate (x right, y down, z forward), rad/s, shape (3,)."""
    return body_to_camera(
        body_rates.roll_rate_rad_s,
        body_rates.pitch_rate_rad_s,
        body_rates.yaw_rate_rad_s,
        mount_pitch_rad=mount_pitch_rad,
    )


def rotational_flow_px_s(
    omega_cam_rad_s: np.ndarray, *, intrinsics: CameraIntrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """The rotational flow field (u, v) in px/s, each (H, W) float64, for camera rate ω."""
    wx, wy, wz = (float(w) for w in omega_cam_rad_s)
    k = intrinsics
    xn = (np.arange(k.width_px, dtype=np.float64) - k.cx_px) / k.fx_px
    yn = (np.arange(k.height_px, dtype=np.float64) - k.cy_px) / k.fy_px
    x, y = np.meshgrid(xn, yn)
    u = k.fx_px * (x * y * wx - (1.0 + x * x) * wy + y * wz)
    v = k.fy_px * ((1.0 + y * y) * wx - x * y * wy - x * wz)
    return u, v
