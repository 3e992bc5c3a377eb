"""Frame conversion of external poses (pure).

The autopilot is fed an earth-fixed, z-down frame with an FRD body (``ExternalPose``). A z-up
source frame (ENU world, FLU body: most motion-capture systems, ROS) becomes it as MAVROS does
it: the world turned 180 deg about (1, 1, 0)/sqrt(2) -- x, y, z -> y, x, -z -- and the body
180 deg about its x axis (FLU -> FRD):

    q_ned_frd = q_ned_enu * q_enu_flu * q_flu_frd

(Hamilton products, scalar first). Roll keeps its sign, pitch flips, yaw becomes
pi/2 - yaw_enu: a body facing the source frame's +x (east) faces +90 deg in NED.
"""

from __future__ import annotations

import math

from ofpilot.pose.config import PoseFrame

Quat = tuple[float, float, float, float]
"""(w, x, y, z), scalar first."""

_S = math.sqrt(0.5)
Q_NED_ENU: Quat = (0.0, _S, _S, 0.0)
"""ENU vectors into NED: 180 deg about (1, 1, 0)/sqrt(2)."""
Q_FLU_FRD: Quat = (0.0, 1.0, 0.0, 0.0)
"""FRD body vectors into FLU: 180 deg about x."""

UNIT_TOLERANCE = 0.1
"""A quaternion whose norm is further than this from 1 is bad input, not a rounding error."""


def quat_multiply(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a * b`` (rotate by ``b``, then by ``a``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def normalized(q: Quat) -> Quat | None:
    """``q`` scaled to unit norm, with a non-negative scalar part (q and -q are the same
    rotation); None when it is not finite or its norm is not within ``UNIT_TOLERANCE`` of 1."""
    if not all(math.isfinite(v) for v in q):
        return None
    n = math.sqrt(sum(v * v for v in q))
    if abs(n - 1.0) > UNIT_TOLERANCE:
        return None
    sign = -1.0 if q[0] < 0.0 else 1.0
    w, x, y, z = (sign * v / n for v in q)
    return w, x, y, z


def to_ned(
    *, x_m: float, y_m: float, z_m: float, q: Quat, frame: PoseFrame
) -> tuple[tuple[float, float, float], Quat]:
    """A source pose (position in ``frame``, unit quaternion body -> ``frame``) as
    ((north_m, east_m, down_m), q body FRD -> NED)."""
    if frame == "ned":
        return (x_m, y_m, z_m), q
    q_ned = quat_multiply(quat_multiply(Q_NED_ENU, q), Q_FLU_FRD)
    return (y_m, x_m, -z_m), _positive_scalar(q_ned)


def _positive_scalar(q: Quat) -> Quat:
    if q[0] < 0.0:
        return -q[0], -q[1], -q[2], -q[3]
    return q
