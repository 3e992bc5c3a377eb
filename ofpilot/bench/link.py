"""``ofpilot bench link``: setpoint-stream period jitter at the stream rate, idle and while
another process saturates a core.

The fake autopilot runs in its own process (``ofpilot fake-autopilot``) on free local ports;
this process connects the chosen backend and runs the real ``SetpointStreamer``. The period is
measured between consecutive sends on the streamer's clock. Figures print as p50 / p99 / max,
with the idle run as the peer of the loaded one.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import socket
import subprocess
import sys
import time
from typing import Any

from ofpilot.bench.machine import machine_info
from ofpilot.link.config import LinkConfig
from ofpilot.link.streamer import SetpointStreamer, period_stats_ms


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "link",
        help="setpoint-stream period jitter (p50/p99), idle and with a core saturated",
        description="Stream setpoints to the fake autopilot (its own process) and print the "
        "stream's period as p50 / p99 / max, idle and while another process saturates a "
        "core: PX4 leaves OFFBOARD below 2 Hz.",
    )
    p.add_argument("--rate-hz", type=float, default=20.0, help="stream rate, Hz (default 20)")
    p.add_argument("--duration-s", type=float, default=10.0, help="seconds per phase (default 10)")
    p.add_argument(
        "--backend",
        choices=["pymavlink", "mavsdk"],
        default="pymavlink",
        help="MAVLink backend (default pymavlink)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


async def _phase(cfg: LinkConfig, *, duration_s: float) -> dict[str, float]:
    from ofpilot.link import open_link

    async with open_link(cfg) as link:
        st = SetpointStreamer(link, cfg)
        task = asyncio.create_task(st.run())
        await asyncio.sleep(duration_s)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    # The first second settles the connection; measure the steady stream.
    times = [t for t in st.send_times_s if t >= st.send_times_s[0] + 1.0] if st.send_times_s else []
    return period_stats_ms(times)


def run(args: argparse.Namespace) -> int:
    if args.rate_hz < 10:
        print("ofpilot bench link: --rate-hz must be >= 10", file=sys.stderr)
        return 2
    listen, remote = _free_udp_port(), _free_udp_port()
    total_s = 2 * (args.duration_s + 3.0) + 10.0
    fake = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ofpilot",
            "--log-level",
            "warning",
            "fake-autopilot",
            "--listen",
            f"127.0.0.1:{listen}",
            "--remote",
            f"127.0.0.1:{remote}",
            "--no-gcs",
            "--duration",
            str(total_s),
        ],
        stdin=subprocess.DEVNULL,
    )
    busy: subprocess.Popen[bytes] | None = None
    cfg = LinkConfig(
        url=f"udpin://127.0.0.1:{remote}",
        autopilot="px4",
        backend=args.backend,
        setpoint_rate_hz=args.rate_hz,
        connect_timeout_s=10.0,
    )
    results: dict[str, Any] = {
        "machine": machine_info(),
        "rate_hz": args.rate_hz,
        "backend": args.backend,
        "duration_s": args.duration_s,
    }
    try:
        time.sleep(0.5)
        results["idle"] = asyncio.run(_phase(cfg, duration_s=args.duration_s))
        busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        time.sleep(0.5)
        results["loaded"] = asyncio.run(_phase(cfg, duration_s=args.duration_s))
    finally:
        for proc in (busy, fake):
            if proc is not None:
                proc.kill()
                proc.wait()
    nominal = 1000.0 / args.rate_hz
    results["nominal_period_ms"] = nominal
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    m = results["machine"]
    print(
        f"machine: {m['cpu']} | {m['cores_available']} cores | Python {m['python']} | "
        f"load {m['load_avg_1min']}"
    )
    print(
        f"setpoint stream at {args.rate_hz:g} Hz (nominal {nominal:.1f} ms), backend "
        f"{args.backend}, {args.duration_s:g} s per phase"
    )
    for phase in ("idle", "loaded"):
        r = results[phase]
        label = "idle" if phase == "idle" else "1 core saturated"
        print(
            f"  {label:17s} n={int(r['n']):4d}  p50 {r['p50_ms']:6.2f} ms  "
            f"p99 {r['p99_ms']:6.2f} ms  max {r['max_ms']:6.2f} ms"
        )
    i, lo = results["idle"], results["loaded"]
    print(f"  loaded/idle p99 ratio {lo['p99_ms'] / i['p99_ms']:.2f}")
    return 0
