"""Chessboard and ChArUco views rendered through a known camera matrix and lens distortion.

Each output pixel is traced back through the lens: its pixel centre is undistorted
(``cv2.undistortPoints``, iterated to convergence) to a ray of the pinhole camera, the ray
meets the board plane, and the board's pattern at that point is the pixel's value (a
chessboard's computed, a ChArUco board's looked up in the image OpenCV draws of it). Rendered
at ``SUPERSAMPLE`` x the size and area-averaged down, so edges are anti-aliased as a real
sensor integrates them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ofpilot.camera.calibration import CharucoBoard

SUPERSAMPLE = 3


@dataclass(frozen=True)
class Lens:
    """A camera at ``width_px`` x ``height_px``: pinhole matrix and OpenCV distortion."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: tuple[float, ...]

    def matrix(self, scale: float = 1.0) -> np.ndarray:
        """The camera matrix after resizing the image by ``scale`` (pixel centres at
        integers: c' = (c + 0.5) * scale - 0.5)."""
        return np.array(
            [
                [self.fx_px * scale, 0.0, (self.cx_px + 0.5) * scale - 0.5],
                [0.0, self.fy_px * scale, (self.cy_px + 0.5) * scale - 0.5],
                [0.0, 0.0, 1.0],
            ]
        )


# A webcam-like lens: 64 degrees horizontal field, strong barrel, principal point off centre.
WEBCAM = Lens(320, 240, 256.0, 254.0, 163.5, 117.0, (-0.32, 0.11, 0.0008, -0.0006, 0.0))


def pixel_rays(lens: Lens, *, scale: float = 1.0) -> np.ndarray:
    """(H', W', 2) normalised pinhole coordinates (x/z, y/z) seen by each pixel centre of the
    image resized by ``scale`` x ``SUPERSAMPLE``."""
    s = scale * SUPERSAMPLE
    w, h = round(lens.width_px * s), round(lens.height_px * s)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rays = cv2.undistortPoints(pts, lens.matrix(s), np.array(lens.distortion), criteria=criteria)
    return rays.reshape(h, w, 2)


@dataclass(frozen=True)
class Board:
    """``columns`` x ``rows`` inner corners, squares of ``square_mm``, white margin around."""

    columns: int = 9
    rows: int = 6
    square_mm: float = 25.0

    def outline_mm(self, margin_squares: float = 1.8) -> np.ndarray:
        """Points along the board's outline with its white margin, (N, 3) mm."""
        s = self.square_mm
        x0, y0 = -margin_squares * s, -margin_squares * s
        x1, y1 = (self.columns - 1 + margin_squares) * s, (self.rows - 1 + margin_squares) * s
        t = np.linspace(0.0, 1.0, 25)
        edges = [
            np.stack([x0 + (x1 - x0) * t, np.full_like(t, y0)], 1),
            np.stack([np.full_like(t, x1), y0 + (y1 - y0) * t], 1),
            np.stack([x1 - (x1 - x0) * t, np.full_like(t, y1)], 1),
            np.stack([np.full_like(t, x0), y1 - (y1 - y0) * t], 1),
        ]
        xy = np.concatenate(edges)
        return np.concatenate([xy, np.zeros((len(xy), 1))], 1)

    @property
    def centre_mm(self) -> np.ndarray:
        return np.array(
            [(self.columns - 1) * self.square_mm / 2, (self.rows - 1) * self.square_mm / 2, 0.0]
        )


def render(
    rays: np.ndarray,
    board: Board,
    rvec: np.ndarray,
    tvec: np.ndarray,
    *,
    size: tuple[int, int],
    noise: float = 1.5,
    seed: int = 0,
) -> np.ndarray:
    """The board at pose (``rvec``, ``tvec``: board -> camera, mm) through ``rays``, as a
    ``size`` (W, H) uint8 gray image."""
    u, v, depth = board_coordinates(rays, rvec, tvec)
    s = board.square_mm
    on_board = (u >= -s) & (u < board.columns * s) & (v >= -s) & (v < board.rows * s)
    on_margin = (u >= -1.8 * s) & (u < (board.columns + 0.8) * s)
    on_margin &= (v >= -1.8 * s) & (v < (board.rows + 0.8) * s)
    black = (np.floor(u / s) + np.floor(v / s)) % 2 == 0
    img = np.full(u.shape, 110.0)
    img[on_margin] = 225.0
    img[on_board & black] = 25.0
    img[depth <= 0] = 110.0
    return _sensor(img, size, noise=noise, seed=seed)


def board_coordinates(
    rays: np.ndarray, rvec: np.ndarray, tvec: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each ray meets the board plane, in board mm (u, v), and the depth along it
    (<= 0: the ray misses the board's front)."""
    r, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
    t = np.asarray(tvec, np.float64).reshape(3)
    d = np.concatenate([rays, np.ones((*rays.shape[:2], 1))], axis=2)
    n = r[:, 2]
    along = d @ n
    depth = np.where(np.abs(along) > 1e-9, float(n @ t) / np.where(along == 0, 1, along), -1.0)
    p = d * depth[..., None] - t
    uv = p @ r  # board coordinates: R^T (X - t)
    return uv[..., 0], uv[..., 1], depth


def _sensor(img: np.ndarray, size: tuple[int, int], *, noise: float, seed: int) -> np.ndarray:
    """The supersampled ``img`` integrated down to ``size`` (W, H), with sensor noise."""
    out = cv2.resize(img.astype(np.float32), size, interpolation=cv2.INTER_AREA)
    out += np.random.default_rng(seed).normal(0.0, noise, out.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


CHARUCO_PX_PER_MM = 8.0


def charuco_sheet(board: CharucoBoard) -> np.ndarray:
    """``board`` as OpenCV draws it, CHARUCO_PX_PER_MM, no margin: pixel (i, j) covers board
    mm [j, j+1) x [i, i+1) / CHARUCO_PX_PER_MM (board origin at its top-left corner)."""
    return board.image(px_per_mm=CHARUCO_PX_PER_MM, margin_mm=0.0)


def render_charuco(
    rays: np.ndarray,
    board: CharucoBoard,
    sheet: np.ndarray,
    rvec: np.ndarray,
    tvec: np.ndarray,
    *,
    size: tuple[int, int],
    noise: float = 1.5,
    seed: int = 0,
) -> np.ndarray:
    """The ChArUco ``board`` (drawn as ``sheet``, see ``charuco_sheet``) at pose (``rvec``,
    ``tvec``: board -> camera, mm; board origin at its top-left corner) through ``rays``, on
    white card with a margin of one square, as a ``size`` (W, H) uint8 gray image."""
    u, v, depth = board_coordinates(rays, rvec, tvec)
    k = CHARUCO_PX_PER_MM
    looked_up = cv2.remap(
        sheet,
        (u * k - 0.5).astype(np.float32),
        (v * k - 0.5).astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=255,
    ).astype(np.float64)
    img = 25.0 + looked_up * (200.0 / 255.0)  # black 25, white 225, as the chessboard's
    s = board.square_mm
    on_card = (
        (u >= -s) & (u < (board.squares_x + 1) * s) & (v >= -s) & (v < (board.squares_y + 1) * s)
    )
    img[~on_card | (depth <= 0)] = 110.0
    return _sensor(img, size, noise=noise, seed=seed)


def charuco_poses(
    lens: Lens, board: CharucoBoard, count: int, *, seed: int = 1, nearer: float = 1.0
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``varied_poses`` of the ChArUco board's inner corners, each brought ``nearer`` (< 1:
    the board runs off the image, as a ChArUco board may)."""
    inner = Board(board.squares_x - 1, board.squares_y - 1, board.square_mm)
    origin = np.array([board.square_mm, board.square_mm, 0.0])  # its first inner corner
    out = []
    for rvec, tvec in varied_poses(lens, inner, count, seed=seed):
        r, _ = cv2.Rodrigues(rvec)
        centre = r @ inner.centre_mm + tvec
        t = centre * nearer - r @ inner.centre_mm
        out.append((rvec, t - r @ origin))
    return out


def board_in_view(lens: Lens, board: Board, rvec: np.ndarray, tvec: np.ndarray) -> bool:
    """The whole board with its margin projects into the image, 4 px inside its edges, and in
    front of the camera within the lens's field (where the distortion model is monotonic)."""
    r, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
    cam = board.outline_mm() @ r.T + np.asarray(tvec, np.float64).reshape(3)
    if (cam[:, 2] <= 0).any():
        return False
    ideal = cam[:, :2] / cam[:, 2:]
    corner = np.array([[[0.0, 0.0]], [[lens.width_px - 1.0, lens.height_px - 1.0]]])
    reach = cv2.undistortPoints(
        corner,
        lens.matrix(),
        np.array(lens.distortion),
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12),
    )
    if (np.linalg.norm(ideal, axis=1) > np.abs(reach).reshape(-1, 2).max() * 1.05).any():
        return False
    px, _ = cv2.projectPoints(
        board.outline_mm(), rvec, tvec, lens.matrix(), np.array(lens.distortion)
    )
    px = px.reshape(-1, 2)
    return bool(
        (px[:, 0] >= 4).all()
        and (px[:, 0] <= lens.width_px - 5).all()
        and (px[:, 1] >= 4).all()
        and (px[:, 1] <= lens.height_px - 5).all()
    )


def varied_poses(
    lens: Lens, board: Board, count: int, *, seed: int = 1
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` poses as a careful user holds the board: in turn over each of the 3 x 3
    regions of the image (as far out as the whole board still fits: the distortion is largest
    in the corners), tilted up to ~35 degrees each way, each as near as it fits in view."""
    rng = np.random.default_rng(seed)
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    k_inv = np.linalg.inv(lens.matrix())
    places = (0.2, 0.5, 0.8)
    while len(poses) < count:
        cell = len(poses) % 9
        tilt_x, tilt_y = rng.uniform(-0.6, 0.6, 2)
        roll = rng.uniform(-0.3, 0.3)
        r = (
            cv2.Rodrigues(np.array([tilt_x, 0.0, 0.0]))[0]
            @ cv2.Rodrigues(np.array([0.0, tilt_y, 0.0]))[0]
            @ cv2.Rodrigues(np.array([0.0, 0.0, roll]))[0]
        )
        rvec = cv2.Rodrigues(r)[0].ravel()
        target = np.array(
            [
                (places[cell % 3] + rng.uniform(-0.05, 0.05)) * lens.width_px,
                (places[cell // 3] + rng.uniform(-0.05, 0.05)) * lens.height_px,
                1.0,
            ]
        )
        ray = k_inv @ target
        ray /= np.linalg.norm(ray)
        for distance_mm in np.arange(rng.uniform(230.0, 400.0), 750.0, 15.0):
            tvec = ray * distance_mm - r @ board.centre_mm
            if board_in_view(lens, board, rvec, tvec):
                poses.append((rvec, tvec))
                break
    return poses


def write_video(path: Path, images: Sequence[np.ndarray], *, fps: float = 10.0) -> None:
    """Gray ``images`` as an MJPG AVI (colour frames, as a camera delivers)."""
    h, w = images[0].shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened()
    for img in images:
        writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    writer.release()
