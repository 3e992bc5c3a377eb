"""``ofpilot sim run | table | worlds``: the built-in simulator."""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

from ofpilot.errors import ConfigError
from ofpilot.sim.config import DEFAULT_PRESET, SimConfig, load_sim_config
from ofpilot.sim.world import WorldError, builtin_world_names, load_world


def _config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--preset",
        default=DEFAULT_PRESET,
        help="configuration preset to start from (default: none, the shipped defaults, "
        "tuned in this simulator; 'paper' = the paper's numbers)",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="TOML file over the preset ([flow], "
        "[guidance], [camera], [record], [sim], [sim.vehicle])",
    )
    p.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        help="override one setting, value in TOML syntax (repeatable), e.g. "
        "--set guidance.k_p_eta=2.0 --set flow.derotate=false --set sim.reproject_setpoints=false",
    )


def _parse_set(items: list[str]) -> dict[str, dict[str, Any]]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        parts = key.strip().split(".")
        if not sep or len(parts) < 2 or not all(parts):
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        try:
            v = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            v = value  # a bare word: take it as a string
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = v
    return out


def build_config(args: argparse.Namespace) -> SimConfig:
    preset = None if args.preset in (None, "none") else args.preset
    cfg = load_sim_config(preset=preset, path=args.config)
    overrides = _parse_set(args.set)
    return cfg.with_overrides(overrides) if overrides else cfg


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "sim",
        help="fly in the built-in simulator (textured worlds, the real flow and guidance)",
        description="Closed-loop simulation: a rendered forward camera in a textured 3-D world, "
        "the same flow and guidance code as the daemon, a PX4-like vehicle model, in lockstep "
        "faster than real time. Deterministic: same world + seed + config, same flight.",
    )
    s = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)

    r = s.add_parser("run", help="fly once; write an MCAP log and a PNG; print one line")
    r.add_argument(
        "--world",
        default="l-shape",
        help=f"built-in world ({', '.join(builtin_world_names())}) or a world file",
    )
    r.add_argument("--seed", type=int, default=1, help="seed of the start pose and the noise")
    r.add_argument("--out", metavar="DIR", help="directory for flight.mcap and flight.png")
    r.add_argument("--time-limit", type=float, metavar="S", help="flight time limit, s")
    r.add_argument("--no-log", action="store_true", help="do not write the MCAP log")
    r.add_argument("--json", action="store_true", help="print the result as JSON")
    _config_args(r)
    r.set_defaults(func=run_cmd)

    t = s.add_parser("table", help="the paper's protocol: runs per map, beside its Table 1")
    t.add_argument("--runs", type=int, default=20, help="runs per map (default 20)")
    t.add_argument(
        "--worlds", nargs="+", metavar="WORLD", default=["l-shape", "t-junction", "ramp", "complex"]
    )
    t.add_argument("--seed0", type=int, default=0, help="run i uses seed SEED0 + i")
    t.add_argument("--workers", type=int, help="processes (default: available cores)")
    t.add_argument(
        "--compensator",
        action="store_true",
        help="also fly T-junction and complex with the eq 32 compensator off and on (no "
        "derotation), derotation instead, and both: U-turns and yaw-rate jitter",
    )
    t.add_argument("--json", action="store_true", help="print the table as one JSON object")
    t.add_argument("--out", metavar="DIR", help="also write table.json (with every flight) here")
    _config_args(t)
    t.set_defaults(func=table_cmd)

    w = s.add_parser("worlds", help="list the built-in worlds")
    w.set_defaults(func=worlds_cmd)


def worlds_cmd(args: argparse.Namespace) -> int:
    for name in builtin_world_names():
        wd = load_world(name)
        print(f"{name:12s} {wd.spec.description}")
    return 0


def run_cmd(args: argparse.Namespace) -> int:
    from ofpilot.sim.loop import run_flight
    from ofpilot.sim.plot import plot_flights

    try:
        world = load_world(args.world)
    except WorldError as e:
        print(f"ofpilot sim: invalid world:\n{e}", file=sys.stderr)
        return 2
    cfg = build_config(args)
    out = Path(args.out) if args.out else None
    recorder = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        if not args.no_log and cfg.record.enabled:
            from ofpilot.record import Recorder

            log_path = out / "flight.mcap"
            if log_path.exists():
                log_path.unlink()  # a demo directory is rewritten on every run
            recorder = Recorder.open(
                log_path,
                config=cfg.record,
                resolved_config=cfg.ofpilot_config().model_dump(mode="json")
                | {"sim": cfg.sim.model_dump(mode="json")},
            )
            recorder.metadata("ofpilot.world", {"toml": world.source_text, "name": world.name})
            recorder.metadata("ofpilot.run", {"world": world.name, "seed": str(args.seed)})
            recorder.intrinsics(cfg.intrinsics())
            recorder.waypoints(0.0, world.waypoints)
    try:
        result = run_flight(
            world, seed=args.seed, config=cfg, time_limit_s=args.time_limit, recorder=recorder
        )
    finally:
        if recorder is not None:
            recorder.close()
    if out is not None:
        plot_flights(world, [result], out / "flight.png")
    if args.json:
        print(json.dumps(_result_dict(result, out)))
    else:
        where = f" -> {out}/flight.png" + (", flight.mcap" if recorder is not None else "")
        print(result.summary() + (where if out is not None else ""))
    return 0 if not result.collided else 1


def _result_dict(result: Any, out: Path | None) -> dict[str, Any]:
    return {
        "world": result.world,
        "seed": result.seed,
        "status": result.status.value,
        "flight_time_s": result.flight_time_s,
        "min_distance_m": result.min_distance_m,
        "collision_radius_m": result.collision_radius_m,
        "path_length_m": result.path_length_m,
        "u_turns": result.u_turns,
        "yaw_rate_sign_changes_per_min": result.yaw_rate_sign_changes_per_min,
        "hold_reasons": result.hold_reasons,
        "real_time_factor": result.real_time_factor,
        "out": str(out) if out is not None else None,
    }


def table_cmd(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ofpilot.sim.table import COMPENSATOR_VARIANTS, COMPENSATOR_WORLDS, format_table, run_table

    cfg = build_config(args)
    for w in args.worlds:
        try:
            load_world(w)
        except WorldError as e:
            print(f"ofpilot sim: invalid world:\n{e}", file=sys.stderr)
            return 2
    total = args.runs * len(args.worlds)
    if args.compensator:
        total += args.runs * len(COMPENSATOR_WORLDS) * len(COMPENSATOR_VARIANTS)
    with tqdm(total=total, unit="run", file=sys.stderr, desc="sim table") as bar:
        table = run_table(
            config=cfg,
            runs=args.runs,
            worlds=args.worlds,
            seed0=args.seed0,
            compensator=args.compensator,
            workers=args.workers,
            on_done=lambda r: bar.update(1),
        )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "table.json").write_text(json.dumps(table, indent=2))
    if args.json:
        print(json.dumps({k: v for k, v in table.items() if k != "flights"}))
    else:
        print(format_table(table))
    return 0
