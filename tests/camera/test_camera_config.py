"""Camera intrinsics from the configuration: calibrated matrix, its size, the distortion."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pydantic import ValidationError

from ofpilot.camera.config import CameraConfig
from ofpilot.config import load_config
from ofpilot.errors import ConfigError


def test_hfov_camera_is_unchanged() -> None:
    k = CameraConfig(width_px=320, height_px=240, hfov_deg=90.0).intrinsics()
    assert (k.fx_px, k.fy_px) == pytest.approx((160.0, 160.0))
    assert (k.cx_px, k.cy_px) == (159.5, 119.5)


def test_calibrated_matrix_at_capture_size_is_used_as_is() -> None:
    k = CameraConfig(fx_px=250.0, fy_px=248.0, cx_px=161.0, cy_px=118.0).intrinsics()
    assert (k.width_px, k.height_px) == (320, 240)
    assert (k.fx_px, k.fy_px, k.cx_px, k.cy_px) == (250.0, 248.0, 161.0, 118.0)


def test_fy_defaults_to_fx() -> None:
    k = CameraConfig(fx_px=250.0).intrinsics()
    assert k.fy_px == 250.0
    assert (k.cx_px, k.cy_px) == (159.5, 119.5)


def test_matrix_calibrated_at_another_size_scales_to_the_capture_size() -> None:
    # Calibrated at 640x480, flown at 320x240: focal lengths halve, and the principal point
    # keeps its place on the sensor: pixel centres sit at integers, so c' = (c + 0.5)/2 - 0.5.
    cam = CameraConfig(
        width_px=320,
        height_px=240,
        fx_px=520.0,
        fy_px=516.0,
        cx_px=327.0,
        cy_px=233.0,
        calibration_width_px=640,
        calibration_height_px=480,
    )
    k = cam.intrinsics()
    assert (k.width_px, k.height_px) == (320, 240)
    assert (k.fx_px, k.fy_px) == (260.0, 258.0)
    assert (k.cx_px, k.cy_px) == (163.25, 116.25)
    # and on to a processing size: the same as scaling the calibration directly
    direct = CameraConfig(
        width_px=640, height_px=480, fx_px=520.0, fy_px=516.0, cx_px=327.0, cy_px=233.0
    ).intrinsics()
    a, b = k.scaled(80, 60), direct.scaled(80, 60)
    assert (a.fx_px, a.fy_px, a.cx_px, a.cy_px) == pytest.approx(
        (b.fx_px, b.fy_px, b.cx_px, b.cy_px)
    )


def test_other_aspect_ratio_is_refused() -> None:
    with pytest.raises(ValidationError, match="aspect ratio"):
        CameraConfig(
            width_px=320,
            height_px=240,
            fx_px=900.0,
            calibration_width_px=1280,
            calibration_height_px=720,
        )


@pytest.mark.parametrize("n", [4, 5, 8])
def test_distortion_of_4_5_or_8_coefficients(n: int) -> None:
    coeffs = tuple(0.01 * (i + 1) for i in range(n))
    assert CameraConfig(fx_px=250.0, distortion=coeffs).distortion == coeffs


@pytest.mark.parametrize(
    ("coeffs", "match"),
    [
        ((0.1, 0.0, 0.0), "4, 5 or 8"),
        ((0.1,) * 6, "4, 5 or 8"),
        ((0.1, math.nan, 0.0, 0.0), "finite"),
        ((0.1, 0.0, math.inf, 0.0, 0.0), "finite"),
    ],
)
def test_bad_distortion_is_refused(coeffs: tuple[float, ...], match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        CameraConfig(fx_px=250.0, distortion=coeffs)


@pytest.mark.parametrize(
    "fields",
    [
        {"distortion": (-0.3, 0.1, 0.0, 0.0)},
        {"fy_px": 250.0},
        {"calibration_width_px": 640, "calibration_height_px": 480},
    ],
)
def test_calibration_fields_need_the_focal_length(fields: dict[str, object]) -> None:
    with pytest.raises(ValidationError, match="set fx_px too"):
        CameraConfig(**fields)  # type: ignore[arg-type]


def test_calibration_size_needs_both_sides() -> None:
    with pytest.raises(ValidationError, match="together"):
        CameraConfig(fx_px=250.0, calibration_width_px=640)


def test_non_finite_matrix_is_refused() -> None:
    with pytest.raises(ValidationError):
        CameraConfig(fx_px=math.inf)
    with pytest.raises(ValidationError):
        CameraConfig(fx_px=250.0, cx_px=math.nan)


def test_distortion_from_a_toml_file(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[camera]\nfx_px = 250.0\ndistortion = [-0.3, 0.1, 0.0, 0.0, 0.02]\n")
    cfg = load_config(f, use_environment=False)
    assert cfg.camera.distortion == (-0.3, 0.1, 0.0, 0.0, 0.02)
    f.write_text("[camera]\nfx_px = 250.0\ndistortion = [-0.3, 0.1]\n")
    with pytest.raises(ConfigError, match=r"camera\.distortion"):
        load_config(f, use_environment=False)
