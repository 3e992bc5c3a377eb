"""The final hold (the streamer's last act) is on ``/setpoint`` like every setpoint sent."""

from __future__ import annotations

import asyncio
from pathlib import Path

from ofpilot.config import OfpilotConfig
from ofpilot.daemon.supervisor import Daemon
from ofpilot.link.types import ModeStatus
from ofpilot.messages import Setpoint
from ofpilot.record import LogReader, Recorder
from ofpilot.record.config import RecordConfig
from tests.link.conftest import wait_until
from tests.link.test_streamer_memory import MemoryLink, _pose


async def test_the_final_hold_is_recorded_on_the_setpoint_channel(tmp_path: Path) -> None:
    loop = asyncio.get_running_loop()
    path = tmp_path / "final.mcap"
    config = OfpilotConfig()
    rec = Recorder.open(path, config=RecordConfig(), resolved_config=config.model_dump())
    link = MemoryLink()
    d = Daemon(config, camera=None, link=link, recorder=rec, clock=loop.time)  # type: ignore[arg-type]
    link.machine = m = d.streamer.machine
    m.on_mode(ModeStatus(loop.time(), "OFFBOARD", True))
    m.on_pose(_pose(loop.time()))
    m.state = "engaged"
    m.origin = m.pose
    task = asyncio.create_task(d.streamer.run())
    try:
        await wait_until(lambda: len(link.wire) >= 3, 5, "streaming")
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    rec.close()
    recorded = [
        e.value for e in LogReader(path).entries(["/setpoint"]) if isinstance(e.value, Setpoint)
    ]
    assert recorded == [s for s, _ in link.wire]
    n = config.link.final_hold_count
    assert len(recorded) > n
    assert all(s.kind == "hold" for s in recorded[-n:])
