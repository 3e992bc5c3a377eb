"""The flow worker process: latest-value mailbox, dropped frames counted, crash -> restart."""

from __future__ import annotations

import asyncio
import os
import signal
import time
from typing import Any

import cv2
import numpy as np
import pytest

from ofpilot.daemon.flow_worker import FlowWorker, FlowWorkerError
from ofpilot.flow.config import FlowConfig
from ofpilot.messages import CameraIntrinsics, FlowSample

CONFIG = FlowConfig(width_px=64, height_px=48, iterations=20, pyramid_levels=1, derotate=False)
INTRINSICS = CameraIntrinsics.from_hfov(width_px=64, height_px=48, hfov_rad=1.2)


def frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    big = cv2.GaussianBlur(rng.integers(0, 255, (48, 200), dtype=np.uint8), (5, 5), 1.5)
    return [np.ascontiguousarray(big[:, i : i + 64]) for i in range(n)]


async def wait_for(cond: object, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while not cond():  # type: ignore[operator]
        if time.monotonic() > end:
            raise AssertionError("timed out")
        await asyncio.sleep(0.02)


async def test_samples_flow_and_a_crashed_worker_is_restarted() -> None:
    samples: list[FlowSample] = []
    worker = FlowWorker(CONFIG, INTRINSICS, clock=time.monotonic, on_sample=samples.append)
    task = asyncio.create_task(worker.run())
    try:
        imgs = frames(40)
        for i in range(4):
            worker.submit(imgs[i], t_s=i * 0.125, body_rates=None)
            await wait_for(
                lambda i=i: worker.frames_submitted == i + 1 and worker._pending is None, 60
            )
        await wait_for(lambda: len(samples) >= 3, 60)
        assert all(s.valid for s in samples)
        assert all(s.compute_time_s > 0 for s in samples)

        pid = await worker.worker_pid()
        os.kill(pid, signal.SIGKILL)
        worker.submit(imgs[5], t_s=5 * 0.125, body_rates=None)
        await wait_for(lambda: worker.crashes == 1, 30)
        n = len(samples)
        for i in range(6, 10):
            # One at a time, each taken before the next: the restarted worker may take seconds
            # to start on a loaded machine, and a frame submitted meanwhile replaces the one
            # waiting (the daemon's drop-the-oldest), which would leave no pair to sample.
            worker.submit(imgs[i], t_s=i * 0.125, body_rates=None)
            await wait_for(lambda: worker._pending is None, 60)
        await wait_for(lambda: len(samples) >= n + 2, 60)
        assert await worker.worker_pid() != pid
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task


async def test_ctrl_c_is_left_to_the_daemon_and_arrows_come_with_each_sample() -> None:
    """Ctrl-C signals the terminal's whole process group: the worker must not die of it (with
    a traceback) before the daemon's ordered shutdown stops it. With ``on_arrows`` each sample
    comes with its field sampled on the overlay grid."""
    samples: list[FlowSample] = []
    arrows: list[Any] = []
    worker = FlowWorker(
        CONFIG,
        INTRINSICS,
        clock=time.monotonic,
        on_sample=samples.append,
        on_arrows=lambda s, a: arrows.append((s.t_curr_s, a)),
        arrows_step_px=16,
    )
    # A shell's background job inherits SIGINT ignored, and so would the worker: start it
    # as a terminal's foreground process is started, SIGINT not ignored.
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    task = asyncio.create_task(worker.run())
    try:
        pid = await worker.worker_pid()
        signal.signal(signal.SIGINT, before)
        os.kill(pid, signal.SIGINT)
        imgs = frames(4)
        for i in range(4):
            worker.submit(imgs[i], t_s=i * 0.125, body_rates=None)
            await wait_for(lambda i=i: worker._pending is None, 60)
        await wait_for(lambda: len(samples) >= 3, 60)
        assert worker.crashes == 0
        assert [t for t, _ in arrows] == [s.t_curr_s for s in samples]
        a = arrows[-1][1]
        assert len(a.x_px) == len(a.u_px) == 3 * 4  # 48 x 64 px every 16 px from 8
        assert a.x_px[:4].tolist() == [8.0, 24.0, 40.0, 56.0]
    finally:
        signal.signal(signal.SIGINT, before)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task


async def test_busy_worker_drops_older_frames_instead_of_queueing() -> None:
    samples: list[FlowSample] = []
    worker = FlowWorker(CONFIG, INTRINSICS, clock=time.monotonic, on_sample=samples.append)
    imgs = frames(30)
    # Nothing is consuming yet: every submission but the last replaces the one waiting.
    for i in range(30):
        worker.submit(imgs[i], t_s=i * 0.125, body_rates=None)
    assert worker.frames_dropped == 29
    assert worker._pending is not None
    assert worker._pending.t_s == 29 * 0.125


async def test_crash_loop_ends_the_worker() -> None:
    worker = FlowWorker(
        CONFIG, INTRINSICS, clock=time.monotonic, on_sample=lambda s: None, max_restarts=1
    )
    task = asyncio.create_task(worker.run())
    imgs = frames(5)
    try:
        for k in range(2):
            pid = await worker.worker_pid()
            os.kill(pid, signal.SIGKILL)
            worker.submit(imgs[k], t_s=k * 0.125, body_rates=None)
            if k == 0:
                await wait_for(lambda: worker.crashes == 1, 30)
        with pytest.raises(FlowWorkerError, match="crashed 2 times"):
            await asyncio.wait_for(task, 30)
    finally:
        task.cancel()


_ORPHAN_SCRIPT = """
import asyncio, sys
from ofpilot.daemon.flow_worker import FlowWorker
from ofpilot.flow.config import FlowConfig
from ofpilot.messages import CameraIntrinsics

async def main():
    w = FlowWorker(FlowConfig(), CameraIntrinsics.from_hfov(width_px=160, height_px=120,
                   hfov_rad=1.0), clock=lambda: 0.0, on_sample=lambda s: None)
    task = asyncio.create_task(w.run())
    print(await w.worker_pid(), flush=True)
    await asyncio.sleep(60)

asyncio.run(main())
"""


def test_a_killed_daemon_takes_its_flow_worker_with_it() -> None:
    # SIGKILL gives the daemon no chance to shut its pool down: the worker must notice by
    # itself that its parent is gone, not live on holding ~190 MB.
    import os
    import signal
    import subprocess
    import sys
    import time

    parent = subprocess.Popen(
        [sys.executable, "-c", _ORPHAN_SCRIPT], stdout=subprocess.PIPE, text=True
    )
    try:
        assert parent.stdout is not None
        worker = int(parent.stdout.readline())
        os.kill(worker, 0)  # alive
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                return
            time.sleep(0.1)
        raise AssertionError(f"flow worker {worker} outlived its killed daemon")
    finally:
        if parent.poll() is None:
            parent.kill()
