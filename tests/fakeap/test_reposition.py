"""The fake's PX4 answers a ground station's "go to location" (DO_REPOSITION) as PX4 does, and
streams GLOBAL_POSITION_INT on its onboard link as the recorded PX4 did."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import all as mavlink

from ofpilot.fakeap.autopilot import FakeAutopilotConfig
from ofpilot.fakeap.lockstep import LockstepFake
from ofpilot.link.truth import GlobalOrigin, global_from_local, local_ned_m
from ofpilot.sim.vehicle import HoverNoiseParams, VehicleParams

CLEAN = {"vehicle": VehicleParams(), "hover_noise": HoverNoiseParams(), "z_wander_m": 0.0}


def _airborne(fake: LockstepFake) -> None:
    """Armed and taken off to MIS_TAKEOFF_ALT (2.5 m), holding in AUTO.LOITER."""
    c = fake.companion
    fake.send(c.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                    0, 0, 0))  # fmt: skip
    fake.send(c.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0))
    fake.advance_to(fake.now_s + 15.0)
    assert fake.ap.mode == "AUTO.LOITER"


def _reposition(fake: LockstepFake, north: float, east: float, up: float, *, flags: int) -> int:
    """DO_REPOSITION to a local point (via the fake's origin); the ACK's result."""
    o = fake.ap.config.local_origin
    lat, lon, alt = global_from_local(GlobalOrigin(*o), north_m=north, east_m=east, down_m=-up)
    n0 = len(fake.of_type("COMMAND_ACK"))
    fake.send(
        fake.companion.command_int_encode(
            1, 1, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
            -1.0, flags, 0.0, 90.0, round(lat * 1e7), round(lon * 1e7), alt,
        )
    )  # fmt: skip
    fake.advance_to(fake.now_s + 0.05)
    acks = [m for _, m in fake.of_type("COMMAND_ACK")[n0:] if m.command == 192]
    assert len(acks) == 1
    return int(acks[0].result)


def test_reposition_flies_to_the_point_and_holds_there() -> None:
    fake = LockstepFake(FakeAutopilotConfig(**CLEAN))
    _airborne(fake)
    ground_up = -fake.ap.vehicle.ground_down_m
    flag = mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    assert _reposition(fake, 1.0, -0.6, ground_up + 1.5, flags=flag) == mavlink.MAV_RESULT_ACCEPTED
    fake.advance_to(fake.now_s + 10.0)
    n, e, d, yaw = fake.ap.reported_pose()
    assert math.dist((n, e, -d), (1.0, -0.6, ground_up + 1.5)) < 0.1
    assert abs(yaw - math.pi / 2) < 0.05
    assert fake.ap.mode == "AUTO.LOITER"


def test_reposition_without_the_mode_flag_is_unsupported_and_disarmed_only_switches() -> None:
    # As PX4 v1.16's commander: param2 must be exactly CHANGE_MODE; its navigator keeps no
    # point while disarmed.
    fake = LockstepFake(FakeAutopilotConfig(**CLEAN))
    flag = mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    assert _reposition(fake, 1.0, 0.0, 1.5, flags=flag) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.ap.mode == "AUTO.LOITER"
    fake.advance_to(fake.now_s + 3.0)
    assert not fake.ap.armed
    assert fake.ap.reported_pose()[0] == 0.0  # still on the ground where it was
    _airborne(fake)
    posctl = 3  # PX4's main mode POSCTL
    c = fake.companion
    fake.send(c.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, posctl, 0, 0, 0, 0, 0))
    fake.advance_to(fake.now_s + 0.1)
    assert fake.ap.mode == "POSCTL"
    assert _reposition(fake, 1.0, 0.0, 1.5, flags=0) == mavlink.MAV_RESULT_UNSUPPORTED
    assert _reposition(fake, 1.0, 0.0, 1.5, flags=3) == mavlink.MAV_RESULT_UNSUPPORTED
    assert fake.ap.mode == "POSCTL"


def test_global_position_int_is_the_local_estimate_at_the_origin() -> None:
    fake = LockstepFake(FakeAutopilotConfig(**CLEAN, estimate_offset_m=(0.4, -0.2, 0.0)))
    _airborne(fake)
    fake.advance_to(fake.now_s + 1.0)
    recent = [m for t, m in fake.of_type("GLOBAL_POSITION_INT") if t > fake.now_s - 1.0]
    assert 40 <= len(recent) <= 55  # ~48 Hz, as the recorded PX4's onboard link
    g = recent[-1]
    local = [m for _, m in fake.of_type("LOCAL_POSITION_NED")][-1]
    north, east, down = local_ned_m(
        GlobalOrigin(*fake.ap.config.local_origin),
        lat_deg=g.lat / 1e7,
        lon_deg=g.lon / 1e7,
        alt_m=g.alt / 1000.0,
    )
    # The estimate, offset and all: the same point LOCAL_POSITION_NED reports.
    assert math.dist((north, east, down), (local.x, local.y, local.z)) < 0.05
    assert g.relative_alt / 1000.0 > 2.0
