"""What the daemon does when the ``auto`` engage policy fails, and how it names a failure nested
in a stage's own task group -- against the fake autopilot on real sockets."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path

from structlog.testing import capture_logs

from ofpilot.camera.capture import CameraError, Frame
from ofpilot.daemon.supervisor import Daemon
from ofpilot.fakeap.autopilot import FakeAutopilot
from ofpilot.link import open_link
from ofpilot.record import LogReader, Recorder
from ofpilot.record.config import RecordConfig
from tests.daemon.test_daemon import daemon_config, start_daemon
from tests.link.conftest import wait_until


async def test_a_mode_request_denied_for_good_holds_and_the_daemon_runs_on(
    px4: tuple[FakeAutopilot, int], tmp_path: Path
) -> None:
    ap, port = px4
    ap.reject_mode("OFFBOARD", times=1000)
    config = daemon_config(port, engage="auto", engage_min_stream_s=0.5, arm_timeout_s=1.5)
    path = tmp_path / "flight.mcap"
    recorder = Recorder.open(path, config=RecordConfig(), resolved_config=config.model_dump())
    stop = asyncio.Event()
    with capture_logs() as logs:
        async with open_link(config.link) as link:
            daemon, task = start_daemon(config, link, stop, recorder=recorder)
            await wait_until(
                lambda: daemon.streamer.auto_engage_failed is not None, 30, "the policy to give up"
            )
            received = len(ap.setpoints)
            await asyncio.sleep(1.0)
            assert not task.done(), "the daemon runs on"
            assert len(ap.setpoints) > received + 5, "holding"
            stop.set()
            assert await asyncio.wait_for(task, 10) == 0
    recorder.close()

    assert not ap.armed
    assert daemon.streamer.sent_counts["guidance"] == 0
    assert not [e for e in logs if e["event"] in ("daemon_failed", "daemon_crashed")]
    (failed,) = [e for e in logs if e["event"] == "auto_engage_failed"]
    assert "set_mode(OFFBOARD): DENIED" in failed["message"]
    events = [e.value for e in LogReader(path).entries(["/events"])]
    (logged,) = [ev for ev in events if ev.name == "engage.auto_engage_failed"]
    assert logged.fields["result"] == "DENIED"


class _CameraFailingInItsOwnTaskGroup:
    """A frame source whose reader task fails inside a task group of its own."""

    async def _reader(self) -> None:
        await asyncio.sleep(0.5)
        raise CameraError("camera '/dev/video9' vanished and did not come back")

    async def frames(self) -> AsyncIterator[Frame]:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._reader())
        return
        yield  # an async generator that never yields


async def test_a_failure_nested_in_a_stage_task_group_is_logged_as_itself(
    px4: tuple[FakeAutopilot, int],
) -> None:
    _, port = px4
    config = daemon_config(port)
    clock = asyncio.get_running_loop().time
    with capture_logs() as logs:
        async with open_link(config.link) as link:
            daemon = Daemon(
                config,
                camera=_CameraFailingInItsOwnTaskGroup(),
                link=link,
                recorder=None,
                clock=clock,
            )
            rc = await asyncio.wait_for(daemon.run(asyncio.Event().wait()), 30)
    assert rc == 1
    (failed,) = [e for e in logs if e["event"] == "daemon_failed"]
    assert failed["kind"] == "CameraError"
    assert failed["error"] == "camera '/dev/video9' vanished and did not come back"
