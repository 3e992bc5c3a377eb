"""``source = "autopilot-truth"``: a simulator's ground truth as the external pose (rig and
simulation only: a real vehicle has no ground truth to read).

PX4 SIH sends where the vehicle really is (HIL_STATE_QUATERNION); the link maps it onto the
local frame of the autopilot's origin (``ofpilot.link.truth``) and publishes it
(``AutopilotLink.ground_truths``). Relayed back to the autopilot's estimator as motion capture
would be, it flies PX4 SIH as real users fly indoors: on a pose that is the truth, not on
SIH's simulated GPS and noisy IMU. The pose is already NED with an FRD body; it is stamped
when the link had it (HIL_STATE_QUATERNION carries no time).

The truth maps onto the local frame only once the origin is known: PX4 without GPS has none
until it is sent one (``[pose] origin_*``, which the relay sends to PX4 as it does to
ArduPilot). Until then no pose comes, which the relay reports as stale.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import AsyncIterator
from typing import Protocol

from ofpilot.messages import ExternalPose, VehicleState, quaternion_wxyz_from_euler
from ofpilot.pose.frames import Quat


class TruthLink(Protocol):
    def ground_truths(self) -> AsyncIterator[VehicleState]: ...


def quaternion_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """The Hamilton quaternion (w, x, y, z), scalar non-negative, of ZYX Euler angles
    (body FRD -> NED): the inverse of ``ExternalPose.euler_rad``."""
    q = quaternion_wxyz_from_euler(roll_rad=roll_rad, pitch_rad=pitch_rad, yaw_rad=yaw_rad)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def pose_of_truth(state: VehicleState) -> ExternalPose | None:
    """The ground truth ``state`` as an external pose captured when it arrived (None when
    it is not finite: counted as rejected)."""
    if not state.is_finite():
        return None
    w, x, y, z = quaternion_zyx(state.roll_rad, state.pitch_rad, state.yaw_rad)
    t = state.time_s
    return ExternalPose(t, t, state.north_m, state.east_m, state.down_m, w, x, y, z)


class AutopilotTruthSource:
    """The link's ground truth as poses (module docstring)."""

    name = "autopilot-truth"

    def __init__(self, link: TruthLink) -> None:
        self._link = link
        self.rejected: Counter[str] = Counter()

    async def poses(self) -> AsyncIterator[ExternalPose]:
        async for state in self._link.ground_truths():
            pose = pose_of_truth(state)
            if pose is None:
                self.rejected["not_finite"] += 1
                continue
            yield pose
