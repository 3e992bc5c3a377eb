"""A simulator's ground truth in the autopilot's local frame.

PX4 SIH knows where the vehicle really is and sends it as HIL_STATE_QUATERNION (built from its
``vehicle_*_groundtruth`` topics; not streamed on the offboard link until asked): the attitude
as a quaternion, the body rates, the position as WGS84 latitude / longitude (1e-7 deg) and
altitude (mm), the NED velocity (cm/s); its ``time_usec`` is not filled in (0). The pose the
autopilot reports (LOCAL_POSITION_NED, ATTITUDE) is its estimator's, in a local frame whose
origin GPS_GLOBAL_ORIGIN gives: the truth maps onto that frame with the same projection the
estimator uses (PX4's ``MapProjection``: azimuthal equidistant on a sphere of 6 371 000 m; down
is the origin's altitude minus the vehicle's).

The latitude's 1e-7 deg is 1.1 cm: quantised positions step by a centimetre while the vehicle
moves a few millimetres between samples, and a camera rendered from them would see the steps.
``GroundTruthTrack`` rebuilds the position from the (quantised to 1 cm/s, but unbiased) velocity
and pulls it toward the quantised position with time constant ``smoothing_s``: the error of a
125 ms position increment falls from 0.3-0.5 cm rms to 0.05 cm (PX4 SIH hover,
docs/realloop.md).

Pure: the backends convert nothing themselves and hand the raw message fields in with their
arrival time.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ofpilot.messages import VehicleState

EARTH_RADIUS_M = 6_371_000.0
"""The sphere PX4's local-frame projection (``lib/geo``) uses, m."""

GROUND_TRUTH_RATE_HZ = 50.0
"""Rate ofpilot asks for HIL_STATE_QUATERNION at, Hz (PX4 SIH delivered 49 Hz when asked for
50, 98 Hz for 100; its own display link uses 25)."""

TRUTH_RESET_M = 0.1
"""A quantised position this far from the rebuilt one is a jump (a simulator reset, an origin
change): the track restarts there instead of easing toward it, m."""

TRUTH_GAP_S = 0.5
"""A gap between two samples longer than this restarts the track, s."""


@dataclass(frozen=True, slots=True)
class GlobalOrigin:
    """The origin of the autopilot's local frame (GPS_GLOBAL_ORIGIN): WGS84 latitude and
    longitude, deg; altitude above mean sea level, m."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    @classmethod
    def from_mavlink(cls, *, latitude_e7: int, longitude_e7: int, altitude_mm: int) -> GlobalOrigin:
        """From GPS_GLOBAL_ORIGIN's integer fields (1e-7 deg, mm)."""
        return cls(latitude_e7 * 1e-7, longitude_e7 * 1e-7, altitude_mm * 1e-3)


def local_ned_m(
    origin: GlobalOrigin, *, lat_deg: float, lon_deg: float, alt_m: float
) -> tuple[float, float, float]:
    """(north_m, east_m, down_m) of a WGS84 position in the local frame at ``origin``.

    Azimuthal equidistant projection on a sphere of ``EARTH_RADIUS_M`` (Snyder, *Map
    Projections: A Working Manual*, eqs 25-2, 22-4, 22-5 with k' = c / sin c), the projection
    PX4's estimator puts its local frame in; down is ``origin.alt_m - alt_m``.
    """
    lat0, lon0 = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    lat, dlon = math.radians(lat_deg), math.radians(lon_deg) - lon0
    cos_c = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * math.cos(dlon)
    c = math.acos(min(1.0, max(-1.0, cos_c)))
    k = c / math.sin(c) if c > 0.0 else 1.0
    north = (
        k
        * EARTH_RADIUS_M
        * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * math.cos(dlon))
    )
    east = k * EARTH_RADIUS_M * math.cos(lat) * math.sin(dlon)
    return north, east, origin.alt_m - alt_m


def global_from_local(
    origin: GlobalOrigin, *, north_m: float, east_m: float, down_m: float
) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m) of a local NED position: the inverse of ``local_ned_m``
    (Snyder eqs 20-14, 20-15 with c = rho / R)."""
    lat0, lon0 = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    rho = math.hypot(north_m, east_m)
    alt = origin.alt_m - down_m
    if rho == 0.0:
        return origin.lat_deg, origin.lon_deg, alt
    c = rho / EARTH_RADIUS_M
    lat = math.asin(math.cos(c) * math.sin(lat0) + north_m * math.sin(c) * math.cos(lat0) / rho)
    lon = lon0 + math.atan2(
        east_m * math.sin(c),
        rho * math.cos(lat0) * math.cos(c) - north_m * math.sin(lat0) * math.sin(c),
    )
    return math.degrees(lat), math.degrees(lon), alt


def euler_zyx_rad(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """(roll_rad, pitch_rad, yaw_rad), ZYX Euler angles of the body-to-NED rotation given as
    the Hamilton quaternion (w, x, y, z) (MAVLink's ``attitude_quaternion`` order); the
    quaternion need not be normalised. Pitch is clamped to +-pi/2 at the gimbal lock."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0:
        raise ValueError(f"not a rotation quaternion: {(w, x, y, z)!r}")
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(min(1.0, max(-1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


class GroundTruthTrack:
    """HIL_STATE_QUATERNION samples -> ``VehicleState`` in the local frame of the latest
    ``GlobalOrigin``, the position rebuilt from the velocity (module docstring).

    Parameters
    ----------
    smoothing_s
        Time constant with which the rebuilt position follows the quantised one, s; 0 passes
        the quantised position through.
    """

    def __init__(self, *, smoothing_s: float = 0.5) -> None:
        if not (math.isfinite(smoothing_s) and smoothing_s >= 0.0):
            raise ValueError(f"smoothing_s must be finite and >= 0, got {smoothing_s!r}")
        self.smoothing_s = smoothing_s
        self.origin: GlobalOrigin | None = None
        self.restarts = 0
        """Times the rebuilt position restarted at a quantised one (a jump, a gap)."""
        self._last: VehicleState | None = None

    def set_origin(self, origin: GlobalOrigin) -> bool:
        """Use ``origin`` from now on; True if it changed (the track then restarts)."""
        if origin == self.origin:
            return False
        self.origin = origin
        self._last = None
        return True

    def update_from_fields(
        self, fields: Mapping[str, Any], *, received_s: float
    ) -> VehicleState | None:
        """:meth:`update` from a HIL_STATE_QUATERNION's fields by name (pymavlink's
        ``msg.to_dict()``, MAVSDK's decoded fields). ``KeyError``/``TypeError``/``ValueError``/
        ``IndexError`` on a malformed message."""
        q = [float(v) for v in fields["attitude_quaternion"]]
        return self.update(
            received_s=received_s,
            attitude_quaternion=(q[0], q[1], q[2], q[3]),
            rollspeed=float(fields["rollspeed"]),
            pitchspeed=float(fields["pitchspeed"]),
            yawspeed=float(fields["yawspeed"]),
            lat=int(fields["lat"]),
            lon=int(fields["lon"]),
            alt=int(fields["alt"]),
            vx=int(fields["vx"]),
            vy=int(fields["vy"]),
            vz=int(fields["vz"]),
        )

    def update(
        self,
        *,
        received_s: float,
        attitude_quaternion: tuple[float, float, float, float],
        rollspeed: float,
        pitchspeed: float,
        yawspeed: float,
        lat: int,
        lon: int,
        alt: int,
        vx: int,
        vy: int,
        vz: int,
    ) -> VehicleState | None:
        """One HIL_STATE_QUATERNION (its own field names, units and scalings: 1e-7 deg, mm,
        cm/s, rad/s), arrived at ``received_s``; None before the origin is known or when the
        sample is not finite (the track keeps its last good state)."""
        origin = self.origin
        if origin is None:
            return None
        try:
            roll, pitch, yaw = euler_zyx_rad(*attitude_quaternion)
        except ValueError:
            return None
        north, east, down = local_ned_m(
            origin, lat_deg=lat * 1e-7, lon_deg=lon * 1e-7, alt_m=alt * 1e-3
        )
        vn, ve, vd = vx * 0.01, vy * 0.01, vz * 0.01
        last = self._last
        if last is not None and self.smoothing_s > 0.0:
            dt = received_s - last.time_s
            pred = (
                last.north_m + 0.5 * (last.vn_m_s + vn) * dt,
                last.east_m + 0.5 * (last.ve_m_s + ve) * dt,
                last.down_m + 0.5 * (last.vd_m_s + vd) * dt,
            )
            innovation = (north - pred[0], east - pred[1], down - pred[2])
            if 0.0 <= dt <= TRUTH_GAP_S and max(map(abs, innovation)) <= TRUTH_RESET_M:
                gain = min(1.0, dt / self.smoothing_s)
                north = pred[0] + gain * innovation[0]
                east = pred[1] + gain * innovation[1]
                down = pred[2] + gain * innovation[2]
            else:
                self.restarts += 1
        state = VehicleState(
            time_s=received_s,
            north_m=north,
            east_m=east,
            down_m=down,
            vn_m_s=vn,
            ve_m_s=ve,
            vd_m_s=vd,
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=yaw,
            roll_rate_rad_s=float(rollspeed),
            pitch_rate_rad_s=float(pitchspeed),
            yaw_rate_rad_s=float(yawspeed),
        )
        if not state.is_finite():
            return None
        self._last = state
        return state
