"""The flow worker: Horn-Schunck in its own process behind a latest-value mailbox.

``on_job`` sees each frame once the estimator has consumed it, just before its sample (the
recorder logs exactly those, so a replay feeds the estimator what it consumed); ``on_arrows``
gets the sample's flow field sampled on a grid (``arrows_step_px``), for the recorder's
overlay: a few dozen arrows cross the process boundary, not the whole field;
``on_restart`` is told when a crashed worker was replaced by a fresh estimator.

At most one frame pair is in flight. A frame that arrives while the worker is busy replaces the
one waiting (the older is dropped and counted), so the queue can never grow and the flow always
works on the newest image. The estimator state (previous frame, warm start) lives in the worker
process; a crashed worker is restarted with fresh state (its first frame yields no sample) and
the crash is logged, up to ``max_restarts`` within ``restart_window_s``, after which
``FlowWorkerError`` ends the daemon (which then holds).
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import structlog

from ofpilot.cpu import prefer_512_bit_vectors
from ofpilot.errors import OfpilotError
from ofpilot.flow.arrows import FlowArrows, flow_arrows
from ofpilot.flow.config import FlowConfig
from ofpilot.messages import Attitude, BodyRates, BodyVelocity, CameraIntrinsics, FlowSample

if TYPE_CHECKING:
    from ofpilot.flow.sample import FlowEstimator

log = structlog.get_logger("ofpilot.flow_worker")

Clock = Callable[[], float]


class FlowWorkerError(OfpilotError):
    """The flow worker keeps crashing."""


_estimator: FlowEstimator | None = None
_arrows_step_px: int | None = None


def _exit_with_parent(parent_pid: int, period_s: float = 0.5) -> None:
    """A worker whose daemon died (SIGKILL, OOM) must not live on holding ~250 MB: exit as
    soon as the parent is gone (the worker is re-parented)."""

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(period_s)
        os._exit(0)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _init_worker(
    config_json: str,
    intrinsics: CameraIntrinsics,
    mount_pitch_rad: float,
    arrows_step_px: int | None = None,
) -> None:
    global _estimator, _arrows_step_px
    # Ctrl-C reaches the terminal's whole process group: the daemon stops this worker in its
    # ordered shutdown; a KeyboardInterrupt here would only print a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent(os.getppid())
    # The estimator (and numba, ~120 MB resident and ~0.4 s to import) only here, in the
    # worker: the daemon's own process needs neither unless its camera is the simulator's.
    # The CPU features as every other process chooses them (numba's cache is keyed by them);
    # a no-op where the parent chose already (the variable is inherited).
    prefer_512_bit_vectors()
    from ofpilot.flow.sample import FlowEstimator

    _estimator = FlowEstimator(
        FlowConfig.model_validate_json(config_json), intrinsics, mount_pitch_rad=mount_pitch_rad
    )
    _arrows_step_px = arrows_step_px


def _update(
    prepared: np.ndarray,
    t_s: float,
    body_rates: BodyRates | None,
    body_velocity: BodyVelocity | None,
    attitude: Attitude | None = None,
) -> tuple[FlowSample | None, FlowArrows | None]:
    assert _estimator is not None, "worker not initialised"
    sample = _estimator.update(
        prepared, t_s=t_s, body_rates=body_rates, body_velocity=body_velocity, attitude=attitude
    )
    field = _estimator.last_field
    if sample is None or field is None or _arrows_step_px is None:
        return sample, None
    return sample, flow_arrows(*field, step_px=_arrows_step_px)


@dataclass(frozen=True, slots=True)
class FlowJob:
    prepared: np.ndarray
    t_s: float
    body_rates: BodyRates | None
    body_velocity: BodyVelocity | None = None
    attitude: Attitude | None = None


JobCallback = Callable[[np.ndarray, float, FlowJob], None]
"""``on_job(prepared, t_s, job)``: the job's body rates, velocity and attitude ride along."""


class FlowWorker:
    """Runs ``FlowEstimator.update`` in a child process; results go to ``on_sample``.

    ``compute_time_s`` of each sample is filled in here (the wall time from submission to
    result on the injected clock, so it includes the hand-over to the process).
    """

    def __init__(
        self,
        config: FlowConfig,
        intrinsics: CameraIntrinsics,
        *,
        mount_pitch_rad: float = 0.0,
        clock: Clock,
        on_sample: Callable[[FlowSample], None],
        on_job: JobCallback | None = None,
        on_restart: Callable[[float], None] | None = None,
        on_arrows: Callable[[FlowSample, FlowArrows], None] | None = None,
        arrows_step_px: int | None = None,
        max_restarts: int = 3,
        restart_window_s: float = 60.0,
    ) -> None:
        self._config = config
        self._intrinsics = intrinsics
        self._mount_pitch_rad = mount_pitch_rad
        self._clock = clock
        self._on_sample = on_sample
        self._on_job = on_job
        self._on_restart = on_restart
        self._on_arrows = on_arrows
        self._arrows_step_px = arrows_step_px if on_arrows is not None else None
        self._max_restarts = max_restarts
        self._restart_window_s = restart_window_s
        self._pending: FlowJob | None = None
        self._wake = asyncio.Event()
        self._pool: ProcessPoolExecutor | None = None
        self._running = asyncio.Event()
        self._restarts: list[float] = []
        self.frames_submitted = 0
        self.frames_dropped = 0
        self.samples = 0
        self.crashes = 0

    def submit(
        self,
        prepared: np.ndarray,
        *,
        t_s: float,
        body_rates: BodyRates | None,
        body_velocity: BodyVelocity | None = None,
        attitude: Attitude | None = None,
    ) -> None:
        """Offer a prepared frame with the FRD body rates (rad/s), body velocity (m/s) and
        attitude measured at its exposure; never blocks. Replaces a frame still waiting. With
        ``attitude``, derotation uses the rotation between the attitudes of the two frames the
        estimator pairs (a dropped frame in between does not matter)."""
        self.frames_submitted += 1
        if self._pending is not None:
            self.frames_dropped += 1
            if self.frames_dropped in (1, 10, 100) or self.frames_dropped % 1000 == 0:
                log.warning("flow_frames_dropped", dropped=self.frames_dropped)
        self._pending = FlowJob(prepared, t_s, body_rates, body_velocity, attitude)
        self._wake.set()

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=1,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(
                self._config.model_dump_json(),
                self._intrinsics,
                self._mount_pitch_rad,
                self._arrows_step_px,
            ),
        )

    def _crashed(self, err: BaseException) -> None:
        self.crashes += 1
        now = self._clock()
        self._restarts = [t for t in self._restarts if now - t < self._restart_window_s]
        self._restarts.append(now)
        log.error("flow_worker_crashed", error=repr(err), crashes=self.crashes)
        if len(self._restarts) > self._max_restarts:
            raise FlowWorkerError(
                f"flow worker crashed {len(self._restarts)} times within "
                f"{self._restart_window_s:g} s"
            ) from err

    async def run(self) -> None:
        """Serve the mailbox until cancelled."""
        loop = asyncio.get_running_loop()
        self._pool = self._new_pool()
        self._running.set()
        try:
            while True:
                await self._wake.wait()
                self._wake.clear()
                job, self._pending = self._pending, None
                if job is None:
                    continue
                started = self._clock()
                try:
                    sample, arrows = await loop.run_in_executor(
                        self._pool,
                        _update,
                        job.prepared,
                        job.t_s,
                        job.body_rates,
                        job.body_velocity,
                        job.attitude,
                    )
                except BrokenProcessPool as e:
                    self._crashed(e)
                    self._pool.shutdown(wait=False, cancel_futures=True)
                    self._pool = self._new_pool()
                    log.info("flow_worker_restarted", crashes=self.crashes)
                    if self._on_restart is not None:
                        self._on_restart(job.t_s)
                    continue
                if self._on_job is not None:
                    # The frames the estimator really consumed (not the dropped ones, not one
                    # lost to a crash or a shutdown mid-update), in order: what a replay feeds.
                    self._on_job(job.prepared, job.t_s, job)
                if sample is None:
                    continue
                self.samples += 1
                sample = replace(sample, compute_time_s=self._clock() - started)
                self._on_sample(sample)
                if arrows is not None and self._on_arrows is not None:
                    self._on_arrows(sample, arrows)
        finally:
            self._running.clear()
            pool, self._pool = self._pool, None
            if pool is not None:
                pool.shutdown(wait=False, cancel_futures=True)

    async def worker_pid(self) -> int:
        """The child process's pid (for monitoring, and for fault-injection tests); waits for
        ``run`` to start the worker."""
        await self._running.wait()
        assert self._pool is not None
        return await asyncio.get_running_loop().run_in_executor(self._pool, os.getpid)
