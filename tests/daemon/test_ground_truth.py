"""The whole daemon (``run_daemon``, its own link) against a fake autopilot whose estimate is
a known offset away from its truth, the camera rendering from the truth: the frames show the
truth, guidance flies the estimate, and both are in the log."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from ofpilot.camera.capture import Frame
from ofpilot.daemon.supervisor import run_daemon
from ofpilot.messages import VehicleState
from ofpilot.record import LogReader, Recorder
from ofpilot.record.config import RecordConfig
from ofpilot.record.reader import GuidanceRecord
from ofpilot.sim.render import Renderer
from ofpilot.sim.world import load_world
from tests.daemon.conftest import fake_px4
from tests.daemon.test_daemon import daemon_config
from tests.link.conftest import free_udp_port, wait_until

OFFSET = (0.5, -0.4, -0.2)  # the fake's estimate minus its truth, m


def _nearest(states: list[VehicleState], t_s: float) -> VehicleState:
    times = np.array([s.time_s for s in states])
    return states[int(np.argmin(np.abs(times - t_s)))]


async def test_frames_show_the_truth_and_guidance_flies_the_estimate(tmp_path: Path) -> None:
    port = free_udp_port()
    ap = fake_px4(port, estimate_offset_m=OFFSET, z_wander_m=0.0)
    # The local frame (as the real-flight rig flies): guidance's pose is the reported one as is.
    base = daemon_config(port, engage="auto", start_altitude_m=1.5, setpoint_frame="local")
    config = base.model_copy(
        update={"camera": base.camera.model_copy(update={"sim_pose": "truth"})}
    )
    path = tmp_path / "truth.mcap"
    recorder = Recorder.open(path, config=RecordConfig(), resolved_config=config.model_dump())
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    async with ap:
        run = asyncio.create_task(
            run_daemon(config, shutdown=stop.wait(), clock=loop.time, recorder=recorder)
        )
        # Arm, climb 1.5 m, then 1.5 m north: seconds idle, far longer on a loaded machine.
        await wait_until(lambda: ap.reported_pose()[0] > 1.5, 90, "guidance flying north")
        stop.set()
        assert await asyncio.wait_for(run, 15) == 0

    reader = LogReader(path)
    truths: list[VehicleState] = []
    states: list[VehicleState] = []
    guided: list[VehicleState] = []
    frames: list[Frame] = []
    for e in reader.entries(["/vehicle/truth", "/vehicle/state", "/guidance/output"]):
        if e.topic == "/vehicle/truth":
            truths.append(e.value)
        elif e.topic == "/vehicle/state":
            states.append(e.value)
        elif isinstance(e.value, GuidanceRecord) and e.value.vehicle is not None:
            guided.append(e.value.vehicle)
    for e in reader.entries(["/camera/image"]):
        frames.append(Frame(e.publish_time_s, e.value.image(), len(frames)))
    assert len(truths) > 100, "the truth is logged"
    assert guided, "guidance ticked"

    # Guidance was handed the reported pose, the estimate: the offset away from the truth.
    for v in guided:
        t = _nearest(truths, v.time_s)
        assert abs(v.north_m - t.north_m - OFFSET[0]) < 0.1
        assert abs(v.east_m - t.east_m - OFFSET[1]) < 0.1
    assert any(s.north_m > 1.0 for s in states)

    # Each frame is the world seen from the truth it is stamped with, not from the estimate.
    cam = config.camera
    renderer = Renderer(load_world("l-shape"), intrinsics=cam.intrinsics())
    checked = 0
    for f in frames[5::5]:
        t = _nearest(truths, f.t_s)
        # Stamped with the truth sample it was rendered from (to the log's nanosecond).
        assert abs(t.time_s - f.t_s) < 1e-6
        kw = {"roll_rad": t.roll_rad, "pitch_rad": t.pitch_rad, "yaw_rad": t.yaw_rad}
        at_truth = renderer.render(north_m=t.north_m, east_m=t.east_m, down_m=t.down_m, **kw)
        at_estimate = renderer.render(
            north_m=t.north_m + OFFSET[0],
            east_m=t.east_m + OFFSET[1],
            down_m=t.down_m + OFFSET[2],
            **kw,
        )
        image = f.image.astype(np.float64)
        to_truth = np.mean(np.abs(image - at_truth))
        to_estimate = np.mean(np.abs(image - at_estimate))
        assert to_truth < 0.3 * to_estimate, (f.t_s, to_truth, to_estimate)
        checked += 1
    assert checked >= 3
