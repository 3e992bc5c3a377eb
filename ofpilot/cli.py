"""The ``ofpilot`` command line."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Collection, Sequence

from ofpilot import __version__
from ofpilot.cpu import prefer_512_bit_vectors
from ofpilot.errors import ConfigError

# Each module under ofpilot.commands adds its subcommand(s) with register(subparsers). Only the
# module of the command being run is imported: several pull in numba, pymavlink and the
# simulator, which cost seconds; the others are listed with their one-line help alone.
COMMANDS: dict[str, tuple[str, str]] = {
    "config": ("config", "validate a config file and print the resolved configuration"),
    "calibrate": (
        "calibrate",
        "calibrate the camera on a chessboard or ChArUco board, write it into the config",
    ),
    "bench": ("bench", "run a benchmark and print its figures"),
    "log": ("log", "review an MCAP flight log: info, plot, export, replay"),
    "sim": ("sim", "fly in the built-in simulator (textured worlds, the real flow and guidance)"),
    "sitl": (
        "sitl",
        "real flights: the daemon against the fake autopilot, PX4 SIH or ArduCopter SITL",
    ),
    "run": ("run", "run the daemon: camera -> flow -> guidance -> autopilot, logged to MCAP"),
    "fake-autopilot": (
        "fake_autopilot",
        "run a fake PX4 / ArduCopter autopilot on the SITL ports",
    ),
}
"""command name -> (module under ofpilot.commands, the help its parser registers)."""


def build_parser(commands: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The command line; the subcommands in ``commands`` (all when None) with their full
    parsers, the others only named with their help."""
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
    for name, (module, help_) in COMMANDS.items():
        if commands is None or name in commands:
            importlib.import_module(f"ofpilot.commands.{module}").register(sub)
        else:
            sub.add_parser(name, help=help_, add_help=False)
    return parser


def command_in(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` names: its first word that is one (a ``--log-level`` value is
    not), or None."""
    previous = ""
    for word in argv:
        if word in COMMANDS and previous != "--log-level":
            return word
        previous = word
    return None


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    command = command_in(args_list)
    if command != "run":
        # Before a command's modules create the first numba kernel. The daemon's own process
        # runs none unless its camera is the simulator's (``load_checked_config`` chooses then,
        # and the flow worker in its own process): llvmlite alone is ~100 MB resident.
        prefer_512_bit_vectors()
    parser = build_parser(() if command is None else (command,))
    args = parser.parse_args(args_list)
    from ofpilot.logs import configure_logging

    configure_logging(level=args.log_level, json=args.log_json)
    try:
        rc: int = args.func(args)
    except ConfigError as e:
        # One problem: one line; several: one line each under the heading.
        sep = "\n" if "\n" in str(e) else " "
        print(f"ofpilot: invalid configuration:{sep}{e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return rc


if __name__ == "__main__":
    sys.exit(main())
