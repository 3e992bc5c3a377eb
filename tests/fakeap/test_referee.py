"""The fake autopilot judges collisions against a world and says so (log and STATUSTEXT)."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import all as mavlink

from ofpilot.fakeap.autopilot import FakeAutopilotConfig
from ofpilot.fakeap.lockstep import LockstepFake
from ofpilot.sim.vehicle import HoverNoiseParams, VehicleParams

CLEAN = {"vehicle": VehicleParams(), "hover_noise": HoverNoiseParams(), "z_wander_m": 0.0}


def _fly_east(fake: LockstepFake, east_m: float, until_s: float) -> None:
    """Arm, take off in OFFBOARD and fly toward ``east_m`` (the L corridor's wall is at 1.5)."""
    c = fake.companion

    def sp(east: float) -> None:
        fake.send(
            c.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x9F8, 0.0, east, -1.5, 0, 0, 0, 0, 0, 0, 0, 0
            )
        )

    t = 0.0
    while t < 1.0:
        sp(0.0)
        t += 0.05
        fake.advance_to(t)
    fake.send(c.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
    fake.send(
        c.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    )
    while t < until_s:
        sp(0.0 if t < 6.0 else east_m)
        t += 0.05
        fake.advance_to(t)


def _statustexts(fake: LockstepFake) -> list[str]:
    return [m.text for _, m in fake.received if m.get_type() == "STATUSTEXT"]


def test_flying_into_the_wall_is_judged_a_collision_once() -> None:
    fake = LockstepFake(FakeAutopilotConfig(judge_world="l-shape", **CLEAN))
    _fly_east(fake, 1.4, 14.0)
    assert fake.ap.referee.collisions == 1
    assert fake.ap.referee.min_distance_m < 0.499
    texts = _statustexts(fake)
    assert len(texts) == 1
    assert texts[0].startswith("collision: ")


def test_a_flight_inside_the_corridor_is_no_collision() -> None:
    fake = LockstepFake(FakeAutopilotConfig(judge_world="l-shape", **CLEAN))
    _fly_east(fake, 0.5, 14.0)
    assert fake.ap.referee.collisions == 0
    # Judged from the moment the climb cleared the floor by the collision radius.
    assert 0.499 <= fake.ap.referee.min_distance_m < 0.6
    assert _statustexts(fake) == []


def test_without_a_world_nothing_is_judged() -> None:
    fake = LockstepFake(FakeAutopilotConfig(**CLEAN))
    _fly_east(fake, 1.4, 14.0)
    assert fake.ap.referee.collisions == 0
    assert math.isinf(fake.ap.referee.min_distance_m)


def test_contacts_in_the_offboard_mode_are_counted_apart() -> None:
    # A real-flight table judges from the engage on: a brush with the wall during the
    # operator's takeoff and hover is a collision, but not one ofpilot flew.
    from ofpilot.fakeap.referee import Referee
    from ofpilot.sim.vehicle import TruthState
    from ofpilot.sim.world import load_world

    r = Referee(load_world("l-shape"))
    track = [  # east of the corridor's centre line, at 1.5 m; the east wall is at 1.5 m
        (0.0, False),
        (1.3, False),  # 0.2 m from the wall: a contact in Hold
        (0.0, False),
        (0.0, True),  # switched to the offboard mode
        (0.8, True),  # 0.7 m: clear
        (1.1, True),  # 0.4 m: a contact ofpilot flew
        (1.2, True),  # the same contact
    ]
    for k, (east, offboard) in enumerate(track):
        r.judge(TruthState(0.1 * k, 2.0, east, -1.5), flying=True, offboard=offboard)
    assert r.collisions == 2
    assert r.collisions_offboard == 1
    assert r.min_distance_m == pytest.approx(0.2)
    assert r.min_distance_offboard_m == pytest.approx(0.3)
    assert Referee(None).collisions_offboard == 0
