"""``ofpilot fake-autopilot``: a MAVLink autopilot on real sockets that behaves like PX4 SITL
(or ArduCopter SITL), flying the shared vehicle model -- for PX4 by default its PX4-like
response with hover noise, as recorded on a real PX4 v1.16 SIH. Faults are typed on stdin."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import os
import signal
import stat
import sys
from typing import Any

import structlog

from ofpilot.fakeap.autopilot import FakeAutopilot, FakeAutopilotConfig
from ofpilot.fakeap.start import start_pose, world_choices
from ofpilot.sim.vehicle import PX4_SIH_NOISE, PX4_SIH_VEHICLE, HoverNoiseParams, VehicleParams
from ofpilot.sim.world import WorldError, load_world

log = structlog.get_logger("ofpilot.fake_autopilot")

FAULT_HELP = """faults (one per line on stdin):
  drop SECONDS          nothing in or out for SECONDS (radio dropout)
  stall SECONDS         stop ATTITUDE/LOCAL_POSITION_NED/ODOMETRY, heartbeats go on
  nan SECONDS           report NaN position and attitude
  reject MODE [TIMES]   deny the next TIMES switches into MODE (default 1)
  garbage [BYTES]       send BYTES random bytes plus malformed frames (default 100000)
  mode MODE             switch mode as the operator's RC switch would
"""


def _hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected HOST:PORT") from None
    if not sep or not 0 <= p < 65536:
        raise argparse.ArgumentTypeError(f"{text!r}: expected HOST:PORT")
    return host or "127.0.0.1", p


def _start(text: str) -> tuple[float, float, float]:
    try:
        north, east, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NORTH,EAST,YAW") from None
    if not all(math.isfinite(v) for v in (north, east, yaw)):
        raise argparse.ArgumentTypeError(f"{text!r}: values must be finite")
    return north, east, yaw


def _hostport_arg(p: argparse.ArgumentParser, flag: str, port: int, what: str) -> None:
    p.add_argument(
        flag, type=_hostport, default=("127.0.0.1", port), help=f"{what} (default 127.0.0.1:{port})"
    )


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "fake-autopilot",
        help="run a fake PX4 / ArduCopter autopilot on the SITL ports",
        description="A MAVLink endpoint that behaves like PX4 SITL (default: listens on UDP "
        "14580, sends to 14540; ground station 18570 -> 14550) or, with --ardupilot, like "
        "ArduCopter SITL (TCP 5760). Tools that connect to those SITLs connect to it unchanged.",
        epilog=FAULT_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--ardupilot", action="store_true", help="behave like ArduCopter SITL")
    for flag, port, what in (
        ("--listen", 14580, "PX4 offboard link: local UDP HOST:PORT"),
        ("--remote", 14540, "PX4 offboard link: send to HOST:PORT"),
        ("--gcs-listen", 18570, "PX4 ground-station link: local UDP HOST:PORT"),
        ("--gcs-remote", 14550, "PX4 ground-station link: send to HOST:PORT"),
    ):
        _hostport_arg(p, flag, port, what)
    p.add_argument("--no-gcs", action="store_true", help="PX4: no ground-station link")
    p.add_argument(
        "--gcs-mode",
        choices=["normal", "minimal"],
        default="normal",
        help="PX4: what the ground-station link streams unasked, as PX4's MAVLink mode of "
        "that name (default normal, as SITL's 18570 link; minimal: `mavlink start -m minimal`)",
    )
    _hostport_arg(p, "--tcp", 5760, "ArduCopter: TCP HOST:PORT to serve")
    p.add_argument(
        "--world",
        default="none",
        help=f"start pose drawn from this world's start distribution ({', '.join(world_choices())}"
        " or a world file; default: none = the origin)",
    )
    p.add_argument(
        "--start",
        type=_start,
        default=None,
        metavar="NORTH,EAST,YAW",
        help="start at this pose instead (metres north and east of the origin, yaw in "
        "radians); overrides --world's draw",
    )
    p.add_argument(
        "--judge",
        action="store_true",
        help="judge collisions against --world: a contact is logged and sent as a STATUSTEXT",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the start pose and z drift (default 0)"
    )
    p.add_argument(
        "--yaw-deg", type=float, default=0.0, help="start yaw, degrees from north (default 0)"
    )
    p.add_argument(
        "--vehicle",
        choices=["default", "px4-sih", "kinematic"],
        default="default",
        help="vehicle model: px4-sih (PX4 v1.16's cascade as recorded on SIH: lag, overshoot, "
        "tilt, with hover wander and attitude jitter), kinematic (the simulator's default "
        "first-order model, no noise); default: px4-sih for PX4, kinematic for ArduCopter",
    )
    p.add_argument(
        "--no-hover-noise",
        action="store_true",
        help="no hold wander and no attitude jitter (a clean vehicle response)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=math.inf,
        help="exit after this many seconds (default: run until SIGTERM/SIGINT)",
    )
    p.set_defaults(func=run)


def build_config(args: argparse.Namespace) -> FakeAutopilotConfig:
    if args.start is not None:
        north, east, yaw = args.start
    else:
        north, east, yaw = start_pose(
            world=args.world, seed=args.seed, yaw_rad=math.radians(args.yaw_deg)
        )
    choice = args.vehicle
    vehicle: VehicleParams | None = {
        "default": None,  # the personality's own
        "px4-sih": PX4_SIH_VEHICLE,
        "kinematic": VehicleParams(),
    }[choice]
    noise: HoverNoiseParams | None = None  # the personality's own
    if args.no_hover_noise:
        noise = HoverNoiseParams()  # all zero
    elif choice == "px4-sih":
        noise = PX4_SIH_NOISE
    return FakeAutopilotConfig(
        personality="ardupilot" if args.ardupilot else "px4",
        offboard_local=args.listen,
        offboard_remote=args.remote,
        gcs_local=None if args.no_gcs else args.gcs_listen,
        gcs_remote=args.gcs_remote,
        gcs_mode=args.gcs_mode,
        tcp_local=args.tcp,
        start_north_m=north,
        start_east_m=east,
        start_yaw_rad=yaw,
        seed=args.seed,
        vehicle=vehicle,
        hover_noise=noise,
        judge_world=_judged_world(args),
    )


def _judged_world(args: argparse.Namespace) -> str | None:
    if not args.judge:
        return None
    if args.world == "none":
        raise ValueError("--judge needs --world: the world to judge collisions against")
    try:
        load_world(args.world)
    except WorldError as e:
        raise ValueError(f"--world {args.world!r}: {e}") from None
    return str(args.world)


def apply_fault(ap: FakeAutopilot, line: str) -> str:
    """Apply one stdin fault command; returns what was done (``ValueError`` if malformed)."""
    words = line.split()
    if not words:
        return ""
    cmd, rest = words[0].lower(), words[1:]
    try:
        if cmd == "drop":
            ap.drop_link(float(rest[0]))
        elif cmd == "stall":
            ap.stall_telemetry(float(rest[0]))
        elif cmd == "nan":
            ap.inject_nan(float(rest[0]))
        elif cmd == "reject":
            ap.reject_mode(rest[0], int(rest[1]) if len(rest) > 1 else 1)
        elif cmd == "garbage":
            ap.send_garbage(n_bytes=int(rest[0]) if rest else 100_000)
        elif cmd == "mode":
            ap.operator_set_mode(rest[0])
        else:
            raise ValueError(f"unknown fault {cmd!r}")
    except IndexError:
        raise ValueError(f"{cmd}: missing argument") from None
    return line.strip()


async def _read_faults(ap: FakeAutopilot) -> None:
    loop = asyncio.get_running_loop()
    try:
        mode = os.fstat(sys.stdin.fileno()).st_mode
    except (OSError, ValueError):
        return
    if not (stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode) or os.isatty(sys.stdin.fileno())):
        return  # e.g. /dev/null under systemd: no fault console (epoll cannot watch it)
    reader = asyncio.StreamReader()
    try:
        await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    except (ValueError, OSError):
        return  # stdin is not a pipe or tty (e.g. /dev/null under systemd): no fault console
    while line := await reader.readline():
        try:
            done = apply_fault(ap, line.decode(errors="replace"))
            if done:
                log.info("fault_applied", command=done)
        except ValueError as e:
            log.warning("fault_rejected", error=str(e))


async def serve(cfg: FakeAutopilotConfig, *, duration_s: float) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    async with FakeAutopilot(cfg) as ap:
        faults = asyncio.create_task(_read_faults(ap))
        try:
            timeout = None if math.isinf(duration_s) else duration_s
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(timeout):
                    await stop.wait()
        finally:
            faults.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await faults
        judged = {}
        if cfg.judge_world is not None:
            r = ap.referee
            judged = {
                "collisions": r.collisions,
                "min_distance_m": round(r.min_distance_m, 3),
                # From the switch to the offboard mode on, as the real-flight table judges.
                "collisions_in_offboard": r.collisions_offboard,
                "min_distance_in_offboard_m": round(r.min_distance_offboard_m, 3),
            }
    log.info("fake_autopilot_stopped", **judged)


def run(args: argparse.Namespace) -> int:
    try:
        cfg = build_config(args)
    except ValueError as e:
        print(f"ofpilot fake-autopilot: {e}", file=sys.stderr)
        return 2
    try:
        asyncio.run(serve(cfg, duration_s=args.duration))
    except OSError as e:
        print(f"ofpilot fake-autopilot: cannot open its sockets: {e}", file=sys.stderr)
        return 1
    return 0
