"""The shared vehicle model tracks position + yaw setpoints within its limits."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ofpilot.messages import Setpoint
from ofpilot.sim.vehicle import TruthState, VehicleParams, step, wrap_pi

P = VehicleParams()


def fly(state: TruthState, sp: Setpoint | None, seconds: float, dt: float = 0.02) -> TruthState:
    for _ in range(round(seconds / dt)):
        state = step(state, sp, dt, P)
    return state


def test_reaches_a_position_and_yaw_setpoint() -> None:
    s = fly(TruthState(0.0, 0.0, 0.0, -1.5), Setpoint(0.0, 3.0, -2.0, -1.0, 1.0), 15.0)
    assert s.north_m == pytest.approx(3.0, abs=0.02)
    assert s.east_m == pytest.approx(-2.0, abs=0.02)
    assert s.down_m == pytest.approx(-1.0, abs=0.02)
    assert s.yaw_rad == pytest.approx(1.0, abs=0.01)
    assert math.hypot(s.vn_m_s, s.ve_m_s) < 0.05


def test_speed_acceleration_and_yaw_rate_limits_hold() -> None:
    s = TruthState(0.0, 0.0, 0.0, -1.5)
    far = Setpoint(0.0, 100.0, 0.0, -30.0, math.pi)
    dt = 0.02
    for _ in range(500):
        nxt = step(s, far, dt, P)
        acc = math.hypot(nxt.vn_m_s - s.vn_m_s, nxt.ve_m_s - s.ve_m_s) / dt
        assert acc <= P.mpc_acc_hor_m_s2 + 1e-9
        assert math.hypot(nxt.vn_m_s, nxt.ve_m_s) <= P.mpc_xy_vel_max_m_s + 1e-9
        assert -nxt.vd_m_s <= P.mpc_z_vel_max_up_m_s + 1e-9
        assert abs(nxt.yaw_rate_rad_s) <= P.mpc_yawrauto_max_rad_s + 1e-9
        s = nxt


def test_accelerating_forward_pitches_nose_down() -> None:
    s = fly(TruthState(0.0, 0.0, 0.0, -1.5), Setpoint(0.0, 10.0, 0.0, -1.5, 0.0), 0.2)
    assert s.pitch_rad < -0.05
    assert abs(s.roll_rad) < 1e-6
    level = step(
        TruthState(0.0, 0.0, 0.0, -1.5),
        Setpoint(0.0, 10.0, 0.0, -1.5, 0.0),
        0.2,
        VehicleParams(tilt_from_accel=False),
    )
    assert level.pitch_rad == 0.0


def test_no_setpoint_brakes_to_a_stop() -> None:
    s = fly(TruthState(0.0, 0.0, 0.0, -1.5, vn_m_s=2.0), None, 3.0)
    assert abs(s.vn_m_s) < 1e-3


def test_yaw_takes_the_short_way_across_pi() -> None:
    s = step(TruthState(0.0, 0.0, 0.0, 0.0, yaw_rad=3.0), Setpoint(0, 0, 0, 0, -3.0), 0.1, P)
    assert s.yaw_rate_rad_s > 0


def test_rejects_non_positive_dt() -> None:
    with pytest.raises(ValueError, match="dt_s"):
        step(TruthState(0.0, 0.0, 0.0, 0.0), None, 0.0, P)


@given(st.floats(-100, 100, allow_nan=False))
def test_wrap_pi_range(a: float) -> None:
    w = wrap_pi(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
