"""The configured lens model, ready for the capture path."""

from __future__ import annotations

from ofpilot.camera.config import CameraConfig
from ofpilot.flow.config import FlowConfig
from ofpilot.flow.undistort import UndistortMaps, undistortion_maps


def undistortion_for(camera: CameraConfig, flow: FlowConfig) -> UndistortMaps | None:
    """Undistortion maps at the flow's processing size for a camera with ``distortion``; None
    without one, or for a rendered ``sim:`` source (a pinhole render has no lens to undo)."""
    if camera.distortion is None or camera.source.startswith("sim:"):
        return None
    return undistortion_maps(
        intrinsics=camera.intrinsics(),
        distortion=camera.distortion,
        width_px=flow.width_px,
        height_px=flow.height_px,
    )
