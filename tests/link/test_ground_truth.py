"""Both backends against the fake autopilot, which sends its ground truth the way PX4 SIH does
(HIL_STATE_QUATERNION only when asked, GPS_GLOBAL_ORIGIN once at start) and reports an
estimate a known offset away from it."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import pytest

from ofpilot.fakeap.autopilot import FakeAutopilot, FakeAutopilotConfig
from ofpilot.link import open_link
from ofpilot.link.config import LinkConfig
from ofpilot.messages import VehicleState

from .conftest import free_udp_port, wait_until

START = (2.0, -1.0, 0.5)  # north_m, east_m, yaw_rad
OFFSET = (0.4, -0.3, 0.2)  # the estimate minus the truth, m


def _fake(port: int, **kw: Any) -> FakeAutopilot:
    return FakeAutopilot(
        FakeAutopilotConfig(
            personality="px4",
            offboard_local=("127.0.0.1", 0),
            offboard_remote=("127.0.0.1", port),
            gcs_local=None,
            start_north_m=START[0],
            start_east_m=START[1],
            start_yaw_rad=START[2],
            estimate_offset_m=OFFSET,
            z_wander_m=0.0,
            **kw,
        )
    )


async def _collect(link: Any, seconds: float) -> tuple[list[VehicleState], list[VehicleState]]:
    truths: list[VehicleState] = []
    states: list[VehicleState] = []

    async def pull(it: Any, out: list[VehicleState]) -> None:
        async for x in it:
            out.append(x)

    tasks = [
        asyncio.create_task(pull(link.ground_truths(), truths)),
        asyncio.create_task(pull(link.vehicle_states(), states)),
    ]
    await asyncio.sleep(seconds)
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    return truths, states


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_the_link_publishes_the_truth_beside_the_estimate(backend: str) -> None:
    port = free_udp_port()
    async with _fake(port) as ap:
        await asyncio.sleep(0.3)  # the origin went out before the link listened: it must ask
        cfg = LinkConfig(
            url=f"udpin://127.0.0.1:{port}",
            autopilot="px4",
            backend=backend,  # type: ignore[arg-type]
            connect_timeout_s=5.0,
        )
        async with open_link(cfg, ground_truth=True) as link:
            await wait_until(
                lambda: link._truths.latest is not None,  # type: ignore[attr-defined]
                5.0,
                "the first ground truth",
            )
            truths, states = await _collect(link, 1.0)
    assert len(truths) > 30, "asked for at 50 Hz"
    t, s = truths[-1], states[-1]
    assert (t.north_m, t.east_m, t.down_m) == (
        pytest.approx(START[0], abs=0.006),  # 1e-7 deg of latitude is 1.1 cm
        pytest.approx(START[1], abs=0.006),
        pytest.approx(0.0, abs=0.001),
    )
    assert t.yaw_rad == pytest.approx(START[2], abs=1e-6)
    assert (s.north_m, s.east_m, s.down_m) == pytest.approx(
        (START[0] + OFFSET[0], START[1] + OFFSET[1], OFFSET[2]), abs=1e-5
    )
    assert ap.truth.north_m == START[0]


async def test_no_truth_unless_asked() -> None:
    port = free_udp_port()
    async with _fake(port):
        cfg = LinkConfig(
            url=f"udpin://127.0.0.1:{port}",
            autopilot="px4",
            backend="pymavlink",
            connect_timeout_s=5.0,
        )
        async with open_link(cfg) as link:
            truths, states = await _collect(link, 1.0)
    assert states
    assert not truths  # PX4 streams no HIL_STATE_QUATERNION on this link by itself


async def test_the_truth_follows_the_moving_vehicle_and_stops_with_its_stream() -> None:
    port = free_udp_port()
    async with _fake(port) as ap:
        cfg = LinkConfig(
            url=f"udpin://127.0.0.1:{port}",
            autopilot="px4",
            backend="pymavlink",
            connect_timeout_s=5.0,
        )
        async with open_link(cfg, ground_truth=True) as link:
            ap.operator_set_mode("POSCTL")
            ap._arm(True, force=False)
            ap._takeoff(0.0)  # AUTO.TAKEOFF to MIS_TAKEOFF_ALT
            await wait_until(lambda: ap.truth.down_m < -0.5, 10.0, "the climb")
            truths, _ = await _collect(link, 0.5)
            tr = ap.truth
            last = truths[-1]
            assert last.vd_m_s < -0.2
            assert (
                math.dist(
                    (last.north_m, last.east_m, last.down_m), (tr.north_m, tr.east_m, tr.down_m)
                )
                < 0.05
            )
            ap.stall_ground_truth(1.0)
            await asyncio.sleep(0.1)
            stalled, states = await _collect(link, 0.6)
    assert not stalled
    assert states, "the estimate flows on"
