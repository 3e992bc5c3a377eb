"""``ofpilot bench daemon``: the daemon's real-time figures over a whole flight against the fake
autopilot, on an idle machine and beside a CPU load the benchmark starts itself.

Each phase flies one flight as ``ofpilot sitl fly`` does (the daemon as its own process with
its flow worker, the fake autopilot in another, a scripted ground station taking off and
switching to OFFBOARD). The figures come from the daemon's own log, measured where it used each
input (``ofpilot log timing``), and from its processes while it flew:

* setpoint-stream jitter: |period - median period| of the setpoints it sent, p99;
* the age of the newest flow sample when a guidance tick used it, p99;
* frame exposure to flow sample (capture -> sample), and tick to the first setpoint carrying
  its decision, p99 each (together: capture -> decision, the wait for the tick excluded);
* peak resident memory of the daemon and of its children (flow worker, resource tracker);
* process start to the first flow sample (the ``flow_ready`` line), s.

The load is ``stress-ng --cpu N`` when it is installed, else N busy Python processes. The
targets printed beside the figures are the ones the daemon is held to; a benchmark reports
them as met or not, it never fails.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ofpilot.bench.machine import machine_info, machine_line

TARGETS: dict[str, float] = {
    "stream_jitter_p99_ms": 2.0,
    "tick_sample_age_p99_ms": 20.0,
    "capture_to_decision_p99_ms": 30.0,
    "rss_total_peak_mb": 150.0,
    "start_to_first_sample_s": 5.0,
}
"""The most each figure may be (the jitter target is for the loaded phase)."""

UNIT_NICE = -5
"""The priority the shipped systemd unit runs the daemon at (``Nice=-5``): the benchmark flies
it so by default, beside a load at the normal priority, as a vehicle's unit would."""

LABELS: dict[str, str] = {
    "stream_jitter_p99_ms": "setpoint-stream jitter p99 [ms]",
    "tick_sample_age_p99_ms": "newest sample's age at the tick p99 [ms]",
    "exposure_to_sample_p99_ms": "frame exposure -> flow sample p99 [ms]",
    "tick_to_setpoint_p99_ms": "tick -> first setpoint p99 [ms]",
    "capture_to_decision_p99_ms": "capture -> decision p99 [ms] (sum)",
    "rss_daemon_peak_mb": "peak RSS, daemon [MB]",
    "rss_children_peak_mb": "peak RSS, its children [MB]",
    "rss_total_peak_mb": "peak RSS, together [MB]",
    "start_to_first_sample_s": "process start -> first flow sample [s]",
    "load_avg_1min": "load average (1 min) at the end",
}


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "daemon",
        help="the daemon's real-time figures over a whole flight, idle and beside a CPU load",
        description="Fly the daemon against the fake autopilot for a whole flight, idle and "
        "beside a CPU load it starts itself, and print its real-time figures (p99 each): "
        "setpoint-stream jitter, the age of the flow sample a tick used, capture to sample and "
        "tick to setpoint, peak memory, start to the first flow sample.",
    )
    p.add_argument("--world", default="l-shape", help="world to fly (default l-shape)")
    p.add_argument("--seed", type=int, default=0, help="start-pose seed (default 0)")
    p.add_argument(
        "--cpu",
        type=int,
        default=len(os.sched_getaffinity(0)),
        help="busy workers in the loaded phase (default: the available cores)",
    )
    p.add_argument(
        "--phases",
        nargs="+",
        choices=["idle", "loaded"],
        default=["idle", "loaded"],
        help="which phases to fly (default both)",
    )
    p.add_argument(
        "--nice",
        type=int,
        default=UNIT_NICE,
        help=f"the daemon's nice value, as the systemd unit sets it (default {UNIT_NICE}; "
        "0 = the load's own priority)",
    )
    p.add_argument("--out", type=Path, default=None, help="keep each flight's logs here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


@dataclass
class _Memory:
    """Peak resident memory of a process and its children, sampled from another thread."""

    daemon_mb: float = 0.0
    children_mb: float = 0.0
    total_mb: float = 0.0
    started_s: float = math.nan
    """The daemon process's start, seconds since the epoch."""
    stop: threading.Event = field(default_factory=threading.Event)

    def watch(self, flight: Any) -> None:
        import psutil

        while not self.stop.is_set():
            proc = flight.daemon
            if proc is not None and proc.poll() is None:
                with contextlib.suppress(psutil.Error):
                    p = psutil.Process(proc.pid)
                    if math.isnan(self.started_s):
                        self.started_s = p.create_time()
                    own = p.memory_info().rss / 2**20
                    kids = sum(c.memory_info().rss for c in p.children(recursive=True)) / 2**20
                    self.daemon_mb = max(self.daemon_mb, own)
                    self.children_mb = max(self.children_mb, kids)
                    self.total_mb = max(self.total_mb, own + kids)
            self.stop.wait(0.2)


def _log_line_time_s(path: Path, event: str) -> float:
    """Seconds since the epoch of the first daemon log line naming ``event`` (NaN: none)."""
    with contextlib.suppress(OSError):
        for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
            parts = line.split()
            if len(parts) > 3 and event in parts[:4]:
                stamp = parts[0].rstrip("Z")
                with contextlib.suppress(ValueError):
                    t = dt.datetime.fromisoformat(stamp).replace(tzinfo=dt.UTC)
                    return t.timestamp()
    return math.nan


def _nice_of(daemon_log: Path, asked: int) -> int:
    """The priority the daemon ran at: ``asked``, or 0 where ``nice`` could not set it (it
    says so first thing in the daemon's output)."""
    with contextlib.suppress(OSError):
        head = daemon_log.read_text(encoding="utf-8", errors="replace")[:2000]
        if asked and "nice: cannot set niceness" in head:
            return 0
    return asked


def _load(n: int) -> list[subprocess.Popen[bytes]]:
    """``n`` busy workers: stress-ng when installed, else plain Python loops."""
    if n <= 0:
        return []
    if shutil.which("stress-ng"):
        return [
            subprocess.Popen(
                ["stress-ng", "--cpu", str(n), "--timeout", "3600s", "--quiet"],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
        ]
    return [
        subprocess.Popen(
            [sys.executable, "-c", "while True: pass"],
            stdout=subprocess.DEVNULL,
            start_new_session=True,
        )
        for _ in range(n)
    ]


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    """End the load: each worker's whole process group (stress-ng's workers are children),
    SIGKILL for one still there 5 s after SIGTERM (a loaded machine is slow to wind down)."""
    import signal

    for sig in (signal.SIGTERM, signal.SIGKILL):
        for p in procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, sig)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(5.0)


def fly_phase(*, world: str, seed: int, cpu: int, workdir: Path, nice: int = 0) -> dict[str, Any]:
    """One flight with ``cpu`` busy workers beside it (0: idle), the daemon at ``nice``; its
    figures by name."""
    from ofpilot.record import LogReader
    from ofpilot.record.timing import log_timing
    from ofpilot.sitl.flight import Flight, FlightSpec
    from ofpilot.sitl.ground import GroundStationError

    load = _load(cpu)
    memory = _Memory()
    spec = FlightSpec(world=world, seed=seed, autopilot="fake", out_dir=workdir, daemon_nice=nice)
    flight = Flight(spec, workdir)
    sampler = threading.Thread(target=memory.watch, args=(flight,), daemon=True)
    sampler.start()
    error: str | None = None
    try:
        if load:
            time.sleep(1.0)  # the load is running before anything starts
        gcs = flight.begin()
        flight.watch(gcs)
        error = flight.result_error
    except (GroundStationError, OSError, RuntimeError) as e:
        error = str(e)
    finally:
        flight.end()
        memory.stop.set()
        sampler.join(2.0)
        load_avg = os.getloadavg()[0]
        _stop(load)
    out: dict[str, Any] = {
        "cpu_load_workers": cpu,
        "daemon_nice": _nice_of(workdir / "daemon.log", nice),
        "status": flight.judge.status,
        "min_distance_m": flight.judge.min_distance_m,
        "error": error,
        "rss_daemon_peak_mb": memory.daemon_mb,
        "rss_children_peak_mb": memory.children_mb,
        "rss_total_peak_mb": memory.total_mb,
        "start_to_first_sample_s": _log_line_time_s(workdir / "daemon.log", "flow_ready")
        - memory.started_s,
        "load_avg_1min": load_avg,
    }
    logs = sorted((workdir / "log").glob("*.mcap"))
    if logs:
        t = log_timing(LogReader(logs[-1]))
        out.update(
            stream_jitter_p99_ms=t["setpoint_period_jitter"].p99_ms,
            tick_sample_age_p99_ms=t["tick_newest_sample_age"].p99_ms,
            exposure_to_sample_p99_ms=t["flow_exposure_to_sample"].p99_ms,
            tick_to_setpoint_p99_ms=t["tick_to_setpoint"].p99_ms,
        )
        out["capture_to_decision_p99_ms"] = (
            out["exposure_to_sample_p99_ms"] + out["tick_to_setpoint_p99_ms"]
        )
    return out


def _verdict(key: str, value: float, phase: str) -> str:
    if key not in TARGETS or not math.isfinite(value):
        return ""
    if key == "stream_jitter_p99_ms" and phase != "loaded":
        return ""
    return "met" if value <= TARGETS[key] else "NOT met"


def format_report(report: dict[str, Any]) -> str:
    phases: dict[str, dict[str, Any]] = report["phases"]
    names = list(phases)
    lines = [f"machine: {machine_line()}", f"world {report['world']}, seed {report['seed']}"]
    head = f"{'figure':44s}" + "".join(f"{n:>16s}" for n in names) + f"{'target':>10s}"
    lines.append(head)
    for key, label in LABELS.items():
        row = f"{label:44s}"
        for n in names:
            v = phases[n].get(key, math.nan)
            cell = f"{v:.1f}" if isinstance(v, float | int) and math.isfinite(v) else "-"
            verdict = _verdict(key, float(v), n) if isinstance(v, float | int) else ""
            row += f"{cell + (' ' + verdict if verdict else ''):>16s}"
        target = TARGETS.get(key)
        row += f"{'<= ' + format(target, 'g') if target is not None else '':>10s}"
        lines.append(row)
    flights = "; ".join(
        f"{n}: {p['status']}, min distance {p['min_distance_m']:.2f} m"
        + (f" ({p['error']})" if p.get("error") else "")
        for n, p in phases.items()
    )
    lines.append(f"flights: {flights}")
    loaded = phases.get("loaded")
    if loaded is not None:
        tool = "stress-ng" if shutil.which("stress-ng") else "busy Python processes"
        lines.append(
            f"loaded: {loaded['cpu_load_workers']} workers of {tool} at nice 0 beside the "
            f"flight, the daemon at nice {loaded.get('daemon_nice', 0)}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    keep = args.out
    root = Path(keep) if keep is not None else Path(tempfile.mkdtemp(prefix="ofpilot-bench-"))
    report: dict[str, Any] = {
        "machine": machine_info(),
        "world": args.world,
        "seed": args.seed,
        "phases": {},
    }
    try:
        for phase in args.phases:
            workdir = root / phase
            workdir.mkdir(parents=True, exist_ok=True)
            report["phases"][phase] = fly_phase(
                world=args.world,
                seed=args.seed,
                cpu=args.cpu if phase == "loaded" else 0,
                workdir=workdir,
                nice=args.nice,
            )
    finally:
        if keep is None:
            shutil.rmtree(root, ignore_errors=True)
    if args.json:
        print(json.dumps(report, default=str))
    else:
        print(format_report(report))
    return 0
