"""``ThreadedRecorder``: the recorder off the event loop.

Same writing methods as ``Recorder``; each call only stamps the record, copies any image and
hands it to a queue without waiting, so it never blocks the caller. A writer thread encodes
(JPEG/PNG/JSON) and writes. At most ``queue_size`` high-rate records (frames, prepared frames,
flow samples, telemetry, setpoints, relayed poses) may wait; beyond that a new one is dropped
and counted.
The rare records (events, guidance ticks, metadata, waypoints, intrinsics) are never dropped.
The writer reports drops as ``recorder.dropped`` events in the log, stamped with the time of
the last dropped record (at most once per second of log time), and as a structlog warning.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import structlog

from ofpilot.flow.arrows import FlowArrows
from ofpilot.messages import (
    Attitude,
    BodyRates,
    BodyVelocity,
    CameraIntrinsics,
    FlowSample,
    GuidanceOutput,
    RelayedPose,
    Setpoint,
    VehicleState,
    Waypoint,
)
from ofpilot.record.config import RecordConfig
from ofpilot.record.live import LiveView
from ofpilot.record.writer import Recorder

log = structlog.get_logger("ofpilot.record")

_STOP = object()
_DROPPABLE = frozenset(
    (
        "frame",
        "prepared_frame",
        "flow_sample",
        "overlay",
        "telemetry",
        "truth",
        "setpoint",
        "relayed_pose",
    )
)
_STAMPED = _DROPPABLE | {"guidance", "event"}
DROP_REPORT_INTERVAL_S = 1.0


class ThreadedRecorder:
    """A ``Recorder`` driven by its own writer thread through a bounded queue.

    Parameters
    ----------
    recorder
        The recorder to drive; it is used from the writer thread only from now on.
    clock
        Injected clock (s) stamping ``log_time`` at hand-over; ``None``: log time = sample time.
    queue_size
        High-rate records that may wait; beyond this, new ones are dropped.
    """

    def __init__(
        self,
        recorder: Recorder,
        *,
        clock: Callable[[], float] | None = None,
        queue_size: int = 512,
    ) -> None:
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self._rec = recorder
        self._clock = clock
        # The queue itself is unbounded; the bound applies to the droppable (high-rate) records
        # only, so the rare ones that must not be lost (events, guidance ticks, metadata,
        # waypoints) always get through.
        self._queue: queue.Queue[Any] = queue.Queue()
        self._queue_size = queue_size
        self._waiting = 0
        self._lock = threading.Lock()
        self._dropped = 0
        self._reported = 0
        self._last_report_s: float | None = None
        self._last_drop_s: float | None = None
        self._error: BaseException | None = None
        self._closed = False
        self._finished = False
        self._rejected = 0
        config = getattr(recorder, "config", None)
        self._decimation = config.frame_decimation if isinstance(config, RecordConfig) else 1
        self._frames = 0
        self._thread = threading.Thread(target=self._run, name="ofpilot-recorder", daemon=True)
        self._thread.start()

    @classmethod
    def open(
        cls,
        target: str | Path,
        *,
        config: RecordConfig,
        resolved_config: Mapping[str, Any] | None = None,
        clock: Callable[[], float] | None = None,
        live: LiveView | None = None,
    ) -> ThreadedRecorder:
        """``Recorder.open`` plus the writer thread; ``config.queue_size`` bounds the queue.
        ``live`` gets every message from the writer thread, never from the caller's."""
        rec = Recorder.open(target, config=config, resolved_config=resolved_config, live=live)
        return cls(rec, clock=clock, queue_size=config.queue_size)

    # --- bookkeeping ------------------------------------------------------------------------

    @property
    def dropped(self) -> int:
        """Records dropped so far because the queue was full."""
        return self._dropped

    @property
    def paths(self) -> list[Path]:
        return self._rec.paths

    @property
    def rejected(self) -> int:
        """Records the writer refused (a bad value, e.g. a non-finite time); the rest go on."""
        return self._rejected

    def _submit(self, name: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> bool:
        if self._closed:
            raise RuntimeError("recorder is closed")
        if self._clock is not None and name in _STAMPED and "log_time_s" not in kwargs:
            kwargs["log_time_s"] = self._clock()
        droppable = name in _DROPPABLE
        with self._lock:
            if droppable and self._waiting >= self._queue_size:
                self._dropped += 1
                self._last_drop_s = kwargs.get("log_time_s", _record_time(args))
                return False
            if droppable:
                self._waiting += 1
        self._queue.put_nowait((name, args, kwargs, droppable))  # unbounded: never raises
        return True

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                if self._error is None:
                    with contextlib.suppress(Exception):
                        self._report_drops((), {}, final=True)
                return
            name, args, kwargs, droppable = item
            if droppable:
                with self._lock:
                    self._waiting -= 1
            if self._error is not None:
                continue  # keep draining so producers never block; the error is raised on close
            try:
                getattr(self._rec, name)(*args, **kwargs)
                self._report_drops(args, kwargs)
            except OSError as e:
                # The file itself failed (disk full, device gone): nothing more can be written.
                self._error = e
                log.error("recorder.failed", error=repr(e), record=name)
            except Exception as e:
                # One bad record (a non-finite time, a wrong image shape): refuse it, keep going.
                self._rejected += 1
                n = self._rejected
                if n <= 10 or n % 1000 == 0:
                    log.warning("recorder.rejected", error=repr(e), record=name, rejected=n)

    def _report_drops(
        self, args: tuple[Any, ...], kwargs: dict[str, Any], *, final: bool = False
    ) -> None:
        """Write a ``recorder.dropped`` event, at most once per second of log time, and always
        a last one (``final``) so the log's total matches the count."""
        with self._lock:
            total, t_s = self._dropped, self._last_drop_s
        if total == self._reported:
            return
        if t_s is None:  # the dropped record had no time: stamp with the one just written
            t_s = kwargs.get("log_time_s", _record_time(args))
        if t_s is None:
            return
        if (
            not final
            and self._last_report_s is not None
            and t_s - self._last_report_s < DROP_REPORT_INTERVAL_S
        ):
            return
        new = total - self._reported
        self._reported = total
        self._last_report_s = t_s
        log.warning("recorder.dropped", dropped=new, dropped_total=total)
        self._rec.event(t_s, "recorder.dropped", dropped=new, dropped_total=total)

    def close(self, *, timeout_s: float | None = 10.0) -> None:
        """Write everything queued, finish the file and stop the thread. Raises the writer
        thread's error, if it had one."""
        if self._finished:
            return
        if not self._closed:
            self._closed = True
            self._queue.put(_STOP)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            # Closing again waits again; the file is finished only once the thread is done.
            raise TimeoutError(f"recorder writer did not finish within {timeout_s} s")
        self._finished = True
        try:
            self._rec.close()
        except Exception:
            if self._error is None:
                raise
            # Finishing a file that already failed fails too: report the first failure.
        if self._error is not None:
            raise RuntimeError(f"recorder writer failed: {self._error!r}") from self._error

    def __enter__(self) -> ThreadedRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- the writing methods (see Recorder for their meaning) -------------------------------

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._submit("metadata", (name, dict(data)), {})

    def intrinsics(self, intrinsics: CameraIntrinsics) -> None:
        self._submit("intrinsics", (intrinsics,), {})

    def waypoints(
        self,
        t_s: float,
        waypoints: Sequence[Waypoint],
        *,
        origin_down_m: float = 0.0,
        frame_origin_ned_m: tuple[float, float, float] | None = None,
    ) -> None:
        self._submit(
            "waypoints",
            (t_s, tuple(waypoints)),
            {"origin_down_m": origin_down_m, "frame_origin_ned_m": frame_origin_ned_m},
        )

    def frame(self, t_s: float, image: np.ndarray) -> bool:
        """Decimated here, so skipped frames are neither copied nor queued; returns whether
        this frame was handed over."""
        n = self._frames
        self._frames += 1
        if n % self._decimation:
            return False
        # Copy: the caller may reuse its buffer for the next capture.
        return self._submit("frame", (t_s, np.array(image, copy=True)), {"decimate": False})

    def prepared_frame(
        self,
        t_s: float,
        gray: np.ndarray,
        *,
        body_rates: BodyRates | None = None,
        body_velocity: BodyVelocity | None = None,
        attitude: Attitude | None = None,
    ) -> None:
        self._submit(
            "prepared_frame",
            (t_s, np.array(gray, copy=True)),
            {"body_rates": body_rates, "body_velocity": body_velocity, "attitude": attitude},
        )

    def flow_sample(
        self, sample: FlowSample, field: tuple[np.ndarray, np.ndarray] | None = None
    ) -> None:
        if field is not None:
            field = (np.array(field[0], copy=True), np.array(field[1], copy=True))
        self._submit("flow_sample", (sample, field), {})

    def overlay(self, t_s: float, arrows: FlowArrows) -> None:
        self._submit("overlay", (t_s, arrows), {})

    def guidance(
        self,
        output: GuidanceOutput,
        *,
        samples: Iterable[FlowSample] | None = None,
        vehicle: VehicleState | None = None,
        veto: bool = False,
    ) -> None:
        s = tuple(samples) if samples is not None else None
        self._submit("guidance", (output,), {"samples": s, "vehicle": vehicle, "veto": veto})

    def telemetry(self, state: VehicleState) -> None:
        self._submit("telemetry", (state,), {})

    def truth(self, state: VehicleState) -> None:
        self._submit("truth", (state,), {})

    def setpoint(self, sp: Setpoint) -> None:
        self._submit("setpoint", (sp,), {})

    def relayed_pose(self, pose: RelayedPose) -> None:
        self._submit("relayed_pose", (pose,), {})

    def event(self, t_s: float, name: str, **fields: Any) -> None:
        self._submit("event", (t_s, name), dict(fields))


def _record_time(args: tuple[Any, ...]) -> float | None:
    """The sample time of a queued record (first argument: a time or a stamped message)."""
    if not args:
        return None
    a = args[0]
    if isinstance(a, int | float):
        return float(a)
    for attr in ("time_s", "t_curr_s"):
        if hasattr(a, attr):
            return float(getattr(a, attr))
    return None
