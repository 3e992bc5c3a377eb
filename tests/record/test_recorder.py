"""Recorder -> MCAP -> reader round trips, through BytesIO and files."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from ofpilot.messages import (
    BodyRates,
    CameraIntrinsics,
    Command,
    FlowSample,
    Hold,
    Setpoint,
    WindowFigures,
)
from ofpilot.record import LogReader, Recorder, codec
from ofpilot.record.config import RecordConfig
from ofpilot.record.reader import Event, Frame, GuidanceRecord, Waypoints
from tests.record._flight import WAYPOINTS, texture, vehicle_state

RESOLVED = {"flow": {"alpha": 8.0}, "guidance": {"rate_hz": 1.0}}


def sample(t: float, **kw: float) -> FlowSample:
    figures = dict(
        m_left_rad_s=0.1,
        m_right_rad_s=0.2,
        m_up_rad_s=0.3,
        m_down_rad_s=0.4,
        eta_left_1_s=0.5,
        eta_right_1_s=0.6,
        eta_sum_1_s=0.55,
        texture_left=0.9,
        texture_right=0.8,
        texture_up=0.7,
        texture_down=0.6,
        quality=0.95,
    )
    figures.update(kw)
    return FlowSample(t - 0.125, t, WindowFigures(**figures))


def write_to(path: Path, config: RecordConfig | None = None, **kw: object) -> Recorder:
    return Recorder.open(path, config=config or RecordConfig(), resolved_config=RESOLVED, **kw)  # type: ignore[arg-type]


def test_every_record_type_round_trips_through_bytesio(tmp_path: Path) -> None:
    buf = io.BytesIO()
    rec = Recorder(buf, config=RecordConfig(), resolved_config=RESOLVED)
    frame = texture(1)
    prepared = np.arange(160 * 120, dtype=np.uint32).reshape(120, 160).astype(np.uint8)
    s = sample(10.0, eta_sum_1_s=math.nan)
    vs = vehicle_state(10.0)
    cmd = Command(11.0, 0.2, -0.1, Setpoint(11.0, 1.0, 2.0, -1.5, 0.3), {"sigma_rl": 0.25})
    hold = Hold(12.0, "no flow samples", {"waypoint_index": 0.0})
    rec.metadata("ofpilot.run", {"world": "l-shape", "seed": "3"})
    rec.waypoints(9.5, WAYPOINTS, origin_down_m=-0.2)
    rec.frame(10.0, frame)
    rec.prepared_frame(10.0, prepared, body_rates=BodyRates(0.1, 0.2, 0.3))
    rec.flow_sample(s, (np.ones((120, 160)), np.zeros((120, 160))))
    rec.telemetry(vs)
    truth = vehicle_state(10.02)
    rec.truth(truth)
    rec.setpoint(Setpoint(10.5, 1.0, 2.0, -1.5, 0.3, "hold"))
    rec.guidance(cmd, samples=[s], vehicle=vs)
    rec.guidance(hold)
    rec.event(12.5, "fault.link_lost", silence_s=1.2)
    rec.close()
    path = tmp_path / "a.mcap"
    path.write_bytes(buf.getvalue())

    reader = LogReader(path)
    assert reader.metadata() == {"ofpilot.run": {"world": "l-shape", "seed": "3"}}
    entries = list(reader.entries())
    assert entries[0].topic == codec.TOPIC_CONFIG
    assert entries[0].value == RESOLVED
    by_topic: dict[str, list[object]] = {}
    for e in entries:
        by_topic.setdefault(e.topic, []).append(e.value)

    (wps,) = by_topic[codec.TOPIC_WAYPOINTS]
    assert isinstance(wps, Waypoints)
    assert wps.waypoints == WAYPOINTS
    assert wps.origin_down_m == -0.2
    (jpeg,) = by_topic[codec.TOPIC_FRAME]
    assert isinstance(jpeg, Frame)
    assert jpeg.format == "jpeg"
    assert jpeg.t_s == 10.0
    assert jpeg.image().shape == frame.shape
    assert np.abs(jpeg.image().astype(int) - frame).mean() < 4  # lossy, but the same picture
    (png,) = by_topic[codec.TOPIC_PREPARED]
    assert isinstance(png, Frame)
    assert png.format == "png"
    np.testing.assert_array_equal(png.image(), prepared)  # bit exact
    (flow,) = by_topic[codec.TOPIC_FLOW]
    assert isinstance(flow, FlowSample)
    assert math.isnan(flow.figures.eta_sum_1_s)
    assert flow == sample(10.0, eta_sum_1_s=flow.figures.eta_sum_1_s)
    (tel,) = by_topic[codec.TOPIC_TELEMETRY]
    assert tel == vs
    (tru,) = by_topic[codec.TOPIC_TRUTH]
    assert tru == truth
    (sp,) = by_topic[codec.TOPIC_SETPOINT]
    assert sp == Setpoint(10.5, 1.0, 2.0, -1.5, 0.3, "hold")
    g_cmd, g_hold = by_topic[codec.TOPIC_GUIDANCE]
    assert isinstance(g_cmd, GuidanceRecord)
    assert g_cmd.output == cmd
    assert g_cmd.sample_t_curr_s == (10.0,)
    assert g_cmd.vehicle == vs
    assert isinstance(g_hold, GuidanceRecord)
    assert g_hold.output == hold
    assert g_hold.sample_t_curr_s is None
    (ev,) = by_topic[codec.TOPIC_EVENT]
    assert ev == Event(12.5, "fault.link_lost", {"silence_s": 1.2})
    assert len(by_topic[codec.TOPIC_OVERLAY]) == 1
    assert len(by_topic[codec.TOPIC_POSE]) == 1
    assert len(by_topic[codec.TOPIC_TF]) == 2  # static world->local_ned, then local_ned->base_link


def test_the_mcap_library_reads_it_with_foxglove_schemas() -> None:
    buf = io.BytesIO()
    with Recorder(buf, config=RecordConfig(), resolved_config=RESOLVED) as rec:
        rec.frame(1.0, texture(2))
        rec.telemetry(vehicle_state(1.0))
        rec.flow_sample(sample(1.0))
    buf.seek(0)
    reader = make_reader(buf, decoder_factories=[DecoderFactory()])
    schemas = {ch.topic: s.name for s, ch, _ in reader.iter_messages()}
    assert schemas[codec.TOPIC_FRAME] == "foxglove.CompressedImage"
    assert schemas[codec.TOPIC_POSE] == "foxglove.PoseInFrame"
    assert schemas[codec.TOPIC_TF] == "foxglove.FrameTransform"
    assert schemas[codec.TOPIC_FLOW] == "ofpilot.FlowSample"
    buf.seek(0)
    reader = make_reader(buf, decoder_factories=[DecoderFactory()])
    poses = [m for _, _, _, m in reader.iter_decoded_messages(topics=[codec.TOPIC_POSE])]
    (pose,) = poses
    assert pose.pose.position.x == pytest.approx(1.0)  # north_m of vehicle_state(1.0)
    assert pose.frame_id == codec.FRAME_NED
    summary = make_reader(io.BytesIO(buf.getvalue())).get_summary()
    assert summary is not None
    assert summary.statistics is not None


def test_publish_time_is_the_sample_time_and_log_time_the_injected_clock() -> None:
    buf = io.BytesIO()
    now = [100.25]
    with Recorder(buf, config=RecordConfig(), clock=lambda: now[0]) as rec:
        rec.setpoint(Setpoint(99.0, 0.0, 0.0, 0.0, 0.0))
        rec.setpoint(Setpoint(99.5, 0.0, 0.0, 0.0, 0.0), log_time_s=101.0)
    buf.seek(0)
    stamps = [
        (m.log_time, m.publish_time)
        for _, ch, m in make_reader(buf).iter_messages()
        if ch.topic == codec.TOPIC_SETPOINT
    ]
    assert stamps == [(100_250_000_000, 99_000_000_000), (101_000_000_000, 99_500_000_000)]


def test_frames_are_decimated() -> None:
    buf = io.BytesIO()
    with Recorder(buf, config=RecordConfig(frame_decimation=3)) as rec:
        kept = [rec.frame(0.1 * i, texture(3)) for i in range(7)]
    assert kept == [True, False, False, True, False, False, True]
    buf.seek(0)
    times = [
        m.publish_time
        for _, ch, m in make_reader(buf).iter_messages()
        if ch.topic == codec.TOPIC_FRAME
    ]
    assert times == [0, 300_000_000, 600_000_000]


def test_switches_leave_out_prepared_frames_and_overlay() -> None:
    buf = io.BytesIO()
    cfg = RecordConfig(prepared_frames=False, flow_overlay=False)
    with Recorder(buf, config=cfg) as rec:
        rec.prepared_frame(1.0, np.zeros((12, 16), np.uint8))
        rec.flow_sample(sample(1.0), (np.ones((12, 16)), np.ones((12, 16))))
    buf.seek(0)
    topics = {ch.topic for _, ch, _ in make_reader(buf).iter_messages()}
    assert topics == {codec.TOPIC_CONFIG, codec.TOPIC_FLOW}


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda r: r.frame(1.0, np.zeros((4, 4), np.float32)), "uint8"),
        (lambda r: r.frame(1.0, np.zeros((4, 4, 2), np.uint8)), "shape"),
        (lambda r: r.prepared_frame(1.0, np.zeros((4, 4, 3), np.uint8)), "shape"),
        (lambda r: r.setpoint(Setpoint(-1.0, 0, 0, 0, 0)), "non-negative"),
        (lambda r: r.event(math.nan, "x"), "finite"),
        (lambda r: r.event(1.0, ""), "event name"),
        (lambda r: r.metadata("m", {"k": 3}), "strings"),
        (lambda r: r.flow_sample(sample(1.0), (np.ones((3, 4)), np.ones((4, 3)))), "flow field"),
    ],
)
def test_bad_input_is_a_value_error_naming_it(call: object, match: str) -> None:
    with (
        Recorder(io.BytesIO(), config=RecordConfig()) as rec,
        pytest.raises(ValueError, match=match),
    ):
        call(rec)  # type: ignore[operator]


def test_writing_after_close_is_refused() -> None:
    rec = Recorder(io.BytesIO(), config=RecordConfig())
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        rec.event(1.0, "late")


def test_open_names_a_file_in_a_directory_and_never_overwrites(tmp_path: Path) -> None:
    with write_to(tmp_path / "logs") as rec:
        rec.event(1.0, "x")
    (path,) = rec.paths
    assert path.parent == tmp_path / "logs"
    assert path.suffix == ".mcap"
    assert LogReader(path).complete
    with pytest.raises(FileExistsError):
        write_to(path)


def test_rotation_by_size_gives_self_contained_files(tmp_path: Path) -> None:
    cfg = RecordConfig(rotate_size_mib=0.1, chunk_size_kib=16)
    rec = write_to(tmp_path / "f.mcap", cfg)
    rec.metadata("ofpilot.run", {"seed": "1"})
    rec.waypoints(0.0, WAYPOINTS)
    intr = CameraIntrinsics.from_hfov(width_px=320, height_px=240, hfov_rad=1.0)
    rec.intrinsics(intr)
    for i in range(40):
        rec.frame(i * 0.125, texture(i))
    rec.close()
    assert len(rec.paths) >= 3
    assert rec.paths[1].name == "f-001.mcap"
    n_frames = 0
    for p in rec.paths:
        r = LogReader(p)
        assert set(r.metadata()) == {"ofpilot.run", "ofpilot.camera"}
        es = list(r.entries([codec.TOPIC_CONFIG, codec.TOPIC_WAYPOINTS, codec.TOPIC_FRAME]))
        assert es[0].topic == codec.TOPIC_CONFIG
        assert es[0].value == RESOLVED
        assert es[1].topic == codec.TOPIC_WAYPOINTS
        assert es[1].value.waypoints == WAYPOINTS
        n_frames += sum(e.topic == codec.TOPIC_FRAME for e in es)
        assert p.stat().st_size < 0.1 * 1048576 + 64 * 1024  # one frame + a chunk of slack
    assert n_frames == 40


def test_rotation_by_time(tmp_path: Path) -> None:
    rec = write_to(tmp_path / "t.mcap", RecordConfig(rotate_time_s=2.0))
    for i in range(50):
        rec.setpoint(Setpoint(i * 0.1, 0, 0, 0, 0))
    rec.close()
    spans = []
    for p in rec.paths:
        ts = [e.publish_time_s for e in LogReader(p).entries([codec.TOPIC_SETPOINT])]
        spans.append(ts[-1] - ts[0])
    assert len(rec.paths) == 3
    assert max(spans) < 2.0


def test_chunks_close_by_age_so_a_crash_loses_little(tmp_path: Path) -> None:
    # 1 setpoint per 0.1 s with a huge chunk size: only the age rule closes chunks.
    cfg = RecordConfig(chunk_size_kib=100_000, max_chunk_age_s=1.0)
    buf = io.BytesIO()
    with Recorder(buf, config=cfg) as rec:
        for i in range(50):
            rec.setpoint(Setpoint(i * 0.1, 0, 0, 0, 0))
    buf.seek(0)
    summary = make_reader(buf).get_summary()
    assert summary is not None
    spans = [(c.message_end_time - c.message_start_time) * 1e-9 for c in summary.chunk_indexes]
    assert len(spans) >= 4
    assert max(spans) <= 1.0 + 1e-9


def test_age_closed_chunks_are_fsynced_on_files_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import ofpilot.record.writer as writer

    synced: list[int] = []
    monkeypatch.setattr(writer.os, "fsync", synced.append)
    cfg = RecordConfig(max_chunk_age_s=1.0)
    with write_to(tmp_path / "s.mcap", cfg) as rec:
        for i in range(35):
            rec.setpoint(Setpoint(i * 0.1, 0, 0, 0, 0))
    assert len(synced) == 3  # at 1.0, 2.1 and 3.2 s of log time
    synced.clear()
    with Recorder(io.BytesIO(), config=cfg) as rec:
        for i in range(35):
            rec.setpoint(Setpoint(i * 0.1, 0, 0, 0, 0))
    assert synced == []
    with write_to(tmp_path / "n.mcap", RecordConfig(max_chunk_age_s=1.0, fsync=False)) as rec:
        for i in range(35):
            rec.setpoint(Setpoint(i * 0.1, 0, 0, 0, 0))
    assert synced == []


def test_two_logs_opened_in_the_same_second_get_distinct_files(tmp_path: Path) -> None:
    a = Recorder.open(tmp_path, config=RecordConfig())
    b = Recorder.open(tmp_path, config=RecordConfig())  # a daemon restarted at once
    a.close()
    b.close()
    assert len(set(a.paths + b.paths)) == 2
    assert len(list(tmp_path.glob("*.mcap"))) == 2
