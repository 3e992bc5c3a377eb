"""The opt-in ``auto`` engage policy (simulation): switch mode, arm, climb, engage."""

from __future__ import annotations

import asyncio

import pytest

from ofpilot.link import SetpointStreamer, open_link
from ofpilot.sim.vehicle import VehicleParams

from .conftest import FAST_VEHICLE, start_rig, wait_until


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_auto_policy_takes_off_and_engages(personality: str) -> None:
    extra = {"arm_refused_for_s": 4.0} if personality == "ardupilot" else {}
    ap, rig = await start_rig(personality, vehicle=VehicleParams(**FAST_VEHICLE), **extra)  # type: ignore[arg-type]
    try:
        cfg = rig.link_config(
            backend="pymavlink", engage="auto", start_altitude_m=1.0, engage_min_stream_s=0.5
        )
        async with open_link(cfg) as link:
            st = SetpointStreamer(link, cfg)
            task = asyncio.create_task(st.run())
            try:
                await asyncio.wait_for(st.wait_engaged(), 8.0)
                await wait_until(lambda: ap.truth.down_m < -0.85, 8.0, "start altitude")
                assert ap.armed
                assert ap.mode == link.offboard_mode
                o = st.machine.origin
                assert o is not None
                assert o.down_m > -0.5  # engaged on the ground (auto policy only)
                if personality == "ardupilot":
                    assert ap.arm_refusals >= 1  # pre-arm checks failed first: it retried
            finally:
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
    finally:
        await ap.__aexit__(None, None, None)


async def test_operator_policy_never_arms() -> None:
    ap, rig = await start_rig("px4")
    try:
        cfg = rig.link_config(backend="pymavlink")
        async with open_link(cfg) as link:
            st = SetpointStreamer(link, cfg)
            task = asyncio.create_task(st.run())
            await asyncio.sleep(2.5)
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        assert not ap.armed
        assert ap.mode == "POSCTL"
        assert st.sent_counts["guidance"] == 0
        assert st.sent_counts["hold"] > 30  # PX4: hold-here streams so OFFBOARD can be accepted
    finally:
        await ap.__aexit__(None, None, None)
