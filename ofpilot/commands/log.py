"""``ofpilot log info|timing|truth|plot|export|replay FILE``: review a recorded flight."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ofpilot.errors import OfpilotError


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "log",
        help="review an MCAP flight log: info, plot, export, replay",
        description="Review an MCAP flight log written by ofpilot. A file whose writer was "
        "killed has no footer: pass --recover to read it up to its last complete chunk.",
    )
    log_sub = p.add_subparsers(dest="log_command", metavar="ACTION", required=True)

    def add(name: str, help_: str, description: str) -> argparse.ArgumentParser:
        q: argparse.ArgumentParser = log_sub.add_parser(name, help=help_, description=description)
        q.add_argument("file", type=Path, help="the .mcap log")
        q.add_argument(
            "--recover",
            action="store_true",
            help="read a truncated log (writer killed) up to its last complete chunk",
        )
        return q

    q = add(
        "info",
        "duration, channels, counts, rates, faults, config digest",
        "Print what the log holds: duration, every channel with its count, rate and size, "
        "guidance decisions, events and faults, and a digest of the recorded configuration.",
    )
    q.set_defaults(func=run_info)

    q = add(
        "timing",
        "how late each input was where the daemon used it (ms percentiles)",
        "From a daemon log: telemetry rate and age, exposure to flow sample, the age of the "
        "samples each guidance tick used, tick to first setpoint, setpoint-stream jitter, and "
        "the attitude's time against each frame's exposure (p50 / p99 / max, ms).",
    )
    q.set_defaults(func=run_timing)

    q = add(
        "truth",
        "the reported pose against the simulator's ground truth (offset, frame jitter)",
        'From a daemon log with the ground truth in it (camera.sim_pose = "truth"): the '
        "reported position minus the truth (mean, SD, largest; and the yaw), and the frame "
        "jitter a camera rendered from the estimate would see: the error of each frame-to-"
        "frame position increment against the truth's (rms, p99).",
    )
    q.add_argument(
        "--fps", type=float, default=8.0, help="frame rate of the jitter figure, Hz (default 8)"
    )
    q.add_argument("--from-engage", action="store_true", help="only from the operator's engage on")
    q.set_defaults(func=run_truth)

    q = add(
        "plot",
        "PNG figures: trajectory, EOF, weights, flow differences, yaw rate, altitude",
        "Write PNG figures: the trajectory from above and along the path flown (with the "
        "world's obstacles when the log came from a rendered world, and every mission's "
        "waypoints in the local frame), and against time from the log's start η_sum with the "
        "sigmoid thresholds, σ_rl/σ_eta/σ_wp, M_left−M_right and M_down−M_up, commanded vs "
        "measured yaw rate, and altitude, with holds shaded by reason and engages, takeovers "
        "and faults marked.",
    )
    q.add_argument("--out", type=Path, default=None, help="output directory (default: beside FILE)")
    q.set_defaults(func=run_plot)

    q = add(
        "export",
        "CSV of the scalar channels",
        "Write one CSV per scalar channel (flow samples, guidance ticks with every term, "
        "vehicle state, setpoints, events) into a directory.",
    )
    q.add_argument(
        "--out", type=Path, default=None, help="output directory (default: FILE without .mcap)"
    )
    q.set_defaults(func=run_export)

    q = add(
        "replay",
        "re-run recorded frames and telemetry through flow and guidance",
        "Run the recorded prepared frames and telemetry through the same flow and guidance "
        "code. With the recorded configuration every flow sample and guidance output must be "
        "identical (exit 1 if not); with --config NEW.toml (its keys laid over the recorded "
        "configuration) it reports what would have changed on the recorded trajectory (open "
        "loop: the vehicle does not fly differently).",
    )
    q.add_argument(
        "--config",
        type=Path,
        default=None,
        help="TOML whose keys override the recorded configuration, e.g. [guidance] k_p_eta = 1",
    )
    q.add_argument(
        "--max-differences",
        type=int,
        default=10,
        help="differences to list per channel (default 10)",
    )
    q.set_defaults(func=run_replay)


def _fail(e: Exception) -> int:
    print(f"ofpilot log: {e}", file=sys.stderr)
    return 1


def run_info(args: argparse.Namespace) -> int:
    from ofpilot.record.reader import LogReader
    from ofpilot.record.summary import summarize

    try:
        print(summarize(LogReader(args.file, recover=args.recover)).format())
    except OfpilotError as e:
        return _fail(e)
    return 0


def run_plot(args: argparse.Namespace) -> int:
    from ofpilot.record.plot import plot_log
    from ofpilot.record.reader import LogReader

    try:
        reader = LogReader(args.file, recover=args.recover)
        paths, notes = plot_log(reader, args.out or args.file.parent)
    except OfpilotError as e:
        return _fail(e)
    for n in notes:
        print(f"note: {n}", file=sys.stderr)
    for p in paths:
        print(p)
    return 0 if paths else 1


def run_export(args: argparse.Namespace) -> int:
    from ofpilot.record.export import export_csv
    from ofpilot.record.reader import LogReader

    out = args.out or args.file.with_suffix("")
    try:
        counts = export_csv(LogReader(args.file, recover=args.recover), out)
    except OfpilotError as e:
        return _fail(e)
    for name, n in counts.items():
        print(f"{out / name}: {n} rows")
    return 0 if counts else 1


def run_replay(args: argparse.Namespace) -> int:
    from ofpilot.config import read_toml
    from ofpilot.errors import ConfigError
    from ofpilot.record.reader import LogReader
    from ofpilot.record.replay import replay_log

    overrides = read_toml(args.config) if args.config is not None else None
    try:
        report = replay_log(
            LogReader(args.file, recover=args.recover),
            overrides=overrides,
            max_differences=args.max_differences,
        )
    except ConfigError:
        raise  # exit 2 naming the field (cli.main)
    except OfpilotError as e:
        return _fail(e)
    if overrides is None:
        print("with the recorded configuration:")
    else:
        print(f"with the recorded configuration and {args.config} over it:")
    print(report.summary())
    if overrides is None and not report.identical:
        return 1
    return 0


def run_truth(args: argparse.Namespace) -> int:
    from ofpilot.record.pose_error import format_pose_errors, log_pose_errors
    from ofpilot.record.reader import LogReader

    if not args.fps > 0:
        print("ofpilot log truth: --fps must be positive", file=sys.stderr)
        return 2
    try:
        p = log_pose_errors(
            LogReader(args.file, recover=args.recover),
            fps_hz=args.fps,
            from_engage=args.from_engage,
        )
    except (OfpilotError, OSError) as e:
        print(f"ofpilot log truth: {e}", file=sys.stderr)
        return 2
    if p["truth_samples"] == 0:
        print(f"ofpilot log truth: {args.file}: no /vehicle/truth in this log", file=sys.stderr)
        return 1
    print(format_pose_errors(p))
    return 0


def run_timing(args: argparse.Namespace) -> int:
    from ofpilot.record.reader import LogReader
    from ofpilot.record.timing import format_timing, log_timing

    try:
        print(format_timing(log_timing(LogReader(args.file, recover=args.recover))))
    except (OfpilotError, OSError) as e:
        print(f"ofpilot log timing: {e}", file=sys.stderr)
        return 2
    return 0
