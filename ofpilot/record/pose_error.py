"""``ofpilot log truth``: the reported pose against the simulator's ground truth, from a log.

A daemon log of a flight whose camera rendered from the ground truth (``camera.sim_pose =
"truth"``) holds both: ``/vehicle/state`` (the estimate the autopilot reported) and
``/vehicle/truth``. Figures, over the log or from the engage on:

* the offset: estimate minus truth (the truth interpolated at each estimate's time), north /
  east / down mean, SD and largest, m; and of the yaw, deg;
* the frame jitter: at frame times ``1 / fps_hz`` apart, the position a camera rendered from
  the estimate would take (the newest sample, carried by its velocity to the frame time, as
  ``ofpilot.sim.camera`` does) -- how far its increment from frame to frame is from the
  truth's increment (the truth interpolated), rms and p99, cm: spurious motion in every frame.

Pure apart from the reader; a log without a truth channel gives NaNs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ofpilot.messages import VehicleState
from ofpilot.record import codec
from ofpilot.record.reader import Event, LogReader


@dataclass(frozen=True, slots=True)
class Axes:
    """One figure per axis (north, east, down) and the unit it is in."""

    north: float
    east: float
    down: float
    unit: str

    def text(self) -> str:
        return f"{self.north:7.2f} {self.east:7.2f} {self.down:7.2f}  {self.unit}"


def _axes(values: np.ndarray, unit: str) -> Axes:
    return Axes(float(values[0]), float(values[1]), float(values[2]), unit)


def _array(states: list[VehicleState]) -> np.ndarray:
    """(t, n, e, d, vn, ve, vd, yaw) rows, sorted by time."""
    a = np.array(
        [
            (s.time_s, s.north_m, s.east_m, s.down_m, s.vn_m_s, s.ve_m_s, s.vd_m_s, s.yaw_rad)
            for s in states
        ],
        dtype=np.float64,
    ).reshape(-1, 8)
    return a[np.argsort(a[:, 0], kind="stable")]


def pose_errors(
    estimate: list[VehicleState], truth: list[VehicleState], *, fps_hz: float = 8.0
) -> dict[str, Any]:
    """The figures of the module docstring for two streams of states (any order)."""
    nan3 = _axes(np.full(3, math.nan), "")
    out: dict[str, Any] = {
        "estimate_samples": len(estimate),
        "truth_samples": len(truth),
        "estimate_rate_hz": math.nan,
        "truth_rate_hz": math.nan,
        "offset_mean_m": nan3,
        "offset_sd_m": nan3,
        "offset_max_m": nan3,
        "yaw_offset_deg": (math.nan, math.nan, math.nan),
        "frame_jitter_rms_cm": nan3,
        "frame_jitter_p99_cm": nan3,
        "frames": 0,
    }
    if len(estimate) < 3 or len(truth) < 3:
        return out
    est, tru = _array(estimate), _array(truth)
    out["estimate_rate_hz"] = (len(est) - 1) / (est[-1, 0] - est[0, 0])
    out["truth_rate_hz"] = (len(tru) - 1) / (tru[-1, 0] - tru[0, 0])
    inside = (est[:, 0] >= tru[0, 0]) & (est[:, 0] <= tru[-1, 0])
    e = est[inside]
    if len(e) < 3:
        return out
    at = np.stack([np.interp(e[:, 0], tru[:, 0], tru[:, i]) for i in (1, 2, 3)], axis=1)
    off = e[:, 1:4] - at
    out["offset_mean_m"] = _axes(off.mean(axis=0), "m")
    out["offset_sd_m"] = _axes(off.std(axis=0), "m")
    out["offset_max_m"] = _axes(np.abs(off).max(axis=0), "m")
    yaw_t = np.unwrap(tru[:, 7])
    dyaw = np.degrees(
        np.remainder(e[:, 7] - np.interp(e[:, 0], tru[:, 0], yaw_t) + math.pi, 2 * math.pi)
        - math.pi
    )
    out["yaw_offset_deg"] = (float(dyaw.mean()), float(dyaw.std()), float(np.abs(dyaw).max()))
    t_frames = np.arange(e[0, 0] + 0.1, e[-1, 0], 1.0 / fps_hz)
    idx = np.searchsorted(est[:, 0], t_frames, side="right") - 1
    ok = idx >= 0
    t_frames, idx = t_frames[ok], idx[ok]
    if len(t_frames) < 3:
        return out
    newest = est[idx]
    lead = np.clip(t_frames - newest[:, 0], -0.1, 0.1)[:, None]
    rendered = newest[:, 1:4] + newest[:, 4:7] * lead
    true_at = np.stack([np.interp(t_frames, tru[:, 0], tru[:, i]) for i in (1, 2, 3)], axis=1)
    err = np.diff(rendered, axis=0) - np.diff(true_at, axis=0)
    out["frame_jitter_rms_cm"] = _axes(np.sqrt(np.mean(err**2, axis=0)) * 100.0, "cm")
    out["frame_jitter_p99_cm"] = _axes(np.percentile(np.abs(err), 99, axis=0) * 100.0, "cm")
    out["frames"] = len(t_frames)
    return out


def log_pose_errors(
    reader: LogReader, *, fps_hz: float = 8.0, from_engage: bool = False
) -> dict[str, Any]:
    """``pose_errors`` of a log's ``/vehicle/state`` against its ``/vehicle/truth``; with
    ``from_engage``, from the first ``engage.engaged`` event on."""
    estimate: list[VehicleState] = []
    truth: list[VehicleState] = []
    engaged_s = math.inf if from_engage else -math.inf
    for e in reader.entries([codec.TOPIC_TELEMETRY, codec.TOPIC_TRUTH, codec.TOPIC_EVENT]):
        v = e.value
        if isinstance(v, Event):
            if v.name == "engage.engaged":
                engaged_s = min(engaged_s, v.time_s)
        elif e.topic == codec.TOPIC_TRUTH:
            truth.append(v)
        elif isinstance(v, VehicleState):
            estimate.append(v)
    estimate = [s for s in estimate if s.time_s >= engaged_s]
    truth = [s for s in truth if s.time_s >= engaged_s]
    return pose_errors(estimate, truth, fps_hz=fps_hz)


def format_pose_errors(p: dict[str, Any]) -> str:
    lines = [
        f"samples                 estimate {p['estimate_samples']} "
        f"({p['estimate_rate_hz']:.1f} Hz), truth {p['truth_samples']} "
        f"({p['truth_rate_hz']:.1f} Hz)",
        "                          north    east    down",
    ]
    for key, label in (
        ("offset_mean_m", "estimate - truth mean"),
        ("offset_sd_m", "estimate - truth SD"),
        ("offset_max_m", "estimate - truth max |.|"),
        ("frame_jitter_rms_cm", "frame jitter rms"),
        ("frame_jitter_p99_cm", "frame jitter p99"),
    ):
        lines.append(f"{label:<25}{p[key].text()}")
    mean, sd, mx = p["yaw_offset_deg"]
    lines.append(f"{'yaw estimate - truth':<25}mean {mean:.1f}  SD {sd:.1f}  max |.| {mx:.1f} deg")
    lines.append(f"{'frames':<25}{p['frames']}")
    return "\n".join(lines)
