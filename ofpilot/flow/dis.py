"""OpenCV DIS optical flow (ultrafast preset) as an alternative ``flow.method``."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np


def create_dis() -> Any:
    """A DIS flow object with OpenCV's ultrafast preset."""
    return cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)


def _as_u8(img: np.ndarray) -> np.ndarray:
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img)
    return np.ascontiguousarray(np.clip(np.rint(img), 0, 255).astype(np.uint8))


def dis_flow(
    prev: np.ndarray,
    curr: np.ndarray,
    *,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
    dis: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """DIS flow from ``prev`` to ``curr`` (validated 2-D frames; float frames are rounded to
    uint8, which DIS needs). Returns float32 (u, v) in pixels per frame, like HS.

    ``dis`` is an object from ``create_dis`` to reuse. ``initial`` is accepted for interface
    symmetry with HS and ignored: the DIS of OpenCV 5 has no initial-flow option, each pair is
    computed from scratch (its own coarse-to-fine search makes a warm start unnecessary).
    """
    d = dis if dis is not None else create_dis()
    del initial
    flow = d.calc(_as_u8(prev), _as_u8(curr), None)
    return (
        np.ascontiguousarray(flow[:, :, 0], np.float32),
        np.ascontiguousarray(flow[:, :, 1], np.float32),
    )
