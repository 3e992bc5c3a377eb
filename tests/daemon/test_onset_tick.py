"""The daemon's onset tick (``guidance.onset_tick``): the flow sample that sees a wall ticks
guidance at once, on the samples that saw it, and the period restarts from there."""

from __future__ import annotations

import asyncio
import time

from ofpilot.config import OfpilotConfig
from ofpilot.daemon.supervisor import Daemon
from ofpilot.messages import Command, VehicleState
from tests.daemon.helpers import OfflineLink
from tests.guidance.helpers import sample

WALL = {"eta_left": 0.6, "eta_right": 0.5}


def _pose(t_s: float) -> VehicleState:
    return VehicleState(t_s - 0.01, 0.0, 0.0, -1.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _guiding_daemon(*, onset: bool) -> Daemon:
    """Engaged, with one command decided on a quiet corridor just now."""
    cfg = OfpilotConfig.model_validate({"guidance": {"onset_tick": onset}})
    d = Daemon(cfg, camera=None, link=OfflineLink(), recorder=None, clock=time.monotonic)  # type: ignore[arg-type]
    now = time.monotonic()
    machine = d.streamer.machine
    machine.state = "engaged"
    machine.origin = d.latest = _pose(now - 1.0)
    d._tick(now - 1.0)  # the engage's first tick holds
    d.latest = _pose(now)
    d._samples = [sample(now - 0.5 + 0.125 * i, eta_left=0.1, eta_right=0.1) for i in range(4)]
    d._tick(now)
    assert isinstance(d.last_output, Command), d.last_output
    return d


async def _feed_wall(d: Daemon, n: int) -> None:
    await asyncio.sleep(0.35)  # past onset_min_interval_s after the tick
    for _ in range(n):
        await asyncio.sleep(0.02)
        d._on_sample(sample(time.monotonic(), **WALL))


async def test_a_wall_in_the_flow_ends_the_wait_for_the_tick_at_once() -> None:
    d = _guiding_daemon(onset=True)
    start = time.monotonic()
    feeder = asyncio.create_task(_feed_wall(d, 4))
    onset = await asyncio.wait_for(d._until(start + 5.0), timeout=4.0)
    await feeder
    assert onset
    assert time.monotonic() - start < 2.0
    d.latest = _pose(time.monotonic())
    d._tick(time.monotonic(), onset=True)
    out = d.last_output
    assert isinstance(out, Command), out
    assert out.terms["n_samples"] == 3.0  # decided on the onset's samples
    assert out.terms["sigma_eta"] > 0.5


async def test_switched_off_the_wait_runs_to_the_period_whatever_the_flow_says() -> None:
    d = _guiding_daemon(onset=False)
    start = time.monotonic()
    feeder = asyncio.create_task(_feed_wall(d, 4))
    onset = await d._until(start + 0.6)
    await feeder
    assert not onset
    assert time.monotonic() - start >= 0.6
