"""``ofpilot sim run | table | worlds``: the built-in simulator."""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ofpilot.errors import ConfigError
from ofpilot.sim.config import (
    DEFAULT_PRESET,
    PAPER_WORLDS,
    SimConfig,
    load_sim_config,
    nest_dotted,
)
from ofpilot.sim.world import WorldError, expand_world_names, load_world, world_problems

if TYPE_CHECKING:
    from ofpilot.sim.sweep import Sweep, SweepRun

"""What ``sim table`` flies by default: the paper's four maps, so that tables stay comparable."""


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
    pairs: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        parts = key.strip().split(".")
        if not sep or len(parts) < 2 or not all(parts):
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        try:
            v = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            v = value  # a bare word: take it as a string
        pairs[key.strip()] = v
    return nest_dotted(pairs, origin="--set")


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

    r = s.add_parser(
        "run",
        help="fly once; write an MCAP log and a PNG; print one line",
        description="Fly one seeded flight in a world, in lockstep (faster than real time), "
        "write flight.mcap and flight.png into --out, and print one line: goal or collision, "
        "time, minimum distance, path length and the real-time factor.",
    )
    r.add_argument(
        "--world",
        default="l-shape",
        help="a built-in world (ofpilot sim worlds lists them) or a world file (default: l-shape)",
    )
    r.add_argument(
        "--seed", type=int, default=1, help="seed of the start pose and the noise (default 1)"
    )
    r.add_argument("--out", metavar="DIR", help="directory for flight.mcap and flight.png")
    r.add_argument("--time-limit", type=float, metavar="S", help="flight time limit, s")
    r.add_argument("--no-log", action="store_true", help="do not write the MCAP log")
    r.add_argument("--json", action="store_true", help="print the result as JSON")
    _config_args(r)
    r.set_defaults(func=run_cmd)

    t = s.add_parser(
        "table",
        help="the paper's protocol: runs per map, beside its Table 1",
        description="Fly --runs seeded flights per world and print the success rate, time and "
        "path per world beside the paper's Table 1.",
    )
    t.add_argument("--runs", type=int, default=20, help="runs per map (default 20)")
    t.add_argument(
        "--worlds",
        nargs="+",
        metavar="WORLD",
        default=list(PAPER_WORLDS),
        help="built-in worlds or world files; 'all' = every built-in world, the paper's four "
        "first (default: " + " ".join(PAPER_WORLDS) + ")",
    )
    t.add_argument("--seed0", type=int, default=0, help="run i uses seed SEED0 + i (default 0)")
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

    sw = s.add_parser(
        "sweep",
        help="a grid or sampled search over settings, each point flown on worlds x seeds",
        description="Fly a sweep file (README 'Sweeps', examples/sweeps/): a grid, random, "
        "Sobol or Latin-hypercube search over settings named by their dotted paths, each point "
        "flown on the file's worlds x seeds x conditions and scored as 'sim table' scores a "
        "flight. Writes DIR/flights.parquet (one row per flight), summary.json (the points "
        "ranked), success.png and pareto.png; prints the ranking. A run resumes: flights "
        "DIR already holds are not flown again. The file is checked whole before anything "
        "flies (exit 2 naming the bad field).",
    )
    sw.add_argument("file", metavar="SWEEP.toml", help="the sweep file")
    _add_run_options(sw, default_out="runs/sweeps/<file name>")
    sw.add_argument("--top", type=int, default=10, help="points printed (default 10)")
    sw.add_argument("--no-plots", action="store_true", help="do not draw the PNGs")
    sw.add_argument(
        "--dry-run", action="store_true", help="check the file, print its size, fly nothing"
    )
    sw.add_argument("--json", action="store_true", help="print the ranked points as JSON")
    sw.set_defaults(func=sweep_cmd)

    m = s.add_parser(
        "matrix",
        help="the robustness matrix: success per condition (speed, field of view, mount "
        "pitch, gyro and image noise) on the world library",
        description="Fly a matrix file (default: the shipped robustness matrix, "
        "ofpilot/sim/sweep/robustness.toml): cruise speed, field of view, mount pitch, gyro "
        "noise and image noise, each axis varied alone around the shipped defaults (--full: "
        "every combination), each cell flown on the file's worlds x seeds through the sweep "
        "engine. Prints success per cell per world group and overall with the status counts; "
        "writes DIR/matrix.json, matrix.png (axis value x world) and the sweep's "
        "flights.parquet. Resumes: flights DIR already holds are not flown again. Everything is "
        "checked before anything flies (exit 2 naming the bad field or option).",
    )
    m.add_argument(
        "file",
        metavar="MATRIX.toml",
        nargs="?",
        help="a matrix file: a sweep file whose [parameters] are the axes, with a [matrix] "
        "table (default: the shipped robustness matrix)",
    )
    m.add_argument(
        "--worlds",
        nargs="+",
        metavar="WORLD",
        help="fly these worlds instead of the file's ('all' = every built-in world)",
    )
    m.add_argument(
        "--runs", type=int, metavar="N", help="seeds a world and cell (default: the file's)"
    )
    m.add_argument("--seed0", type=int, metavar="S", help="the first seed (default: the file's)")
    m.add_argument(
        "--axes",
        nargs="+",
        metavar="AXIS",
        help="only these axes, by setting (camera.hfov_deg) or its last part (hfov_deg)",
    )
    m.add_argument(
        "--full",
        action="store_true",
        help="a cell for every combination of the axes' values (the factorial: for a cluster) "
        "instead of one axis at a time",
    )
    _add_run_options(m, default_out="runs/matrix/<file name>")
    m.add_argument("--no-plot", action="store_true", help="do not draw matrix.png")
    m.add_argument(
        "--dry-run", action="store_true", help="check the file, print its size, fly nothing"
    )
    m.add_argument("--json", action="store_true", help="print the matrix as one JSON object")
    m.set_defaults(func=matrix_cmd)

    w = s.add_parser(
        "worlds",
        help="list the built-in worlds; --check a world file",
        description="List the built-in worlds, one line each; with --check, check worlds "
        "(built-in or files) before flying them.",
    )
    w.add_argument(
        "--check",
        nargs="*",
        metavar="WORLD",
        help="check worlds (default: every built-in one): start pose and waypoints outside the "
        "collision radius, goal reachable through free space; exit 1 on a problem",
    )
    w.set_defaults(func=worlds_cmd)


def _add_run_options(p: argparse.ArgumentParser, *, default_out: str) -> None:
    """Where a sweep-engine command keeps its results and what it flies on."""
    p.add_argument(
        "--out",
        metavar="DIR",
        help="results directory; what it already holds is not flown again "
        f"(default: {default_out})",
    )
    p.add_argument("--workers", type=int, help="local processes (default: available cores)")
    p.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="fly on the Dask cluster whose scheduler is at ADDRESS (tcp://host:8786) instead "
        "of local processes; its workers need the same ofpilot installed",
    )


def resolve_worlds(names: list[str]) -> list[str]:
    """``--worlds`` as flown: ``all`` becomes every built-in world (the paper's four first,
    then the rest by name); duplicates are dropped, the order kept."""
    return expand_world_names(names, first=PAPER_WORLDS)


def worlds_cmd(args: argparse.Namespace) -> int:
    if args.check is None:
        names = resolve_worlds(["all"])
        width = max(len(n) for n in names)
        for name in names:
            print(f"{name:{width}s}  {load_world(name).spec.description}")
        return 0
    failed = False
    for name in resolve_worlds(args.check or ["all"]):
        try:
            problems = world_problems(load_world(name))
        except WorldError as e:
            problems = [str(e)]
        failed = failed or bool(problems)
        print(f"{name}: {'problems:' if problems else 'ok'}")
        for problem in problems:
            print(f"  {problem}")
    return 1 if failed else 0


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
    worlds = resolve_worlds(args.worlds)
    for w in worlds:
        try:
            load_world(w)
        except WorldError as e:
            hint = "" if Path(w).is_file() else "\n(--worlds all flies every built-in world)"
            print(f"ofpilot sim: invalid world:\n{e}{hint}", file=sys.stderr)
            return 2
    total = args.runs * len(worlds)
    if args.compensator:
        total += args.runs * len(COMPENSATOR_WORLDS) * len(COMPENSATOR_VARIANTS)
    with tqdm(total=total, unit="run", file=sys.stderr, desc="sim table") as bar:
        table = run_table(
            config=cfg,
            runs=args.runs,
            worlds=worlds,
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
    elif not args.compensator and (
        len(worlds) > len(PAPER_WORLDS) or max(len(w) for w in worlds) > 12
    ):
        print(format_by_world(table))  # one column per map would not fit a terminal
    else:
        print(format_table(table))
    return 0


def _count(n: int, what: str) -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


def _fly_sweep(
    sweep: Sweep, *, out: Path, args: argparse.Namespace, what: str, unit: str
) -> SweepRun | None:
    """``run_sweep`` with a progress bar (``args.workers``, ``args.cluster``); None when
    interrupted, the finished ``unit``s (points, cells) kept."""
    from tqdm import tqdm

    from ofpilot.sim.sweep import run_sweep

    bars: list[Any] = []  # made once the number of flights left to fly is known

    def started(n: int) -> None:
        bars.append(tqdm(total=n, unit="flight", file=sys.stderr, desc=f"sim {what}"))

    try:
        return run_sweep(
            sweep,
            out=out,
            workers=args.workers,
            cluster=args.cluster,
            on_start=started,
            on_flight=lambda f, r: bars[0].update(1),
        )
    except KeyboardInterrupt:
        for bar in bars:
            bar.close()
        kept = len(list((out / "parts").glob("*.parquet")))
        print(
            f"ofpilot sim {what}: interrupted; {_count(kept, f'finished {unit}')} kept in "
            f"{out}/parts, "
            "the same command flies the rest",
            file=sys.stderr,
        )
        return None
    finally:
        for bar in bars:
            bar.close()


def _size(sweep: Sweep) -> str:
    """``N points x N conditions x N worlds x N seeds = N flights``."""
    p = sweep.spec.protocol
    return (
        " x ".join(
            _count(n, what)
            for n, what in (
                (len(sweep.points), "point"),
                (len(p.conditions), "condition"),
                (len(p.worlds), "world"),
                (len(p.seed_list()), "seed"),
            )
        )
        + f" = {_count(len(sweep.flights), 'flight')}"
    )


def _ran(run: SweepRun, size: str, out: Path, table: str, *, reused: int) -> str:
    """The closing line: what was flown, at what rate, what was reused, where it went."""
    rate = run.flown / run.seconds if run.seconds > 0 else 0.0
    return (
        f"{size}: {run.flown} flown"
        + (f" ({rate:.2f} flights/s on {run.workers} workers)" if run.flown else "")
        + f", {reused} already in {out}; {run.seconds:.0f} s -> {out}/{table}"
    )


def matrix_cmd(args: argparse.Namespace) -> int:
    from ofpilot.sim.sweep.matrix import (
        DEFAULT_MATRIX,
        format_matrix,
        load_matrix,
        matrix_stats,
        plot_matrix,
    )

    path = Path(args.file) if args.file else DEFAULT_MATRIX
    # ConfigError (exit 2) before anything flies.
    matrix = load_matrix(
        path, worlds=args.worlds, runs=args.runs, seed0=args.seed0, axes=args.axes, full=args.full
    )
    out = Path(args.out) if args.out else Path("runs") / "matrix" / path.stem
    sweep = matrix.sweep
    size = f"{_count(len(sweep.points), 'cell')} ({_count(len(sweep.configs), 'configuration')}) x "
    size += f"{_count(len(matrix.worlds), 'world')} x {_count(len(matrix.seeds), 'seed')}"
    # A flight two cells share (the base values', one at a time) is one flight.
    flights = len({f.key for f in sweep.flights})
    size += f" = {_count(flights, 'flight')}"
    if args.dry_run:
        print(f"{path}: {'full' if matrix.full else 'one axis at a time'}, {size}")
        return 0
    run = _fly_sweep(sweep, out=out, args=args, what="matrix", unit="cell")
    if run is None:
        return 130
    stats = matrix_stats(matrix, run.table)
    stats["seconds"] = run.seconds
    (out / "matrix.json").write_text(json.dumps(stats, indent=2))
    if not args.no_plot:
        plot_matrix(stats, out / "matrix.png")
    if args.json:
        print(json.dumps(stats))
        return 0
    print(format_matrix(stats))
    files = "matrix.json" + ("" if args.no_plot else ", matrix.png")
    print(_ran(run, size, out, files, reused=flights - run.flown))
    return 0


def sweep_cmd(args: argparse.Namespace) -> int:
    from ofpilot.sim.sweep import load_sweep
    from ofpilot.sim.sweep.report import format_summary, plot_pareto, plot_success, point_stats

    sweep = load_sweep(args.file)  # ConfigError (exit 2) before anything flies
    out = Path(args.out) if args.out else Path("runs") / "sweeps" / Path(args.file).stem
    size = _size(sweep)
    if args.dry_run:
        print(f"{args.file}: {sweep.spec.sweep.method}, {size}")
        return 0
    run = _fly_sweep(sweep, out=out, args=args, what="sweep", unit="point")
    if run is None:
        return 130
    stats = point_stats(sweep, run.table)
    (out / "summary.json").write_text(json.dumps(stats, indent=2))
    if not args.no_plots:
        plot_success(stats, sweep.parameter_names, out / "success.png")
        plot_pareto(stats, out / "pareto.png")
    if args.json:
        print(json.dumps(stats))
        return 0
    print(format_summary(stats, sweep.parameter_names, top=args.top))
    print(_ran(run, size, out, "flights.parquet", reused=run.reused))
    return 0


_BY_WORLD_COLUMNS: tuple[tuple[str, int], ...] = (
    ("runs", 6),
    ("success %", 11),
    ("goal %", 8),
    ("no coll. %", 12),
    ("min d [m]", 11),
    ("SD [m]", 8),
    ("time [s]", 10),
    ("U-turns", 9),
    ("sign chg/min", 14),
    ("paper", 14),
)


def format_by_world(table: dict[str, Any]) -> str:
    """The maps of a table one row per world (for many worlds or long names), the paper's
    success and minimum distance beside ours where it has them."""
    maps: dict[str, Any] = table["maps"]
    width = max(len("world"), *(len(w) for w in maps))
    lines = ["world".ljust(width) + "".join(c.rjust(n) for c, n in _BY_WORLD_COLUMNS)]
    for name, m in maps.items():
        paper = m["paper"]
        cells = (
            str(m["runs"]),
            f"{100 * m['success_rate']:.0f}",
            f"{100 * m['goal_rate']:.0f}",
            f"{100 * m['collision_free_rate']:.0f}",
            f"{m['min_distance_mean_m']:.2f}",
            f"{m['min_distance_sd_m']:.3f}",
            f"{m['flight_time_mean_s']:.1f}",
            f"{m['u_turns_mean']:.2f}",
            f"{m['yaw_rate_sign_changes_per_min_mean']:.1f}",
            f"{100 * paper['success_rate']:.0f} %, {paper['min_distance_mean_m']:.2f}"
            if paper
            else "-",
        )
        row = "".join(c.rjust(n) for c, (_, n) in zip(cells, _BY_WORLD_COLUMNS, strict=True))
        lines.append(name.ljust(width) + row)
    lines.append(f"({table['seconds']:.0f} s wall)")
    return "\n".join(lines)
