"""The relay against the fake autopilot on real sockets: a UDP JSON sender feeds poses, the
fake keeps what reached it. Rates are bounded generously (a loaded machine delays ticks)."""

from __future__ import annotations

import asyncio
import contextlib
import math
import statistics
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest

from ofpilot.fakeap.autopilot import FakeAutopilot
from ofpilot.link import open_link
from ofpilot.link.config import LinkConfig
from ofpilot.pose.config import PoseConfig
from ofpilot.pose.relay import PoseRelay
from tests.link.conftest import free_udp_port, start_rig, wait_until
from tests.pose.helpers import Collected, Sender

ORIGIN = {"origin_latitude_deg": 47.397742, "origin_longitude_deg": 8.545594}


@contextlib.asynccontextmanager
async def relaying(
    link_cfg: LinkConfig, pose: dict[str, Any], *, rate_hz: float = 80.0
) -> AsyncIterator[tuple[Any, PoseRelay, Sender, Collected, list[tuple[bool, float]]]]:
    port = free_udp_port()
    cfg = PoseConfig.model_validate({"source": "udp-json", "udp": {"port": port}, **pose})
    rec = Collected()
    faults: list[tuple[bool, float]] = []
    async with open_link(link_cfg, clock=time.monotonic) as link:
        relay = PoseRelay(
            cfg,
            link=link,
            clock=time.monotonic,
            recorder=rec,
            on_fault=lambda active, t, _d: faults.append((active, t)),
        )
        sender = Sender(port, rate_hz=rate_hz)
        tasks = [asyncio.create_task(relay.run()), asyncio.create_task(sender.run())]
        try:
            yield link, relay, sender, rec, faults
            for t in tasks:
                assert not t.done(), t  # neither ended nor crashed
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)


@pytest.fixture
async def px4() -> AsyncIterator[tuple[FakeAutopilot, LinkConfig]]:
    ap, rig = await start_rig("px4")
    try:
        yield ap, rig.link_config(backend="pymavlink")
    finally:
        await ap.__aexit__(None, None, None)


async def test_px4_gets_odometry_in_its_frame_at_the_rate_stamped_on_its_clock(
    px4: tuple[FakeAutopilot, LinkConfig],
) -> None:
    ap, link_cfg = px4
    async with relaying(link_cfg, {"rate_hz": 50.0}) as (_link, relay, sender, rec, faults):
        await wait_until(lambda: len(ap.external_poses) >= 10, 5.0, "first poses")
        n0, t0 = len(ap.external_poses), ap.now_s
        sent0 = sender.sent
        await asyncio.sleep(2.0)
        n1, t1 = len(ap.external_poses), ap.now_s
        sent1 = sender.sent
    got = ap.external_poses
    rate = (n1 - n0) / (t1 - t0)
    source_rate = (sent1 - sent0) / (t1 - t0)
    # 80 Hz in, capped at 50 Hz out; each pose once (no more out than in).
    assert 20.0 <= rate <= 52.5, (rate, source_rate)
    assert rate <= source_rate * 1.05
    assert {p.message for p in got} == {"ODOMETRY"}
    assert {(p.frame_id, p.child_frame_id) for p in got} == {(20, 12)}  # LOCAL_FRD, BODY_FRD
    # VISION: PX4 hands MOCAP odometry to a topic EKF2 does not read. Velocity not measured.
    assert {p.estimator_type for p in got} == {2}
    assert all(p.velocity_m_s is not None and all(map(math.isnan, p.velocity_m_s)) for p in got)
    assert all(math.isnan(p.covariance0) for p in got)
    # ENU (x 0.5..1.5, y 2, z 1.5 up, facing +x = east) as NED: north = y, east = x, down = -z.
    for p in got:
        assert p.x_m == pytest.approx(2.0)
        assert 0.5 - 1e-6 <= p.y_m <= 1.5 + 1e-6
        assert p.z_m == pytest.approx(-1.5)
        assert p.yaw_rad == pytest.approx(math.pi / 2, abs=1e-6)
        assert p.roll_rad == pytest.approx(0.0, abs=1e-6)
        assert p.pitch_rad == pytest.approx(0.0, abs=1e-6)
    # The stamp is the capture time on the autopilot's clock: a little before it arrived.
    ages = [p.time_s - p.stamp_us / 1e6 for p in got]
    assert min(ages) >= -0.005, min(ages)
    assert statistics.median(ages) <= 0.05, statistics.median(ages)
    # PX4 asks TIMESYNC at 10 Hz; the link answers on PX4's clock.
    assert len(ap.timesync_answers) >= 5
    for arrived, tc1 in ap.timesync_answers:
        assert -0.005 <= arrived - tc1 <= 0.1, (arrived, tc1)
    assert relay.sent == len(rec.poses) >= len(got)
    assert statistics.median(relay.latencies_s) < 0.05
    assert faults == []
    assert rec.named("pose.stale") == []


async def test_ardupilot_gets_vision_position_estimate_and_an_origin_resent_until_it_takes() -> (
    None
):
    # An origin sent before EKF3 starts is lost: the fake's EKF starts 1.5 s after boot.
    ap, rig = await start_rig("ardupilot", ekf_starts_after_s=1.5)
    try:
        pose = {"rate_hz": 30.0, "origin_resend_s": 0.5, **ORIGIN}
        async with relaying(rig.link_config(), pose, rate_hz=40.0) as (link, _relay, _, rec, _f):
            await wait_until(lambda: ap.origin is not None, 6.0, "origin set")
            await wait_until(lambda: link.global_position_known, 3.0, "GLOBAL_POSITION_INT")
            await wait_until(lambda: bool(rec.named("pose.origin_set")), 2.0, "origin_set")
            sends = ap.origin_messages
            await asyncio.sleep(1.5)
            assert ap.origin_messages == sends  # no more once it took
            await wait_until(lambda: len(ap.external_poses) >= 20, 5.0, "poses")
    finally:
        await ap.__aexit__(None, None, None)
    assert sends >= 2  # the first ones were lost
    assert ap.origin == pytest.approx((47.397742, 8.545594, 0.0), abs=1e-7)
    assert rec.named("pose.origin_set")[0]["sends"] == sends
    got = ap.external_poses
    assert {p.message for p in got} == {"VISION_POSITION_ESTIMATE"}
    for p in got:
        assert (p.x_m, p.z_m) == pytest.approx((2.0, -1.5))
        assert p.yaw_rad == pytest.approx(math.pi / 2, abs=1e-6)
    span = got[-1].time_s - got[0].time_s
    assert len(got) / span <= 31.5  # capped at 30 Hz from a 40 Hz source


async def test_bad_input_is_dropped_counted_and_logged_never_a_crash(
    px4: tuple[FakeAutopilot, LinkConfig],
) -> None:
    ap, link_cfg = px4
    bad = [
        b"{not json",
        b"\x00\xff garbage",
        b'{"t": 1, "x": NaN, "y": 0, "z": 0, "qw": 1, "qx": 0, "qy": 0, "qz": 0}',
        b'{"x": 1}',
        b"[1, 2]",
        b'{"t": 1, "x": 0, "y": 0, "z": 0, "qw": 0, "qx": 0, "qy": 0, "qz": 0}',
    ]
    async with relaying(link_cfg, {"rate_hz": 50.0}, rate_hz=40.0) as (_, relay, sender, rec, f):
        sender.extra = bad
        await asyncio.sleep(2.5)
        good_so_far = len(ap.external_poses)
        await asyncio.sleep(0.5)
        assert len(ap.external_poses) > good_so_far  # still relaying
    rejected = relay.rejected()
    for reason in (
        "not_json",
        "not_finite:x",
        "missing:y",
        "not_an_object",
        "quaternion_not_unit",
    ):
        assert rejected[reason] >= 5, (reason, rejected)
    assert sum(rejected.values()) >= 30
    reported: dict[str, int] = {}
    for fields in rec.named("pose.rejected"):
        for k, v in fields.items():
            reported[k] = reported.get(k, 0) + v
    assert reported  # logged, at most once a second
    assert len(rec.named("pose.rejected")) <= 4
    assert all(reported[k] <= rejected[k] for k in reported)
    assert f == []  # the good poses kept coming: no fault


async def test_no_pose_for_stale_s_is_a_fault_and_its_end_is_logged(
    px4: tuple[FakeAutopilot, LinkConfig],
) -> None:
    ap, link_cfg = px4
    async with relaying(link_cfg, {"stale_s": 0.4}) as (_, relay, sender, rec, faults):
        await wait_until(lambda: len(ap.external_poses) >= 10, 5.0, "first poses")
        sender.paused = True
        paused_at = time.monotonic()
        await wait_until(lambda: relay.stale, 2.0, "stale")
        stale_after = time.monotonic() - paused_at
        n = len(ap.external_poses)
        await asyncio.sleep(0.5)
        assert len(ap.external_poses) == n  # nothing made up while stale
        sender.paused = False
        await wait_until(lambda: not relay.stale, 2.0, "fresh")
    # Staleness counts from the last capture, up to one sender period (12.5 ms) before the
    # pause.
    assert 0.4 - 0.02 <= stale_after <= 1.2
    assert [a for a, _ in faults] == [True, False]
    [stale] = rec.named("pose.stale")
    assert stale["age_s"] > 0.4
    [fresh] = rec.named("pose.fresh")
    assert fresh["stale_for_s"] >= 0.4


async def test_no_pose_at_all_is_stale_from_the_start(
    px4: tuple[FakeAutopilot, LinkConfig],
) -> None:
    ap, link_cfg = px4
    async with relaying(link_cfg, {"stale_s": 0.3}) as (_, relay, sender, rec, faults):
        sender.paused = True
        await wait_until(lambda: relay.stale, 2.0, "stale")
    assert faults[0][0] is True
    assert rec.named("pose.stale")[0]["reason"] == "no pose received yet"
    assert ap.external_poses == []


async def test_through_mavsdk_px4_gets_the_same_odometry(
    px4: tuple[FakeAutopilot, LinkConfig],
) -> None:
    ap, link_cfg = px4
    cfg = link_cfg.model_copy(update={"backend": "mavsdk"})
    async with relaying(cfg, {"rate_hz": 50.0}) as (_link, relay, _s, rec, faults):
        await wait_until(lambda: len(ap.external_poses) >= 30, 8.0, "poses through MAVSDK")
    got = ap.external_poses
    assert {p.message for p in got} == {"ODOMETRY"}
    for p in got:
        assert (p.x_m, p.z_m) == pytest.approx((2.0, -1.5))
        assert p.yaw_rad == pytest.approx(math.pi / 2, abs=1e-6)
    assert {(p.frame_id, p.child_frame_id) for p in got} == {(20, 12)}  # LOCAL_FRD, BODY_FRD
    assert {p.estimator_type for p in got} == {2}  # VISION, which EKF2 reads
    assert all(p.velocity_m_s is not None and all(map(math.isnan, p.velocity_m_s)) for p in got)
    # Stamped on PX4's clock (from the attitude stamps), a little before arrival.
    ages = [p.time_s - p.stamp_us / 1e6 for p in got]
    assert min(ages) >= -0.005, min(ages)
    assert statistics.median(ages) <= 0.05, statistics.median(ages)
    assert {p.stamp_us for p in got} <= {p.stamp_us for p in rec.poses}
    assert faults == []
    assert relay.sent >= len(got)
