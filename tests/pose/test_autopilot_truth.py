"""``source = "autopilot-truth"``: the link's ground truth as the relayed pose (pure parts and
the source over a stand-in link)."""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator

import pytest
from pydantic import ValidationError

from ofpilot.config import OfpilotConfig
from ofpilot.messages import ExternalPose, VehicleState
from ofpilot.pose.autopilot_truth import AutopilotTruthSource, pose_of_truth, quaternion_zyx
from ofpilot.pose.config import PoseConfig
from ofpilot.pose.source import make_source

ORIGIN = {"origin_latitude_deg": 47.397742, "origin_longitude_deg": 8.545594}


def state(t: float, roll: float = 0.1, pitch: float = -0.2, yaw: float = 2.5) -> VehicleState:
    return VehicleState(t, 1.0, -2.0, -1.5, 0.3, 0.0, 0.0, roll, pitch, yaw)


@pytest.mark.parametrize(
    ("roll", "pitch", "yaw"),
    [(0.0, 0.0, 0.0), (0.1, -0.2, 2.5), (-0.4, 0.3, -3.0), (0.0, 0.0, math.pi), (0.2, 0.1, -1.0)],
)
def test_the_quaternion_gives_back_the_angles(roll: float, pitch: float, yaw: float) -> None:
    w, x, y, z = quaternion_zyx(roll, pitch, yaw)
    assert w >= 0.0
    assert math.hypot(w, x, y, z) == pytest.approx(1.0)
    got = ExternalPose(0.0, 0.0, 0.0, 0.0, 0.0, w, x, y, z).euler_rad()
    assert got[0] == pytest.approx(roll, abs=1e-9)
    assert got[1] == pytest.approx(pitch, abs=1e-9)
    # yaw pi and -pi are one heading
    assert math.remainder(got[2] - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_a_yaw_of_90_degrees_turns_about_down() -> None:
    w, x, y, z = quaternion_zyx(0.0, 0.0, math.pi / 2)
    assert (w, x, y, z) == pytest.approx((math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)))


def test_the_truth_is_the_pose_captured_when_it_arrived() -> None:
    pose = pose_of_truth(state(12.5))
    assert pose is not None
    assert (pose.time_s, pose.received_s) == (12.5, 12.5)
    assert (pose.north_m, pose.east_m, pose.down_m) == (1.0, -2.0, -1.5)
    assert pose.euler_rad() == pytest.approx((0.1, -0.2, 2.5))


def test_a_truth_that_is_not_finite_is_no_pose() -> None:
    bad = VehicleState(1.0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert pose_of_truth(bad) is None


class TruthLink:
    def __init__(self, states: list[VehicleState]) -> None:
        self.states = states

    async def ground_truths(self) -> AsyncIterator[VehicleState]:
        for s in self.states:
            await asyncio.sleep(0)
            yield s


async def test_the_source_yields_the_truth_and_counts_what_is_no_pose() -> None:
    bad = VehicleState(2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, math.inf, 0.0)
    link = TruthLink([state(1.0), bad, state(3.0)])
    cfg = PoseConfig.model_validate({"source": "autopilot-truth", "frame": "ned", **ORIGIN})
    source = make_source(cfg, clock=lambda: 0.0, link=link)
    assert isinstance(source, AutopilotTruthSource)
    assert source.name == "autopilot-truth"
    got = [p.time_s async for p in source.poses()]
    assert got == [1.0, 3.0]
    assert source.rejected == {"not_finite": 1}


def test_the_source_needs_the_link() -> None:
    cfg = PoseConfig.model_validate({"source": "autopilot-truth", "frame": "ned", **ORIGIN})
    with pytest.raises(ValueError, match="needs the link"):
        make_source(cfg, clock=lambda: 0.0)


@pytest.mark.parametrize(
    ("extra", "match"),
    [({"frame": "ned"}, "origin"), ({"frame": "enu", **ORIGIN}, "frame 'ned'")],
)
def test_the_truth_source_takes_ned_and_the_simulators_origin(
    extra: dict[str, object], match: str
) -> None:
    with pytest.raises(ValidationError, match=match):
        PoseConfig.model_validate({"source": "autopilot-truth", **extra})


def test_the_truth_source_needs_the_pymavlink_backend() -> None:
    pose = {"source": "autopilot-truth", "frame": "ned", **ORIGIN}
    with pytest.raises(ValidationError, match=r"link\.backend"):
        OfpilotConfig.model_validate({"pose": pose, "link": {"autopilot": "px4"}})
    ok = OfpilotConfig.model_validate(
        {"pose": pose, "link": {"autopilot": "px4", "backend": "pymavlink"}}
    )
    assert ok.pose.source == "autopilot-truth"


async def test_the_fake_px4s_truth_goes_back_to_it_north_aligned() -> None:
    import time

    from ofpilot.link import open_link
    from ofpilot.pose.relay import PoseRelay
    from tests.link.conftest import start_rig, wait_until

    ap, rig = await start_rig("px4")
    try:
        cfg = PoseConfig.model_validate({"source": "autopilot-truth", "frame": "ned", **ORIGIN})
        link_cfg = rig.link_config(backend="pymavlink")
        async with open_link(link_cfg, clock=time.monotonic, ground_truth=True) as link:
            relay = PoseRelay(cfg, link=link, clock=time.monotonic)
            task = asyncio.create_task(relay.run())
            try:
                await wait_until(lambda: len(ap.external_poses) >= 20, 8.0, "relayed truth")
            finally:
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
        got = ap.external_poses
        assert {p.message for p in got} == {"ODOMETRY"}
        assert {(p.frame_id, p.child_frame_id) for p in got} == {(1, 12)}  # LOCAL_NED, BODY_FRD
        tr = ap.truth
        last = got[-1]
        assert math.dist((last.x_m, last.y_m, last.z_m), (tr.north_m, tr.east_m, tr.down_m)) < 0.1
        assert math.remainder(last.yaw_rad - tr.yaw_rad, 2 * math.pi) == pytest.approx(
            0.0, abs=0.02
        )
        # The fake has an origin from the start (GPS_GLOBAL_ORIGIN): it is sent none (PX4
        # without GPS has none and is sent one: tests/sitl/test_pose_truth_px4.py).
        assert link.global_position_known
        assert relay.origin_sends == 0
        assert ap.origin_messages == 0
    finally:
        await ap.__aexit__(None, None, None)
