"""Flow configuration (docs/design.md §2).

The defaults are the settings that flew best in the built-in simulator (``docs/tuning.md``):
flow on 80x60 with a 1 px blur, a 3-level pyramid and derotation. Derotation needs the
rotational flow measured in full, which single-scale Horn-Schunck does not do for a fast yaw;
at 160x120 single scale the L and T corridors fail every run. The ``paper`` preset keeps the
paper's single-scale, non-derotated flow.

The camera mount pitch used by derotation is not repeated here: it belongs to the camera
(``camera.mount_pitch_deg``) and is passed to ``flow_sample`` / ``FlowEstimator`` as
``mount_pitch_rad``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class FlowConfig(BaseModel):
    """How frames become a ``FlowSample``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    method: Literal["horn_schunck", "dis"] = Field(
        "horn_schunck", description="Flow method: Horn-Schunck (the paper) or OpenCV DIS."
    )
    width_px: int = Field(80, gt=7, description="Processing width, pixels.")
    height_px: int = Field(60, gt=7, description="Processing height, pixels.")
    blur_px: float = Field(
        1.0, ge=0, description="Gaussian blur sigma before flow, pixels (0 = off)."
    )
    alpha: float = Field(
        8.0, gt=0, description="HS smoothness weight alpha (eq 8), intensity units."
    )
    iterations: int = Field(60, gt=0, description="HS iterations per level (eqs 9-10).")
    warm_start: bool = Field(False, description="Start HS from the previous field.")
    second_order_data_term: bool = Field(
        False,
        description="After half the HS iterations (of each level), correct the temporal "
        "derivative to second order in the flow found so far, It + (r·∇)² It / 12: the plain "
        "data term overestimates a displacement d by about (ω d)² / 12 of itself "
        "(single scale, 1.5 px: end-point error 0.074 -> 0.010 px). Off: the plain linearised "
        "data term, the paper.",
    )
    pyramid_levels: int = Field(
        3, ge=1, le=6, description="Coarse-to-fine levels (1 = single scale, the paper)."
    )
    derotate: bool = Field(
        True, description="Subtract the rotational flow predicted from body rates (off = paper)."
    )
    max_pair_rotation_rad: float = Field(
        0.2,
        ge=0,
        description="A frame pair that turned more than this between its exposures (the body "
        "rates x dt used to derotate it), rad, gives an invalid sample: the flow cannot follow "
        "such a jump (an engage's or a gust's tilt kick) and what is left after derotation is "
        "noise, not structure (0 = no limit, the paper).",
    )
    horizontal_bands: int = Field(
        5, ge=1, description="Horizontal bands; the window is one of them."
    )
    horizontal_band_index: int = Field(2, ge=0, description="Which horizontal band (0 = top).")
    vertical_bands: int = Field(5, ge=1, description="Vertical bands; the window is one of them.")
    vertical_band_index: int = Field(2, ge=0, description="Which vertical band (0 = left).")
    eta_exclusion_radius_px: float = Field(
        4.0, ge=0, description="EOF ignores pixels this close to the principal point, pixels."
    )
    texture_threshold: float = Field(
        4.0,
        ge=0,
        description="Gradient magnitude a pixel needs to count as textured, "
        "intensity units (0-255) per pixel.",
    )
    foe_split: bool = Field(
        True,
        description="Split the window halves at the focus of expansion predicted from the "
        "measured velocity, and measure the EOF r vectors from it (off = image centre and "
        "principal point, the paper).",
    )
    foe_source: Literal["velocity", "flow"] = Field(
        "flow",
        description="With foe_split, where the FOE comes from: 'velocity' = predicted from the "
        "measured velocity; 'flow' = found in the derotated flow itself (least squares over "
        "its vectors' lines), the velocity's where the flow pins none down. The velocity still "
        "decides whether the vehicle moves forward enough to split at all.",
    )
    foe_min_forward_speed_m_s: float = Field(
        0.2,
        gt=0,
        description="Below this speed along the optical axis the FOE is not trusted and the "
        "windows split at the image centre, m/s.",
    )
    foe_eof_origin: bool = Field(
        True,
        description="With foe_split, measure the EOF r vectors (eq 18) from the FOE (off: from "
        "the principal point, as the paper; only the halves move).",
    )
    foe_symmetric_halves: bool = Field(
        True,
        description="With foe_split, both halves reach equally far from the FOE (the wider "
        "side is cut to the narrower one's width), so neither half sees flow from larger angles "
        "off the direction of travel just because it is wider.",
    )
    foe_min_half_fraction: float = Field(
        0.25,
        gt=0,
        le=0.5,
        description="Each half keeps at least this fraction of the image width (height): the "
        "split column (row) is clamped to it (0.5 = always the centre).",
    )

    @model_validator(mode="after")
    def _bands_exist(self) -> FlowConfig:
        if self.horizontal_band_index >= self.horizontal_bands:
            raise ValueError(
                f"horizontal_band_index {self.horizontal_band_index} must be < "
                f"horizontal_bands {self.horizontal_bands}"
            )
        if self.vertical_band_index >= self.vertical_bands:
            raise ValueError(
                f"vertical_band_index {self.vertical_band_index} must be < "
                f"vertical_bands {self.vertical_bands}"
            )
        if self.horizontal_bands > self.height_px or self.vertical_bands > self.width_px:
            raise ValueError("more bands than pixel rows/columns at the processing size")
        return self
