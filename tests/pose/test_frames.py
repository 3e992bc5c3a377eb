"""Frame conversion of external poses: a z-up (ENU/FLU) source as the autopilot's NED/FRD."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ofpilot.messages import ExternalPose
from ofpilot.pose.frames import Quat, normalized, quat_multiply, to_ned


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """ZYX Euler angles -> quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def rotate(q: Quat, v: tuple[float, float, float]) -> tuple[float, float, float]:
    _w, x, y, z = quat_multiply(quat_multiply(q, (0.0, *v)), (q[0], -q[1], -q[2], -q[3]))
    return x, y, z


def euler(q: Quat) -> tuple[float, float, float]:
    return ExternalPose(0.0, 0.0, 0.0, 0.0, 0.0, *q).euler_rad()


def test_position_enu_becomes_ned() -> None:
    (n, e, d), _ = to_ned(x_m=1.0, y_m=2.0, z_m=3.0, q=(1.0, 0.0, 0.0, 0.0), frame="enu")
    assert (n, e, d) == (2.0, 1.0, -3.0)  # north = y, east = x, down = -up
    (n, e, d), _ = to_ned(x_m=1.0, y_m=2.0, z_m=3.0, q=(1.0, 0.0, 0.0, 0.0), frame="ned")
    assert (n, e, d) == (1.0, 2.0, 3.0)


@pytest.mark.parametrize(
    ("yaw_enu_deg", "yaw_ned_deg"),
    [(0.0, 90.0), (90.0, 0.0), (180.0, -90.0), (-90.0, 180.0), (30.0, 60.0)],
)
def test_heading_facing_east_in_enu_is_90_deg_in_ned(
    yaw_enu_deg: float, yaw_ned_deg: float
) -> None:
    q = quat_from_euler(0.0, 0.0, math.radians(yaw_enu_deg))
    _, q_ned = to_ned(x_m=0.0, y_m=0.0, z_m=0.0, q=q, frame="enu")
    roll, pitch, yaw = euler(q_ned)
    assert roll == pytest.approx(0.0, abs=1e-9)
    assert pitch == pytest.approx(0.0, abs=1e-9)
    assert math.remainder(yaw - math.radians(yaw_ned_deg), 2 * math.pi) == pytest.approx(
        0.0, abs=1e-9
    )


def test_roll_keeps_its_sign_and_pitch_flips() -> None:
    # FLU roll +0.2 (left side up = right wing down) is FRD roll +0.2; FLU pitch +0.1 (nose
    # down, about the left-pointing y) is FRD pitch -0.1 (nose down).
    q = quat_from_euler(0.2, 0.1, math.radians(90.0))  # facing north in ENU
    _, q_ned = to_ned(x_m=0.0, y_m=0.0, z_m=0.0, q=q, frame="enu")
    roll, pitch, yaw = euler(q_ned)
    assert roll == pytest.approx(0.2, abs=1e-9)
    assert pitch == pytest.approx(-0.1, abs=1e-9)
    assert yaw == pytest.approx(0.0, abs=1e-9)


angles = st.floats(-math.pi, math.pi, allow_nan=False)


@given(angles, st.floats(-1.4, 1.4), angles, st.tuples(*[st.floats(-5, 5)] * 3))
def test_a_body_vector_points_the_same_way_in_both_frames(
    roll: float, pitch: float, yaw: float, v: tuple[float, float, float]
) -> None:
    """Rotating an FLU body vector into ENU, then writing it in NED, equals writing it in FRD
    and rotating it with the converted quaternion."""
    q = quat_from_euler(roll, pitch, yaw)
    _, q_ned = to_ned(x_m=0.0, y_m=0.0, z_m=0.0, q=q, frame="enu")
    e, n, u = rotate(q, v)  # ENU
    expected = (n, e, -u)
    frd = (v[0], -v[1], -v[2])
    got = rotate(q_ned, frd)
    assert got == pytest.approx(expected, abs=1e-9)
    assert q_ned[0] >= 0.0
    assert math.fsum(c * c for c in q_ned) == pytest.approx(1.0)


def test_normalized_rejects_what_is_no_rotation() -> None:
    assert normalized((0.0, 0.0, 0.0, 0.0)) is None
    assert normalized((2.0, 0.0, 0.0, 0.0)) is None
    assert normalized((math.nan, 0.0, 0.0, 1.0)) is None
    w, x, y, z = normalized((-1.02, 0.0, 0.0, 0.0))  # type: ignore[misc]
    assert (w, x, y, z) == (1.0, -0.0, -0.0, -0.0)
