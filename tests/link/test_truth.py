"""The ground truth's frame mapping and the rebuilt position (``ofpilot.link.truth``), pure."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ofpilot.link.truth import (
    EARTH_RADIUS_M,
    GlobalOrigin,
    GroundTruthTrack,
    euler_zyx_rad,
    global_from_local,
    local_ned_m,
)

# PX4 SIH's default location and the EKF origin it reported there (GPS_GLOBAL_ORIGIN).
ORIGIN = GlobalOrigin.from_mavlink(latitude_e7=473977450, longitude_e7=85455936, altitude_mm=488989)


def _great_circle(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    """(distance_m, initial bearing_rad) on the sphere, haversine and the forward azimuth."""
    p0, p1, dl = math.radians(lat0), math.radians(lat), math.radians(lon - lon0)
    h = math.sin((p1 - p0) / 2) ** 2 + math.cos(p0) * math.cos(p1) * math.sin(dl / 2) ** 2
    d = 2 * EARTH_RADIUS_M * math.asin(math.sqrt(h))
    bearing = math.atan2(
        math.sin(dl) * math.cos(p1),
        math.cos(p0) * math.sin(p1) - math.sin(p0) * math.cos(p1) * math.cos(dl),
    )
    return d, bearing


def test_origin_fields_keep_their_scalings() -> None:
    assert ORIGIN.lat_deg == pytest.approx(47.397745)
    assert ORIGIN.lon_deg == pytest.approx(8.5455936)
    assert ORIGIN.alt_m == pytest.approx(488.989)


def test_the_origin_is_zero_and_down_is_the_altitude_below_it() -> None:
    assert local_ned_m(ORIGIN, lat_deg=ORIGIN.lat_deg, lon_deg=ORIGIN.lon_deg, alt_m=490.5) == (
        0.0,
        0.0,
        pytest.approx(-1.511),
    )


def test_one_unit_of_latitude_is_1_1_cm_north() -> None:
    # HIL_STATE_QUATERNION's 1e-7 deg: R * pi / 180 * 1e-7 north, nothing east.
    n, e, _ = local_ned_m(
        ORIGIN, lat_deg=ORIGIN.lat_deg + 1e-7, lon_deg=ORIGIN.lon_deg, alt_m=ORIGIN.alt_m
    )
    assert n == pytest.approx(0.0111195, rel=1e-5)
    assert e == pytest.approx(0.0, abs=1e-12)


def test_east_shrinks_with_the_cosine_of_latitude() -> None:
    n, e, _ = local_ned_m(
        ORIGIN, lat_deg=ORIGIN.lat_deg, lon_deg=ORIGIN.lon_deg + 1e-4, alt_m=ORIGIN.alt_m
    )
    expected = EARTH_RADIUS_M * math.radians(1e-4) * math.cos(math.radians(ORIGIN.lat_deg))
    assert e == pytest.approx(expected, rel=1e-7)
    assert abs(n) < 1e-4  # the parallel curves away from the tangent plane's east axis


@given(
    north=st.floats(-200.0, 200.0),
    east=st.floats(-200.0, 200.0),
    down=st.floats(-50.0, 5.0),
)
def test_distance_and_bearing_from_the_origin_are_kept(
    north: float, east: float, down: float
) -> None:
    """Azimuthal equidistant: the distance and the bearing from the origin are the great
    circle's (an independent check of both directions of the projection)."""
    lat, lon, alt = global_from_local(ORIGIN, north_m=north, east_m=east, down_m=down)
    d, bearing = _great_circle(ORIGIN.lat_deg, ORIGIN.lon_deg, lat, lon)
    assert d == pytest.approx(math.hypot(north, east), abs=1e-6)
    if d > 0.01:
        assert math.remainder(bearing - math.atan2(east, north), math.tau) == pytest.approx(
            0.0, abs=1e-6
        )
    n, e, dn = local_ned_m(ORIGIN, lat_deg=lat, lon_deg=lon, alt_m=alt)
    assert (n, e, dn) == (
        pytest.approx(north, abs=1e-6),
        pytest.approx(east, abs=1e-6),
        pytest.approx(down, abs=1e-9),
    )


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """q = q_yaw * q_pitch * q_roll (Hamilton, w first), by quaternion products."""

    def mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
        aw, ax, ay, az = a
        bw, bx, by, bz = b
        return (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        )

    qr = (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0)
    qp = (math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)
    qy = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    return mul(mul(qy, qp), qr)


@given(
    roll=st.floats(-3.1, 3.1),
    pitch=st.floats(-1.5, 1.5),
    yaw=st.floats(-3.1, 3.1),
    scale=st.floats(0.5, 2.0),
)
def test_euler_angles_of_a_composed_rotation(
    roll: float, pitch: float, yaw: float, scale: float
) -> None:
    q = tuple(scale * c for c in _quaternion(roll, pitch, yaw))
    r, p, y = euler_zyx_rad(*q)
    assert (r, p, y) == (
        pytest.approx(roll, abs=1e-9),
        pytest.approx(pitch, abs=1e-9),
        pytest.approx(yaw, abs=1e-9),
    )


def test_a_quarter_turn_about_down_is_yaw_east() -> None:
    c = math.sqrt(0.5)
    assert euler_zyx_rad(c, 0.0, 0.0, c) == pytest.approx((0.0, 0.0, math.pi / 2))


def test_a_zero_quaternion_is_no_rotation() -> None:
    with pytest.raises(ValueError, match="not a rotation"):
        euler_zyx_rad(0.0, 0.0, 0.0, 0.0)


def _sample(
    t: float, north: float, east: float, down: float, vn: float, ve: float, vd: float
) -> dict[str, object]:
    """HIL_STATE_QUATERNION fields for a true state, with PX4's integer scalings."""
    lat, lon, alt = global_from_local(ORIGIN, north_m=north, east_m=east, down_m=down)
    return dict(
        received_s=t,
        attitude_quaternion=_quaternion(0.01, -0.02, 0.3),
        rollspeed=0.1,
        pitchspeed=-0.2,
        yawspeed=0.05,
        lat=round(lat * 1e7),
        lon=round(lon * 1e7),
        alt=round(alt * 1e3),
        vx=round(vn * 100),
        vy=round(ve * 100),
        vz=round(vd * 100),
    )


def _flight(track: GroundTruthTrack) -> tuple[np.ndarray, np.ndarray]:
    """A hover-like wander (0.3 m, 0.4 m/s) sent at 50 Hz; (true, tracked) positions at
    8 Hz frame times."""
    track.set_origin(ORIGIN)
    rate, t_end = 50.0, 20.0
    truth, tracked = [], []
    for k in range(int(rate * t_end)):
        t = k / rate

        def pos(t: float) -> tuple[float, float, float]:
            return (
                1.0 + 0.3 * math.sin(1.3 * t),
                -2.0 + 0.3 * math.sin(0.9 * t + 1.0),
                -1.5 + 0.1 * math.sin(0.7 * t),
            )

        def vel(t: float) -> tuple[float, float, float]:
            return (
                0.39 * math.cos(1.3 * t),
                0.27 * math.cos(0.9 * t + 1.0),
                0.07 * math.cos(0.7 * t),
            )

        s = track.update(**_sample(t, *pos(t), *vel(t)))  # type: ignore[arg-type]
        assert s is not None
        if k % round(rate / 8.0) == 0 and t > 2.0:
            truth.append(pos(t))
            tracked.append((s.north_m, s.east_m, s.down_m))
    return np.array(truth), np.array(tracked)


def _frame_increment_error_cm(track: GroundTruthTrack) -> np.ndarray:
    truth, tracked = _flight(track)
    err = np.diff(tracked, axis=0) - np.diff(truth, axis=0)
    return np.sqrt(np.mean(err**2, axis=0)) * 100.0


def test_the_rebuilt_position_removes_the_latitude_quantisation() -> None:
    raw = _frame_increment_error_cm(GroundTruthTrack(smoothing_s=0.0))
    rebuilt = _frame_increment_error_cm(GroundTruthTrack())
    # Raw: a centimetre's steps (0.3-0.5 cm rms on PX4 SIH); rebuilt: a tenth of that.
    assert raw[0] > 0.25
    assert raw[1] > 0.15
    assert np.all(rebuilt < 0.08), rebuilt


def test_the_rebuilt_position_stays_on_the_truth() -> None:
    truth, tracked = _flight(GroundTruthTrack())
    assert np.max(np.abs(tracked - truth)) < 0.01


def test_nothing_before_the_origin_is_known() -> None:
    track = GroundTruthTrack()
    assert track.update(**_sample(0.0, 1, 2, -3, 0, 0, 0)) is None  # type: ignore[arg-type]
    assert track.set_origin(ORIGIN)
    s = track.update(**_sample(0.1, 1, 2, -3, 0, 0, 0))  # type: ignore[arg-type]
    assert s is not None
    assert (s.north_m, s.east_m, s.down_m) == (
        pytest.approx(1.0, abs=0.006),
        pytest.approx(2.0, abs=0.006),
        pytest.approx(-3.0, abs=0.001),
    )
    assert (s.roll_rad, s.pitch_rad, s.yaw_rad) == pytest.approx((0.01, -0.02, 0.3))
    assert s.body_rates.pitch_rate_rad_s == -0.2
    assert s.time_s == 0.1


def test_a_jump_restarts_the_track_where_the_simulator_put_the_vehicle() -> None:
    track = GroundTruthTrack()
    track.set_origin(ORIGIN)
    for k in range(10):
        track.update(**_sample(k * 0.02, 0, 0, -2, 0, 0, 0))  # type: ignore[arg-type]
    s = track.update(**_sample(0.2, 5.0, 0, -2, 0, 0, 0))  # type: ignore[arg-type]
    assert s is not None
    assert s.north_m == pytest.approx(5.0, abs=0.006)
    assert track.restarts == 1


def test_a_new_origin_moves_the_frame() -> None:
    track = GroundTruthTrack()
    track.set_origin(ORIGIN)
    fields = _sample(0.0, 3.0, 0, -2, 0, 0, 0)
    moved = GlobalOrigin(ORIGIN.lat_deg + math.degrees(1.0 / EARTH_RADIUS_M), ORIGIN.lon_deg, 489.0)
    assert track.set_origin(moved)
    assert not track.set_origin(moved)
    s = track.update(**fields)  # type: ignore[arg-type]
    assert s is not None
    assert s.north_m == pytest.approx(2.0, abs=0.006)
    assert s.down_m == pytest.approx(-2.0 + 489.0 - ORIGIN.alt_m, abs=0.001)


def test_a_non_finite_sample_is_dropped() -> None:
    track = GroundTruthTrack()
    track.set_origin(ORIGIN)
    fields = _sample(0.0, 0, 0, -2, 0, 0, 0)
    fields["rollspeed"] = math.nan
    assert track.update(**fields) is None  # type: ignore[arg-type]
    fields["attitude_quaternion"] = (0.0, 0.0, 0.0, 0.0)
    fields["rollspeed"] = 0.0
    assert track.update(**fields) is None  # type: ignore[arg-type]
