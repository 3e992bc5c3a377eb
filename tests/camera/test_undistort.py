"""Undistortion in the prepare path: straight lines come out straight, at the processing size."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ofpilot.camera.config import CameraConfig
from ofpilot.camera.lens import undistortion_for
from ofpilot.flow.config import FlowConfig
from ofpilot.flow.frames import prepare_frame
from ofpilot.flow.undistort import undistort, undistortion_maps
from ofpilot.messages import CameraIntrinsics
from tests.camera.boards import WEBCAM, Board, board_in_view, pixel_rays, render

BOARD = Board(columns=9, rows=6, square_mm=25.0)
CAPTURE = (640, 480)  # twice the size WEBCAM was calibrated at
PROCESSING = (256, 192)  # neither the calibration nor the capture size


def calibrated_camera(**overrides: object) -> CameraConfig:
    fields: dict[str, object] = {
        "source": "flight.avi",
        "width_px": CAPTURE[0],
        "height_px": CAPTURE[1],
        "fx_px": WEBCAM.fx_px,
        "fy_px": WEBCAM.fy_px,
        "cx_px": WEBCAM.cx_px,
        "cy_px": WEBCAM.cy_px,
        "calibration_width_px": WEBCAM.width_px,
        "calibration_height_px": WEBCAM.height_px,
        "distortion": WEBCAM.distortion,
        **overrides,
    }
    return CameraConfig(**fields)  # type: ignore[arg-type]


def flow_config() -> FlowConfig:
    return FlowConfig(width_px=PROCESSING[0], height_px=PROCESSING[1], blur_px=0.0)


def render_board_filling_the_view() -> np.ndarray:
    """A nearly fronto-parallel board as close as it fits: its outer rows and columns run
    through the strongly distorted edges of the image. Rendered at the capture size."""
    rvec = np.array([0.04, -0.05, 0.03])
    centre = np.array([0.0, 0.0, 0.0])
    for distance_mm in np.arange(180.0, 600.0, 5.0):
        centre = np.array([0.0, 0.0, distance_mm])
        r, _ = cv2.Rodrigues(rvec)
        tvec = centre - r @ BOARD.centre_mm
        if board_in_view(WEBCAM, BOARD, rvec, tvec):
            break
    rays = pixel_rays(WEBCAM, scale=CAPTURE[0] / WEBCAM.width_px)
    return render(rays, BOARD, rvec, tvec, size=CAPTURE)


@pytest.fixture(scope="module")
def board_filling_the_view() -> np.ndarray:
    return render_board_filling_the_view()


def straightness_px(gray: np.ndarray) -> float:
    """Largest distance of a board corner from the straight line fitted through its row or
    column (cv2.fitLine), pixels."""
    found, corners = cv2.findChessboardCorners(gray, (BOARD.columns, BOARD.rows))
    assert found
    corners = cv2.cornerSubPix(
        gray, corners, (4, 4), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-3)
    )
    grid = corners.reshape(BOARD.rows, BOARD.columns, 2).astype(np.float64)
    worst = 0.0
    for line in [*grid, *grid.transpose(1, 0, 2)]:
        vx, vy, x0, y0 = cv2.fitLine(line.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel()
        normal = np.array([-vy, vx])
        worst = max(worst, float(np.abs((line - [x0, y0]) @ normal).max()))
    return worst


def test_undistortion_straightens_the_board_rows(board_filling_the_view: np.ndarray) -> None:
    flow = flow_config()
    maps = undistortion_for(calibrated_camera(), flow)
    assert maps is not None
    assert (maps.width_px, maps.height_px) == PROCESSING
    bent = prepare_frame(board_filling_the_view, config=flow)
    straight = prepare_frame(board_filling_the_view, config=flow, undistortion=maps)
    assert straight.shape == (PROCESSING[1], PROCESSING[0])
    assert straight.dtype == np.uint8
    # measured: 1.65 px bent, 0.15 px undistorted (the corner detector's own noise)
    assert straightness_px(bent) > 1.0
    assert straightness_px(straight) < 0.3


def test_undistortion_with_a_wrong_focal_length_leaves_lines_bent(
    board_filling_the_view: np.ndarray,
) -> None:
    # The residual measures the lens model, not the remap alone: a focal length 20 % short
    # over-corrects the barrel into a pincushion.
    flow = flow_config()
    good = undistortion_for(calibrated_camera(), flow)
    off = undistortion_for(calibrated_camera(fx_px=WEBCAM.fx_px * 0.8), flow)
    assert good is not None
    assert off is not None
    r_good = straightness_px(prepare_frame(board_filling_the_view, config=flow, undistortion=good))
    r_off = straightness_px(prepare_frame(board_filling_the_view, config=flow, undistortion=off))
    assert r_off > 3 * r_good


def test_no_distortion_or_a_rendered_camera_gets_no_maps() -> None:
    flow = flow_config()
    assert undistortion_for(calibrated_camera(distortion=None), flow) is None
    assert undistortion_for(CameraConfig(), flow) is None
    assert undistortion_for(calibrated_camera(source="sim:l-shape"), flow) is None


def test_zero_distortion_maps_are_the_identity() -> None:
    k = CameraIntrinsics.from_hfov(width_px=80, height_px=60, hfov_rad=1.0)
    maps = undistortion_maps(intrinsics=k, distortion=(0.0,) * 5, width_px=80, height_px=60)
    img = np.random.default_rng(3).integers(0, 256, (60, 80), np.uint8)
    assert np.abs(undistort(img, maps=maps).astype(int) - img).max() <= 1


def test_maps_of_another_size_are_refused() -> None:
    k = CameraIntrinsics.from_hfov(width_px=80, height_px=60, hfov_rad=1.0)
    maps = undistortion_maps(intrinsics=k, distortion=(-0.2, 0, 0, 0), width_px=80, height_px=60)
    with pytest.raises(ValueError, match="80x60"):
        prepare_frame(
            np.zeros((48, 64), np.uint8),
            config=FlowConfig(width_px=64, height_px=48),
            undistortion=maps,
        )


@pytest.mark.parametrize(
    ("distortion", "match"),
    [((0.1, 0.0), "4, 5 or 8"), ((0.1, float("nan"), 0.0, 0.0), "finite")],
)
def test_bad_coefficients_are_refused(distortion: tuple[float, ...], match: str) -> None:
    k = CameraIntrinsics.from_hfov(width_px=80, height_px=60, hfov_rad=1.0)
    with pytest.raises(ValueError, match=match):
        undistortion_maps(intrinsics=k, distortion=distortion, width_px=80, height_px=60)
