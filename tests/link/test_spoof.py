"""On real sockets: only the autopilot's own address speaks for it (a second UDP sender claiming
system id 1 moves neither the reply address nor the engage state), and the operator's Hold ->
OFFBOARD within a second re-engages against the fake autopilot's CURRENT_MODE."""

from __future__ import annotations

import asyncio
import contextlib
import socket

import pytest
from pymavlink.dialects.v20 import all as mavlink

from ofpilot.link import LinkConfig, ModeStatus
from ofpilot.link.mavlink_backend import MavlinkLink
from ofpilot.link.modes import px4_custom_mode
from ofpilot.messages import Setpoint
from ofpilot.sim.vehicle import VehicleParams

from .conftest import (
    FAST_VEHICLE,
    flying,
    free_udp_port,
    received_messages,
    start_rig,
    udp_socket,
    wait_until,
)

FAST = VehicleParams(**FAST_VEHICLE)  # type: ignore[arg-type]
ARMED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED


class Px4Sender:
    """Frames as PX4 (system 1, component 1) would send them, from one socket."""

    def __init__(self, sock: socket.socket, port: int) -> None:
        self.sock = sock
        self.port = port
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def heartbeat(self, mode: str, status: int = mavlink.MAV_STATE_ACTIVE) -> None:
        hb = self.mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_PX4,
            ARMED,
            px4_custom_mode(mode),
            status,
        )
        self.sock.sendto(hb.pack(self.mav), ("127.0.0.1", self.port))

    def current_mode(self, mode: str, intended: str) -> None:
        cm = self.mav.current_mode_encode(0, px4_custom_mode(mode), px4_custom_mode(intended))
        self.sock.sendto(cm.pack(self.mav), ("127.0.0.1", self.port))


async def test_second_sender_claiming_system_1_is_dropped_and_never_answered() -> None:
    port = free_udp_port()
    cfg = LinkConfig(url=f"udpin://127.0.0.1:{port}", autopilot="px4", connect_timeout_s=3.0)
    with contextlib.closing(udp_socket()) as ap_sock, contextlib.closing(udp_socket()) as spy:
        ap, spoofer = Px4Sender(ap_sock, port), Px4Sender(spy, port)
        link = MavlinkLink(cfg)
        seen: list[ModeStatus] = []

        async def beat() -> None:
            while True:
                ap.heartbeat("OFFBOARD")
                ap.current_mode("OFFBOARD", "OFFBOARD")
                await asyncio.sleep(0.1)

        beater = asyncio.create_task(beat())
        try:
            async with link:

                async def watch() -> None:
                    async for s in link.mode_statuses():
                        seen.append(s)

                watcher = asyncio.create_task(watch())
                await wait_until(lambda: len(seen) >= 4, 2.0, "mode reports")
                assert seen[-1].intended_mode == "OFFBOARD"  # CURRENT_MODE parsed
                ap_addr = f"127.0.0.1:{ap_sock.getsockname()[1]}"
                assert link.autopilot_address == ap_addr
                received_messages(ap_sock)  # drop what came so far (the CURRENT_MODE request)
                # Three heartbeats and a CURRENT_MODE claiming system 1 from another port.
                for _ in range(3):
                    spoofer.heartbeat("POSCTL")
                spoofer.current_mode("AUTO.LOITER", "AUTO.LOITER")
                await wait_until(lambda: link.spoofed_frames >= 4, 2.0, "spoofed frames counted")
                await link.send_setpoint(Setpoint(0.0, 1.0, 2.0, -3.0, 0.5))
                await asyncio.sleep(0.3)
                assert received_messages(spy) == []  # no reply went to the spoofer
                got = received_messages(ap_sock)
                assert any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in got)
                assert link.autopilot_address == ap_addr
                assert all(s.mode == "OFFBOARD" for s in seen)  # nothing of the spoof seen
                watcher.cancel()
        finally:
            beater.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await beater


async def test_spoofed_heartbeats_cause_no_takeover_and_no_re_engage() -> None:
    ap, rig = await start_rig("px4", vehicle=FAST)
    try:
        cfg = rig.link_config(backend="pymavlink")
        link_port = int(rig.link_url.rsplit(":", 1)[1])
        async with flying(rig, cfg) as f:
            assert f.st.machine.engaged
            with contextlib.closing(udp_socket()) as spy:
                spoofer = Px4Sender(spy, link_port)
                for _ in range(3):
                    spoofer.heartbeat("POSCTL")  # a takeover, if believed
                    await asyncio.sleep(0.05)
                await asyncio.sleep(0.5)
                assert f.st.machine.engaged
                # A fake operator switch away and back: no re-engage (no second origin).
                spoofer.current_mode("AUTO.LOITER", "AUTO.LOITER")
                spoofer.heartbeat("AUTO.LOITER")
                await asyncio.sleep(0.3)
                spoofer.current_mode("OFFBOARD", "OFFBOARD")
                spoofer.heartbeat("OFFBOARD")
                n0 = len(ap.setpoints)
                await asyncio.sleep(0.7)
                assert received_messages(spy) == []
                assert len(ap.setpoints) > n0  # setpoints still go to the real autopilot
            assert f.link.spoofed_frames >= 7
            assert f.st.machine.engaged
        names = f.event_names()
        assert "takeover" not in names
        assert names.count("engaged") == 1
    finally:
        await ap.__aexit__(None, None, None)


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
async def test_operator_hold_then_offboard_within_a_second_re_engages(backend: str) -> None:
    ap, rig = await start_rig("px4", vehicle=FAST)
    try:
        cfg = rig.link_config(backend=backend)
        async with flying(rig, cfg) as f:
            intended: list[str | None] = []

            async def watch() -> None:
                async for s in f.link.mode_statuses():
                    intended.append(s.intended_mode)

            watcher = asyncio.create_task(watch())
            await asyncio.sleep(1.2)
            if not any(i is not None for i in intended):
                watcher.cancel()
                pytest.skip("the fake autopilot sends no CURRENT_MODE intended mode")
            assert await f.op.set_mode("AUTO.LOITER") == mavlink.MAV_RESULT_ACCEPTED
            await wait_until(lambda: f.st.machine.state == "taken_over", 3.0, "takeover seen")
            await asyncio.sleep(0.3)
            assert await f.op.set_mode("OFFBOARD") == mavlink.MAV_RESULT_ACCEPTED
            await wait_until(lambda: f.st.machine.engaged, 3.0, "re-engaged")
            await wait_until(lambda: f.event_names().count("engaged") == 2, 2.0, "event logged")
            watcher.cancel()
        names = f.event_names()
        assert names.count("engaged") == 2
        assert "engage_refused" not in names
    finally:
        await ap.__aexit__(None, None, None)
