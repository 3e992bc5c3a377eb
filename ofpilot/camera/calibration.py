"""Camera calibration with OpenCV on a chessboard or a ChArUco board: corners, view selection
by coverage, the solve.

The pieces ``ofpilot calibrate`` strings together, each usable on its own:

* ``Chessboard.find`` — ``cv2.findChessboardCorners`` refined by ``cv2.cornerSubPix``: the
  whole board or nothing;
* ``CharucoBoard.find`` — ``cv2.aruco.CharucoDetector``: the corners next to the markers it
  reads, so a board that runs off the edge of the image still gives the corners in view —
  where the distortion is largest;
* ``describe_view`` / ``Coverage`` — where a view puts the board (position, size, tilt) and
  whether it adds anything to the views kept so far: a view that repeats one already kept
  adds no information and only weights that pose more;
* ``calibrate`` — ``cv2.calibrateCameraExtended`` on the kept views: the camera matrix, the
  distortion, the RMS reprojection error and each view's own.

A chessboard is named by its *inner* corners (a board of 10 x 7 squares has 9 x 6), a ChArUco
board by its squares (OpenCV's convention for each).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol

import cv2
import numpy as np

GRID = 3
"""Coverage is counted over GRID x GRID image regions."""

TILT_MIN = 0.1
"""A view is tilted when one edge of the board is this much longer (relative) than the
opposite one: about 15-20 degrees for a board at arm's length."""

SIZE_BINS = (0.35, 0.6)
"""Board size (square root of its image-area fraction) small < 0.35 <= medium < 0.6 <= large."""

TILTS = ("left", "right", "up", "down")


def _outline(grid: np.ndarray) -> np.ndarray:
    """(4, 3) the corners of a (rows, columns, 3) grid of board points: top-left, top-right,
    bottom-right, bottom-left."""
    return np.array([grid[0, 0], grid[0, -1], grid[-1, -1], grid[-1, 0]], grid.dtype)


@dataclass(frozen=True, slots=True)
class View:
    """The corners of one image of a board: where each is on the board and in the image.

    ``board_mm``: (N, 3) float32, z = 0; ``image_px``: (N, 2) float32, row k the image of row k.
    """

    board_mm: np.ndarray
    image_px: np.ndarray


class Board(Protocol):
    """What calibration needs of a calibration target."""

    @property
    def name(self) -> str:
        """What the user holds, in words: ``9x6 chessboard``."""
        ...

    def find(self, gray: np.ndarray) -> View | None:
        """The board's corners in ``gray`` (uint8 H x W); None when too few are seen."""
        ...

    def outline_mm(self) -> np.ndarray:
        """(4, 3) the board's outermost corners: top-left, top-right, bottom-right,
        bottom-left (board coordinates)."""
        ...


@dataclass(frozen=True, slots=True)
class Chessboard:
    """A flat chessboard: ``columns`` x ``rows`` inner corners, squares of ``square_mm``."""

    columns: int
    rows: int
    square_mm: float = 25.0

    def __post_init__(self) -> None:
        if self.columns < 3 or self.rows < 3:
            raise ValueError(
                f"a chessboard needs at least 3x3 inner corners, got {self.columns}x{self.rows}"
            )
        if self.columns == self.rows:
            # A square board's corner order is ambiguous under a quarter turn.
            raise ValueError(f"use a board with unequal sides, got {self.columns}x{self.rows}")
        if not (math.isfinite(self.square_mm) and self.square_mm > 0):
            raise ValueError(f"square_mm must be positive, got {self.square_mm!r}")

    @property
    def pattern_size(self) -> tuple[int, int]:
        return self.columns, self.rows

    def object_points(self) -> np.ndarray:
        """(columns*rows, 3) float32 corner positions on the board, mm, z = 0, in the order
        OpenCV reports the corners (row by row)."""
        j, i = np.mgrid[0 : self.rows, 0 : self.columns]
        pts = np.zeros((self.rows * self.columns, 3), np.float32)
        pts[:, 0] = i.ravel() * self.square_mm
        pts[:, 1] = j.ravel() * self.square_mm
        return pts

    @property
    def name(self) -> str:
        return f"{self.columns}x{self.rows} chessboard"

    def outline_mm(self) -> np.ndarray:
        return _outline(self.object_points().reshape(self.rows, self.columns, 3))

    def view(self, corners: np.ndarray) -> View:
        """The ``View`` of every inner corner, ``corners`` (columns*rows, 2) in OpenCV's
        order."""
        return View(self.object_points(), np.asarray(corners, np.float32).reshape(-1, 2))

    def find(self, gray: np.ndarray) -> View | None:
        corners = find_chessboard(gray, self)
        return None if corners is None else self.view(corners)


CHARUCO_MIN_CORNERS = 6
"""A ChArUco view is kept only with at least this many corners, over two rows and two columns
at least: fewer (or all on one line) pin no homography down and drag the solve."""


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board: ``squares_x`` x ``squares_y`` squares of ``square_mm``, an ArUco marker of
    ``marker_mm`` from ``dictionary`` in each white square (``cv2.aruco.CharucoBoard``).
    ``legacy``: the pattern OpenCV drew before 4.6 (differs for an even number of rows)."""

    squares_x: int
    squares_y: int
    square_mm: float = 30.0
    marker_mm: float = 22.0
    dictionary: str = "DICT_4X4_50"
    legacy: bool = False

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3:
            raise ValueError(
                f"a ChArUco board needs at least 3x3 squares, got {self.squares_x}x{self.squares_y}"
            )
        if not (math.isfinite(self.square_mm) and self.square_mm > 0):
            raise ValueError(f"square_mm must be positive, got {self.square_mm!r}")
        if not (math.isfinite(self.marker_mm) and 0 < self.marker_mm < self.square_mm):
            raise ValueError(
                f"marker_mm must be positive and smaller than the square ({self.square_mm:g} "
                f"mm), got {self.marker_mm!r}"
            )
        if self.dictionary not in charuco_dictionaries():
            raise ValueError(
                f"unknown ArUco dictionary {self.dictionary!r}; one of "
                + ", ".join(charuco_dictionaries())
            )
        markers = self.squares_x * self.squares_y // 2
        codes = self._aruco_dictionary.bytesList
        if markers > len(codes):
            raise ValueError(
                f"a {self.squares_x}x{self.squares_y} board has {markers} markers, "
                f"{self.dictionary} only {len(codes)}"
            )

    @cached_property
    def _aruco_dictionary(self) -> cv2.aruco.Dictionary:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    @cached_property
    def cv_board(self) -> cv2.aruco.CharucoBoard:
        board = cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_mm, self.marker_mm, self._aruco_dictionary
        )
        board.setLegacyPattern(self.legacy)
        return board

    @cached_property
    def _detector(self) -> cv2.aruco.CharucoDetector:
        return cv2.aruco.CharucoDetector(self.cv_board)

    @property
    def name(self) -> str:
        return f"{self.squares_x}x{self.squares_y} ChArUco board ({self.dictionary})"

    def outline_mm(self) -> np.ndarray:
        corners = np.asarray(self.cv_board.getChessboardCorners(), np.float32)
        return _outline(corners.reshape(self.squares_y - 1, self.squares_x - 1, 3))

    def find(self, gray: np.ndarray) -> View | None:
        corners, ids, _markers, _marker_ids = self._detector.detectBoard(gray)
        if ids is None or len(ids) < CHARUCO_MIN_CORNERS:
            return None
        columns = self.squares_x - 1
        flat = np.ravel(ids)
        if len(set(flat % columns)) < 2 or len(set(flat // columns)) < 2:
            return None
        # detectBoard's corners are one (N, 1, 2) array; the stubs type the argument as
        # matchImagePoints' other use, a list of marker corners.
        obj, img = self.cv_board.matchImagePoints(corners, ids)  # type: ignore[call-overload]
        return View(
            np.asarray(obj, np.float32).reshape(-1, 3), np.asarray(img, np.float32).reshape(-1, 2)
        )

    def image(self, *, px_per_mm: float, margin_mm: float) -> np.ndarray:
        """The board to print, uint8 gray, ``px_per_mm`` with a white margin of ``margin_mm``."""
        margin = round(margin_mm * px_per_mm)
        w = round(self.squares_x * self.square_mm * px_per_mm) + 2 * margin
        h = round(self.squares_y * self.square_mm * px_per_mm) + 2 * margin
        out: np.ndarray = self.cv_board.generateImage((w, h), marginSize=margin, borderBits=1)
        return out


def charuco_dictionaries() -> tuple[str, ...]:
    """The names of OpenCV's predefined ArUco dictionaries (``DICT_4X4_50`` ...)."""
    return tuple(
        n for n in dir(cv2.aruco) if n.startswith("DICT_") and n.upper() == n and "_SIZE" not in n
    )


def find_chessboard(gray: np.ndarray, board: Chessboard) -> np.ndarray | None:
    """The board's inner corners in ``gray`` (uint8 H x W), sub-pixel refined, as a
    (columns*rows, 2) float32 array of pixel coordinates; None when the whole board is not
    seen."""
    # No CALIB_CB_FAST_CHECK: on tilted boards under a strong barrel it rejects a third of the
    # views the full search finds, and it saves nothing on a textured scene without a board.
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, board.pattern_size, flags=flags)
    if not found:
        return None
    # The refinement window must not reach the neighbouring corner.
    grid = corners.reshape(board.rows, board.columns, 2)
    spacing = min(
        float(np.linalg.norm(np.diff(grid, axis=1), axis=2).min()),
        float(np.linalg.norm(np.diff(grid, axis=0), axis=2).min()),
    )
    half = int(np.clip(round(spacing * 0.4), 2, 11))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 0.001)
    refined = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), criteria)
    out: np.ndarray = refined.reshape(-1, 2).astype(np.float32)
    return out


@dataclass(frozen=True, slots=True)
class ViewPose:
    """Where a view puts the board in the image, in units independent of the image size.

    ``x``, ``y``: centre of the board's outline, 0..1 of the image width / height. ``size``:
    square root of the fraction of the image the outline covers. ``tilt_x``: relative length
    difference of the outline's right and left edges (> 0: the right edge is nearer, the board
    is turned to face left); ``tilt_y`` the same for bottom and top (> 0: bottom nearer).
    """

    x: float
    y: float
    size: float
    tilt_x: float
    tilt_y: float

    def distance(self, other: ViewPose) -> float:
        """L1 distance in (x, y, size, tilt_x, tilt_y), tilts counted twice: the foreshortening
        of tilted views is what pins the focal length down, and a tilt's outline changes
        less than a move's (a 30 degree turn at 0.7 m changes ``tilt_x`` by 0.14)."""
        return (
            abs(self.x - other.x)
            + abs(self.y - other.y)
            + abs(self.size - other.size)
            + 2.0 * abs(self.tilt_x - other.tilt_x)
            + 2.0 * abs(self.tilt_y - other.tilt_y)
        )

    @property
    def tilts(self) -> frozenset[str]:
        """Which way the board faces away from the camera, from ``TILTS``."""
        out = set()
        if self.tilt_x > TILT_MIN:
            out.add("left")
        elif self.tilt_x < -TILT_MIN:
            out.add("right")
        if self.tilt_y > TILT_MIN:
            out.add("up")
        elif self.tilt_y < -TILT_MIN:
            out.add("down")
        return frozenset(out)

    @property
    def size_bin(self) -> str:
        if self.size < SIZE_BINS[0]:
            return "small"
        return "medium" if self.size < SIZE_BINS[1] else "large"


def board_outline_px(view: View, board: Board) -> np.ndarray:
    """(4, 2) the image of the board's outline (``Board.outline_mm``): a corner found is where
    it was found; one not in view (a partial ChArUco view) where the homography fitted to the
    corners found puts it."""
    outline = board.outline_mm().astype(np.float32)
    quad = np.zeros((4, 2))
    missing = []
    for k, corner in enumerate(outline):
        hit = np.flatnonzero((view.board_mm == corner).all(axis=1))
        if len(hit):
            quad[k] = view.image_px[hit[0]]
        else:
            missing.append(k)
    if missing:
        h, _ = cv2.findHomography(view.board_mm[:, :2], view.image_px)
        if h is None:
            raise ValueError("the corners of the view fit no homography (all on one line?)")
        fitted = cv2.perspectiveTransform(outline[missing, :2].reshape(-1, 1, 2), h)
        quad[missing] = fitted.reshape(-1, 2)
    return quad


def describe_view(view: View, board: Board, *, width_px: int, height_px: int) -> ViewPose:
    """The ``ViewPose`` of a ``view`` of ``board``."""
    quad = board_outline_px(view, board)
    area = float(cv2.contourArea(quad.astype(np.float32)))
    centre = quad.mean(axis=0)
    edges = [(quad[k], quad[(k + 1) % 4]) for k in range(4)]

    def horizontal(e: tuple[np.ndarray, np.ndarray]) -> float:
        d = e[1] - e[0]
        return abs(d[0]) / (abs(d[0]) + abs(d[1]) + 1e-12)

    # Opposite edges pair up (0, 2) and (1, 3); the more horizontal pair is top/bottom. The
    # detected corner order may start at any corner, so edges are placed by where they are.
    pairs = [(edges[0], edges[2]), (edges[1], edges[3])]
    a_h = horizontal(edges[0]) + horizontal(edges[2])
    b_h = horizontal(edges[1]) + horizontal(edges[3])
    top_bottom, left_right = (pairs[0], pairs[1]) if a_h >= b_h else (pairs[1], pairs[0])

    def mid(e: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        return (e[0] + e[1]) / 2.0

    def length(e: tuple[np.ndarray, np.ndarray]) -> float:
        return float(np.linalg.norm(e[1] - e[0]))

    def relative(near: float, far: float) -> float:
        return (near - far) / max((near + far) / 2.0, 1e-12)

    top, bottom = sorted(top_bottom, key=lambda e: mid(e)[1])
    left, right = sorted(left_right, key=lambda e: mid(e)[0])
    return ViewPose(
        x=float(centre[0] / width_px),
        y=float(centre[1] / height_px),
        size=math.sqrt(area / (width_px * height_px)),
        tilt_x=relative(length(right), length(left)),
        tilt_y=relative(length(bottom), length(top)),
    )


@dataclass(slots=True)
class Coverage:
    """The views kept so far and what they cover: corners per image region, tilts, sizes.

    ``offer`` keeps a view only when it is at least ``min_novelty`` away (``ViewPose.distance``)
    from every view kept, so a board held still, or swept back over the same place, adds one
    view, not hundreds.
    """

    width_px: int
    height_px: int
    min_novelty: float = 0.2
    views: list[View] = field(default_factory=list)
    poses: list[ViewPose] = field(default_factory=list)
    corners_per_cell: np.ndarray = field(default_factory=lambda: np.zeros((GRID, GRID), int))

    def offer(self, view: View, board: Board) -> ViewPose | None:
        """Keep ``view`` if it adds coverage; the view's pose when kept, else None."""
        pose = describe_view(view, board, width_px=self.width_px, height_px=self.height_px)
        if any(pose.distance(p) < self.min_novelty for p in self.poses):
            return None
        self.views.append(view)
        self.poses.append(pose)
        corners = view.image_px
        col = np.clip((corners[:, 0] * GRID / self.width_px).astype(int), 0, GRID - 1)
        row = np.clip((corners[:, 1] * GRID / self.height_px).astype(int), 0, GRID - 1)
        np.add.at(self.corners_per_cell, (row, col), 1)
        return pose

    @property
    def cells_covered(self) -> int:
        return int((self.corners_per_cell > 0).sum())

    @property
    def tilts_seen(self) -> frozenset[str]:
        return frozenset().union(*(p.tilts for p in self.poses))

    @property
    def sizes_seen(self) -> frozenset[str]:
        return frozenset(p.size_bin for p in self.poses)

    def summary(self) -> str:
        """One line: views, regions covered, tilts and sizes seen."""
        tilts = " ".join(t if t in self.tilts_seen else "-" for t in TILTS)
        sizes = " ".join(s if s in self.sizes_seen else "-" for s in ("small", "medium", "large"))
        return (
            f"{len(self.views)} views; regions {self.cells_covered}/{GRID * GRID}; "
            f"tilts {tilts}; sizes {sizes}"
        )

    def grid_lines(self) -> list[str]:
        """The corner counts per image region as GRID text rows (top row first)."""
        return ["  ".join(f"{n:5d}" for n in row) for row in self.corners_per_cell]

    def gaps(self) -> list[str]:
        """What is still missing, in words a user can act on."""
        out = []
        names = {0: "top", 1: "middle", 2: "bottom"}, {0: "left", 1: "centre", 2: "right"}
        empty = [
            f"{names[0][r]}-{names[1][c]}"
            for r in range(GRID)
            for c in range(GRID)
            if self.corners_per_cell[r, c] == 0
        ]
        if empty:
            out.append("no corners yet in the " + ", ".join(empty) + " of the image")
        missing_tilts = [t for t in TILTS if t not in self.tilts_seen]
        if missing_tilts:
            out.append("no view tilted " + ", ".join(missing_tilts))
        return out


@dataclass(frozen=True, slots=True)
class Calibration:
    """A solved camera at ``width_px`` x ``height_px``.

    ``distortion`` in OpenCV's order (k1, k2, p1, p2[, k3[, k4, k5, k6]]); ``rms_px`` the RMS
    reprojection error over every corner, ``view_errors_px`` each view's own RMS.
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: tuple[float, ...]
    rms_px: float
    view_errors_px: tuple[float, ...]

    def camera_matrix(self) -> np.ndarray:
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )


MODEL_FLAGS = {4: cv2.CALIB_FIX_K3, 5: 0, 8: cv2.CALIB_RATIONAL_MODEL}
"""calibrateCamera flags for 4 (k3 fixed at 0), 5 and 8 (rational model) coefficients."""


def calibrate(
    views: Sequence[View],
    *,
    width_px: int,
    height_px: int,
    coefficients: int = 5,
) -> Calibration:
    """``cv2.calibrateCameraExtended`` on ``views``.

    Raises
    ------
    ValueError
        Fewer than 3 views (the solve is underdetermined), or ``coefficients`` not 4, 5 or 8.
    """
    if coefficients not in MODEL_FLAGS:
        raise ValueError(f"coefficients must be 4, 5 or 8, got {coefficients}")
    if len(views) < 3:
        raise ValueError(f"calibration needs at least 3 views, got {len(views)}")
    object_points = [v.board_mm.reshape(-1, 1, 3).astype(np.float32) for v in views]
    image_points = [v.image_px.reshape(-1, 1, 2).astype(np.float32) for v in views]
    rms, k, dist, _r, _t, _si, _se, per_view = cv2.calibrateCameraExtended(
        object_points,
        image_points,
        (width_px, height_px),
        np.eye(3),  # ignored without CALIB_USE_INTRINSIC_GUESS
        np.zeros(max(coefficients, 5)),
        flags=MODEL_FLAGS[coefficients],
    )
    d = tuple(float(c) for c in np.ravel(dist)[:coefficients])
    return Calibration(
        width_px=width_px,
        height_px=height_px,
        fx_px=float(k[0, 0]),
        fy_px=float(k[1, 1]),
        cx_px=float(k[0, 2]),
        cy_px=float(k[1, 2]),
        distortion=d,
        rms_px=float(rms),
        view_errors_px=tuple(float(e) for e in np.ravel(per_view)),
    )


OUTLIER_FACTOR = 3.0
"""A view is an outlier above this many times the median per-view error..."""
OUTLIER_FLOOR_PX = 0.5
"""...and above this error (a good calibration's views all sit well under it)."""


def calibrate_dropping_outliers(
    views: Sequence[View],
    *,
    width_px: int,
    height_px: int,
    coefficients: int = 5,
    rounds: int = 2,
) -> tuple[Calibration, list[int]]:
    """``calibrate``, then again without the views whose own error marks them as outliers
    (a misread board, motion blur), up to ``rounds`` times; the result and the indices of the
    views it used. A misread view pulls the whole solution (one misordered board moved the
    principal point by 4 px in a test), so it is dropped rather than averaged in."""
    used = list(range(len(views)))
    cal = calibrate(views, width_px=width_px, height_px=height_px, coefficients=coefficients)
    for _ in range(rounds):
        limit = max(OUTLIER_FACTOR * float(np.median(cal.view_errors_px)), OUTLIER_FLOOR_PX)
        keep = [i for i, e in zip(used, cal.view_errors_px, strict=True) if e <= limit]
        if len(keep) == len(used) or len(keep) < 3:
            break
        used = keep
        cal = calibrate(
            [views[i] for i in used],
            width_px=width_px,
            height_px=height_px,
            coefficients=coefficients,
        )
    return cal, used
