"""``ofpilot bench daemon``'s own parts: reading the daemon's log lines, the load it starts,
and the report's verdicts against the targets (the flight itself is the sitl tests')."""

from __future__ import annotations

import contextlib
import math
import subprocess
import time
from pathlib import Path

import psutil
import pytest

from ofpilot.bench.daemon import UNIT_NICE, _load, _log_line_time_s, _nice_of, _stop, format_report


def test_the_first_line_naming_an_event_gives_its_time(tmp_path: Path) -> None:
    log = tmp_path / "daemon.log"
    log.write_text(
        "2026-12-21T19:13:27.097328Z [info     ] recording        directory=log\n"
        "2026-12-21T19:13:29.500000Z [info     ] flow_ready       compute_ms=41.0\n"
        "2026-12-21T19:13:30.000000Z [info     ] flow_ready       compute_ms=40.0\n"
        "a line that is no log line\n"
    )
    t = _log_line_time_s(log, "flow_ready")
    assert t - _log_line_time_s(log, "recording") == pytest.approx(2.402672, abs=1e-5)
    assert math.isnan(_log_line_time_s(log, "never_said"))
    assert math.isnan(_log_line_time_s(tmp_path / "missing.log", "flow_ready"))


def _tree(procs: list[subprocess.Popen[bytes]]) -> list[psutil.Process]:
    """The processes ``procs`` are and their children (stress-ng works in a child)."""
    out: list[psutil.Process] = []
    for p in procs:
        with contextlib.suppress(psutil.NoSuchProcess):
            root = psutil.Process(p.pid)
            out += [root, *root.children(recursive=True)]
    return out


def _runnable_share(ps: list[psutil.Process], window_s: float) -> dict[int, float]:
    """Of each process, the share of samples over ``window_s`` that found it runnable (on a
    core or waiting for one)."""
    runnable = {p.pid: 0 for p in ps}
    samples = 0
    end = time.monotonic() + window_s
    while time.monotonic() < end or samples < 20:
        for p in ps:
            with contextlib.suppress(psutil.NoSuchProcess):
                runnable[p.pid] += p.status() == psutil.STATUS_RUNNING
        samples += 1
        time.sleep(0.01)
    return {pid: n / samples for pid, n in runnable.items()}


def _cpu_s(p: psutil.Process) -> float:
    """CPU time ``p`` has used, s (0 once it is gone)."""
    try:
        t = p.cpu_times()
    except psutil.NoSuchProcess:
        return 0.0
    return float(t.user + t.system)


def _running(p: psutil.Process) -> bool:
    try:
        return p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_the_load_it_starts_is_busy_and_stopped() -> None:
    # Busy is always runnable -- on a core, or waiting for one -- not a share of a core: beside
    # other people's load a busy worker gets only its turn (a 0.1 s cpu_percent of one read
    # 30 % on a machine loaded far beyond its two cores), and that is the machine's doing.
    # A process that sleeps (stress-ng's own parent, a load that does nothing) is runnable in
    # few samples; one that has exited is not there at all.
    procs = _load(1)
    tree: list[psutil.Process] = []
    try:
        assert procs
        deadline = time.monotonic() + 30.0  # stress-ng starts its worker late on a busy machine
        while True:
            tree = _tree(procs)
            shares = _runnable_share(tree, 1.0)
            busy = [p for p in tree if shares[p.pid] >= 0.9]
            if busy or time.monotonic() > deadline:
                break
        assert busy, f"no worker stays runnable (runnable share by pid: {shares})"
        assert all(_cpu_s(p) > 0.0 for p in busy), "a busy worker gets onto a core"
    finally:
        _stop(procs)
    assert all(p.poll() is not None for p in procs)
    _, alive = psutil.wait_procs(tree, timeout=10.0)
    assert [p for p in alive if _running(p)] == [], "every worker ends"
    assert _load(0) == []


def test_the_report_says_which_targets_are_met() -> None:
    phase = {
        "cpu_load_workers": 0,
        "status": "goal",
        "min_distance_m": 0.6,
        "error": None,
        "stream_jitter_p99_ms": 8.4,
        "tick_sample_age_p99_ms": 12.0,
        "capture_to_decision_p99_ms": 57.0,
        "rss_total_peak_mb": 420.0,
        "start_to_first_sample_s": 3.0,
    }
    report = {
        "world": "l-shape",
        "seed": 0,
        "phases": {"idle": phase, "loaded": {**phase, "cpu_load_workers": 2}},
    }
    text = format_report(report)
    rows = {line[:44].strip(): line[44:] for line in text.splitlines()}
    jitter = rows["setpoint-stream jitter p99 [ms]"]
    assert jitter.count("NOT met") == 1, "the jitter target is the loaded phase's"
    assert rows["newest sample's age at the tick p99 [ms]"].count(" met") == 2
    assert rows["peak RSS, together [MB]"].count("NOT met") == 2
    assert rows["process start -> first flow sample [s]"].count("NOT met") == 0
    assert "loaded: 2 workers" in text


def test_the_daemon_is_benchmarked_at_the_units_priority() -> None:
    unit = (Path(__file__).parents[1] / "systemd" / "ofpilot.service").read_text()
    assert f"Nice={UNIT_NICE}" in unit.splitlines()


def test_a_priority_that_could_not_be_raised_is_reported_as_the_normal_one(
    tmp_path: Path,
) -> None:
    log = tmp_path / "daemon.log"
    log.write_text("nice: cannot set niceness: Permission denied\n2026-12-21T19:13:27Z [info] x\n")
    assert _nice_of(log, -5) == 0
    log.write_text("2026-12-21T19:13:27Z [info] recording\n")
    assert _nice_of(log, -5) == -5
    assert _nice_of(tmp_path / "missing.log", -5) == -5
