"""A tiny synthetic flight for the recorder tests: seeded texture frames and hand-written
telemetry, flown through an estimator and a guidance object into a recorder."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ofpilot.config import OfpilotConfig
from ofpilot.flow.frames import prepare_frame
from ofpilot.flow.sample import FlowEstimator
from ofpilot.guidance import Guidance
from ofpilot.messages import (
    CameraIntrinsics,
    Command,
    FlowSample,
    Hold,
    Setpoint,
    VehicleState,
    Waypoint,
)
from ofpilot.record import Recorder
from ofpilot.record.config import RecordConfig

WAYPOINTS = (Waypoint(20.0, 0.0, -1.5), Waypoint(20.0, 10.0, -1.5))
CONFIG = OfpilotConfig()
INTRINSICS = CameraIntrinsics.from_hfov(width_px=320, height_px=240, hfov_rad=math.radians(60))


def texture(seed: int, *, height: int = 240, width: int = 320) -> np.ndarray:
    """Smooth seeded noise (BGR uint8): compresses like a real scene, not like white noise."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (height // 8, width // 8, 3), dtype=np.uint8)
    big = cv2.resize(small, (width * 2, height), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(big, (5, 5), 1.5)


def vehicle_state(t_s: float) -> VehicleState:
    """North at 1 m/s, a slow weave in yaw, a little bob in height."""
    yaw = 0.2 * math.sin(0.5 * t_s)
    return VehicleState(
        time_s=t_s,
        north_m=t_s,
        east_m=0.1 * math.sin(0.3 * t_s),
        down_m=-1.5 - 0.05 * math.sin(t_s),
        vn_m_s=1.0,
        ve_m_s=0.03 * math.cos(0.3 * t_s),
        vd_m_s=-0.05 * math.cos(t_s),
        roll_rad=0.01,
        pitch_rad=-0.02,
        yaw_rad=yaw,
        yaw_rate_rad_s=0.1 * math.cos(0.5 * t_s),
    )


def estimator() -> FlowEstimator:
    """The real flow step on the synthetic flight's camera."""
    return FlowEstimator(CONFIG.flow, INTRINSICS)


def gray(frame: np.ndarray, size: tuple[int, int] = (160, 120)) -> np.ndarray:
    return cv2.resize(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), size, interpolation=cv2.INTER_AREA)


def fly(
    recorder: Any,
    *,
    estimator: Any,
    guidance: Any,
    prepare: Callable[[np.ndarray], np.ndarray] = gray,
    seconds: float = 4.0,
    fps_hz: float = 8.0,
    telemetry_hz: float = 16.0,
    guidance_hz: float = 1.0,
    seed: int = 7,
    t0_s: float = 10.0,
) -> list[Command | Hold]:
    """Drive one synthetic flight; returns the guidance outputs in order."""
    tex = texture(seed)
    recorder.waypoints(t0_s, WAYPOINTS)
    steps = round(seconds * telemetry_hz)
    per_frame = round(telemetry_hz / fps_hz)
    per_tick = round(telemetry_hz / guidance_hz)
    pending: list[FlowSample] = []
    outputs: list[Command | Hold] = []
    recorder.event(t0_s, "mode", mode="OFFBOARD")
    for k in range(steps + 1):
        t = t0_s + k / telemetry_hz
        vs = vehicle_state(t)
        recorder.telemetry(vs)
        if k % per_frame == 0:
            shift = 3 * (k // per_frame)
            frame = np.ascontiguousarray(tex[:, shift : shift + 320])
            prepared = prepare(frame)
            rates, velocity = vs.body_rates, vs.body_velocity
            sample = estimator.update(prepared, t_s=t, body_rates=rates, body_velocity=velocity)
            recorder.frame(t, frame)
            recorder.prepared_frame(t, prepared, body_rates=rates, body_velocity=velocity)
            if sample is not None:
                recorder.flow_sample(sample)
                pending.append(sample)
        if k % per_tick == 0 and k > 0:
            out = guidance.step(t_s=t, samples=list(pending), vehicle=vs)
            recorder.guidance(out, samples=pending, vehicle=vs)
            pending = []
            outputs.append(out)
            sp = (
                out.setpoint
                if isinstance(out, Command)
                else Setpoint(t, vs.north_m, vs.east_m, vs.down_m, vs.yaw_rad, "hold")
            )
            recorder.setpoint(sp)
    recorder.event(t0_s + seconds, "fault.camera_stall", stalled_s=0.5)
    return outputs


def record_flight(
    path: Path,
    *,
    inputs: bool = True,
    tamper: bool = False,
    tamper_holds: bool = False,
    metadata: dict[str, dict[str, str]] | None = None,
    config: OfpilotConfig = CONFIG,
) -> list[Any]:
    """Fly the synthetic flight with the real flow and guidance core into ``path``."""
    rec = Recorder.open(path, config=RecordConfig(), resolved_config=config.model_dump(mode="json"))
    rec.intrinsics(INTRINSICS)
    for name, data in (metadata or {}).items():
        rec.metadata(name, data)
    target: Any = rec
    if not inputs or tamper or tamper_holds:
        target = _Filter(rec, inputs=inputs, tamper=tamper, tamper_holds=tamper_holds)
    outputs = fly(
        target,
        estimator=FlowEstimator(config.flow, INTRINSICS),
        guidance=Guidance(config.guidance, WAYPOINTS),
        prepare=lambda f: prepare_frame(f, config=config.flow),
        seconds=4.0,
    )
    rec.close()
    return outputs


class _Filter:
    """Passes everything to the recorder; can drop the tick inputs, falsify commands, or add a
    term to each hold (the same decision, other figures)."""

    def __init__(self, rec: Recorder, *, inputs: bool, tamper: bool, tamper_holds: bool) -> None:
        self._rec, self._inputs, self._tamper = rec, inputs, tamper
        self._tamper_holds = tamper_holds

    def __getattr__(self, name: str) -> Any:
        return getattr(self._rec, name)

    def guidance(self, out: Command | Hold, **kw: Any) -> None:
        if self._tamper and isinstance(out, Command):
            out = dataclasses.replace(out, yaw_rate_rad_s=out.yaw_rate_rad_s + 1e-9)
        if self._tamper_holds and isinstance(out, Hold):
            out = dataclasses.replace(out, terms={**out.terms, "tampered": 1.0})
        self._rec.guidance(out, **(kw if self._inputs else {}))
