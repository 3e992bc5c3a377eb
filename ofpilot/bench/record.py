"""``ofpilot bench record``: what recording costs — CPU share of one core and bytes per minute.

A synthetic flight at the daemon's rates is recorded as fast as the machine allows: camera
frames (``--fps``, ``--width`` x ``--height`` BGR, a smooth seeded texture panning a few pixels
per frame, so JPEG sizes are those of a real scene rather than of noise), the prepared
160x120 gray frame (PNG) with its body rates, a flow sample with its field overlay per frame,
telemetry (pose + transform) at ``--telemetry-hz``, setpoints at ``--setpoint-hz``, a guidance
tick with ~70 terms at 1 Hz and an event every 10 s.

CPU share = (process CPU time of the recorded run − the same loop without a recorder) /
simulated flight time: the fraction of one core the recorder needs at the real rates. The
threaded variant's writer-thread time is included (process time counts every thread). Bytes per
minute = file size / flight minutes. Variants in the same run: chunk compression zstd / lz4 /
none, the threaded recorder, and without prepared frames / without the flow overlay. Last, the
time one recorder call takes in the caller's thread (p50/p99/max), direct vs threaded, over a
flight paced in real time (``--latency-seconds``): what the event loop waits for.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ofpilot.bench.machine import machine_line
from ofpilot.messages import (
    BodyRates,
    Command,
    FlowSample,
    Setpoint,
    VehicleState,
    WindowFigures,
)
from ofpilot.record.config import RecordConfig
from ofpilot.record.threaded import ThreadedRecorder
from ofpilot.record.writer import Recorder

PREPARED_SIZE = (160, 120)


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "record",
        help="recorder overhead: CPU share of one core and bytes per minute",
        description="Record a simulated flight's messages at flight rates and print the "
        "recorder's share of one core, the bytes per minute and the write latency.",
    )
    p.add_argument("--seconds", type=float, default=60.0, help="simulated flight, s (default 60)")
    p.add_argument("--fps", type=float, default=8.0, help="camera frames per second (default 8)")
    p.add_argument("--width", type=int, default=320, help="frame width, px (default 320)")
    p.add_argument("--height", type=int, default=240, help="frame height, px (default 240)")
    p.add_argument("--telemetry-hz", type=float, default=30.0, help="telemetry rate (default 30)")
    p.add_argument("--setpoint-hz", type=float, default=20.0, help="setpoint rate (default 20)")
    p.add_argument(
        "--jpeg-quality",
        type=int,
        default=RecordConfig().jpeg_quality,
        help=f"JPEG quality (default {RecordConfig().jpeg_quality})",
    )
    p.add_argument(
        "--latency-seconds",
        type=float,
        default=5.0,
        help="real-time flight for the per-call latency figures, s (default 5)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


class _Inputs:
    """Everything a flight hands the recorder, made on the fly from a few seeded sources."""

    def __init__(self, *, width: int, height: int, seed: int = 1) -> None:
        rng = np.random.default_rng(seed)
        small = rng.integers(0, 256, (height // 8, (width * 3) // 8, 3), dtype=np.uint8)
        self.texture = cv2.GaussianBlur(
            cv2.resize(small, (width * 3, height), interpolation=cv2.INTER_CUBIC), (5, 5), 1.5
        )
        self.width = width
        self.terms = {f"term_{i:02d}": float(i) * 0.01 for i in range(70)}
        h, w = PREPARED_SIZE[1], PREPARED_SIZE[0]
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        self.field = ((xx - w / 2) * 0.02, (yy - h / 2) * 0.02)

    def frame(self, i: int) -> np.ndarray:
        x = (3 * i) % (self.texture.shape[1] - self.width)
        return np.ascontiguousarray(self.texture[:, x : x + self.width])

    @staticmethod
    def prepared(frame: np.ndarray) -> np.ndarray:
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        out: np.ndarray = cv2.resize(gray, PREPARED_SIZE, interpolation=cv2.INTER_AREA)
        return out

    @staticmethod
    def sample(t: float, dt: float) -> FlowSample:
        s = math.sin(t)
        figures = WindowFigures(0.1 + s, 0.2, 0.3, 0.4, 0.5, 0.6, 0.55, 0.9, 0.8, 0.7, 0.6, 1.0)
        return FlowSample(t - dt, t, figures)

    @staticmethod
    def state(t: float) -> VehicleState:
        return VehicleState(t, t, 0.1 * math.sin(t), -1.5, 1.0, 0.0, 0.0, 0.01, -0.02, 0.1 * t)


def _fly(
    rec: Any, inputs: _Inputs, args: argparse.Namespace, *, paced_s: float | None = None
) -> None:
    """The flight's calls in time order on a common 240 Hz grid (rec=None: inputs only).

    ``paced_s``: fly only that long, in real time (sleeping between grid steps)."""
    base_hz = 240.0
    n = round((paced_s if paced_s is not None else args.seconds) * base_hz)
    wall0 = time.perf_counter()
    every = {
        k: max(1, round(base_hz / hz))
        for k, hz in (("frame", args.fps), ("tel", args.telemetry_hz), ("sp", args.setpoint_hz))
    }
    frame_i = 0
    for k in range(n):
        t = 1.0 + k / base_hz
        if paced_s is not None:
            time.sleep(max(0.0, wall0 + k / base_hz - time.perf_counter()))
        if k % every["frame"] == 0:
            frame = inputs.frame(frame_i)
            prepared = inputs.prepared(frame)
            sample = inputs.sample(t, 1.0 / args.fps)
            frame_i += 1
            if rec is not None:
                rec.frame(t, frame)
                rec.prepared_frame(t, prepared, body_rates=BodyRates(0.0, 0.0, 0.1))
                rec.flow_sample(sample, inputs.field)
        if k % every["tel"] == 0:
            state = inputs.state(t)
            if rec is not None:
                rec.telemetry(state)
        if k % every["sp"] == 0 and rec is not None:
            rec.setpoint(Setpoint(t, t + 1.0, 0.0, -1.5, 0.1 * t))
        if k % round(base_hz) == 0 and k > 0 and rec is not None:
            sp = Setpoint(t, t + 1.0, 0.0, -1.5, 0.1 * t)
            rec.guidance(Command(t, 0.1, 0.0, sp, inputs.terms), vehicle=inputs.state(t))
        if k % round(10 * base_hz) == 0 and rec is not None:
            rec.event(t, "bench.tick", k=k)


def _measure(
    name: str, make: Any, inputs: _Inputs, args: argparse.Namespace, base_cpu_s: float
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.mcap"
        c0, w0 = time.process_time(), time.perf_counter()
        rec = make(path)
        _fly(rec, inputs, args)
        rec.close()
        cpu = time.process_time() - c0 - base_cpu_s
        wall = time.perf_counter() - w0
        size = sum(p.stat().st_size for p in Path(d).iterdir())
        dropped = getattr(rec, "dropped", 0)
    minutes = args.seconds / 60.0
    return {
        "variant": name,
        "cpu_share_of_one_core": cpu / args.seconds,
        "cpu_ms_per_flight_s": 1e3 * cpu / args.seconds,
        "mib_per_minute": size / 1048576 / minutes,
        "bytes_per_minute": round(size / minutes),
        "wall_s": wall,
        "dropped": dropped,
    }


class _Timed:
    """Times every call the flight makes on the recorder, in the caller's thread."""

    def __init__(self, rec: Any) -> None:
        self.rec = rec
        self.calls_s: list[float] = []

    def __getattr__(self, name: str) -> Any:
        fn = getattr(self.rec, name)

        def timed(*a: Any, **kw: Any) -> Any:
            t0 = time.perf_counter()
            out = fn(*a, **kw)
            self.calls_s.append(time.perf_counter() - t0)
            return out

        return timed


def _caller_latency(make: Any, inputs: _Inputs, args: argparse.Namespace) -> dict[str, float]:
    """Per-call time in the caller's thread (what the event loop would wait), µs, over a
    flight paced in real time (an unpaced one keeps the writer thread saturated, which no
    real flight does)."""
    with tempfile.TemporaryDirectory() as d:
        timed = _Timed(make(Path(d) / "lat.mcap"))
        _fly(timed, inputs, args, paced_s=args.latency_seconds)
        timed.rec.close()
    us = np.array(timed.calls_s) * 1e6
    return {
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }


def run(args: argparse.Namespace) -> int:
    cv2.setNumThreads(1)  # one core: what the recorder costs, not what a pool can hide
    inputs = _Inputs(width=args.width, height=args.height)
    inputs.frame(0)
    # Baseline: the same loop making the same inputs with no recorder.
    c0 = time.process_time()
    _fly(None, inputs, args)
    base = time.process_time() - c0
    resolved = {"bench": {"seconds": args.seconds}}

    def direct(**kw: Any) -> Any:
        cfg = RecordConfig(jpeg_quality=args.jpeg_quality, **kw)
        return lambda p: Recorder.open(p, config=cfg, resolved_config=resolved)

    def threaded(**kw: Any) -> Any:
        cfg = RecordConfig(jpeg_quality=args.jpeg_quality, **kw)
        return lambda p: ThreadedRecorder.open(p, config=cfg, resolved_config=resolved)

    variants = [
        ("direct, zstd (default)", direct()),
        ("direct, lz4", direct(compression="lz4")),
        ("direct, no compression", direct(compression="none")),
        # Fed as fast as it encodes (not paced): a deep queue so the CPU figure counts every
        # record; the paced latency run below uses the shipped queue size.
        ("threaded, zstd", threaded(queue_size=100_000)),
        ("direct, zstd, no prepared frames", direct(prepared_frames=False)),
        ("direct, zstd, no flow overlay", direct(flow_overlay=False)),
    ]
    rows = [_measure(name, make, inputs, args, base) for name, make in variants]
    latency = {
        "direct": _caller_latency(direct(), inputs, args),
        "threaded": _caller_latency(threaded(), inputs, args),
    }
    report = {
        "machine": machine_line(),
        "flight_s": args.seconds,
        "fps_hz": args.fps,
        "frame": f"{args.width}x{args.height} BGR, JPEG quality {args.jpeg_quality}",
        "telemetry_hz": args.telemetry_hz,
        "setpoint_hz": args.setpoint_hz,
        "baseline_cpu_s": base,
        "variants": rows,
        "caller_latency": latency,
    }
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"machine: {report['machine']}")
    print(
        f"flight: {args.seconds:g} s at {args.fps:g} Hz, {report['frame']}; prepared "
        f"{PREPARED_SIZE[0]}x{PREPARED_SIZE[1]} PNG + flow overlay per frame; telemetry "
        f"{args.telemetry_hz:g} Hz (+pose, tf); setpoints {args.setpoint_hz:g} Hz; guidance 1 Hz"
    )
    print(f"input generation (excluded): {base:.2f} s CPU")
    print(f"{'variant':<34} {'CPU % of 1 core':>15} {'ms CPU/s':>9} {'MiB/min':>8} {'drops':>6}")
    for r in rows:
        print(
            f"{r['variant']:<34} {100 * r['cpu_share_of_one_core']:>15.1f} "
            f"{r['cpu_ms_per_flight_s']:>9.1f} {r['mib_per_minute']:>8.2f} {r['dropped']:>6}"
        )
    print(
        f"time a recorder call takes in the caller's thread, {args.latency_seconds:g} s paced "
        "in real time (what the event loop waits):"
    )
    for name, lat in latency.items():
        print(
            f"  {name:<9} p50 {lat['p50_us']:7.1f} us   p99 {lat['p99_us']:7.1f} us   "
            f"max {lat['max_us']:8.1f} us"
        )
    return 0
