"""The link against a real PX4 or ArduPilot SITL (opt-in, see sitl/README.md)."""

from __future__ import annotations

import asyncio
import math
import os

import pytest

from ofpilot.link import LinkConfig, SetpointStreamer, open_link
from ofpilot.messages import Setpoint

pytestmark = pytest.mark.sitl

KIND = os.environ.get("OFPILOT_SITL_AUTOPILOT", "px4")
URL = os.environ.get(
    "OFPILOT_SITL_URL", "udp://:14540" if KIND == "px4" else "tcp://127.0.0.1:5760"
)
BACKENDS = ["pymavlink", "mavsdk"] if KIND == "px4" else ["pymavlink"]


@pytest.mark.parametrize("backend", BACKENDS)
async def test_connect_and_get_telemetry(backend: str) -> None:
    cfg = LinkConfig(url=URL, autopilot=KIND, backend=backend, connect_timeout_s=30.0)  # type: ignore[arg-type]
    async with open_link(cfg) as link:
        assert link.kind == KIND
        state = await asyncio.wait_for(anext(aiter(link.vehicle_states())), 30.0)
        assert state.is_finite()
        mode = await asyncio.wait_for(anext(aiter(link.mode_statuses())), 5.0)
        assert not mode.mode.startswith("UNKNOWN")


@pytest.mark.parametrize("backend", BACKENDS)
async def test_operator_policy_streams_hold_only(backend: str) -> None:
    cfg = LinkConfig(url=URL, autopilot=KIND, backend=backend, connect_timeout_s=30.0)  # type: ignore[arg-type]
    async with open_link(cfg) as link:
        st = SetpointStreamer(link, cfg)
        task = asyncio.create_task(st.run())
        await asyncio.sleep(5.0)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    assert not st.machine.engaged
    assert st.sent_counts["guidance"] == 0
    if KIND == "px4":
        assert st.sent_counts["hold"] > 50


@pytest.mark.skipif(os.environ.get("OFPILOT_SITL_FLY") != "1", reason="set OFPILOT_SITL_FLY=1")
async def test_auto_policy_flies_a_square_relative_to_engage() -> None:
    cfg = LinkConfig(
        url=URL,
        autopilot=KIND,
        backend="pymavlink",
        engage="auto",  # type: ignore[arg-type]
        connect_timeout_s=30.0,
        start_altitude_m=1.5,
    )
    async with open_link(cfg) as link:
        st = SetpointStreamer(link, cfg)
        task = asyncio.create_task(st.run())
        try:
            await asyncio.wait_for(st.wait_engaged(), 90.0)
            await asyncio.sleep(10.0)  # climb
            for n, e, yaw in ((1, 0, 0.0), (1, 1, math.pi / 2), (0, 1, math.pi), (0, 0, 0.0)):
                for _ in range(60):
                    st.write(Setpoint(0.0, n, e, -1.5, yaw))
                    await asyncio.sleep(0.1)
                p = st.guidance_pose(st.machine.pose)  # type: ignore[arg-type]
                assert math.hypot(p.north_m - n, p.east_m - e) < 0.3
            await link.set_mode("AUTO.LAND" if KIND == "px4" else "LAND")
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
