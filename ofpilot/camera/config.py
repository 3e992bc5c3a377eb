"""Camera configuration."""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from ofpilot.messages import CameraIntrinsics


class CameraConfig(BaseModel):
    """The forward-looking camera: where frames come from and its intrinsics."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    source: str = Field(
        "0",
        description="OpenCV capture source: a device index ('0'), a device path "
        "('/dev/video0'), a video file or a stream URL.",
    )
    width_px: int = Field(320, gt=0, description="Capture width, pixels.")
    height_px: int = Field(240, gt=0, description="Capture height, pixels.")
    fps_hz: float = Field(8.0, gt=0, description="Frame rate the flow runs at, Hz.")
    hfov_deg: float = Field(
        60.0, gt=0, lt=180, description="Horizontal field of view, degrees (square pixels)."
    )
    fx_px: float | None = Field(
        None, gt=0, description="Focal length at capture size, pixels; overrides hfov_deg."
    )
    cx_px: float | None = Field(None, description="Principal point x at capture size, pixels.")
    cy_px: float | None = Field(None, description="Principal point y at capture size, pixels.")
    mount_pitch_deg: float = Field(
        0.0, ge=-90, le=90, description="Camera mount pitch, degrees, positive nose-up."
    )

    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics at capture size."""
        base = CameraIntrinsics.from_hfov(
            width_px=self.width_px, height_px=self.height_px, hfov_rad=math.radians(self.hfov_deg)
        )
        fx = self.fx_px if self.fx_px is not None else base.fx_px
        return CameraIntrinsics(
            self.width_px,
            self.height_px,
            fx,
            fx,
            self.cx_px if self.cx_px is not None else base.cx_px,
            self.cy_px if self.cy_px is not None else base.cy_px,
        )
