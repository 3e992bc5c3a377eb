"""A shutdown reaches every stage: a cancel that meets the stage's wake-up is not lost, and a
stage that will not end never keeps the daemon from exiting with its log closed.

Python 3.11's ``asyncio.wait_for`` returns the result, and drops the cancel, when the awaited
thing completes in the same loop step as the cancel arrives: a flow sample arriving as the
shutdown cancels guidance left guidance waiting for the next sample for ever, the task group
waiting for guidance, and the daemon killed by its supervisor with its log unfinished."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Coroutine
from typing import Any

import pytest
from structlog.testing import capture_logs

from ofpilot.config import OfpilotConfig
from ofpilot.daemon import supervisor
from ofpilot.daemon.supervisor import Daemon
from ofpilot.messages import Attitude
from tests.daemon.helpers import OfflineLink
from tests.guidance.helpers import sample


def _daemon(**guidance: Any) -> Daemon:
    cfg = OfpilotConfig.model_validate({"guidance": guidance})
    return Daemon(cfg, camera=None, link=OfflineLink(), recorder=None, clock=time.monotonic)  # type: ignore[arg-type]


def _wake_sample(d: Daemon) -> None:
    d._on_sample(sample(time.monotonic(), eta_left=0.1, eta_right=0.1))


def _wake_attitude(d: Daemon) -> None:
    d.attitudes.add(Attitude(time.monotonic() - 10.0, 0.0, 0.0, 0.0))
    d._attitude_arrived.set()


WAITS = {
    "the wait for the tick (onset on)": (
        lambda d: d._until(time.monotonic() + 30.0),
        _wake_sample,
        {"onset_tick": True},
    ),
    "the wait for the tick (onset off)": (
        lambda d: d._until(time.monotonic() + 30.0),
        _wake_sample,
        {"onset_tick": False},
    ),
    "the wait for the next sample": (lambda d: d._next_sample(), _wake_sample, {}),
    "the wait for a frame's attitude": (
        lambda d: d._attitude_at(time.monotonic() + 30.0),
        _wake_attitude,
        {},
    ),
}


@pytest.mark.parametrize("name", list(WAITS))
async def test_a_cancel_that_meets_the_wake_up_ends_the_wait(name: str) -> None:
    start, wake, guidance = WAITS[name]
    d = _daemon(**guidance)
    task: asyncio.Task[Any] = asyncio.create_task(start(d))
    await asyncio.sleep(0.05)  # waiting now
    assert not task.done()

    def wake_and_cancel() -> None:  # one loop step: the wake-up and the shutdown's cancel
        wake(d)
        task.cancel()

    asyncio.get_running_loop().call_soon(wake_and_cancel)
    await asyncio.wait({task}, timeout=5.0)
    assert task.done(), f"{name} went on after its cancel"
    assert task.cancelled(), f"{name} swallowed its cancel: {task.result()!r}"


class _StubbornDaemon:
    """A daemon whose one stage ignores cancels until released."""

    def __init__(self) -> None:
        self.stopping = asyncio.Event()
        self.release = asyncio.Event()
        self.cancels_ignored = 0

    async def _stage(self) -> None:
        while not self.release.is_set():
            try:
                await self.release.wait()
            except asyncio.CancelledError:
                self.cancels_ignored += 1

    async def run(self, shutdown: Coroutine[Any, Any, object]) -> int:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._stage(), name="stubborn-stage")
            await shutdown
            self.stopping.set()
        return 0


async def test_a_stage_that_will_not_end_is_named_and_the_daemon_exits_all_the_same(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(supervisor, "SHUTDOWN_GRACE_S", 0.3)
    d = _StubbornDaemon()
    started = time.monotonic()
    with capture_logs() as logs:
        rc = await supervisor._bounded(d, asyncio.sleep(0.05), timeout_s=0.2)  # type: ignore[arg-type]
    took = time.monotonic() - started
    try:
        assert rc == 1
        assert d.cancels_ignored >= 1  # it was asked to end, and did not
        events = {e["event"]: e for e in logs}
        assert "shutdown_timeout" in events
        assert "shutdown_stuck" in events
        waiting = events["shutdown_stuck"]["waiting"]
        assert any(w.startswith("stubborn-stage@_stage:") for w in waiting), waiting
        # The timeout, its grace and the final bound: never the supervisor's SIGKILL.
        assert took < 0.05 + 0.2 + 0.3 + 0.3 + 2.0
    finally:
        d.release.set()
        await asyncio.sleep(0.05)
