"""The daemon's own holds (fence, stale or missing telemetry) are recorded on
``/guidance/output`` like guidance's holds, marked as the daemon's, so the log shows every
decision, ``log info`` counts each once and replay does not step guidance on them."""

from __future__ import annotations

from pathlib import Path

from ofpilot.config import OfpilotConfig
from ofpilot.daemon.supervisor import Daemon
from ofpilot.messages import Hold, VehicleState
from ofpilot.record import LogReader, Recorder
from ofpilot.record.config import RecordConfig
from ofpilot.record.plot import _load, hold_spans
from ofpilot.record.reader import GuidanceRecord
from ofpilot.record.replay import replay_log
from ofpilot.record.summary import summarize
from tests.daemon.helpers import OfflineLink


def _state(t_s: float, north_m: float) -> VehicleState:
    return VehicleState(t_s, north_m, 0.0, -1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _flight_outside_the_fence(path: Path) -> None:
    config = OfpilotConfig.model_validate(
        {"daemon": {"waypoints": [{"north_m": 10.0, "east_m": 0.0}], "fence_radius_m": 5.0}}
    )
    rec = Recorder.open(path, config=RecordConfig(), resolved_config=config.model_dump())
    d = Daemon(config, camera=None, link=OfflineLink(), recorder=rec, clock=lambda: 0.0)  # type: ignore[arg-type]
    m = d.streamer.machine
    m.state = "engaged"
    m.origin = _state(0.0, 0.0)
    for t in (10.0, 11.0):
        d.latest = _state(t - 0.01, 6.0)  # 6 m from the engage pose, fresh
        rec.telemetry(d.latest)
        d._tick(t)
    rec.close()


def test_a_fence_hold_is_on_the_guidance_output_channel(tmp_path: Path) -> None:
    path = tmp_path / "fence.mcap"
    _flight_outside_the_fence(path)
    records = [e.value for e in LogReader(path).entries(["/guidance/output"])]
    assert [(r.output.time_s, r.output.reason) for r in records] == [
        (10.0, "outside fence"),
        (11.0, "outside fence"),
    ]
    assert all(isinstance(r, GuidanceRecord) and isinstance(r.output, Hold) for r in records)
    assert all(r.veto for r in records), "marked as the daemon's, not guidance's"
    vehicle = records[0].vehicle
    assert vehicle is not None
    assert vehicle.north_m == 6.0


def test_log_info_plot_and_replay_see_each_fence_hold_once(tmp_path: Path) -> None:
    path = tmp_path / "fence.mcap"
    _flight_outside_the_fence(path)
    assert summarize(LogReader(path)).decisions == {"outside fence": 2}
    spans = hold_spans(_load(LogReader(path)))
    assert [(a, r) for a, _, r in spans] == [(10.0, "outside fence"), (11.0, "outside fence")]
    report = replay_log(LogReader(path))
    assert report.guidance_ticks == 2
    assert report.identical, report.summary()
