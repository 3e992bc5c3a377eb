"""A video file as the daemon's camera, against the fake autopilot on real sockets."""

from __future__ import annotations

import asyncio
from pathlib import Path

from structlog.testing import capture_logs

from ofpilot.daemon.supervisor import run_daemon
from ofpilot.record import LogReader, Recorder
from ofpilot.record.config import RecordConfig
from tests.camera.test_capture import damage_frame, write_video
from tests.daemon.conftest import fake_px4
from tests.daemon.test_daemon import daemon_config
from tests.link.conftest import free_udp_port


async def test_a_video_is_read_at_its_rate_and_its_end_ends_the_flight_as_a_lost_camera(
    tmp_path: Path,
) -> None:
    video = tmp_path / "flight.avi"
    write_video(video, 17, size=(160, 120), fps_hz=8.0)  # 2 s of video
    damage_frame(video, 8, 17)
    port = free_udp_port()
    base = daemon_config(port)
    config = base.model_copy(
        update={"camera": base.camera.model_copy(update={"source": str(video)})}
    )
    path = tmp_path / "flight.mcap"
    recorder = Recorder.open(path, config=RecordConfig(), resolved_config=config.model_dump())
    ap = fake_px4(port)
    loop = asyncio.get_running_loop()
    async with ap:
        with capture_logs() as logs:
            t0 = loop.time()
            rc = await asyncio.wait_for(
                run_daemon(
                    config, shutdown=asyncio.Event().wait(), clock=loop.time, recorder=recorder
                ),
                60,
            )
            wall_s = loop.time() - t0

    assert rc == 1, "as for a camera gone for good"
    names = [e["event"] for e in logs]
    (opened,) = [e for e in logs if e["event"] == "camera_opened"]
    assert opened["paced_hz"] == 8.0
    assert wall_s >= 1.5, "2 s of video, read at its own frame rate"
    (corrupt,) = [e for e in logs if e["event"] == "camera_frame_corrupt"]
    assert corrupt["dropped"] == 1
    (ended,) = [e for e in logs if e["event"] == "camera_ended"]
    assert (ended["frames"], ended["corrupt"]) == (16, 1)
    (failed,) = [e for e in logs if e["event"] == "daemon_failed"]
    assert failed["kind"] == "CameraEnded"
    # The same ordered shutdown as a vanished camera: the final hold, then the log finished.
    assert names.index("camera_ended") < names.index("final_hold_sent")
    assert "daemon_stopped" in names
    events = [e.value for e in LogReader(path).entries(["/events"])]
    (fault,) = [ev for ev in events if ev.name == "fault.daemon"]
    assert "ended after 16 frames (1 corrupt, dropped)" in fault.fields["error"]
