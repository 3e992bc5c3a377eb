"""Relayed poses in the MCAP log: a JSON channel of every field, and a Foxglove pose beside
the autopilot's own estimate; through the threaded recorder as the daemon writes them."""

from __future__ import annotations

from pathlib import Path

from ofpilot.messages import ExternalPose
from ofpilot.pose.relay import relayed
from ofpilot.record import LogReader, Recorder, ThreadedRecorder
from ofpilot.record.config import RecordConfig
from ofpilot.record.export import export_csv


def test_relayed_poses_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "poses.mcap"
    rec = ThreadedRecorder(Recorder.open(path, config=RecordConfig()), clock=None)
    sent = []
    for i in range(50):
        t = 10.0 + i * 0.02
        pose = ExternalPose(t, t + 0.003, 2.0, 0.01 * i, -1.5, 0.7071068, 0.0, 0.0, 0.7071068)
        r = relayed(pose, sent_s=t + 0.004, message="ODOMETRY", stamp_us=int(t * 1e6) - 1000)
        rec.relayed_pose(r)
        sent.append(r)
    rec.event(11.0, "pose.stale", age_s=0.6, stale_s=0.5)
    rec.close()
    reader = LogReader(path)
    got = [e.value for e in reader.entries(["/pose/relayed"])]
    assert got == sent
    assert got[3].yaw_rad == sent[3].yaw_rad
    external = list(reader.entries(["/pose/external"]))
    assert len(external) == 50
    assert external[0].publish_time_s == 10.0
    msg = external[0].value  # a protobuf foxglove.PoseInFrame
    assert msg.frame_id == "local_ned"
    assert (msg.pose.position.x, msg.pose.position.z) == (2.0, -1.5)
    events = [e.value for e in reader.entries(["/events"])]
    assert [e.name for e in events] == ["pose.stale"]
    counts = export_csv(reader, tmp_path / "csv")
    assert counts["relayed_pose.csv"] == 50
    header = (tmp_path / "csv" / "relayed_pose.csv").read_text().splitlines()[0].split(",")
    assert {"time_s", "sent_s", "stamp_us", "north_m", "yaw_rad"} <= set(header)
