"""The PX4-like vehicle response, the hover noise, and the fake's PX4 mode reporting, in
lockstep (no sockets; the recordings' comparison is test_px4_recordings.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import all as mavlink

from ofpilot.fakeap.autopilot import FakeAutopilotConfig
from ofpilot.fakeap.lockstep import LockstepFake
from ofpilot.link.modes import px4_custom_mode
from ofpilot.messages import Setpoint
from ofpilot.sim.vehicle import (
    PX4_SIH_NOISE,
    PX4_SIH_VEHICLE,
    HoverNoise,
    HoverNoiseParams,
    TruthState,
    VehicleParams,
    step,
)

DT = 0.01


def fly(s: TruthState, sp: Setpoint, seconds: float) -> list[TruthState]:
    out = []
    for _ in range(round(seconds / DT)):
        s = step(s, sp, DT, PX4_SIH_VEHICLE)
        out.append(s)
    return out


def test_px4_response_reaches_the_target_with_overshoot_and_limits() -> None:
    # The velocity integrator that fought the drag unwinds slowly: a long tail, as PX4's.
    states = fly(TruthState(0.0, 0.0, 0.0, -1.5), Setpoint(0.0, 3.0, 0.0, -1.5, 1.0), 20.0)
    end = states[-1]
    assert (end.north_m, end.east_m, end.down_m) == pytest.approx((3.0, 0.0, -1.5), abs=0.02)
    assert end.yaw_rad == pytest.approx(1.0, abs=0.01)
    north = np.array([s.north_m for s in states])
    assert 0.02 < north.max() - 3.0 < 0.4  # PX4 overshoots a 3 m step
    tilt = np.array([math.hypot(s.roll_rad, s.pitch_rad) for s in states])
    assert tilt.max() <= PX4_SIH_VEHICLE.mpc_tiltmax_air_rad + 1e-6
    yaw_rate = np.array([abs(s.yaw_rate_rad_s) for s in states])
    assert yaw_rate.max() <= PX4_SIH_VEHICLE.mc_yawrate_max_rad_s + 1e-6
    assert np.abs(np.diff([s.pitch_rad for s in states])).max() / DT <= math.radians(220) + 1e-6


@pytest.mark.parametrize(
    ("yaw", "target", "sign_pitch", "sign_roll"),
    [
        (0.0, (1.0, 0.0), -1, 0),  # forward: nose down
        (0.0, (0.0, 1.0), 0, 1),  # to the right: right wing down
        (math.pi / 2, (0.0, 1.0), -1, 0),  # east at yaw 90 deg is forward
        (math.pi / 2, (1.0, 0.0), 0, -1),  # north at yaw 90 deg is to the left
    ],
)
def test_px4_response_leans_with_px4s_signs(
    yaw: float, target: tuple[float, float], sign_pitch: int, sign_roll: int
) -> None:
    s = TruthState(0.0, 0.0, 0.0, -1.5, yaw_rad=yaw)
    s = fly(s, Setpoint(0.0, target[0], target[1], -1.5, yaw), 0.3)[-1]
    for angle, sign in ((s.pitch_rad, sign_pitch), (s.roll_rad, sign_roll)):
        if sign:
            assert math.copysign(1.0, angle) == sign
            assert abs(angle) > math.radians(3)
        else:
            assert abs(angle) < math.radians(0.5)


def test_the_kinematic_response_stays_the_default() -> None:
    assert VehicleParams().response == "kinematic"
    s = TruthState(0.0, 0.0, 0.0, -1.5)
    nxt = step(s, Setpoint(0.0, 3.0, 0.0, -1.5, 0.0), 0.02, VehicleParams())
    assert (nxt.vel_int_n_m_s2, nxt.accel_d_m_s2, nxt.yaw_acc_rad_s2) == (0.0, 0.0, 0.0)


def test_hover_noise_is_seeded_and_has_its_sds() -> None:
    a, b = HoverNoise(PX4_SIH_NOISE, seed=4), HoverNoise(PX4_SIH_NOISE, seed=4)
    samples = [a.step(DT) for _ in range(30_000)]
    assert samples[:50] == [b.step(DT) for _ in range(50)]
    p = PX4_SIH_NOISE
    roll_rate = np.array([x.roll_rate_rad_s for x in samples])
    want = math.hypot(p.roll_rate_lf_sd_rad_s, p.roll_rate_hf_sd_rad_s)
    assert roll_rate.std() == pytest.approx(want, rel=0.15)
    pitch_rate = np.array([x.pitch_rate_rad_s for x in samples])
    want = math.hypot(p.pitch_rate_lf_sd_rad_s, p.pitch_rate_hf_sd_rad_s)
    assert pitch_rate.std() == pytest.approx(want, rel=0.15)
    north = np.array([x.north_m for x in samples])  # 300 s: ~40 correlation times
    assert north.std() == pytest.approx(p.wander_xy_sd_m, rel=0.5)
    quiet = HoverNoise(HoverNoiseParams(), seed=1).step(DT)
    assert quiet == replace(quiet, north_m=0.0, roll_rate_rad_s=0.0, pitch_rad=0.0)


def test_a_named_vehicle_flies_without_noise_unless_asked() -> None:
    assert FakeAutopilotConfig().vehicle_params() is PX4_SIH_VEHICLE
    assert FakeAutopilotConfig().hover_noise_params() is PX4_SIH_NOISE
    assert FakeAutopilotConfig(vehicle=VehicleParams()).hover_noise_params() is None
    assert FakeAutopilotConfig(personality="ardupilot").vehicle_params() == VehicleParams()
    assert FakeAutopilotConfig(personality="ardupilot").hover_noise_params() is None


def modes_seen(fake: LockstepFake, since: float) -> list[tuple[int, int]]:
    return [
        (m.custom_mode, m.intended_custom_mode)
        for t, m in fake.of_type("CURRENT_MODE")
        if t >= since
    ]


def test_px4_offboard_rules_as_acknowledged() -> None:
    """The commander's OFFBOARD rules (test_commander.py) as the MAVLink answers carry them."""
    fake = LockstepFake()
    c = fake.companion

    def command(t: float, cmd: int, *params: float) -> list[int]:
        n = len(fake.of_type("COMMAND_ACK"))
        fake.send(c.command_long_encode(1, 1, cmd, 0, *params, *[0.0] * (7 - len(params))))
        fake.advance_to(t)
        return [m.result for _, m in fake.of_type("COMMAND_ACK")[n:] if m.command == cmd]

    def hold(t: float) -> None:
        n, e, d, yaw = fake.ap.reported_pose()
        fake.send(c.set_position_target_local_ned_encode(0, 1, 1, 1, 0x9F8, n, e, d, 0, 0, 0,
                                                         0, 0, 0, yaw, 0))  # fmt: skip
        fake.advance_to(t)

    set_mode, arm = mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    ok, denied = [mavlink.MAV_RESULT_ACCEPTED], [mavlink.MAV_RESULT_DENIED]
    # Disarmed: OFFBOARD accepted with no setpoints, and acknowledged twice ...
    assert command(0.2, set_mode, 1, 6, 0) == ok * 2
    # ... but arming in OFFBOARD is refused until setpoints flow.
    assert command(0.25, arm, 1) == denied
    for k in range(5):
        hold(0.3 + 0.05 * k)
    assert command(0.6, arm, 1) == ok
    # Armed in POSCTL: switching to OFFBOARD needs recent setpoints.
    assert command(0.65, set_mode, 1, 3, 0) == ok * 2
    fake.advance_to(1.9)
    assert command(1.95, set_mode, 1, 6, 0) == denied * 2
    # Setpoints count as offboard signal even outside OFFBOARD.
    hold(2.0)
    assert fake.ap.mode == "POSCTL"
    assert command(2.05, set_mode, 1, 6, 0) == ok * 2


def test_current_mode_interval_default_off_and_as_asked() -> None:
    fake = LockstepFake()
    c, cm = fake.companion, mavlink.MAVLINK_MSG_ID_CURRENT_MODE
    fake.advance_to(10.0)
    assert len(fake.of_type("CURRENT_MODE")) == 5  # every 2 s
    fake.send(c.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, cm, -1, 0, 0,
                                    0, 0, 0))  # fmt: skip
    fake.advance_to(15.0)
    assert len(fake.of_type("CURRENT_MODE")) == 5  # -1: off
    fake.send(c.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, cm, 1e6, 0, 0,
                                    0, 0, 0))  # fmt: skip
    fake.advance_to(20.0)
    assert len(fake.of_type("CURRENT_MODE")) == 10  # 1 Hz, as asked


def test_a_land_failsafe_keeps_the_intention_and_is_critical_until_disarmed() -> None:
    """COM_OBL_RC_ACT 4 (Land): Hold, then AUTO.LAND, intended OFFBOARD and CRITICAL all along;
    landed and disarmed, the failsafe is over."""
    fake = LockstepFake(FakeAutopilotConfig(seed=2))
    ap, c = fake.ap, fake.companion
    ap.params["COM_OBL_RC_ACT"] = (4, mavlink.MAV_PARAM_TYPE_INT32)
    ap.params["COM_FAIL_ACT_T"] = (1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    n, e, d, yaw = ap.reported_pose()
    for i in range(100):  # 5 s of setpoints 1.5 m up, OFFBOARD and armed at 0.5 s
        fake.advance_to(i * 0.05)
        fake.send(c.set_position_target_local_ned_encode(0, 1, 1, 1, 0x9F8, n, e, d - 1.5, 0, 0,
                                                         0, 0, 0, 0, yaw, 0))  # fmt: skip
        if i == 10:
            fake.send(c.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
            fake.send(c.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert ap.armed
    assert ap.mode == "OFFBOARD"
    fake.advance_to(5.0 + 1.07 + 1.0 + 0.1)
    assert ap.mode == "AUTO.LAND"
    assert ap.commander.intended_mode == "OFFBOARD"
    assert ap.commander.failsafe_active
    fake.advance_to(20.0)
    assert not ap.armed
    assert not ap.commander.failsafe_active
    assert modes_seen(fake, 6.0)[-1] == (px4_custom_mode("AUTO.LAND"), px4_custom_mode("OFFBOARD"))
    statuses = [m.system_status for t, m in fake.of_type("HEARTBEAT") if t > 6.2]
    assert statuses[0] == mavlink.MAV_STATE_CRITICAL
    assert statuses[-1] == mavlink.MAV_STATE_STANDBY


def test_the_ground_truth_jitters_with_the_airframe_as_px4_sihs_does() -> None:
    # On PX4 SIH HIL_STATE_QUATERNION's attitude and ATTITUDE's move together (high-passed
    # roll 0.036 rad SD, 0.003 rad apart): the airframe jitters, and a camera rendered from
    # the truth must turn with the attitude its derotation is told of.
    fake = LockstepFake(FakeAutopilotConfig(seed=5))
    c = fake.companion
    hil = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
    fake.send(c.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, hil, 20_000,
                                    0, 0, 0, 0, 0))  # fmt: skip
    fake.send(c.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                    0, 0, 0))  # fmt: skip
    fake.send(c.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0))
    fake.advance_to(20.0)
    t0 = 12.0  # hovering at the take-off height
    att = [(t, m.roll, m.rollspeed) for t, m in fake.of_type("ATTITUDE") if t >= t0]
    hq = [(t, m.attitude_quaternion, m.rollspeed) for t, m in fake.of_type("HIL_STATE_QUATERNION")
          if t >= t0]  # fmt: skip
    assert len(hq) > 300
    by_t = {round(t, 4): (roll, rate) for t, roll, rate in att}
    pairs = []
    for t, q, rate in hq:
        if round(t, 4) in by_t:
            w, x, y, z = q
            roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
            pairs.append((by_t[round(t, 4)], (roll, rate)))
    assert len(pairs) > 300
    est = np.array([[r, w] for (r, w), _ in pairs])
    truth = np.array([[r, w] for _, (r, w) in pairs])
    assert est[:, 1].std() > 0.05  # the jitter is there (roll rate, rad/s)
    assert np.abs(est - truth).max() < 1e-3  # and the truth has it too
