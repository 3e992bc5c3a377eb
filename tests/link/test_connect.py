"""Connecting: autopilot detection, clear errors, TCP reconnect to a rebooted ArduPilot."""

from __future__ import annotations

import asyncio
import socket

import pytest

from ofpilot.fakeap.autopilot import FakeAutopilot, FakeAutopilotConfig
from ofpilot.link import LinkConfig, LinkError, open_link
from ofpilot.link.mavlink_backend import MavlinkLink

from .conftest import Rig, free_udp_port, start_rig, wait_until


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
async def test_autopilot_and_backend_detected_from_heartbeat(personality: str) -> None:
    ap, rig = await start_rig(personality)
    try:
        cfg = rig.link_config(autopilot="auto", backend="auto")
        async with open_link(cfg) as link:
            assert link.kind == personality
            assert type(link).__name__ == ("MavsdkLink" if personality == "px4" else "MavlinkLink")
            assert link.offboard_mode == ("OFFBOARD" if personality == "px4" else "GUIDED")
            s = await asyncio.wait_for(anext(aiter(link.vehicle_states())), 3.0)
            assert s.is_finite()
    finally:
        await ap.__aexit__(None, None, None)


async def test_no_autopilot_is_a_timeout_error() -> None:
    cfg = LinkConfig(
        url=f"udpin://127.0.0.1:{free_udp_port()}",
        autopilot="px4",
        backend="pymavlink",
        connect_timeout_s=0.5,
    )
    with pytest.raises(LinkError) as err:
        async with MavlinkLink(cfg):
            pass
    assert (err.value.result, err.value.origin) == ("TIMEOUT", "connect")


async def test_refused_tcp_is_a_connection_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nobody listens there
    cfg = LinkConfig(url=f"tcp://127.0.0.1:{port}", autopilot="ardupilot", connect_timeout_s=1.0)
    with pytest.raises(LinkError) as err:
        async with open_link(cfg):
            pass
    assert err.value.result == "CONNECTION_ERROR"


async def test_tcp_link_reconnects_and_rerequests_streams(ardupilot_rig: Rig) -> None:
    port = ardupilot_rig.ap.addresses["serial0"][1]
    cfg = ardupilot_rig.link_config(link_timeout_s=1.0)
    async with open_link(cfg) as link:
        healths: list[bool] = []
        states: list[float] = []

        async def watch_health() -> None:
            async for h in link.link_healths():
                healths.append(h.connected)

        async def watch_states() -> None:
            async for s in link.vehicle_states():
                states.append(s.time_s)

        tasks = [asyncio.create_task(watch_health()), asyncio.create_task(watch_states())]
        await wait_until(lambda: bool(states), 2.0, "telemetry")
        await ardupilot_rig.ap.__aexit__(None, None, None)  # SITL goes away...
        await wait_until(lambda: False in healths, 3.0, "link lost")
        # ... and a fresh one boots on the same port: it streams nothing until asked again.
        reborn = FakeAutopilot(
            FakeAutopilotConfig(personality="ardupilot", tcp_local=("127.0.0.1", port))
        )
        async with reborn:
            n = len(states)
            await wait_until(lambda: healths[-1] is True, 5.0, "link back")
            await wait_until(lambda: len(states) > n + 10, 3.0, "telemetry re-requested")
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        ardupilot_rig.ap = reborn  # the fixture closes it (idempotent)
