"""``ofpilot log timing``: how late every input of a real flight was, from its log.

Each figure is measured where the daemon used the input, on its own clock:

* telemetry: the rate of ``/vehicle/state`` and its age when logged (log time minus the sample
  time the link mapped from the autopilot's clock: the link delay as the daemon saw it);
* flow: exposure (a sample's ``t_curr_s``) to the sample being ready (its log time);
* the tick: the age of the newest sample a guidance tick used, and of the oldest;
* setpoints: the stream's period jitter (|period - median|) and the delay from a tick to the
  first setpoint that carries its decision;
* attitude: for each frame handed to the flow, the attitude's time against the exposure time
  (0 for a camera rendered from the estimate; the interpolation distance for a real one or
  one rendered from the ground truth).

Percentiles p50 / p99 / max, in milliseconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ofpilot.messages import Command, FlowSample, Setpoint, VehicleState
from ofpilot.record import codec
from ofpilot.record.reader import FlowInput, GuidanceRecord, LogReader


@dataclass(frozen=True, slots=True)
class Spread:
    """p50 / p99 / max of a set of durations, ms (NaN when there were none)."""

    n: int
    p50_ms: float
    p99_ms: float
    max_ms: float

    @classmethod
    def of(cls, seconds: Sequence[float]) -> Spread:
        a = np.asarray([s for s in seconds if math.isfinite(s)], dtype=np.float64) * 1e3
        if a.size == 0:
            return cls(0, math.nan, math.nan, math.nan)
        return cls(
            int(a.size),
            float(np.percentile(a, 50)),
            float(np.percentile(a, 99)),
            float(a.max()),
        )

    def text(self) -> str:
        if self.n == 0:
            return "-"
        return (
            f"p50 {self.p50_ms:7.1f}  p99 {self.p99_ms:7.1f}  max {self.max_ms:7.1f}  (n={self.n})"
        )


def log_timing(reader: LogReader) -> dict[str, Any]:
    """The figures of the module docstring, by name (``Spread`` values and rates in Hz)."""
    state_t: list[float] = []
    state_age: list[float] = []
    flow_latency: list[float] = []
    newest_age: list[float] = []
    oldest_age: list[float] = []
    sent_log: list[float] = []
    sent: list[tuple[float, Setpoint]] = []
    ticks: list[tuple[float, Command]] = []
    attitude_offset: list[float] = []
    topics = [
        codec.TOPIC_TELEMETRY,
        codec.TOPIC_FLOW,
        codec.TOPIC_GUIDANCE,
        codec.TOPIC_SETPOINT,
        codec.TOPIC_BODY_RATES,
    ]
    for e in reader.entries(topics):
        v = e.value
        if isinstance(v, VehicleState):
            state_t.append(v.time_s)
            state_age.append(e.log_time_s - v.time_s)
        elif isinstance(v, FlowSample):
            if v.valid:
                flow_latency.append(e.log_time_s - v.t_curr_s)
        elif isinstance(v, GuidanceRecord):
            t = v.output.time_s
            if v.sample_t_curr_s:
                newest_age.append(t - max(v.sample_t_curr_s))
                oldest_age.append(t - min(v.sample_t_curr_s))
            if isinstance(v.output, Command):
                ticks.append((t, v.output))
        elif isinstance(v, Setpoint):
            sent_log.append(v.time_s)
            sent.append((v.time_s, v))
        elif isinstance(v, FlowInput) and v.attitude is not None:
            attitude_offset.append(abs(v.attitude.time_s - v.t_s))
    periods = np.diff(np.asarray(sent_log)) if len(sent_log) > 2 else np.asarray([])
    jitter = np.abs(periods - np.median(periods)) if periods.size else periods
    carried: list[float] = []
    sent_guidance = [ts for ts, sp in sent if sp.kind == "guidance"]
    for t, _ in ticks:
        # The first guidance setpoint after the tick carries its decision.
        i = int(np.searchsorted(sent_guidance, t))
        if i < len(sent_guidance):
            carried.append(sent_guidance[i] - t)
    duration = (state_t[-1] - state_t[0]) if len(state_t) > 1 else math.nan
    return {
        "telemetry_rate_hz": (len(state_t) - 1) / duration if duration > 0 else math.nan,
        "telemetry_age": Spread.of(state_age),
        "flow_exposure_to_sample": Spread.of(flow_latency),
        "tick_newest_sample_age": Spread.of(newest_age),
        "tick_oldest_sample_age": Spread.of(oldest_age),
        "setpoint_period_jitter": Spread.of(jitter.tolist()),
        "setpoint_period_median_ms": float(np.median(periods) * 1e3) if periods.size else math.nan,
        "tick_to_setpoint": Spread.of(carried),
        "attitude_to_exposure": Spread.of(attitude_offset),
    }


def format_timing(t: dict[str, Any]) -> str:
    lines = [f"telemetry rate          {t['telemetry_rate_hz']:.1f} Hz"]
    for key, label in (
        ("telemetry_age", "telemetry age at use"),
        ("flow_exposure_to_sample", "exposure -> flow sample"),
        ("tick_newest_sample_age", "tick: newest sample age"),
        ("tick_oldest_sample_age", "tick: oldest sample age"),
        ("tick_to_setpoint", "tick -> first setpoint"),
        ("setpoint_period_jitter", "setpoint period jitter"),
        ("attitude_to_exposure", "attitude vs exposure"),
    ):
        lines.append(f"{label:<24}{t[key].text()}")
    lines.append(f"setpoint period median  {t['setpoint_period_median_ms']:.1f} ms")
    return "\n".join(lines)
