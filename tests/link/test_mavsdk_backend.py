"""The MAVSDK backend's telemetry assembly, fed MAVSDK-shaped objects by hand (no sockets)."""

from __future__ import annotations

from types import SimpleNamespace

from ofpilot.link.config import LinkConfig
from ofpilot.link.mavsdk_backend import MavsdkLink


def test_no_vehicle_state_before_real_body_rates() -> None:
    link = MavsdkLink(LinkConfig(url="udp://:14540", autopilot="px4"), clock=lambda: 5.0)
    pv = SimpleNamespace(
        position=SimpleNamespace(north_m=1.0, east_m=2.0, down_m=-3.0),
        velocity=SimpleNamespace(north_m_s=0.1, east_m_s=0.2, down_m_s=0.3),
    )
    link._on_attitude(SimpleNamespace(roll_deg=1.0, pitch_deg=2.0, yaw_deg=90.0))
    link._on_pos_vel(pv)
    assert link._states.latest is None  # attitude alone: rates unknown, nothing published
    link._on_rates(SimpleNamespace(roll_rad_s=0.1, pitch_rad_s=-0.2, yaw_rad_s=0.3))
    link._on_pos_vel(pv)
    s = link._states.latest
    assert s is not None
    assert (s.roll_rate_rad_s, s.pitch_rate_rad_s, s.yaw_rate_rad_s) == (0.1, -0.2, 0.3)
    assert s.north_m == 1.0
