"""The ``ofpilot`` command line."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ofpilot import __version__
from ofpilot.errors import ConfigError
from ofpilot.logs import configure_logging

# Each module under ofpilot.commands adds its subcommand(s) with register(subparsers).
COMMAND_MODULES: tuple[str, ...] = (
    "config",
    "calibrate",
    "bench",
    "log",
    "sim",
    "sitl",
    "run",
    "fake_autopilot",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ofpilot",
        description="Optical-flow obstacle avoidance for small multirotors: Horn-Schunck flow, "
        "the hybrid balance / expansion-of-flow / waypoint guidance, PX4 OFFBOARD and "
        "ArduPilot GUIDED over MAVLink, everything logged to MCAP.",
    )
    parser.add_argument("--version", action="version", version=f"ofpilot {__version__}")
    parser.add_argument(
        "--log-level",
        default="info",
        choices=["debug", "info", "warning", "error"],
        help="log verbosity (default: info)",
    )
    parser.add_argument("--log-json", action="store_true", help="log as JSON lines")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"ofpilot.commands.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(level=args.log_level, json=args.log_json)
    try:
        rc: int = args.func(args)
    except ConfigError as e:
        print(f"ofpilot: invalid configuration:\n{e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return rc


if __name__ == "__main__":
    sys.exit(main())
