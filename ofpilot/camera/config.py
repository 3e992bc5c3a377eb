"""Camera configuration."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ofpilot.messages import CameraIntrinsics

DISTORTION_LENGTHS = (4, 5, 8)
"""Distortion vectors OpenCV takes for the standard and rational models:
(k1, k2, p1, p2), (k1, k2, p1, p2, k3), (k1, k2, p1, p2, k3, k4, k5, k6)."""

ASPECT_TOLERANCE = 0.01
"""Relative aspect-ratio mismatch between calibration and capture size that is still the same
sensor area; more means a cropped sensor mode, which scaling cannot map."""


class CameraConfig(BaseModel):
    """The forward-looking camera: where frames come from and its intrinsics.

    Intrinsics are either ``hfov_deg`` (square pixels, centred principal point) or a calibrated
    camera matrix ``fx_px``/``fy_px``/``cx_px``/``cy_px`` at ``calibration_width_px`` x
    ``calibration_height_px`` (default: the capture size), with optional OpenCV ``distortion``
    coefficients (``ofpilot calibrate`` writes all of these). The matrix is scaled to the
    capture size, and from there to the processing size, with the pixel-centre convention of
    ``CameraIntrinsics.scaled``; the distortion coefficients act on normalised image
    coordinates and do not change with the image size.
    """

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
        None,
        gt=0,
        allow_inf_nan=False,
        description="Focal length x at the calibration size, pixels; overrides hfov_deg.",
    )
    fy_px: float | None = Field(
        None,
        gt=0,
        allow_inf_nan=False,
        description="Focal length y at the calibration size, pixels (default: fx_px).",
    )
    cx_px: float | None = Field(
        None, allow_inf_nan=False, description="Principal point x at the calibration size, pixels."
    )
    cy_px: float | None = Field(
        None, allow_inf_nan=False, description="Principal point y at the calibration size, pixels."
    )
    calibration_width_px: int | None = Field(
        None,
        gt=0,
        description="Image width fx/fy/cx/cy refer to, pixels (default: width_px).",
    )
    calibration_height_px: int | None = Field(
        None,
        gt=0,
        description="Image height fx/fy/cx/cy refer to, pixels (default: height_px).",
    )
    distortion: tuple[float, ...] | None = Field(
        None,
        description="OpenCV distortion coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]) of the "
        "calibrated camera; when set, frames are undistorted before the flow.",
    )
    mount_pitch_deg: float = Field(
        0.0, ge=-90, le=90, description="Camera mount pitch, degrees, positive nose-up."
    )
    sim_pose: Literal["estimate", "truth"] = Field(
        "estimate",
        description="A 'sim:WORLD' source renders the world from: 'estimate', the pose the "
        "autopilot reports (LOCAL_POSITION_NED + ATTITUDE, its estimator's); 'truth', the "
        "simulator's ground truth (PX4 SIH: HIL_STATE_QUATERNION, asked for by the link), as "
        "a real camera sees the real world while guidance flies the estimate. PX4 SIH's "
        "estimate jitters 0.7-1.6 cm rms per 8 Hz frame against its motion, which a camera "
        "rendered from it sees as flow. With 'truth' no frame is rendered while the truth is "
        "missing.",
    )

    @field_validator("distortion")
    @classmethod
    def _distortion_shape(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is None:
            return v
        if len(v) not in DISTORTION_LENGTHS:
            raise ValueError(
                f"distortion takes 4, 5 or 8 coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]), "
                f"got {len(v)}"
            )
        if not all(math.isfinite(c) for c in v):
            raise ValueError("distortion coefficients must be finite")
        return v

    @model_validator(mode="after")
    def _sim_pose_needs_a_rendered_source(self) -> CameraConfig:
        if self.sim_pose != "estimate" and not self.source.startswith("sim:"):
            raise ValueError(
                f"sim_pose = {self.sim_pose!r} is for a rendered camera (source 'sim:WORLD'); "
                f"a real camera ({self.source!r}) sees what it sees"
            )
        return self

    @model_validator(mode="after")
    def _calibration_consistent(self) -> CameraConfig:
        calibrated = {
            "fy_px": self.fy_px,
            "calibration_width_px": self.calibration_width_px,
            "calibration_height_px": self.calibration_height_px,
            "distortion": self.distortion,
        }
        if self.fx_px is None:
            given = [k for k, v in calibrated.items() if v is not None]
            if given:
                raise ValueError(
                    f"{', '.join(given)} belong to a calibrated camera matrix: set fx_px too "
                    "(ofpilot calibrate writes them together)"
                )
        if (self.calibration_width_px is None) != (self.calibration_height_px is None):
            raise ValueError("set calibration_width_px and calibration_height_px together")
        cw, ch = self.calibration_size()
        capture = self.width_px / self.height_px
        calibration = cw / ch
        if abs(calibration / capture - 1.0) > ASPECT_TOLERANCE:
            raise ValueError(
                f"calibrated at {cw}x{ch} but capturing at {self.width_px}x{self.height_px}: a "
                "different aspect ratio is a cropped sensor mode; calibrate at the capture "
                "aspect ratio"
            )
        return self

    def calibration_size(self) -> tuple[int, int]:
        """(width, height) in pixels that ``fx_px``/``fy_px``/``cx_px``/``cy_px`` refer to."""
        if self.calibration_width_px is None or self.calibration_height_px is None:
            return self.width_px, self.height_px
        return self.calibration_width_px, self.calibration_height_px

    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics at capture size."""
        if self.fx_px is None:
            base = CameraIntrinsics.from_hfov(
                width_px=self.width_px,
                height_px=self.height_px,
                hfov_rad=math.radians(self.hfov_deg),
            )
            return CameraIntrinsics(
                self.width_px,
                self.height_px,
                base.fx_px,
                base.fy_px,
                self.cx_px if self.cx_px is not None else base.cx_px,
                self.cy_px if self.cy_px is not None else base.cy_px,
            )
        cw, ch = self.calibration_size()
        calibrated = CameraIntrinsics(
            cw,
            ch,
            self.fx_px,
            self.fy_px if self.fy_px is not None else self.fx_px,
            self.cx_px if self.cx_px is not None else (cw - 1) / 2.0,
            self.cy_px if self.cy_px is not None else (ch - 1) / 2.0,
        )
        if (cw, ch) == (self.width_px, self.height_px):
            return calibrated
        return calibrated.scaled(self.width_px, self.height_px)
