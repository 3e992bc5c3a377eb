"""The setpoint streamer against an in-memory link: what goes on the wire is decided from the
engage state at the moment it goes out, and every setpoint sent, the final hold's included,
is handed to ``on_sent`` (the recorder's ``/setpoint``)."""

from __future__ import annotations

import asyncio
from typing import Any

from ofpilot.link import LinkConfig, SetpointStreamer
from ofpilot.link.topic import TelemetryTopics
from ofpilot.link.types import ModeStatus
from ofpilot.messages import Command, Setpoint, VehicleState

from .conftest import wait_until


class MemoryLink(TelemetryTopics):
    """An ``AutopilotLink`` whose wire is a list: each setpoint with the engage state of the
    streamer's machine at the moment it was transmitted."""

    kind = "px4"
    offboard_mode = "OFFBOARD"
    repeats_last_setpoint = False

    def __init__(self) -> None:
        super().__init__()
        self.machine: Any = None
        self.wire: list[tuple[Setpoint, str]] = []

    async def send_setpoint(self, setpoint: Setpoint) -> None:
        self.wire.append((setpoint, self.machine.state))


def _pose(t_s: float) -> VehicleState:
    return VehicleState(t_s, 0.0, 0.0, -1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _engaged(clock: Any) -> tuple[MemoryLink, SetpointStreamer, list[Setpoint]]:
    link = MemoryLink()
    recorded: list[Setpoint] = []
    config = LinkConfig(url="udpin://127.0.0.1:14540", autopilot="px4")
    st = SetpointStreamer(link, config, clock=clock, on_sent=recorded.append)
    link.machine = m = st.machine
    m.on_mode(ModeStatus(clock(), "OFFBOARD", True))
    m.on_pose(_pose(clock()))
    m.state = "engaged"
    m.origin = m.pose
    return link, st, recorded


def _command(t_s: float) -> Command:
    return Command(t_s, 0.0, 0.0, Setpoint(t_s, 3.0, 0.0, 0.0, 0.0))


async def test_a_decision_overtaken_by_a_takeover_is_never_transmitted() -> None:
    loop = asyncio.get_running_loop()
    link, st, _ = _engaged(loop.time)
    task = asyncio.create_task(st.run())
    try:
        st.write(_command(loop.time()))
        await wait_until(lambda: any(s.kind == "guidance" for s, _ in link.wire), 5, "guiding")
        # Guidance decides; before the stream's next slot the operator takes over.
        link._states.publish(_pose(loop.time()))
        st.write(_command(loop.time()))
        link._modes.publish(ModeStatus(loop.time(), "POSCTL", True))
        await wait_until(lambda: st.machine.state == "taken_over", 5, "the takeover seen")
        at_takeover = len(link.wire)
        for _ in range(4):  # guidance goes on deciding for a moment
            st.write(_command(loop.time()))
            await asyncio.sleep(0.06)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    after = [s for s, _ in link.wire[at_takeover:]]
    assert after, "hold-here goes on after the takeover"
    assert all(s.kind == "hold" for s in after)
    assert all(state == "engaged" for s, state in link.wire if s.kind == "guidance")


async def test_the_final_hold_is_handed_over_like_every_setpoint_sent() -> None:
    loop = asyncio.get_running_loop()
    link, st, recorded = _engaged(loop.time)
    task = asyncio.create_task(st.run())
    try:
        st.write(_command(loop.time()))
        await wait_until(lambda: len(link.wire) >= 3, 5, "streaming")
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    assert [s for s, _ in link.wire] == recorded, "every setpoint on the wire is recorded"
    final = recorded[-st.config.final_hold_count :]
    assert all(s.kind == "hold" for s in final)
    assert st.sent_counts["hold"] + st.sent_counts["guidance"] == len(recorded)
