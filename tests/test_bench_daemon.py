"""``ofpilot bench daemon``'s own parts: reading the daemon's log lines, the load it starts,
and the report's verdicts against the targets (the flight itself is the sitl tests')."""

from __future__ import annotations

import math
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


def test_the_load_it_starts_is_busy_and_stopped() -> None:
    procs = _load(1)
    try:
        assert procs
        time.sleep(1.0)
        cpu = sum(
            psutil.Process(p.pid).cpu_percent(interval=0.5)
            + sum(c.cpu_percent(interval=0.1) for c in psutil.Process(p.pid).children())
            for p in procs
        )
        assert cpu > 30.0, "a busy worker uses a core"
    finally:
        _stop(procs)
    assert all(p.poll() is not None for p in procs)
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
