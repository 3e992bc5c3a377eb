"""``ofpilot sitl fly | table``: real flights through the daemon against a real autopilot."""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ofpilot.sim.config import PAPER_WORLDS
from ofpilot.sim.world import WorldError, load_world

AUTOPILOT_HELP = (
    "fake = ofpilot fake-autopilot (PX4 personality); px4 = PX4 SITL with SIH from the "
    "build in $PX4_DIR; ardupilot = ArduCopter SITL from the build in $ARDUPILOT_DIR"
)


def register(sub: Any) -> None:
    s = sub.add_parser(
        "sitl",
        help="real flights: the daemon against the fake autopilot, PX4 SIH or ArduCopter SITL",
        description="Fly the simulator's worlds through the real daemon (ofpilot run: camera "
        "rendered from the autopilot's ground truth where it sends one -- PX4 SIH -- else from "
        "the pose it reports, flow worker process, guidance, setpoint streamer) against a "
        "fresh autopilot per flight. A scripted ground station takes off, flies to the seeded "
        "start pose and switches into OFFBOARD / GUIDED (the operator engage); collisions and "
        "the goal are judged against the world from the ground truth where there is one, else "
        "from the reported pose, with sim table's boundary and start poses. --set "
        "camera.sim_pose='\"estimate\"' renders PX4 from its estimate (still judged from the "
        "truth).",
    )
    ss = s.add_subparsers(dest="sitl_command", metavar="SUBCOMMAND", required=True)

    def common(p: argparse.ArgumentParser, *, whole: bool = False) -> None:
        p.add_argument(
            "--autopilot",
            choices=["fake", "px4", "ardupilot", *(["all"] if whole else [])],
            default="fake",
            help=AUTOPILOT_HELP
            + (
                "; all = the whole real-flight table in one pool of --parallel flights: PX4 "
                "(on --pose) and the fake on --worlds, ArduCopter on the L and the T of them"
                if whole
                else ""
            )
            + " (default: fake)",
        )
        p.add_argument(
            "--time-limit",
            type=float,
            metavar="S",
            help="flight time limit after the engage, s (default: the world's)",
        )
        p.add_argument(
            "--set",
            metavar="SECTION.KEY=VALUE",
            action="append",
            default=[],
            help="override one daemon setting, value in TOML syntax (repeatable), e.g. "
            "--set link.reproject_setpoint=true",
        )
        p.add_argument(
            "--pose",
            choices=["gps", "truth"],
            default="gps",
            help="what PX4 estimates its pose from: gps (default), SIH's simulated sensors; "
            "truth, SIH's ground truth relayed by the daemon as external vision, as on "
            "motion capture (pose.source = 'autopilot-truth', EV parameters, Takeoff mode)",
        )
        p.add_argument("--json", action="store_true", help="print the result as JSON")

    f = ss.add_parser(
        "fly",
        help="one flight; keeps every log in --out",
        description="Start the autopilot, fly one seeded flight of a world through the real "
        "daemon, judge it against the world (goal, collision, minimum distance), print one "
        "line, and keep every log of the flight in --out.",
    )
    f.add_argument("--world", default="l-shape", help="world to fly (default l-shape)")
    f.add_argument(
        "--seed", type=int, default=0, help="start-pose seed, as sim table's (default 0)"
    )
    f.add_argument(
        "--instance", type=int, default=0, help="autopilot instance, shifts the ports (default 0)"
    )
    f.add_argument("--out", metavar="DIR", required=True, help="where the logs go")
    common(f)
    f.set_defaults(func=fly_cmd)

    st = ss.add_parser(
        "start",
        help="start a built PX4 SIH / ArduCopter SITL for flying by hand; Ctrl-C stops it",
        description="Starts PX4 SITL with its SIH quadrotor (from $PX4_DIR) or ArduCopter SITL "
        "(from $ARDUPILOT_DIR) in a fresh working directory, prints where the daemon and a "
        "ground station connect, and stops it (by its pid) on Ctrl-C or SIGTERM. Nothing is "
        "built: build them first (README).",
    )
    st.add_argument(
        "--autopilot", choices=["px4", "ardupilot"], default="px4", help="which (default px4)"
    )
    st.add_argument(
        "--instance", type=int, default=0, help="instance N, shifts the ports (default 0)"
    )
    st.add_argument("--dir", metavar="DIR", help="working directory (default: a fresh one)")
    st.set_defaults(func=start_cmd)

    t = ss.add_parser(
        "table",
        help="N flights per world, in the shape of sim table",
        description="Fly --runs seeded flights per world through the real daemon against the "
        "chosen autopilot, --parallel instances side by side, and print sim table's table.",
    )
    t.add_argument("--runs", type=int, default=20, help="flights per world (default 20)")
    t.add_argument(
        "--worlds",
        nargs="+",
        metavar="WORLD",
        default=list(PAPER_WORLDS),
        help="worlds to fly (default: l-shape t-junction ramp complex)",
    )
    t.add_argument("--seed0", type=int, default=0, help="flight i uses seed SEED0 + i (default 0)")
    t.add_argument(
        "--parallel",
        type=int,
        default=2,
        help="flights side by side (default 2); each autopilot takes instances INSTANCE0 .. "
        "INSTANCE0 + PARALLEL - 1",
    )
    t.add_argument(
        "--instance0", type=int, default=0, help="first instance number, for the ports (default 0)"
    )
    t.add_argument("--out", metavar="DIR", help="keep every flight's logs and table.json here")
    common(t, whole=True)
    t.set_defaults(func=table_cmd)


def _overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    from ofpilot.commands.sim import _parse_set

    return _parse_set(args.set)


def _check(args: argparse.Namespace, worlds: list[str]) -> str | None:
    from ofpilot.sitl.autopilots import AutopilotName, available, px4_instance_problem

    for w in worlds:
        try:
            load_world(w)
        except WorldError as e:
            return f"invalid world:\n{e}"
    if args.pose == "truth" and args.autopilot not in ("px4", "all"):
        return "--pose truth flies PX4 SIH only (its ground truth): add --autopilot px4"
    names: list[AutopilotName] = (
        ["px4", "fake", "ardupilot"] if args.autopilot == "all" else [args.autopilot]
    )
    if "px4" in names:
        first = getattr(args, "instance0", getattr(args, "instance", 0))
        problem = px4_instance_problem(first, first + getattr(args, "parallel", 1) - 1)
        if problem:
            return problem
    for name in names:
        why = available(name)
        if why:
            return why
    return None


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def fly_cmd(args: argparse.Namespace) -> int:
    from ofpilot.sitl.flight import FlightSpec, fly

    why = _check(args, [args.world])
    if why:
        print(f"ofpilot sitl: {why}", file=sys.stderr)
        return 2
    r = fly(
        FlightSpec(
            world=args.world,
            seed=args.seed,
            autopilot=args.autopilot,
            instance=args.instance,
            out_dir=Path(args.out),
            time_limit_s=args.time_limit,
            daemon_overrides=_overrides(args),
            pose=args.pose,
        )
    )
    if args.json:
        print(json.dumps(_clean(asdict(r))))
    else:
        print(r.describe())
    return 0 if r.summary.status != "error" else 1


def table_cmd(args: argparse.Namespace) -> int:
    import os
    import signal

    from tqdm import tqdm

    from ofpilot.sitl.flight import FlightResult
    from ofpilot.sitl.table import (
        Part,
        format_real_table,
        format_real_tables,
        one_table,
        run_real_tables,
        whole_table,
    )

    why = _check(args, args.worlds)
    if why:
        print(f"ofpilot sitl: {why}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else None
    if args.autopilot == "all":
        parts = whole_table(args.worlds, px4_pose=args.pose)
    else:
        parts = [Part(args.autopilot, tuple(args.worlds), args.pose)]
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # as Ctrl-C
    try:
        with tqdm(
            total=args.runs * sum(len(p.worlds) for p in parts),
            unit="flight",
            file=sys.stderr,
            desc="sitl table",
        ) as bar:

            def done(r: FlightResult) -> None:  # a line per flight as it ends
                bar.write(r.describe(), file=sys.stderr)
                bar.update(1)

            result = run_real_tables(
                parts,
                runs=args.runs,
                seed0=args.seed0,
                parallel=args.parallel,
                out_dir=out,
                instance0=args.instance0,
                time_limit_s=args.time_limit,
                daemon_overrides=_overrides(args),
                on_done=done,
            )
    except KeyboardInterrupt:
        print(
            "ofpilot sitl: interrupted; every flight's daemon and autopilot stopped",
            file=sys.stderr,
        )
        sys.stdout.flush()
        sys.stderr.flush()
        # The flights' threads end in errors of their own, up to their waits' timeouts; the
        # processes they drove are gone, so they are not waited for.
        os._exit(130)
    if len(parts) == 1:  # one autopilot: the table itself, in sim table's shape
        result = one_table(result, parts[0].autopilot)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "table.json").write_text(json.dumps(_clean(result), indent=2))
    if args.json:
        print(json.dumps(_clean(_without_flights(result))))
    elif len(parts) == 1:
        print(format_real_table(result))
    else:
        print(format_real_tables(result))
    return 0


def _without_flights(result: dict[str, Any]) -> dict[str, Any]:
    out = {k: v for k, v in result.items() if k != "flights"}
    if "tables" in out:
        out["tables"] = {k: _without_flights(v) for k, v in out["tables"].items()}
    return out


def start_cmd(args: argparse.Namespace) -> int:
    import signal
    import threading

    from ofpilot.sitl.autopilots import (
        ArduPilotProcess,
        AutopilotUnavailable,
        Px4Process,
        available,
        make,
        scratch_dir,
    )

    why = available(args.autopilot)
    if why:
        print(f"ofpilot sitl: {why}", file=sys.stderr)
        return 2
    workdir = Path(args.dir) if args.dir else scratch_dir(f"ofpilot-{args.autopilot}-")
    workdir.mkdir(parents=True, exist_ok=True)
    ap = make(args.autopilot, args.instance, workdir)
    if isinstance(ap, ArduPilotProcess):
        ap.boot_speedup = 1  # flown by hand: real time from the start (the EKF takes ~40 s)
    if isinstance(ap, Px4Process):
        ap.lean = False  # flown by hand: its ulog, and QGroundControl's link on 14550
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        ports = ap.start(north_m=0.0, east_m=0.0, yaw_rad=0.0, seed=0)
    except AutopilotUnavailable as e:
        ap.stop()
        print(f"ofpilot sitl: {e}", file=sys.stderr)
        return 1
    print(
        f"{args.autopilot} instance {args.instance} running in {workdir} (output in "
        f"{workdir / (args.autopilot + '.log')})\n"
        f'  daemon:         [link] url = "{ports.daemon_url}"\n'
        f"  ground station: {ports.gcs_url} (system id {ports.system_id})\n"
        "Ctrl-C stops it.",
        flush=True,
    )
    try:
        while not stop.wait(0.5):
            if not ap.alive():
                print("ofpilot sitl: the autopilot exited", file=sys.stderr)
                return 1
    finally:
        ap.stop()
    return 0
