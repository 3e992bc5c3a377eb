"""Both backends against the fake autopilot, which sends its ground truth the way PX4 SIH does
(HIL_STATE_QUATERNION only when asked, GPS_GLOBAL_ORIGIN once at start) and reports an
estimate a known offset away from it."""

from __future__ import annotations

import asyncio
import math
import socket
import sys
import threading
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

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


def _link_config(port: int, backend: str = "pymavlink") -> LinkConfig:
    """The daemon's side of a PX4 link listening on ``port``."""
    return LinkConfig(
        url=f"udpin://127.0.0.1:{port}",
        autopilot="px4",
        backend=backend,  # type: ignore[arg-type]
        connect_timeout_s=5.0,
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
        cfg = _link_config(port, backend)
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
        cfg = _link_config(port)
        async with open_link(cfg) as link:
            truths, states = await _collect(link, 1.0)
    assert states
    assert not truths  # PX4 streams no HIL_STATE_QUATERNION on this link by itself


async def test_the_truth_follows_the_moving_vehicle_and_stops_with_its_stream() -> None:
    port = free_udp_port()
    async with _fake(port) as ap:
        cfg = _link_config(port)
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


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="kernel stamps: Linux only")
async def test_a_truth_read_late_is_dated_from_its_arrival() -> None:
    # HIL_STATE_QUATERNION carries no time of its own (PX4 leaves time_usec 0): the truth is
    # dated by its arrival, and the relay stamps the autopilot's vision with that. A daemon
    # starved of CPU reads it late; dated from the read, a pose 0.4 s old went to the
    # estimator as new. Each truth sent carries its number in vx, and its send time is kept.
    port = free_udp_port()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sent_at: dict[int, tuple[float, float]] = {}  # before and after its sendto
    stop = threading.Event()

    def autopilot() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            k = 0
            while not stop.is_set():
                if k % 25 == 0:
                    for m in (
                        mav.heartbeat_encode(
                            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4
                        ),
                        mav.gps_global_origin_encode(473977432, 85455942, 0),
                    ):
                        s.sendto(m.pack(mav), ("127.0.0.1", port))
                hil = mav.hil_state_quaternion_encode(
                    0, (1, 0, 0, 0), 0, 0, 0, 473977432, 85455942, 0, k, 0, 0, 0, 0, 0, 0, 0
                )
                data = hil.pack(mav)
                before = time.monotonic()
                s.sendto(data, ("127.0.0.1", port))
                sent_at[k] = (before, time.monotonic())
                k += 1
                time.sleep(0.02)

    thread = threading.Thread(target=autopilot, daemon=True)
    thread.start()
    try:
        cfg = _link_config(port)
        async with open_link(cfg, ground_truth=True) as link:
            await wait_until(
                lambda: link._truths.latest is not None,  # type: ignore[attr-defined]
                5.0,
                "the first ground truth",
            )
            truths: list[VehicleState] = []

            async def pull() -> None:
                async for x in link.ground_truths():
                    truths.append(x)

            puller = asyncio.create_task(pull())
            await asyncio.sleep(0.2)
            stalled_from = time.monotonic()
            time.sleep(0.4)  # noqa: ASYNC251 -- the stall under test: the truths wait
            stalled_to = time.monotonic()
            await asyncio.sleep(0.3)
            puller.cancel()
            await asyncio.gather(puller, return_exceptions=True)
    finally:
        stop.set()
        thread.join()

    def sent(t: VehicleState) -> tuple[float, float]:
        return sent_at[round(t.vn_m_s * 100)]

    waited = [t for t in truths if stalled_from + 0.05 < sent(t)[0] and sent(t)[1] < stalled_to]
    assert len(waited) >= 5
    for t in waited:  # dated between its send and a few ms after (loopback, the clocks' read)
        assert sent(t)[0] - 0.005 <= t.time_s <= sent(t)[1] + 0.02
