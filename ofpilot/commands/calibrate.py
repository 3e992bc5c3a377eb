"""``ofpilot calibrate``: chessboard or ChArUco calibration of the camera, written into the
config file."""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ofpilot.camera.calibration import Board, Calibration, CharucoBoard, Coverage

DEFAULT_BOARD = {"chessboard": "9x6", "charuco": "7x5"}
DEFAULT_SQUARE_MM = {"chessboard": 25.0, "charuco": 30.0}
MARKER_FRACTION = 0.75
"""A ChArUco marker's side by default, as a fraction of the square's (the board
``--write-board`` draws)."""
DEFAULT_DICTIONARY = "DICT_4X4_50"
BOARD_PX_PER_MM = 10.0
EXIT_REFUSED = 2


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "calibrate",
        help="calibrate the camera on a chessboard or ChArUco board, write it into the config",
        description="Find a printed chessboard or ChArUco board in a live camera or a video, "
        "keep the views "
        "that add coverage (image regions, tilts, sizes), solve the camera matrix and the lens "
        "distortion with OpenCV, print the reprojection error, and write fx_px, fy_px, cx_px, "
        "cy_px, the calibration size and the distortion into the [camera] section of --config "
        "(the rest of the file is kept). Refuses (exit 2) when too few views were kept or the "
        "error is too large. Without --config the [camera] lines are only printed. A ChArUco "
        "board (--pattern charuco) is read even when part of it is out of the image, so views "
        "can reach the image corners; --write-board draws one to print.",
    )
    p.add_argument(
        "--source",
        help="camera index ('0'), device path or video file "
        "(default: camera.source of --config, else '0')",
    )
    p.add_argument("--config", type=Path, help="TOML config file to write the calibration into")
    p.add_argument(
        "--pattern",
        choices=("chessboard", "charuco"),
        default="chessboard",
        help="the board: a plain chessboard (all of it must be in view) or a ChArUco board "
        "(markers in the white squares; partial views count) (default chessboard)",
    )
    p.add_argument(
        "--board",
        help="COLSxROWS: a chessboard's inner corners (default 9x6: a 10x7-square board), a "
        "ChArUco board's squares (default 7x5)",
    )
    p.add_argument(
        "--square-mm",
        type=float,
        help="square side, mm, as measured on the print (default 25 chessboard, 30 ChArUco)",
    )
    p.add_argument(
        "--marker-mm",
        type=float,
        help=f"ChArUco marker side, mm, as measured (default {MARKER_FRACTION} x --square-mm)",
    )
    p.add_argument(
        "--dictionary",
        default=DEFAULT_DICTIONARY,
        help=f"ChArUco markers' ArUco dictionary, OpenCV's name (default {DEFAULT_DICTIONARY})",
    )
    p.add_argument(
        "--legacy",
        action="store_true",
        help="a ChArUco board drawn by OpenCV before 4.6 (its pattern differs for an even "
        "number of rows)",
    )
    p.add_argument(
        "--write-board",
        type=Path,
        metavar="PNG",
        help="write the ChArUco board (--board, --square-mm, --marker-mm, --dictionary) as an "
        f"image of {BOARD_PX_PER_MM:g} px/mm to print, and exit",
    )
    p.add_argument(
        "--coefficients",
        type=int,
        choices=(4, 5, 8),
        default=5,
        help="distortion model: 4 (k1 k2 p1 p2), 5 (+k3), 8 (rational) (default 5)",
    )
    p.add_argument(
        "--width", type=int, help="capture width asked of a live camera (default: camera.width_px)"
    )
    p.add_argument(
        "--height",
        type=int,
        help="capture height asked of a live camera (default: camera.height_px)",
    )
    p.add_argument(
        "--min-views", type=int, default=10, help="refuse with fewer kept views (default 10)"
    )
    p.add_argument(
        "--max-views", type=int, default=40, help="stop once this many views are kept (default 40)"
    )
    p.add_argument(
        "--max-rms",
        type=float,
        default=1.0,
        help="refuse above this RMS reprojection error, px (default 1.0)",
    )
    p.add_argument(
        "--max-frames",
        type=int,
        help="stop after this many frames (default: the end of a video; Ctrl-C for a camera)",
    )
    p.add_argument(
        "--novelty",
        type=float,
        default=0.2,
        help="how different a view must be from every kept one to be kept (default 0.2)",
    )
    p.set_defaults(func=run)


def parse_board(
    text: str | None,
    square_mm: float | None,
    *,
    pattern: str = "chessboard",
    marker_mm: float | None = None,
    dictionary: str = DEFAULT_DICTIONARY,
    legacy: bool = False,
) -> Board:
    """The board the options describe; ``ValueError`` naming the option that is wrong."""
    from ofpilot.camera.calibration import CharucoBoard, Chessboard

    text = DEFAULT_BOARD[pattern] if text is None else text
    square = DEFAULT_SQUARE_MM[pattern] if square_mm is None else square_mm
    counted = "inner corners" if pattern == "chessboard" else "squares"
    try:
        cols, rows = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ValueError(
            f"--board must be COLSxROWS {counted}, e.g. {DEFAULT_BOARD[pattern]}, got {text!r}"
        ) from None
    if pattern == "chessboard":
        return Chessboard(cols, rows, square)
    marker = MARKER_FRACTION * square if marker_mm is None else marker_mm
    return CharucoBoard(cols, rows, square, marker, dictionary.upper(), legacy)


def write_board(path: Path, board: CharucoBoard) -> None:
    import cv2

    image = board.image(px_per_mm=BOARD_PX_PER_MM, margin_mm=board.square_mm / 2)
    if not cv2.imwrite(str(path), image):
        raise ValueError(f"could not write {path} (an image name: .png)")


def _refuse(message: str) -> int:
    print(f"ofpilot calibrate: {message}", file=sys.stderr)
    return EXIT_REFUSED


def collect_views(
    source: str,
    board: Board,
    *,
    width_px: int,
    height_px: int,
    max_views: int,
    max_frames: int | None,
    novelty: float,
) -> tuple[Coverage | None, int, int, list[int]]:
    """Read frames, keep the views that add coverage; (coverage, frames read, frames with the
    board, frame index of each kept view). Coverage is None when no frame was read."""
    import cv2

    from ofpilot.camera.calibration import Coverage
    from ofpilot.camera.capture import open_capture

    cap = open_capture(source, width_px, height_px, 30.0)
    coverage: Coverage | None = None
    frames = found = 0
    kept_at: list[int] = []
    try:
        while max_frames is None or frames < max_frames:
            ok, image = cap.read()
            if not ok:
                break
            frames += 1
            gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            h, w = gray.shape
            if coverage is None:
                coverage = Coverage(w, h, min_novelty=novelty)
                print(f"frames of {w}x{h} from {source}; looking for a {board.name}")
            elif (w, h) != (coverage.width_px, coverage.height_px):
                raise ValueError(
                    f"frame {frames} is {w}x{h}, earlier frames were "
                    f"{coverage.width_px}x{coverage.height_px}"
                )
            view = board.find(gray)
            if view is None:
                continue
            found += 1
            pose = coverage.offer(view, board)
            if pose is None:
                continue
            kept_at.append(frames - 1)
            tilts = "+".join(sorted(pose.tilts)) or "facing"
            print(
                f"view {len(coverage.views):2d} kept (frame {frames - 1}): centre "
                f"({pose.x:.2f}, {pose.y:.2f}), {pose.size_bin}, {tilts} | {coverage.summary()}",
                flush=True,
            )
            if len(coverage.views) >= max_views:
                print(f"{max_views} views kept: enough")
                break
    except KeyboardInterrupt:
        print("stopped: calibrating on the views kept so far")
    finally:
        cap.release()
    return coverage, frames, found, kept_at


def print_result(cal: Calibration, kept_at: list[int]) -> None:
    errs = cal.view_errors_px
    print(f"RMS reprojection error {cal.rms_px:.3f} px over {len(errs)} views")
    median = statistics.median(errs)
    outliers = [e > 2 * median and e > 0.3 for e in errs]
    print("per-view RMS, px (frame: error; ! more than twice the median):")
    cells = [
        f"{frame:>6}: {e:.3f}{'!' if bad else ' '}"
        for frame, e, bad in zip(kept_at, errs, outliers, strict=True)
    ]
    for i in range(0, len(cells), 6):
        print(" ".join(cells[i : i + 6]))
    print(
        f"at {cal.width_px}x{cal.height_px}: fx {cal.fx_px:.2f} fy {cal.fy_px:.2f} "
        f"cx {cal.cx_px:.2f} cy {cal.cy_px:.2f} px; distortion (k1 k2 p1 p2 ...) "
        + " ".join(f"{c:.5g}" for c in cal.distortion)
    )


def camera_entries(cal: Calibration) -> dict[str, Any]:
    """The ``[camera]`` keys a calibration sets, rounded to what the solve can tell."""
    return {
        "fx_px": round(cal.fx_px, 3),
        "fy_px": round(cal.fy_px, 3),
        "cx_px": round(cal.cx_px, 3),
        "cy_px": round(cal.cy_px, 3),
        "calibration_width_px": cal.width_px,
        "calibration_height_px": cal.height_px,
        "distortion": [float(f"{c:.6g}") for c in cal.distortion],
    }


def write_calibration(path: Path, entries: dict[str, Any], *, note: str) -> None:
    """Set ``entries`` in the ``[camera]`` table of the TOML file ``path`` (created when
    missing), keeping every other line and comment; the file is replaced only if the result is
    a valid configuration. Raises ``ConfigError`` (nothing written) otherwise."""
    import tomlkit
    from pydantic import ValidationError

    from ofpilot.config import OfpilotConfig, format_validation_error
    from ofpilot.errors import ConfigError

    text = path.read_text(encoding="utf-8") if path.exists() else ""
    try:
        doc = tomlkit.parse(text)
    except tomlkit.exceptions.ParseError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    camera = doc.get("camera")
    if camera is None:
        camera = tomlkit.table()
        doc["camera"] = camera
    for key, value in entries.items():
        camera[key] = value
    camera["fx_px"].comment(note)
    try:
        OfpilotConfig.model_validate(doc.unwrap())
    except ValidationError as e:
        raise ConfigError(
            f"{path}: calibration not written, the file would not be valid with it:\n"
            + format_validation_error(e, origin=str(path))
        ) from None
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(tomlkit.dumps(doc))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run(args: argparse.Namespace) -> int:
    from ofpilot.camera.calibration import CharucoBoard, calibrate_dropping_outliers
    from ofpilot.camera.capture import CameraError
    from ofpilot.camera.config import CameraConfig
    from ofpilot.config import load_config

    try:
        board = parse_board(
            args.board,
            args.square_mm,
            pattern=args.pattern,
            marker_mm=args.marker_mm,
            dictionary=args.dictionary,
            legacy=args.legacy,
        )
    except ValueError as e:
        return _refuse(str(e))
    if args.write_board is not None:
        if not isinstance(board, CharucoBoard):
            return _refuse("--write-board draws a ChArUco board: add --pattern charuco")
        try:
            write_board(args.write_board, board)
        except ValueError as e:
            return _refuse(str(e))
        print(
            f"wrote {board.name} to {args.write_board}: print it at 100 % scale on stiff card, "
            f"then measure a square (--square-mm {board.square_mm:g}) and a marker "
            f"(--marker-mm {board.marker_mm:g}) and pass what you measure"
        )
        return 0
    camera = (
        load_config(args.config, use_environment=False).camera
        if args.config is not None and args.config.exists()
        else CameraConfig()
    )
    source = args.source if args.source is not None else camera.source
    if source.startswith("sim:"):
        return _refuse(f"{source!r} is a rendered camera: nothing to calibrate (give --source)")
    try:
        coverage, frames, found, kept_at = collect_views(
            source,
            board,
            width_px=args.width or camera.width_px,
            height_px=args.height or camera.height_px,
            max_views=args.max_views,
            max_frames=args.max_frames,
            novelty=args.novelty,
        )
    except (CameraError, ValueError) as e:
        return _refuse(str(e))
    if coverage is None:
        return _refuse(f"no frames could be read from {source!r}")
    if found == 0:
        hint = (
            "--board counts squares; check --dictionary and --marker-mm (a board drawn by "
            "OpenCV before 4.6 with an even number of rows needs --legacy); at least "
            "a few markers must be in view, sharp and evenly lit"
            if isinstance(board, CharucoBoard)
            else "--board counts inner corners (a board of 10x7 squares is 9x6); the whole "
            "board, with its white margin, must be in view, sharp and evenly lit"
        )
        return _refuse(
            f"no {board.name} found in {frames} frames of {source!r}. {hint}. Nothing written."
        )
    print(f"board found in {found} of {frames} frames; kept {coverage.summary()}")
    print("board corners per image region (top row first):")
    for line in coverage.grid_lines():
        print(f"  {line}")
    kept = len(coverage.views)
    if kept < args.min_views:
        gaps = "; ".join(coverage.gaps())
        return _refuse(
            f"only {kept} distinct view{'' if kept == 1 else 's'} of the board kept (it was "
            f"found in {found} of {frames} frames), need at least {args.min_views}: move the "
            "board across the whole image, nearer and farther, and tilt it left, right, up and down"
            + (f" ({gaps})" if gaps else "")
            + ". Nothing written."
        )
    cal, used = calibrate_dropping_outliers(
        coverage.views,
        width_px=coverage.width_px,
        height_px=coverage.height_px,
        coefficients=args.coefficients,
    )
    dropped = [kept_at[i] for i in range(kept) if i not in used]
    if dropped:
        views = "view" if len(dropped) == 1 else "views"
        frames_text = ", ".join(map(str, dropped))
        print(
            f"dropped {len(dropped)} {views} far worse than the rest (a misread board or motion "
            f"blur), frames {frames_text}; solved again on {len(used)}"
        )
    print_result(cal, [kept_at[i] for i in used])
    if cal.rms_px > args.max_rms:
        return _refuse(
            f"RMS reprojection error {cal.rms_px:.3f} px is above --max-rms {args.max_rms}: "
            "not written. Usual causes: a board that is not flat, a wrong --board, motion blur "
            "(hold the board still), or autofocus changing the lens during the capture."
        )
    for gap in coverage.gaps():
        print(f"warning: {gap}: the distortion there is extrapolated")
    entries = camera_entries(cal)
    lines = [f"{k} = {v}" for k, v in entries.items()]
    if args.config is None:
        print("not written (no --config); the [camera] lines:")
        print("[camera]\n" + "\n".join(lines))
        return 0
    stamp = datetime.date.today().isoformat()
    note = (
        f"ofpilot calibrate {stamp}: RMS {cal.rms_px:.3f} px, {len(used)} views of a "
        f"{board.name} at {cal.width_px}x{cal.height_px}"
    )
    write_calibration(args.config, entries, note=note)
    print(f"wrote into [camera] of {args.config}:")
    for line in lines:
        print(f"  {line}")
    if (camera.width_px, camera.height_px) != (cal.width_px, cal.height_px):
        print(
            f"the flight capture size {camera.width_px}x{camera.height_px} differs: the matrix "
            "is scaled to it (same sensor area assumed)"
        )
    return 0
