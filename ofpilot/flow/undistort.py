"""Lens undistortion with maps computed once per processing size.

A calibrated camera (``camera.distortion``) bends straight lines, and with them the flow field
the windows average. ``undistortion_maps`` builds the OpenCV remap tables for one image size
(``cv2.initUndistortRectifyMap``), once; ``undistort`` is then a single ``cv2.remap`` per frame.
The undistorted image keeps the camera matrix (no new matrix is chosen), so the intrinsics the
derotation and the EOF use stay the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ofpilot.messages import CameraIntrinsics


@dataclass(frozen=True, slots=True, eq=False)
class UndistortMaps:
    """Remap tables for images of ``width_px`` x ``height_px`` (OpenCV fixed-point maps:
    ``map_xy`` (H, W, 2) int16, ``map_frac`` (H, W) uint16)."""

    width_px: int
    height_px: int
    map_xy: np.ndarray
    map_frac: np.ndarray


def camera_matrix(intrinsics: CameraIntrinsics) -> np.ndarray:
    """The 3x3 OpenCV camera matrix of ``intrinsics``, float64."""
    k = intrinsics
    return np.array(
        [[k.fx_px, 0.0, k.cx_px], [0.0, k.fy_px, k.cy_px], [0.0, 0.0, 1.0]], dtype=np.float64
    )


def undistortion_maps(
    *,
    intrinsics: CameraIntrinsics,
    distortion: Sequence[float],
    width_px: int,
    height_px: int,
) -> UndistortMaps:
    """Remap tables that undistort images of ``width_px`` x ``height_px``.

    Parameters
    ----------
    intrinsics : CameraIntrinsics
        The calibrated camera matrix at any size; it is scaled to ``width_px`` x ``height_px``.
    distortion : sequence of 4, 5 or 8 float
        OpenCV distortion coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]).
    width_px, height_px : int
        Size of the images to undistort (the flow's processing size).

    Raises
    ------
    ValueError
        Wrong number of coefficients, a non-finite one, or a non-positive size.
    """
    coeffs = tuple(float(c) for c in distortion)
    if len(coeffs) not in (4, 5, 8):
        raise ValueError(f"distortion takes 4, 5 or 8 coefficients, got {len(coeffs)}")
    if not all(math.isfinite(c) for c in coeffs):
        raise ValueError(f"distortion coefficients must be finite, got {coeffs}")
    if width_px <= 0 or height_px <= 0:
        raise ValueError(f"image size must be positive, got {width_px}x{height_px}")
    k = camera_matrix(intrinsics.scaled(width_px, height_px))
    map_xy, map_frac = cv2.initUndistortRectifyMap(
        k, np.array(coeffs, np.float64), None, k, (width_px, height_px), cv2.CV_16SC2
    )
    return UndistortMaps(width_px, height_px, map_xy, map_frac)


def undistort(image: np.ndarray, *, maps: UndistortMaps) -> np.ndarray:
    """``image`` as a pinhole camera would have seen it: bilinear ``cv2.remap``.

    Pixels whose source falls outside the frame (the corners, under pincushion distortion)
    repeat the nearest edge pixel rather than going black, so no artificial edge enters the
    flow.

    Raises
    ------
    ValueError
        ``image`` is not of the maps' size.
    """
    if image.shape[:2] != (maps.height_px, maps.width_px):
        raise ValueError(
            f"image is {image.shape[1]}x{image.shape[0]}, the undistortion maps are "
            f"{maps.width_px}x{maps.height_px}"
        )
    out: np.ndarray = cv2.remap(
        image, maps.map_xy, maps.map_frac, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    return out
