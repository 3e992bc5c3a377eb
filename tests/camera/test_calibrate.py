"""``ofpilot calibrate`` on videos of a chessboard and a ChArUco board rendered through a known
lens."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ofpilot.camera.calibration import CharucoBoard, Chessboard, Coverage, describe_view
from ofpilot.cli import main
from ofpilot.config import load_config
from tests.camera.boards import (
    WEBCAM,
    Board,
    Lens,
    charuco_poses,
    charuco_sheet,
    pixel_rays,
    render,
    render_charuco,
    varied_poses,
    write_video,
)

BOARD = Board(columns=9, rows=6, square_mm=25.0)

USER_CONFIG = """\
# the quadrotor's camera
[camera]
source = "/dev/video0"
width_px = 640   # flown at twice the calibration size
height_px = 480
hfov_deg = 70.0

[flow]
alpha = 12.0
"""


@pytest.fixture(scope="module")
def board_video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """36 views of the board over the image, near and far, tilted every way, through WEBCAM,
    as an MJPG AVI."""
    rays = pixel_rays(WEBCAM)
    size = (WEBCAM.width_px, WEBCAM.height_px)
    images = [
        render(rays, BOARD, rvec, tvec, size=size, seed=i)
        for i, (rvec, tvec) in enumerate(varied_poses(WEBCAM, BOARD, 36))
    ]
    path = tmp_path_factory.mktemp("calib") / "board.avi"
    write_video(path, images)
    return path


def user_config(tmp_path: Path, text: str = USER_CONFIG) -> Path:
    f = tmp_path / "drone.toml"
    f.write_text(text)
    return f


def lens_error_px(k: np.ndarray, distortion: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """How far a recovered lens puts what the true lens images on each pixel of a grid over
    the whole image (the pixel's true ray, undistorted by WEBCAM, reprojected through
    ``k``/``distortion``), pixels; and each pixel's distance from the image centre, as a
    fraction of the half diagonal."""
    x, y = np.meshgrid(np.linspace(0, 319, 33), np.linspace(0, 239, 25))
    px = np.stack([x.ravel(), y.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    ideal = cv2.undistortPoints(
        px, WEBCAM.matrix(), np.array(WEBCAM.distortion), criteria=criteria
    ).reshape(-1, 2)
    rays = np.concatenate([ideal, np.ones((len(ideal), 1))], axis=1)
    back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), k, np.array(distortion))
    err = np.linalg.norm(back.reshape(-1, 2) - px.reshape(-1, 2), axis=1)
    radius = np.hypot(x.ravel() - 159.5, y.ravel() - 119.5) / np.hypot(159.5, 119.5)
    return err, radius


def test_calibration_recovers_the_lens_and_writes_it_into_the_config(
    board_video: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg_path = user_config(tmp_path)
    rc = main(["calibrate", "--source", str(board_video), "--config", str(cfg_path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "RMS reprojection error" in out
    assert f"wrote into [camera] of {cfg_path}" in out

    cam = load_config(cfg_path, use_environment=False).camera
    assert (cam.calibration_width_px, cam.calibration_height_px) == (320, 240)
    # Measured over five pose seeds: fx, fy within 0.3 %, cx, cy within 1.2 px, k1 within
    # 0.004; the image mapped within 1.3 px inside 0.8 of the half diagonal (the boards reach
    # that far), 2.2 px in the corners beyond (extrapolated).
    assert cam.fx_px == pytest.approx(WEBCAM.fx_px, rel=0.01)
    assert cam.fy_px == pytest.approx(WEBCAM.fy_px, rel=0.01)
    assert cam.cx_px == pytest.approx(WEBCAM.cx_px, abs=2.0)
    assert cam.cy_px == pytest.approx(WEBCAM.cy_px, abs=2.0)
    assert cam.distortion is not None
    assert len(cam.distortion) == 5
    assert cam.distortion[0] == pytest.approx(WEBCAM.distortion[0], abs=0.01)
    # k1..k3 trade off against each other; the mapping they make must not be off.
    k = np.array([[cam.fx_px, 0, cam.cx_px], [0, cam.fy_px, cam.cy_px], [0, 0, 1.0]])
    err, radius = lens_error_px(k, cam.distortion)
    assert err[radius < 0.8].max() < 1.5
    assert err.max() < 3.0
    # Flown at 640x480: the matrix doubles.
    flown = cam.intrinsics()
    assert flown.fx_px == pytest.approx(2 * cam.fx_px)
    assert flown.cx_px == pytest.approx(2 * cam.cx_px + 0.5)

    # The rest of the file is the user's, unchanged.
    text = cfg_path.read_text()
    assert text.startswith('# the quadrotor\'s camera\n[camera]\nsource = "/dev/video0"\n')
    assert "width_px = 640   # flown at twice the calibration size" in text
    assert "[flow]\nalpha = 12.0" in text
    assert "ofpilot calibrate" in text  # the written values say where they came from
    assert load_config(cfg_path, use_environment=False).flow.alpha == 12.0


def test_coverage_and_per_view_errors_are_printed(
    board_video: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["calibrate", "--source", str(board_video)]) == 0
    out = capsys.readouterr().out
    assert "regions 9/9" in out
    assert "tilts left right up down" in out
    assert "per-view RMS" in out
    # no --config: nothing written, the lines to paste are printed
    assert "not written (no --config)" in out
    assert "distortion = [" in out


def test_large_error_is_refused_and_nothing_written(
    board_video: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg_path = user_config(tmp_path)
    args = ["calibrate", "--source", str(board_video), "--config", str(cfg_path)]
    assert main([*args, "--max-rms", "0.01"]) == 2
    err = capsys.readouterr().err
    assert "above --max-rms 0.01: not written" in err
    assert cfg_path.read_text() == USER_CONFIG


def test_no_board_in_the_video_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(5)
    scene = [
        cv2.GaussianBlur(rng.integers(0, 256, (240, 320), np.uint8), (0, 0), 2) for _ in range(6)
    ]
    video = tmp_path / "no_board.avi"
    write_video(video, scene)
    cfg_path = user_config(tmp_path)
    assert main(["calibrate", "--source", str(video), "--config", str(cfg_path)]) == 2
    err = capsys.readouterr().err
    assert "no 9x6 chessboard found in 6 frames" in err
    assert "inner corners" in err
    assert cfg_path.read_text() == USER_CONFIG


def test_wrong_board_size_finds_no_board(
    board_video: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["calibrate", "--source", str(board_video), "--board", "7x5"]) == 2
    assert "no 7x5 chessboard found" in capsys.readouterr().err


def test_one_pose_held_still_is_too_few_views(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rays = pixel_rays(WEBCAM)
    rvec, tvec = varied_poses(WEBCAM, BOARD, 5, seed=4)[4]  # the centre region, near
    still = [render(rays, BOARD, rvec, tvec, size=(320, 240), seed=i) for i in range(12)]
    video = tmp_path / "still.avi"
    write_video(video, still)
    cfg_path = user_config(tmp_path)
    assert main(["calibrate", "--source", str(video), "--config", str(cfg_path)]) == 2
    err = capsys.readouterr().err
    assert "only 1 distinct view of the board kept (it was found in 12 of 12 frames)" in err
    assert "tilt it" in err
    assert cfg_path.read_text() == USER_CONFIG


def test_result_that_would_not_fit_the_config_is_not_written(
    board_video: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Calibrated at 4:3, the config flies 16:9: a cropped sensor mode scaling cannot map.
    text = USER_CONFIG.replace("width_px = 640", "width_px = 1280").replace(
        "height_px = 480", "height_px = 720"
    )
    cfg_path = user_config(tmp_path, text)
    assert main(["calibrate", "--source", str(board_video), "--config", str(cfg_path)]) == 2
    err = capsys.readouterr().err
    assert "calibration not written" in err
    assert "aspect ratio" in err
    assert cfg_path.read_text() == text


def test_missing_config_file_is_created(
    board_video: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg_path = tmp_path / "new.toml"
    assert main(["calibrate", "--source", str(board_video), "--config", str(cfg_path)]) == 0
    cam = load_config(cfg_path, use_environment=False).camera
    assert cam.fx_px == pytest.approx(WEBCAM.fx_px, rel=0.01)
    assert (cam.width_px, cam.height_px) == (320, 240)


def test_unreadable_source_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "--source", str(tmp_path / "missing.avi")]) == 2
    assert "could not be opened" in capsys.readouterr().err


# -- view selection ------------------------------------------------------------------------


def board_corners(
    turn: tuple[float, float, float], centre_px: tuple[float, float], distance_mm: float = 400.0
) -> np.ndarray:
    """The board's inner corners through a pinhole 320x240 camera, the board's centre on
    ``centre_px`` at ``distance_mm``, tilted about the camera's x then y axis and rolled
    about its own normal by ``turn`` (rad)."""
    k = WEBCAM.matrix()
    rx, ry, rz = (cv2.Rodrigues(np.array(v, np.float64))[0] for v in np.diag(turn))
    r = rx @ ry @ rz
    ray = np.linalg.inv(k) @ np.array([*centre_px, 1.0])
    tvec = ray * distance_mm / np.linalg.norm(ray) - r @ BOARD.centre_mm
    obj = Chessboard(BOARD.columns, BOARD.rows, BOARD.square_mm).object_points()
    px, _ = cv2.projectPoints(obj, cv2.Rodrigues(r)[0], tvec, k, None)
    return px.reshape(-1, 2).astype(np.float32)


@pytest.mark.parametrize(
    ("turn", "tilts"),
    [
        ((0.0, 0.0, 0.0), set()),
        ((0.0, 0.5, 0.0), {"left"}),  # right edge nearer: the board faces left
        ((0.0, -0.5, 0.0), {"right"}),
        ((-0.5, 0.0, 0.0), {"up"}),
        ((0.5, 0.0, 0.0), {"down"}),
        ((0.0, 0.5, np.pi), {"left"}),  # turned upside down: the corners come in reverse
    ],
)
def test_tilt_is_read_from_the_board_outline(
    turn: tuple[float, float, float], tilts: set[str]
) -> None:
    board = Chessboard(9, 6)
    view = board.view(board_corners(turn, (160, 120)))
    pose = describe_view(view, board, width_px=320, height_px=240)
    assert set(pose.tilts) == tilts
    assert pose.x == pytest.approx(0.5, abs=0.05)
    assert pose.y == pytest.approx(0.5, abs=0.05)


def test_coverage_keeps_only_views_that_add_something() -> None:
    board = Chessboard(9, 6)
    cov = Coverage(320, 240)
    centre = board_corners((0.0, 0.0, 0.0), (160, 120), 700.0)
    assert cov.offer(board.view(centre), board) is not None
    assert cov.offer(board.view(centre + 0.5), board) is None  # the same view, half a pixel on
    tilted = board_corners((0.0, 0.5, 0.0), (160, 120), 700.0)
    assert cov.offer(board.view(tilted), board) is not None
    top_left = board_corners((0.0, 0.0, 0.0), (60, 50), 700.0)
    assert cov.offer(board.view(top_left), board) is not None
    assert len(cov.views) == 3
    assert cov.tilts_seen == {"left"}
    assert cov.corners_per_cell[0, 0] == 54  # the top-left view, all in the top-left region
    assert cov.corners_per_cell[1, 1] == 2 * 54
    assert cov.cells_covered == 2
    gaps = " ".join(cov.gaps())
    assert "bottom-right" in gaps
    assert "no view tilted right, up, down" in gaps


def test_square_board_is_refused() -> None:
    with pytest.raises(ValueError, match="unequal sides"):
        Chessboard(7, 7)


# -- ChArUco -------------------------------------------------------------------------------

# The WEBCAM lens at 640x480: a ChArUco board's markers need more pixels than a chessboard's
# corners (at 320x240 most of these views' markers are not read).
VGA = Lens(640, 480, 512.0, 508.0, 327.5, 234.5, WEBCAM.distortion)
CHARUCO = CharucoBoard(7, 5, square_mm=30.0, marker_mm=22.5)
CHARUCO_ARGS = ["--pattern", "charuco", "--board", "7x5", "--square-mm", "30"]  # marker 0.75


@pytest.fixture(scope="module")
def vga_rays() -> np.ndarray:
    return pixel_rays(VGA)


@pytest.fixture(scope="module")
def charuco_video(tmp_path_factory: pytest.TempPathFactory, vga_rays: np.ndarray) -> Path:
    """36 views of the ChArUco board through VGA: 18 whole, 18 brought nearer so that most run
    off the edge of the image."""
    sheet = charuco_sheet(CHARUCO)
    poses = charuco_poses(VGA, CHARUCO, 18) + charuco_poses(VGA, CHARUCO, 18, seed=2, nearer=0.6)
    images = [
        render_charuco(vga_rays, CHARUCO, sheet, rvec, tvec, size=(640, 480), seed=i)
        for i, (rvec, tvec) in enumerate(poses)
    ]
    path = tmp_path_factory.mktemp("charuco") / "charuco.avi"
    write_video(path, images)
    return path


def test_charuco_calibration_recovers_the_lens(
    charuco_video: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg_path = user_config(tmp_path)
    args = ["calibrate", "--source", str(charuco_video), "--config", str(cfg_path)]
    assert main([*args, *CHARUCO_ARGS]) == 0
    out = capsys.readouterr().out
    assert "looking for a 7x5 ChArUco board (DICT_4X4_50)" in out
    assert "regions 9/9" in out
    cam = load_config(cfg_path, use_environment=False).camera
    assert (cam.calibration_width_px, cam.calibration_height_px) == (640, 480)
    # Measured: fx, fy within 0.1 %, cx, cy within 0.4 px, k1 within 0.004.
    assert cam.fx_px == pytest.approx(VGA.fx_px, rel=0.01)
    assert cam.fy_px == pytest.approx(VGA.fy_px, rel=0.01)
    assert cam.cx_px == pytest.approx(VGA.cx_px, abs=2.0)
    assert cam.cy_px == pytest.approx(VGA.cy_px, abs=2.0)
    assert cam.distortion is not None
    assert cam.distortion[0] == pytest.approx(VGA.distortion[0], abs=0.01)
    assert "7x5 ChArUco board (DICT_4X4_50) at 640x480" in cfg_path.read_text()


def test_a_charuco_board_partly_out_of_the_image_gives_the_corners_in_view(
    vga_rays: np.ndarray,
) -> None:
    sheet = charuco_sheet(CHARUCO)
    rvec, tvec = charuco_poses(VGA, CHARUCO, 3, seed=2, nearer=0.6)[2]  # the top-right region
    image = render_charuco(vga_rays, CHARUCO, sheet, rvec, tvec, size=(640, 480))
    view = CHARUCO.find(image)
    assert view is not None
    assert 6 <= len(view.image_px) < 24
    truth, _ = cv2.projectPoints(
        view.board_mm.astype(np.float64), rvec, tvec, VGA.matrix(), np.array(VGA.distortion)
    )
    assert np.abs(truth.reshape(-1, 2) - view.image_px).max() < 1.0
    # Where it is: in the top-right of the image, the outline extrapolated beyond its edge.
    pose = describe_view(view, CHARUCO, width_px=640, height_px=480)
    assert pose.x > 0.6
    assert pose.y < 0.4


def test_the_board_written_to_print_is_the_board_looked_for(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    png = tmp_path / "board.png"
    assert main(["calibrate", *CHARUCO_ARGS, "--write-board", str(png)]) == 0
    assert "print it at 100 % scale" in capsys.readouterr().out
    image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (5 * 300 + 300, 7 * 300 + 300)  # 10 px/mm, half a square of margin
    view = CHARUCO.find(cv2.resize(image, (840, 600), interpolation=cv2.INTER_AREA))
    assert view is not None
    assert len(view.image_px) == 24


def test_a_wrong_dictionary_finds_no_charuco_board(
    charuco_video: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["calibrate", "--source", str(charuco_video), *CHARUCO_ARGS]
    assert main([*args, "--dictionary", "DICT_5X5_50", "--max-frames", "6"]) == 2
    err = capsys.readouterr().err
    assert "no 7x5 ChArUco board (DICT_5X5_50) found in 6 frames" in err
    assert "check --dictionary and --marker-mm" in err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--dictionary", "DICT_9X9_1"], "unknown ArUco dictionary 'DICT_9X9_1'; one of DICT_4X4"),
        (["--marker-mm", "30"], "marker_mm must be positive and smaller than the square (30 mm)"),
        (["--board", "12x10"], "a 12x10 board has 60 markers, DICT_4X4_50 only 50"),
        (["--board", "7by5"], "--board must be COLSxROWS squares, e.g. 7x5"),
    ],
)
def test_bad_charuco_options_are_one_line_each(
    extra: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["calibrate", "--source", "unused.avi", *CHARUCO_ARGS, *extra]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.count("\n") == 1


def test_write_board_is_for_a_charuco_board(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "--write-board", "board.png"]) == 2
    assert "--write-board draws a ChArUco board: add --pattern charuco" in capsys.readouterr().err
