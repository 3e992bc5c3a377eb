"""``ofpilot bench sim``: simulator speed — render, flow step, the whole lockstep loop.

Prints (or ``--json``) per-frame render time of the compiled ray caster and of its NumPy
reference (ratio measured in the same run), the flow step on the rendered frames, and the
real-time factor of whole flights on one core (simulated seconds per wall second) at the
default rates (flow 8 Hz, guidance 1 Hz, stream 20 Hz, physics 40 Hz).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from typing import Any

from ofpilot.bench.machine import machine_info
from ofpilot.messages import CameraIntrinsics
from ofpilot.sim.config import PAPER_WORLDS


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "sim",
        help="simulator speed: render, flow step, whole loop (real-time factor)",
        description="Time the simulator's parts on this machine: the textured render, the "
        "flow step, and whole lockstep flights of each world, as a real-time factor (how many "
        "simulated seconds per wall-clock second).",
    )
    p.add_argument("--width", type=int, default=160, help="render width, px (default 160)")
    p.add_argument("--height", type=int, default=120, help="render height, px (default 120)")
    p.add_argument(
        "--frames", type=int, default=200, help="frames per render measurement (default 200)"
    )
    p.add_argument(
        "--flight-s", type=float, default=30.0, help="simulated seconds per flight (default 30)"
    )
    p.add_argument(
        "--worlds",
        nargs="+",
        default=list(PAPER_WORLDS),
        help="built-in worlds or world files; 'all' = every built-in world "
        "(default: l-shape t-junction ramp complex)",
    )
    p.add_argument(
        "--preset", default=None, help="configuration preset (default: none, the shipped defaults)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import cv2

    # One core, as the figure says: OpenCV's pool on frames this small only waits for a second
    # core (under load its resize / pyrDown calls took 20x as long).
    cv2.setNumThreads(1)
    from ofpilot.flow.frames import prepare_frame
    from ofpilot.flow.sample import FlowEstimator
    from ofpilot.sim.config import load_sim_config
    from ofpilot.sim.loop import run_flight
    from ofpilot.sim.render import Renderer
    from ofpilot.sim.world import WorldError, expand_world_names, load_world

    cfg = load_sim_config(preset=args.preset).with_overrides(
        {"sim": {"render_width_px": args.width, "render_height_px": args.height}}
    )
    k: CameraIntrinsics = cfg.intrinsics()
    report: dict[str, Any] = {
        "machine": machine_info(),
        "render_size": f"{k.width_px}x{k.height_px}",
        "flow_size": f"{cfg.flow.width_px}x{cfg.flow.height_px}",
        "rates_hz": {
            "flow": cfg.camera.fps_hz,
            "guidance": cfg.guidance.rate_hz,
            "stream": cfg.sim.stream_hz,
            "physics": cfg.sim.physics_hz,
        },
        "worlds": {},
    }
    try:
        worlds = {n: load_world(n) for n in expand_world_names(args.worlds, first=PAPER_WORLDS)}
    except WorldError as e:
        print(f"ofpilot bench sim: {e}", file=sys.stderr)
        return 2
    for name, world in worlds.items():
        t0 = time.perf_counter()
        renderer = Renderer(world, intrinsics=k)
        setup_ms = (time.perf_counter() - t0) * 1e3
        start = world.mean_start()
        poses = [
            dict(
                north_m=start.north_m + 0.05 * i,
                east_m=start.east_m + 0.2 * math.sin(i / 20),
                down_m=start.down_m,
                roll_rad=0.05 * math.sin(i / 7),
                pitch_rad=-0.05,
                yaw_rad=start.yaw_rad + 0.3 * math.sin(i / 30),
            )
            for i in range(args.frames)
        ]
        renderer.render(**poses[0])  # compile / warm up
        times = []
        frames = []
        for pose in poses:
            t0 = time.perf_counter()
            frames.append(renderer.render(**pose))
            times.append(time.perf_counter() - t0)
        fast_ms = statistics.median(times) * 1e3
        ref = []
        for pose in poses[: max(5, args.frames // 20)]:
            t0 = time.perf_counter()
            renderer.render_reference(**pose)
            ref.append(time.perf_counter() - t0)
        ref_ms = statistics.median(ref) * 1e3
        est = FlowEstimator(cfg.flow, k)
        est.update(prepare_frame(frames[0], config=cfg.flow), t_s=0.0)
        flow_t = []
        for i, f in enumerate(frames[1:], start=1):
            t0 = time.perf_counter()
            est.update(prepare_frame(f, config=cfg.flow), t_s=i / cfg.camera.fps_hz)
            flow_t.append(time.perf_counter() - t0)
        flow_ms = statistics.median(flow_t) * 1e3
        result = run_flight(world, seed=1, config=cfg, time_limit_s=args.flight_s)
        report["worlds"][name] = {
            "setup_ms": setup_ms,
            "render_ms": fast_ms,
            "render_numpy_ms": ref_ms,
            "render_speedup_vs_numpy": ref_ms / fast_ms if fast_ms > 0 else math.inf,
            "flow_step_ms": flow_ms,
            "flight_sim_s": result.flight_time_s,
            "flight_wall_s": result.wall_time_s,
            "real_time_factor": result.real_time_factor,
            "flight_status": result.status.value,
        }
    factors = [w["real_time_factor"] for w in report["worlds"].values()]
    report["real_time_factor_min"] = min(factors)
    # Sweeps fly thousands of seeded flights: the goal is a minute of flight a second per core.
    report["target_real_time_factor"] = 60.0
    if args.json:
        print(json.dumps(report))
        return 0
    m = report["machine"]
    print(
        f"machine: {m['cpu']}, {m['cores_available']} cores available, "
        f"load {m['load_avg_1min']:.2f}, Python {m['python']}"
    )
    print(f"render {report['render_size']}, flow {report['flow_size']}, rates {report['rates_hz']}")
    print(
        f"{'world':12s} {'render ms':>10s} {'numpy ms':>9s} {'x numpy':>8s} {'flow ms':>8s} "
        f"{'flight':>14s} {'x real time':>12s}"
    )
    for name, w in report["worlds"].items():
        print(
            f"{name:12s} {w['render_ms']:10.2f} {w['render_numpy_ms']:9.2f} "
            f"{w['render_speedup_vs_numpy']:8.1f} {w['flow_step_ms']:8.2f} "
            f"{w['flight_sim_s']:5.1f} s {w['flight_status']:>7s} {w['real_time_factor']:12.1f}"
        )
    print(
        f"slowest world: {report['real_time_factor_min']:.1f}x real time on one core "
        f"(target >= {report['target_real_time_factor']:.0f}x)"
    )
    return 0
