"""HEARTBEAT + CURRENT_MODE -> ModeStatus (``ModeReports``, both backends), the MAVSDK
backend's raw-message callbacks fed by hand, and ``SourceLatch`` (no sockets)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from ofpilot.link.config import LinkConfig
from ofpilot.link.mavsdk_backend import MavsdkLink
from ofpilot.link.modes import px4_custom_mode
from ofpilot.link.transport import SourceLatch
from ofpilot.link.types import ModeReports, ModeStatus

OFF, LOITER = px4_custom_mode("OFFBOARD"), px4_custom_mode("AUTO.LOITER")


def test_reports_merge_heartbeat_and_current_mode() -> None:
    r = ModeReports("px4")
    # Before the first heartbeat arming is unknown: no item, but the intended mode is kept.
    assert r.current_mode(0.0, custom_mode=LOITER, intended_custom_mode=OFF) is None
    hb = r.heartbeat(0.2, custom_mode=LOITER, armed=True, system_status=5)
    assert hb == ModeStatus(0.2, "AUTO.LOITER", True, LOITER, "OFFBOARD", 5)
    assert hb.failsafe is True
    cm = r.current_mode(0.5, custom_mode=OFF, intended_custom_mode=OFF)
    assert cm == ModeStatus(0.5, "OFFBOARD", True, OFF, "OFFBOARD", 5)  # status: last heartbeat
    # An intended mode of 0 is "not known"; so is one older than intended_max_age_s.
    cm0 = r.current_mode(0.7, custom_mode=OFF, intended_custom_mode=0)
    assert cm0 is not None
    assert cm0.intended_mode is None
    r.current_mode(1.0, custom_mode=OFF, intended_custom_mode=OFF)
    assert (
        r.heartbeat(3.9, custom_mode=OFF, armed=True, system_status=4).intended_mode == "OFFBOARD"
    )
    late = r.heartbeat(4.1, custom_mode=OFF, armed=True, system_status=4)
    assert late.intended_mode is None
    assert late.failsafe is False
    assert ModeStatus(0.0, "OFFBOARD", True).failsafe is None  # status not known


def raw(name: str, fields: dict[str, object], *, component: int = 1) -> SimpleNamespace:
    return SimpleNamespace(
        message_name=name,
        system_id=1,
        component_id=component,
        fields_json=json.dumps({"message_name": name, **fields}),
    )


def test_mavsdk_raw_heartbeat_and_current_mode_become_mode_statuses() -> None:
    link = MavsdkLink(LinkConfig(url="udp://:14540", autopilot="px4"), clock=lambda: 7.0)
    hb = {"custom_mode": LOITER, "base_mode": 157, "system_status": 5, "type": 2}
    link._on_raw_heartbeat(raw("HEARTBEAT", hb))
    s = link._modes.latest
    assert s == ModeStatus(7.0, "AUTO.LOITER", True, LOITER, None, 5)
    link._on_raw_current_mode(
        raw("CURRENT_MODE", {"custom_mode": LOITER, "intended_custom_mode": OFF})
    )
    s = link._modes.latest
    assert s is not None
    assert (s.mode, s.intended_mode, s.failsafe) == ("AUTO.LOITER", "OFFBOARD", True)
    # Another component of the vehicle (a gimbal's heartbeat) and garbage change nothing.
    link._on_raw_heartbeat(raw("HEARTBEAT", {**hb, "custom_mode": OFF}, component=154))
    bad = SimpleNamespace(system_id=1, component_id=1, fields_json="{not json")
    link._on_raw_heartbeat(bad)
    assert link._modes.latest is s
    assert link.bad_frames == 1


@pytest.mark.parametrize(
    ("frames", "accepted", "spoofed"),
    [
        # (address, system id) in arrival order; the first one latches.
        ([("a:1", 1), ("a:1", 1)], [True, True], 0),
        ([("a:1", 1), ("b:2", 1), ("a:2", 1), ("a:1", 1)], [True, False, False, True], 2),
        ([("a:1", 1), ("b:2", 255)], [True, True], 0),  # another system: not ours to judge
        ([(None, 1), (None, 1)], [True, True], 0),  # one fixed peer (serial, TCP client)
    ],
)
def test_source_latch(
    frames: list[tuple[str | None, int]], accepted: list[bool], spoofed: int
) -> None:
    latch = SourceLatch()
    got = []
    for addr, sysid in frames:
        latch.latch(addr, sysid)  # only the first call latches
        got.append(latch.accepts(addr, sysid))
    assert got == accepted
    assert latch.spoofed == spoofed
    assert latch.address == frames[0][0]
