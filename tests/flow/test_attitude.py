"""Attitude over time: mean rates between two attitudes, the history's interpolation, and why
derotation must use the rotation between the two exposures (a jittering hover)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ofpilot.flow.attitude import (
    AttitudeHistory,
    extrapolate,
    interpolate,
    mean_body_rates,
    rotation_ned_from_body,
)
from ofpilot.flow.config import FlowConfig
from ofpilot.flow.frames import prepare_frame
from ofpilot.flow.sample import FlowEstimator
from ofpilot.messages import Attitude, BodyRates, CameraIntrinsics
from ofpilot.sim.render import Renderer
from ofpilot.sim.world import load_world

angle = st.floats(-0.5, 0.5)
rate = st.floats(-2.0, 2.0)


def _rotate(a: Attitude, rates: tuple[float, float, float], dt: float) -> Attitude:
    """``a`` turned at constant FRD body rates for ``dt`` (the exact exponential map)."""
    spun = Attitude(a.time_s, a.roll_rad, a.pitch_rad, a.yaw_rad, *rates)
    return extrapolate(spun, a.time_s + dt)


@settings(max_examples=60, deadline=None)
@given(angle, angle, st.floats(-3.0, 3.0), rate, rate, rate, st.floats(0.01, 0.3))
def test_mean_body_rates_recovers_a_constant_body_rate(
    roll: float, pitch: float, yaw: float, p: float, q: float, r: float, dt: float
) -> None:
    a = Attitude(0.0, roll, pitch, yaw)
    b = _rotate(a, (p, q, r), dt)
    got = mean_body_rates(a, b, dt)
    assert got.roll_rate_rad_s == pytest.approx(p, abs=1e-6)
    assert got.pitch_rate_rad_s == pytest.approx(q, abs=1e-6)
    assert got.yaw_rate_rad_s == pytest.approx(r, abs=1e-6)


def test_mean_body_rates_is_in_the_body_frame_not_euler_rates() -> None:
    # Rolled 90 degrees right, a pure body pitch rate turns the heading: Euler-angle
    # differences would call it yaw; the body rate is pitch.
    a = Attitude(0.0, math.pi / 2, 0.0, 0.0)
    b = _rotate(a, (0.0, 0.5, 0.0), 0.1)
    assert abs(b.yaw_rad) > 0.04  # the Euler yaw moved
    got = mean_body_rates(a, b, 0.1)
    assert got.pitch_rate_rad_s == pytest.approx(0.5, abs=1e-9)
    assert got.yaw_rate_rad_s == pytest.approx(0.0, abs=1e-9)


def test_mean_body_rates_refuses_a_non_positive_dt() -> None:
    a = Attitude(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        mean_body_rates(a, a, 0.0)


def test_interpolation_follows_a_constant_rate_rotation() -> None:
    a = Attitude(1.0, 0.1, -0.05, 3.1, 0.3, -0.2, 0.8)
    b = _rotate(a, (0.3, -0.2, 0.8), 0.01)
    mid = interpolate(a, b, 1.004)
    truth = _rotate(a, (0.3, -0.2, 0.8), 0.004)
    r_mid = rotation_ned_from_body(
        roll_rad=mid.roll_rad, pitch_rad=mid.pitch_rad, yaw_rad=mid.yaw_rad
    )
    r_truth = rotation_ned_from_body(
        roll_rad=truth.roll_rad, pitch_rad=truth.pitch_rad, yaw_rad=truth.yaw_rad
    )
    np.testing.assert_allclose(r_mid, r_truth, atol=1e-9)
    # Across the +-pi yaw wrap it takes the short way round.
    c = Attitude(0.0, 0.0, 0.0, math.pi - 0.01)
    d = Attitude(1.0, 0.0, 0.0, -math.pi + 0.01)
    assert abs(abs(interpolate(c, d, 0.5).yaw_rad) - math.pi) < 1e-9


def _stream(n: int, dt: float = 0.01, t0: float = 10.0) -> list[Attitude]:
    return [Attitude(t0 + i * dt, 0.0, 0.0, 0.2 * i * dt, 0.0, 0.0, 0.2) for i in range(n)]


def test_history_interpolates_extrapolates_briefly_and_refuses_the_rest() -> None:
    h = AttitudeHistory(span_s=0.5, max_extrapolation_s=0.05, max_gap_s=0.1)
    assert h.at(10.0) is None  # empty
    for a in _stream(100):  # 10.00 .. 10.99 s at 100 Hz, yawing at 0.2 rad/s
        h.add(a)
    got = h.at(10.905)
    assert got is not None
    assert got.yaw_rad == pytest.approx(0.2 * 0.905, abs=1e-9)
    ahead = h.at(10.99 + 0.04)
    assert ahead is not None
    assert ahead.yaw_rad == pytest.approx(0.2 * 1.03, abs=1e-9)
    assert h.at(10.99 + 0.06) is None  # too far ahead of the newest sample
    assert h.at(10.3) is None  # older than the span kept
    assert h.at(math.nan) is None


def test_history_refuses_a_time_inside_a_telemetry_gap() -> None:
    h = AttitudeHistory(max_gap_s=0.1)
    h.add(Attitude(1.0, 0.0, 0.0, 0.0))
    h.add(Attitude(1.5, 0.0, 0.0, 0.5))  # 0.5 s with no attitude: nobody knows what happened
    assert h.at(1.2) is None
    assert h.at(1.5) is not None


def test_history_ignores_duplicates_and_non_finite_and_restarts_on_a_step_back() -> None:
    h = AttitudeHistory()
    for a in _stream(10):
        h.add(a)
    h.add(_stream(10)[-1])  # duplicated
    h.add(Attitude(20.0, math.nan, 0.0, 0.0))  # vouches for nothing
    assert len(h) == 10
    h.add(Attitude(5.0, 0.0, 0.0, 0.0))  # the autopilot rebooted
    assert len(h) == 1
    assert h.at(10.05) is None


# -- why: a hovering multirotor's attitude jitters faster than the camera samples it -----------

K = CameraIntrinsics.from_hfov(width_px=160, height_px=120, hfov_rad=math.radians(60.0))


def _jitter(t: float) -> tuple[float, float, float, float, float, float]:
    """Roll/pitch wobble at 5.5 and 7 Hz (PX4 SIH hovering: roll-rate SD ~0.11 rad/s, most
    of the pitch-rate power above 4 Hz): (roll, pitch, yaw, p, q, r) to first order."""
    wr, wp = 2 * math.pi * 5.5, 2 * math.pi * 7.0
    ar, ap = 0.11 * math.sqrt(2) / wr, 0.05 * math.sqrt(2) / wp
    return (
        ar * math.sin(wr * t),
        ap * math.sin(wp * t + 1.0),
        0.0,
        ar * wr * math.cos(wr * t),
        ap * wp * math.cos(wp * t + 1.0),
        0.0,
    )


def _hover_samples(*, use_attitude: bool) -> list[float]:
    world = load_world("l-shape")
    renderer = Renderer(world, intrinsics=K, mount_pitch_rad=0.0)
    config = FlowConfig()
    est = FlowEstimator(config, K)
    m: list[float] = []
    for i in range(14):
        t = 0.3 + i / 8.0
        roll, pitch, yaw, p, q, r = _jitter(t)
        image = renderer.render(
            north_m=0.0, east_m=0.0, down_m=-1.5, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw
        )
        prepared = prepare_frame(image, config=config)
        s = est.update(
            prepared,
            t_s=t,
            body_rates=BodyRates(p, q, r),  # the one rate sample at the frame
            attitude=Attitude(t, roll, pitch, yaw, p, q, r) if use_attitude else None,
        )
        if s is not None:
            assert s.valid
            assert s.derotated
            f = s.figures
            m.append(f.m_left_rad_s + f.m_right_rad_s + f.m_up_rad_s + f.m_down_rad_s)
    return m


def test_derotating_with_the_rotation_between_exposures_removes_hover_jitter() -> None:
    # The vehicle does not move: every bit of flow is rotation. One rate sample per frame
    # leaves most of it in; the attitude difference between the two frames takes it out.
    by_rate = float(np.mean(_hover_samples(use_attitude=False)))
    by_attitude = float(np.mean(_hover_samples(use_attitude=True)))
    assert by_attitude < 0.35 * by_rate, (by_attitude, by_rate)
