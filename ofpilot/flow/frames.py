"""Frame preparation: camera frame -> uint8 grayscale at the processing size."""

from __future__ import annotations

import cv2
import numpy as np

from ofpilot.flow.config import FlowConfig
from ofpilot.flow.undistort import UndistortMaps, undistort


def prepare_frame(
    frame: np.ndarray, *, config: FlowConfig, undistortion: UndistortMaps | None = None
) -> np.ndarray:
    """Turn a camera frame into the frame the flow runs on.

    Gray conversion (``cv2.COLOR_BGR2GRAY`` / ``BGRA2GRAY``), resize to
    ``config.width_px`` x ``config.height_px`` with ``cv2.INTER_AREA`` (skipped at that size
    already), lens undistortion with ``undistortion`` maps when given (built for the processing
    size by ``undistortion_maps``: the remap then costs a processing-size frame, not a capture),
    then a Gaussian blur of sigma ``config.blur_px`` pixels when it is > 0. The result
    stays uint8 so that a recorder can store exactly the frame the flow saw (lossless PNG) and a
    replay reproduces the flow bit for bit.

    Parameters
    ----------
    frame : ndarray, uint8
        (H, W) gray, (H, W, 1) gray, (H, W, 3) BGR or (H, W, 4) BGRA, any size.
    config : FlowConfig
        Processing size and blur.
    undistortion : UndistortMaps, optional
        Remap tables at the processing size; None leaves the lens distortion in.

    Returns
    -------
    ndarray, shape (config.height_px, config.width_px), uint8

    Raises
    ------
    ValueError
        Not a uint8 array, empty, an unsupported channel count, or ``undistortion`` maps of
        another size than the processing size.
    """
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"frame must be a numpy array, got {type(frame).__name__}")
    if frame.dtype != np.uint8:
        raise ValueError(f"frame must be uint8, got dtype {frame.dtype}")
    if frame.size == 0 or frame.ndim not in (2, 3):
        raise ValueError(f"frame must be a non-empty (H, W) or (H, W, C) image, got {frame.shape}")
    if frame.ndim == 3:
        channels = frame.shape[2]
        if channels == 1:
            gray = frame[:, :, 0]
        elif channels == 3:
            gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        elif channels == 4:
            gray = cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY)
        else:
            raise ValueError(f"frame must have 1, 3 (BGR) or 4 (BGRA) channels, got {channels}")
    else:
        gray = frame
    size = (config.width_px, config.height_px)
    if (gray.shape[1], gray.shape[0]) != size:
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    if undistortion is not None:
        gray = undistort(gray, maps=undistortion)
    if config.blur_px > 0:
        gray = cv2.GaussianBlur(gray, (0, 0), sigmaX=config.blur_px, sigmaY=config.blur_px)
    return np.ascontiguousarray(gray, dtype=np.uint8)
