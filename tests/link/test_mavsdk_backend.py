"""The MAVSDK backend's telemetry assembly, fed MAVSDK-shaped objects by hand (no sockets)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import structlog

from ofpilot.link.config import LinkConfig
from ofpilot.link.mavsdk_backend import MavsdkLink


def test_no_vehicle_state_before_real_body_rates() -> None:
    link = MavsdkLink(LinkConfig(url="udp://:14540", autopilot="px4"), clock=lambda: 5.0)
    pv = SimpleNamespace(
        position=SimpleNamespace(north_m=1.0, east_m=2.0, down_m=-3.0),
        velocity=SimpleNamespace(north_m_s=0.1, east_m_s=0.2, down_m_s=0.3),
    )
    link._on_attitude(SimpleNamespace(roll_deg=1.0, pitch_deg=2.0, yaw_deg=90.0), 5.0)
    link._on_pos_vel(pv, 5.0)
    assert link._states.latest is None  # attitude alone: rates unknown, nothing published
    link._on_rates(SimpleNamespace(roll_rad_s=0.1, pitch_rad_s=-0.2, yaw_rad_s=0.3))
    link._on_pos_vel(pv, 5.0)
    s = link._states.latest
    assert s is not None
    assert (s.roll_rate_rad_s, s.pitch_rate_rad_s, s.yaw_rate_rad_s) == (0.1, -0.2, 0.3)
    assert s.north_m == 1.0


class _BackloggedLoop:
    """An event loop that runs what MAVSDK's thread handed it only when told (a stall)."""

    def __init__(self) -> None:
        self.queue: list[tuple[Callable[..., None], tuple[Any, ...]]] = []

    def call_soon_threadsafe(self, fn: Callable[..., None], *args: Any) -> None:
        self.queue.append((fn, args))

    def run_backlog(self) -> None:
        queue, self.queue = self.queue, []
        for fn, args in queue:
            fn(*args)


class _Telemetry:
    """MAVSDK's Telemetry plugin as ``_subscribe`` uses it: keeps each callback."""

    def __init__(self) -> None:
        self.callbacks: dict[str, Callable[[Any, Any], None]] = {}

    def __getattr__(self, name: str) -> Callable[..., Any]:
        if name.startswith("subscribe_"):
            topic = name.removeprefix("subscribe_")
            return lambda cb: self.callbacks.setdefault(topic, cb) and topic
        return lambda handle: None


def test_a_pose_read_from_the_loops_backlog_keeps_its_arrival_time() -> None:
    """A stalled event loop reads the pose 0.9 s after MAVSDK's thread got it: it must be
    stamped 0.9 s old (held as stale where it is used), not fresh at the read."""
    now = [5.0]
    link = MavsdkLink(LinkConfig(url="udp://:14540", autopilot="px4"), clock=lambda: now[0])
    loop, tel = _BackloggedLoop(), _Telemetry()
    link._loop, link._telemetry, link._direct = loop, tel, None  # type: ignore[assignment]
    link._subscribe()
    cb = tel.callbacks
    cb["attitude_angular_velocity_body"](
        SimpleNamespace(roll_rad_s=0.0, pitch_rad_s=0.0, yaw_rad_s=0.0), None
    )
    cb["attitude_euler"](
        SimpleNamespace(roll_deg=0.0, pitch_deg=0.0, yaw_deg=0.0, timestamp_us=1_000_000), None
    )
    cb["position_velocity_ned"](
        SimpleNamespace(
            position=SimpleNamespace(north_m=1.0, east_m=0.0, down_m=-2.0),
            velocity=SimpleNamespace(north_m_s=1.0, east_m_s=0.0, down_m_s=0.0),
        ),
        None,
    )
    now[0] = 5.9  # the loop gets round to it
    loop.run_backlog()
    s = link._states.latest
    assert s is not None
    assert s.time_s == 5.0
    a = link._attitudes.latest
    assert a is not None
    assert a.time_s == 5.0


def test_mavsdk_warnings_repeated_while_the_autopilot_is_gone_are_counted_not_flooded() -> None:
    """610 "Sending message failed" in 25 s (the autopilot gone): one line per 10 s, each
    after the first saying how many it stood for; other lines and debug lines unaffected."""
    from mavsdk import LogLevel
    from structlog.testing import capture_logs

    from ofpilot.link.mavsdk_backend import RepeatLimiter, mavsdk_log_handler

    now = [0.0]
    handler = mavsdk_log_handler(RepeatLimiter(period_s=10.0), clock=lambda: now[0])
    # Debug lines pass whatever level an earlier test configured (capture_logs keeps the
    # configured wrapper, whose level filter would drop them).
    saved = structlog.get_config()
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.DEBUG))
    try:
        with capture_logs() as logs:
            for i in range(610):
                now[0] = i * 25.0 / 610
                handler(LogLevel.WARN, "Sending message failed", None, 0)
                if i == 300:
                    handler(LogLevel.ERROR, "Connection lost", None, 0)
                    handler(LogLevel.DEBUG, "tick", None, 0)
    finally:
        structlog.configure(**saved)
    warned = [e for e in logs if e["log_level"] == "warning"]
    failed = [e for e in warned if e["message"] == "Sending message failed"]
    assert len(failed) == 3  # at 0, 10 and 20 s
    assert "repeated" not in failed[0]
    assert sum(e.get("repeated", 0) for e in failed) + len(failed) < 610
    assert all(e["repeated"] > 200 for e in failed[1:])
    assert [e["message"] for e in warned if e["message"] != "Sending message failed"] == [
        "Connection lost"
    ]
    assert [e["message"] for e in logs if e["log_level"] == "debug"] == ["tick"]
