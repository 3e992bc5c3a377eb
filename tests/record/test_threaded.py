"""The threaded recorder: same log as the direct one, never blocks, counts and logs drops."""

from __future__ import annotations

import io
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ofpilot.messages import Hold, Setpoint
from ofpilot.record import LogReader, Recorder, ThreadedRecorder, codec
from ofpilot.record.config import RecordConfig
from tests.record._flight import estimator, texture


class _Guidance:
    """Minimal deterministic guidance for the comparison."""

    def step(self, *, t_s: float, samples: Any, vehicle: Any) -> Any:
        from ofpilot.messages import Hold

        return Hold(t_s, "no flow samples", {"n_samples": float(len(samples))})


def _flight(rec: Any) -> None:
    from tests.record._flight import fly, vehicle_state

    fly(rec, estimator=estimator(), guidance=_Guidance(), seconds=2.0)
    for k in range(5):
        rec.truth(vehicle_state(2.0 + 0.02 * k))


def test_threaded_and_direct_recorders_write_the_same_messages(tmp_path: Path) -> None:
    direct = tmp_path / "direct.mcap"
    threaded = tmp_path / "threaded.mcap"
    with Recorder.open(direct, config=RecordConfig(), resolved_config={"a": 1}) as rec:
        _flight(rec)
    with ThreadedRecorder.open(threaded, config=RecordConfig(), resolved_config={"a": 1}) as trec:
        _flight(trec)
    assert trec.dropped == 0

    def content(p: Path) -> list[tuple[str, float, bytes]]:
        return [(e.topic, e.log_time_s, e.value) for e in LogReader(p).entries(decode=False)]

    a, b = content(direct), content(threaded)
    assert len(a) > 50
    assert a == b
    assert sum(topic == codec.TOPIC_TRUTH for topic, _, _ in b) == 5


class _BlockingRecorder:
    """Stands in for a Recorder whose disk has stalled: every write waits for ``release``."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []

    def __getattr__(self, name: str) -> Any:
        def call(*args: Any, **kwargs: Any) -> None:
            self.release.wait(10)
            self.calls.append((name, args, kwargs))

        return call

    def close(self) -> None:
        self.calls.append(("close", (), {}))


def test_a_full_queue_drops_new_records_without_blocking_and_reports_them() -> None:
    inner = _BlockingRecorder()
    trec = ThreadedRecorder(inner, queue_size=2)  # type: ignore[arg-type]
    frame = texture(1)
    trec.frame(0.0, frame)  # taken by the writer thread, which then blocks
    deadline = threading.Event()
    for _ in range(100):  # wait until the thread holds it (the queue is empty again)
        if trec._queue.empty():
            break
        deadline.wait(0.01)
    for i in range(1, 11):
        trec.setpoint(Setpoint(i * 0.1, 0.0, 0.0, 0.0, 0.0))
    assert trec.dropped == 8  # 2 queued, 8 dropped; none of the calls waited
    inner.release.set()
    trec.close()
    names = [c[0] for c in inner.calls]
    assert names.count("setpoint") == 2
    reports = [c for c in inner.calls if c[0] == "event"]
    # Stamped with the last dropped record's time.
    assert reports == [("event", (1.0, "recorder.dropped"), {"dropped": 8, "dropped_total": 8})]
    assert names[-1] == "close"


def test_events_and_guidance_ticks_are_never_dropped() -> None:
    from ofpilot.messages import Hold

    inner = _BlockingRecorder()
    trec = ThreadedRecorder(inner, queue_size=1)  # type: ignore[arg-type]
    for i in range(5):
        trec.setpoint(Setpoint(i * 0.1, 0.0, 0.0, 0.0, 0.0))
        trec.event(i * 0.1, "fault.test", i=i)
        trec.guidance(Hold(i * 0.1, "no flow samples"))
    assert trec.dropped >= 3  # setpoints beyond the bound
    inner.release.set()
    trec.close()
    names = [c[0] for c in inner.calls]
    faults = [c for c in inner.calls if c[0] == "event" and c[1][1] == "fault.test"]
    assert len(faults) == 5
    assert names.count("guidance") == 5


def test_frames_are_copied_at_hand_over() -> None:
    gate = _BlockingRecorder()
    trec = ThreadedRecorder(gate, queue_size=4)  # type: ignore[arg-type]
    img = np.zeros((8, 8), np.uint8)
    trec.prepared_frame(1.0, img)
    img[:] = 255  # the caller reuses its buffer
    gate.release.set()
    trec.close()
    ((_, args, _),) = [c for c in gate.calls if c[0] == "prepared_frame"]
    assert int(args[1].max()) == 0


def test_frames_are_decimated_before_the_queue(tmp_path: Path) -> None:
    path = tmp_path / "d.mcap"
    rec = Recorder.open(path, config=RecordConfig(frame_decimation=4))
    trec = ThreadedRecorder(rec, queue_size=3)
    handed = [trec.frame(0.1 * i, texture(1)) for i in range(8)]
    trec.close()
    assert handed == [True, False, False, False, True, False, False, False]
    assert trec.dropped == 0  # a 3-deep queue holds the 2 frames that were handed over
    times = [e.publish_time_s for e in LogReader(path).entries([codec.TOPIC_FRAME])]
    assert times == pytest.approx([0.0, 0.4])


def test_a_bad_record_is_refused_and_the_rest_are_still_written(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    trec = ThreadedRecorder(Recorder.open(path, config=RecordConfig()))
    trec.event(1.0, "fault.before")
    trec.setpoint(Setpoint(-1.0, 0.0, 0.0, 0.0, 0.0))  # negative time: refused
    trec.event(float("nan"), "fault.nonfinite")  # refused
    trec.event(2.0, "fault.after")
    trec.guidance(Hold(3.0, "no flow samples"))
    trec.close()  # a refused record is not a writer failure
    assert trec.rejected == 2
    names = [e.value.name for e in LogReader(path).entries([codec.TOPIC_EVENT])]
    assert names == ["fault.before", "fault.after"]
    assert len(list(LogReader(path).entries([codec.TOPIC_GUIDANCE]))) == 1


class _FullDisk(io.BytesIO):
    def write(self, b: Any) -> int:
        if self.tell() > 2000:
            raise OSError(28, "No space left on device")
        return super().write(b)


def test_a_failing_file_surfaces_on_close() -> None:
    trec = ThreadedRecorder(Recorder(_FullDisk(), config=RecordConfig(chunk_size_kib=1)))
    for i in range(200):
        trec.event(0.01 * i, "filler", text="x" * 100)
    with pytest.raises(RuntimeError, match="No space left"):
        trec.close()


def test_the_last_drops_are_reported_at_close() -> None:
    gate = _BlockingRecorder()
    trec = ThreadedRecorder(gate, queue_size=2)  # type: ignore[arg-type]
    for i in range(10):
        trec.setpoint(Setpoint(0.01 * i, 0.0, 0.0, 0.0, 0.0))  # all within one second
    gate.release.set()
    trec.close()
    reports = [c for c in gate.calls if c[0] == "event" and c[1][1] == "recorder.dropped"]
    assert trec.dropped == 8
    assert reports
    assert reports[-1][2]["dropped_total"] == 8


def test_log_time_is_stamped_at_hand_over(tmp_path: Path) -> None:
    now = [50.0]
    path = tmp_path / "c.mcap"
    rec = Recorder.open(path, config=RecordConfig())
    trec = ThreadedRecorder(rec, clock=lambda: now[0])
    trec.setpoint(Setpoint(49.0, 0.0, 0.0, 0.0, 0.0))
    now[0] = 60.0
    trec.close()
    (e,) = LogReader(path).entries([codec.TOPIC_SETPOINT])
    assert (e.log_time_s, e.publish_time_s) == (50.0, 49.0)
