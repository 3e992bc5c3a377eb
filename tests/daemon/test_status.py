"""What a person at the terminal sees while the daemon flies: the status line, and the log
lines for holds (whatever decided them) and for a re-engage that restarts the mission."""

from __future__ import annotations

import io
import math
import threading
import time
from dataclasses import replace
from typing import Any

import pytest
import structlog
from structlog.testing import capture_logs

from ofpilot.config import OfpilotConfig
from ofpilot.daemon.status import Status, TerminalStatus, format_status, status_wanted
from ofpilot.daemon.supervisor import Daemon
from ofpilot.link.types import LinkHealth
from ofpilot.logs import configure_logging, set_line_guard
from ofpilot.messages import Hold, VehicleState

BASE = Status(
    state="engaged",
    offboard_mode="OFFBOARD",
    mode="OFFBOARD",
    armed=True,
    hold_reason=None,
    faults=(),
    flow_hz=7.96,
    link_connected=True,
    heartbeat_age_s=0.4,
    telemetry_age_s=0.021,
    altitude_m=1.534,
    waypoint_index=0,
    waypoint_count=2,
    waypoint_distance_m=8.26,
)


def test_engaged_and_guiding_shows_waypoint_flow_link_and_altitude() -> None:
    assert format_status(BASE) == (
        "ENGAGED guiding | wp 1/2 8.3 m | flow 8.0 Hz | link ok, pose 21 ms | alt 1.53 m"
    )


@pytest.mark.parametrize(
    ("change", "shown"),
    [
        ({"hold_reason": "outside fence"}, "ENGAGED holding: outside fence | "),
        ({"hold_reason": "texture below gate"}, "ENGAGED holding: texture below gate | "),
        (
            {"state": "faulted", "faults": ("telemetry_stale",)},
            "FAULT telemetry_stale: holding until the operator engages again | ",
        ),
        ({"state": "taken_over", "mode": "POSCTL"}, "TAKEN OVER (POSCTL): not commanding | "),
        (
            {"state": "waiting", "mode": "POSCTL", "armed": False},
            "WAITING for OFFBOARD (POSCTL, disarmed) | ",
        ),
        (
            {"state": "waiting", "mode": None, "faults": ("pose_stale",)},
            "WAITING for OFFBOARD (mode ?, armed; fault pose_stale) | ",
        ),
    ],
)
def test_the_state_says_what_the_daemon_does_and_why(change: dict[str, Any], shown: str) -> None:
    assert format_status(replace(BASE, **change)).startswith(shown)


@pytest.mark.parametrize(
    ("change", "shown"),
    [
        ({"link_connected": False}, "link LOST, pose 21 ms"),
        ({"link_connected": None}, "link ?, pose 21 ms"),
        ({"heartbeat_age_s": 2.5}, "link late 2.5 s, pose 21 ms"),
        ({"telemetry_age_s": 3.21}, "link ok, pose STALE 3.2 s"),
        ({"telemetry_age_s": math.inf}, "link ok, no pose"),
        ({"altitude_m": math.nan}, "alt ?"),
        ({"waypoint_index": -1}, "wp 2/2 reached"),
        ({"waypoint_distance_m": math.nan}, "| wp 1/2 |"),
        ({"flow_hz": 0.0}, "flow 0.0 Hz"),
    ],
)
def test_link_pose_and_mission_figures(change: dict[str, Any], shown: str) -> None:
    assert shown in format_status(replace(BASE, **change))


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize(
    ("stream", "environ", "enabled", "wanted"),
    [
        (_Tty(), {"TERM": "xterm"}, True, True),
        (io.StringIO(), {"TERM": "xterm"}, True, False),  # piped or redirected
        (_Tty(), {"INVOCATION_ID": "0f3a"}, True, False),  # systemd
        (_Tty(), {"JOURNAL_STREAM": "8:1234"}, True, False),  # systemd, journal on stdout
        (_Tty(), {"TERM": "dumb"}, True, False),
        (_Tty(), {}, False, False),  # --no-status / daemon.status_line = false
    ],
)
def test_the_line_is_shown_only_on_a_persons_terminal(
    stream: io.StringIO, environ: dict[str, str], enabled: bool, wanted: bool
) -> None:
    assert status_wanted(stream, environ, enabled=enabled) is wanted


def _wait(cond: Any, timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.005)


def test_terminal_line_is_redrawn_in_place_cut_to_width_and_cleared_for_log_lines() -> None:
    out = io.StringIO()
    status = TerminalStatus(out, width=lambda: 11)
    try:
        status.show("ENGAGED guiding | flow 8.0 Hz")
        _wait(lambda: out.getvalue().endswith("\x1b[K"))
        assert out.getvalue() == "\rENGAGED gu\x1b[K"  # one column left free: no wrap
        with status.around_log_line():
            out.write("a log line\n")
        # Cleared before the log line, drawn again after it.
        _wait(lambda: out.getvalue().count("\rENGAGED gu\x1b[K") == 2)
        assert out.getvalue() == "\rENGAGED gu\x1b[K\r\x1b[Ka log line\n\rENGAGED gu\x1b[K"
    finally:
        status.close()
    assert out.getvalue().endswith("\r\x1b[K")  # nothing left on the line at exit


class _StuckTerminal(io.StringIO):
    """A terminal that stops taking output (flow control, a dead SSH link)."""

    def __init__(self) -> None:
        super().__init__()
        self.release = threading.Event()
        self.writing = threading.Event()

    def write(self, s: str) -> int:
        self.writing.set()
        self.release.wait(10.0)
        return super().write(s)


def test_a_stuck_terminal_never_blocks_the_caller() -> None:
    term = _StuckTerminal()
    status = TerminalStatus(term, width=lambda: 80)
    try:
        status.show("first")
        assert term.writing.wait(5.0)  # the writer thread is stuck in write()
        t0 = time.monotonic()
        for i in range(100):
            status.show(f"line {i}")
        with status.around_log_line():
            pass
        assert time.monotonic() - t0 < 0.5
    finally:
        term.release.set()
        status.close()


def test_log_lines_go_through_the_line_guard(capsys: pytest.CaptureFixture[str]) -> None:
    calls: list[str] = []

    class _Guard:
        def __enter__(self) -> None:
            calls.append("enter")

        def __exit__(self, *exc: object) -> None:
            calls.append("exit")

    configure_logging()
    set_line_guard(_Guard)
    try:
        structlog.get_logger("t").warning("holding", reason="outside fence")
    finally:
        set_line_guard(None)
    assert calls == ["enter", "exit"]
    assert "holding" in capsys.readouterr().err


# -- the daemon's side ---------------------------------------------------------------------


class _Link:
    """What constructing the daemon reads of a link (nothing here connects)."""

    kind = "px4"
    offboard_mode = "OFFBOARD"
    repeats_last_setpoint = False


def _state(t_s: float, north_m: float, east_m: float = 0.0, down_m: float = -1.5) -> VehicleState:
    return VehicleState(t_s, north_m, east_m, down_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _engaged_daemon(**daemon: Any) -> Daemon:
    config = OfpilotConfig.model_validate(
        {"daemon": {"waypoints": [{"north_m": 10.0, "east_m": 0.0}], **daemon}}
    )
    d = Daemon(config, camera=None, link=_Link(), recorder=None, clock=lambda: 0.0)  # type: ignore[arg-type]
    m = d.streamer.machine
    m.state = "engaged"
    m.origin = _state(0.0, 0.0, down_m=0.0)
    return d


def test_a_hold_outside_the_fence_is_logged_with_the_distance() -> None:
    d = _engaged_daemon(fence_radius_m=5.0)
    d.latest = _state(10.0, 6.0, 2.0)
    with capture_logs() as logs:
        d._tick(10.0)
    holds = [e for e in logs if e["event"] == "holding"]
    assert holds == [
        {
            "event": "holding",
            "log_level": "warning",
            "reason": "outside fence",
            "distance_m": 6.3,
            "fence_radius_m": 5.0,
        }
    ]
    assert d.status(10.0, flow_hz=0.0).hold_reason == "outside fence"


def test_a_hold_is_logged_when_it_begins_not_at_every_tick() -> None:
    d = _engaged_daemon(fence_radius_m=5.0)
    with capture_logs() as logs:
        for t in range(10, 15):
            d.latest = _state(float(t), 6.0)
            d._tick(float(t))
    assert [e["event"] for e in logs].count("holding") == 1
    assert d.stats.holds == {"outside fence": 5}


def test_a_flickering_hold_is_counted_and_the_count_said_later() -> None:
    d = _engaged_daemon()
    t = 0.0
    with capture_logs() as logs:
        for _ in range(4):  # hold, "command", hold, ... within HOLD_LOG_REPEAT_S
            t += 1.0
            d._note_decision(t, Hold(t, "texture below gate"), None)
            t += 1.0
            d._note_decision(t, Hold(t, "no flow samples"), None)
        t += 20.0
        d._note_decision(t, Hold(t, "texture below gate"), None)
    texture = [e for e in logs if e.get("reason") == "texture below gate"]
    assert len(texture) == 2
    assert texture[1]["not_logged_since"] == 3


def test_a_reengage_says_the_mission_starts_over_from_the_current_pose() -> None:
    d = _engaged_daemon()
    with capture_logs() as logs:
        d._start_mission(1.0, _state(1.0, 0.0))
        d._start_mission(30.0, _state(30.0, 4.0, 1.0, -2.0))
    started, restarted = logs[0], logs[1]
    assert started["event"] == "mission_started"
    assert restarted["event"] == "mission_restarted"
    assert restarted["log_level"] == "warning"
    assert restarted["engagement"] == 2
    assert (restarted["origin_north_m"], restarted["origin_east_m"]) == (4.0, 1.0)
    assert "starts over at waypoint 1" in restarted["message"]
    assert "relative to the pose at this engage" in restarted["message"]


def test_status_snapshot_from_the_daemon_state() -> None:
    d = _engaged_daemon()
    d._start_mission(0.0, d.streamer.machine.origin)
    d._engage_origin = d.streamer.machine.origin
    d.latest = _state(9.9, 2.0, 0.0, -1.5)
    d.health = LinkHealth(9.5, True, 0.2)
    s = d.status(10.0, flow_hz=8.0)
    assert s.state == "engaged"
    assert s.hold_reason is None
    assert s.telemetry_age_s == pytest.approx(0.1)
    assert s.heartbeat_age_s == pytest.approx(0.7)
    assert s.altitude_m == pytest.approx(1.5)
    assert (s.waypoint_index, s.waypoint_count) == (0, 1)
    assert s.waypoint_distance_m == pytest.approx(math.hypot(8.0, 1.5))
