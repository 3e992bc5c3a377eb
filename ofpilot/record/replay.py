"""Replay a recorded flight through the same flow and guidance code.

Open loop: the recorded prepared frames (with the body rates and velocity handed over with them) go
through a fresh ``FlowEstimator``; the replayed flow samples and the recorded telemetry go through a
fresh ``Guidance`` at the recorded tick times. With the recorded configuration every sample and
every command must come out identical (the core is deterministic); with a new configuration the
report says what would have changed on the recorded trajectory (the vehicle does not fly
differently: the telemetry is what was recorded).

How the inputs are matched: a tick recorded with its inputs (``Recorder.guidance(...,
samples=, vehicle=)``) gets exactly those samples (by ``t_curr_s``) and that vehicle state;
otherwise every sample with ``t_curr_s`` in (previous tick, tick] and the latest telemetry at
or before the tick. A ``Waypoints`` record starts a new ``Guidance`` (without one, the route is
the recorded world's waypoints, else empty); an event named ``guidance.reset`` (field
``origin_down_m`` optional) calls ``Guidance.reset``; one named ``flow.reset`` starts a fresh
``FlowEstimator`` (record it whenever the loop makes a new one). A hold the daemon decided
before guidance saw the tick (``veto``: fence, stale telemetry) is taken as recorded.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from pydantic import BaseModel, ValidationError

from ofpilot.camera.config import CameraConfig
from ofpilot.config import format_validation_error, merge_tables
from ofpilot.errors import ConfigError, OfpilotError
from ofpilot.flow.config import FlowConfig
from ofpilot.guidance.config import GuidanceConfig
from ofpilot.messages import (
    Attitude,
    BodyRates,
    BodyVelocity,
    CameraIntrinsics,
    FlowSample,
    GuidanceOutput,
    VehicleState,
    Waypoint,
)
from ofpilot.record import codec
from ofpilot.record.reader import (
    Event,
    FlowInput,
    Frame,
    GuidanceRecord,
    LogError,
    LogReader,
    Waypoints,
    intrinsics_from_metadata,
)

RESET_EVENT = "guidance.reset"
"""Event name: the loop called ``Guidance.reset`` (field ``origin_down_m`` optional)."""
FLOW_RESET_EVENT = "flow.reset"
"""Event name: the loop started a fresh ``FlowEstimator`` (e.g. after a camera restart)."""


class ReplayError(OfpilotError, ValueError):
    """The log cannot be replayed (no configuration, nothing to replay, bad config)."""


class _Estimator(Protocol):
    def update(
        self,
        prepared: Any,
        *,
        t_s: float,
        body_rates: BodyRates | None = None,
        body_velocity: BodyVelocity | None = None,
        attitude: Attitude | None = None,
    ) -> FlowSample | None: ...


class _Guidance(Protocol):
    def step(
        self, *, t_s: float, samples: Sequence[FlowSample], vehicle: VehicleState
    ) -> GuidanceOutput: ...

    def reset(self, *, origin_down_m: float | None = None) -> None: ...


EstimatorFactory = Callable[[FlowConfig, CameraIntrinsics], _Estimator]
GuidanceFactory = Callable[[GuidanceConfig, Sequence[Waypoint], float], _Guidance]


def _estimator_for(camera: CameraConfig) -> EstimatorFactory:
    """The real ``FlowEstimator``, derotating with the recorded camera's mount pitch."""
    from ofpilot.flow.sample import FlowEstimator

    pitch_rad = math.radians(camera.mount_pitch_deg)

    def make(config: FlowConfig, intrinsics: CameraIntrinsics) -> _Estimator:
        est: _Estimator = FlowEstimator(config, intrinsics, mount_pitch_rad=pitch_rad)
        return est

    return make


def _default_guidance(
    config: GuidanceConfig, waypoints: Sequence[Waypoint], origin_down_m: float
) -> _Guidance:
    from ofpilot.guidance import Guidance

    g: _Guidance = Guidance(config, waypoints, origin_down_m=origin_down_m)
    return g


@dataclass(frozen=True, slots=True)
class ReplayConfig:
    """The sections of the configuration replay needs."""

    camera: CameraConfig
    flow: FlowConfig
    guidance: GuidanceConfig

    @classmethod
    def from_resolved(cls, data: Mapping[str, Any], *, origin: str) -> ReplayConfig:
        """The camera/flow/guidance sections of a resolved configuration (other sections are
        not used by replay). ``ConfigError`` names every bad field as ``section.field``."""
        sections: dict[str, type[BaseModel]] = {
            "camera": CameraConfig,
            "flow": FlowConfig,
            "guidance": GuidanceConfig,
        }
        parsed: dict[str, Any] = {}
        problems: list[str] = []
        for name, model in sections.items():
            try:
                parsed[name] = model.model_validate(data.get(name, {}))
            except ValidationError as e:
                problems.append(format_validation_error(e, origin=origin, prefix=name))
        if problems:
            raise ConfigError("\n".join(problems))
        return cls(**parsed)


def config_changes(
    before: Mapping[str, Any], after: Mapping[str, Any], *, prefix: str = ""
) -> list[str]:
    """``section.key old -> new`` for every leaf that differs."""
    lines = []
    for k in sorted(set(before) | set(after)):
        a, b = before.get(k), after.get(k)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            lines += config_changes(a, b, prefix=f"{prefix}{k}.")
        elif a != b:
            lines.append(f"{prefix}{k} {a!r} -> {b!r}")
    return lines


@dataclass(frozen=True, slots=True)
class Difference:
    """One place where the replay differs from the recording."""

    time_s: float
    channel: str
    detail: str

    def __str__(self) -> str:
        return f"t={self.time_s:.3f} s {self.channel}: {self.detail}"


@dataclass(frozen=True, slots=True)
class ReplayReport:
    frames: int
    """Prepared frames fed to the flow estimator."""
    flow_samples: int
    """Samples the replayed estimator produced."""
    flow_compared: int
    flow_mismatches: int
    guidance_ticks: int
    guidance_mismatches: int
    decision_changes: int
    """Ticks where command vs hold (or the hold reason) changed."""
    differences: tuple[Difference, ...]
    """The first ``max_differences`` flow differences, then the first guidance ones."""
    outputs: tuple[GuidanceOutput, ...]
    """Every replayed guidance output."""
    notes: tuple[str, ...] = ()
    config_changes: tuple[str, ...] = ()
    """``section.key old -> new`` against the recorded configuration."""
    yaw_rate_delta_rad_s: tuple[float, float, float] | None = None
    """(mean |Δ|, max |Δ|, time of the max) of the commanded yaw rate over ticks that are a
    command in both, rad/s, rad/s, s."""
    climb_rate_delta_m_s: tuple[float, float, float] | None = None
    """The same for the commanded climb rate, m/s, m/s, s."""

    @property
    def identical(self) -> bool:
        return self.flow_mismatches == 0 and self.guidance_mismatches == 0

    def summary(self) -> str:
        lines = []
        if self.config_changes:
            lines.append(f"configuration changes ({len(self.config_changes)}):")
            lines += [f"  {c}" for c in self.config_changes]
        lines += [
            f"flow: {self.frames} prepared frames -> {self.flow_samples} samples, "
            f"{self.flow_compared} compared, {self.flow_mismatches} differ",
            f"guidance: {self.guidance_ticks} ticks, {self.guidance_mismatches} differ "
            f"({self.decision_changes} change command/hold)",
        ]
        for label, d, unit in (
            ("yaw rate", self.yaw_rate_delta_rad_s, "rad/s"),
            ("climb rate", self.climb_rate_delta_m_s, "m/s"),
        ):
            if d is not None and d[1] > 0:
                lines.append(
                    f"commanded {label}: mean |change| {d[0]:.4g} {unit}, "
                    f"max {d[1]:.4g} {unit} at t={d[2]:.3f} s"
                )
        lines += [f"note: {n}" for n in self.notes]
        if self.identical:
            lines.append("identical to the recording")
        else:
            lines.append("first differences:")
            lines += [f"  {d}" for d in self.differences]
        return "\n".join(lines)


def _sample_key(s: FlowSample) -> dict[str, Any]:
    d = codec.loads(codec.dumps(s))
    d.pop("compute_time_s", None)  # wall time of the step: not part of the result
    out: dict[str, Any] = d
    return out


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else repr(v)


def _diff_dicts(a: Mapping[str, Any], b: Mapping[str, Any], *, limit: int = 3) -> str:
    """``n fields differ: key old -> new, ...`` (the ``limit`` largest numeric changes first)."""
    changed: list[tuple[float, str]] = []

    def walk(x: Mapping[str, Any], y: Mapping[str, Any], prefix: str) -> None:
        for k in set(x) | set(y):
            va, vb = x.get(k), y.get(k)
            if isinstance(va, Mapping) and isinstance(vb, Mapping):
                walk(va, vb, f"{prefix}{k}.")
            elif va != vb:
                size = abs(vb - va) if isinstance(va, float) and isinstance(vb, float) else math.inf
                changed.append((size, f"{prefix}{k} {_fmt(va)} -> {_fmt(vb)}"))

    walk(a, b, "")
    changed.sort(key=lambda c: (-c[0], c[1]))
    shown = ", ".join(text for _, text in changed[:limit])
    return f"{len(changed)} fields differ: {shown}" + (", ..." if len(changed) > limit else "")


def _guidance_diff(a: Mapping[str, Any], b: Mapping[str, Any]) -> str:
    head = []
    for k in ("yaw_rate_rad_s", "climb_rate_m_s"):
        if a.get(k) != b.get(k):
            head.append(f"{k} {_fmt(a.get(k))} -> {_fmt(b.get(k))}")
    rest = _diff_dicts(a.get("terms") or {}, b.get("terms") or {}, limit=2)
    return "; ".join([*head, f"terms: {rest}"])


def _decision(d: Mapping[str, Any]) -> str:
    return "command" if d["kind"] == "command" else f"hold({d['reason']})"


def _fallback_route(meta: Mapping[str, Mapping[str, str]]) -> tuple[tuple[Waypoint, ...], str]:
    """No ``Waypoints`` record: the simulated world's waypoints, else an empty route."""
    world = meta.get("ofpilot.world", {})
    if "toml" in world:
        try:
            from ofpilot.sim.world import parse_world_toml

            wps = tuple(parse_world_toml(world["toml"]).waypoints)
            return wps, "no mission recorded: replayed with the recorded world's waypoints"
        except Exception as e:  # a broken world only costs the route
            return (), f"no mission recorded and the world does not parse ({e}): empty route"
    return (), "no mission recorded: replayed with an empty route"


def replay_log(
    reader: LogReader,
    *,
    config: ReplayConfig | None = None,
    overrides: Mapping[str, Any] | None = None,
    estimator_factory: EstimatorFactory | None = None,
    guidance_factory: GuidanceFactory | None = None,
    max_differences: int = 10,
) -> ReplayReport:
    """Replay ``reader``'s flight; see the module docstring.

    Parameters
    ----------
    reader
        The log.
    config
        The whole configuration to try instead of the recorded one.
    overrides
        Or: settings laid over the recorded configuration (a parsed TOML file: only the keys
        it names change). Neither: the recorded configuration.
    estimator_factory, guidance_factory
        The flow and guidance implementations (default: ``ofpilot.flow.sample.FlowEstimator`` and
        ``ofpilot.guidance.Guidance``).
    max_differences
        How many differences to keep for the report.

    Raises
    ------
    ReplayError
        No recorded configuration (and none given), or nothing to replay.
    ConfigError
        The configuration to try does not validate (names ``section.field``).
    LogError
        The file cannot be read.
    """
    make_guid = guidance_factory or _default_guidance
    notes: list[str] = []
    diffs: dict[str, list[Difference]] = {"flow": [], "guidance": []}

    def note_diff(d: Difference) -> None:
        if len(diffs[d.channel]) < max_differences:
            diffs[d.channel].append(d)

    meta = reader.metadata()
    recorded_cfg: dict[str, Any] | None = None
    for e in reader.entries([codec.TOPIC_CONFIG]):
        recorded_cfg = e.value
        break
    changes: list[str] = []
    if config is None and overrides is None:
        if not recorded_cfg:
            raise ReplayError(f"{reader.path}: no recorded configuration; pass --config")
        config = ReplayConfig.from_resolved(recorded_cfg, origin=str(reader.path))
    elif config is None:
        assert overrides is not None
        if not recorded_cfg:
            notes.append("no recorded configuration: overrides applied to the defaults")
        merged = merge_tables(recorded_cfg or {}, overrides)
        config = ReplayConfig.from_resolved(merged, origin="replay configuration")
        unused = sorted(set(overrides) - {"camera", "flow", "guidance"})
        if unused:
            notes.append(f"sections not used by replay: {', '.join(unused)}")
    if recorded_cfg:
        changes = config_changes(
            {k: recorded_cfg.get(k, {}) for k in ("camera", "flow", "guidance")},
            {k: getattr(config, k).model_dump(mode="json") for k in ("camera", "flow", "guidance")},
        )
    if "ofpilot.camera" in meta:
        intrinsics = intrinsics_from_metadata(meta["ofpilot.camera"])
    else:
        intrinsics = config.camera.intrinsics()
        notes.append("no recorded camera intrinsics: derived from the camera configuration")

    # Phase 1: flow. The body rates / velocity record follows its prepared frame (same t_s).
    make_est = estimator_factory or _estimator_for(config.camera)
    estimator = make_est(config.flow, intrinsics)
    replayed: dict[float, FlowSample] = {}
    recorded: dict[float, FlowSample] = {}
    frames = 0
    pending: Frame | None = None
    flow_compared = flow_mismatches = 0

    def run(
        frame: Frame,
        rates: BodyRates | None,
        velocity: BodyVelocity | None = None,
        attitude: Attitude | None = None,
    ) -> None:
        nonlocal frames
        frames += 1
        s = estimator.update(
            frame.image(),
            t_s=frame.t_s,
            body_rates=rates,
            body_velocity=velocity,
            attitude=attitude,
        )
        if s is not None:
            replayed[s.t_curr_s] = s

    topics = [codec.TOPIC_PREPARED, codec.TOPIC_BODY_RATES, codec.TOPIC_FLOW, codec.TOPIC_EVENT]
    for e in reader.entries(topics):
        v = e.value
        if isinstance(v, Event):
            if v.name == FLOW_RESET_EVENT:
                if pending is not None:
                    run(pending, None)
                    pending = None
                estimator = make_est(config.flow, intrinsics)
        elif isinstance(v, Frame):
            if pending is not None:
                run(pending, None)
            pending = v
        elif isinstance(v, FlowInput):
            if pending is not None and codec.time_ns(pending.t_s) == codec.time_ns(v.t_s):
                # The JSON record keeps the exact float time; the image stamp is ns-rounded.
                exact = dataclasses.replace(pending, t_s=v.t_s)
                run(exact, v.body_rates, v.body_velocity, v.attitude)
                pending = None
        elif isinstance(v, FlowSample):
            recorded[v.t_curr_s] = v
    if pending is not None:
        run(pending, None)

    for t in sorted(set(recorded) | (set(replayed) if recorded else set())):
        if t not in recorded:
            flow_mismatches += 1
            flow_compared += 1
            note_diff(Difference(t, "flow", "replay gives a sample the recording does not have"))
            continue
        rec = recorded[t]
        if t not in replayed:
            if frames:
                flow_mismatches += 1
                flow_compared += 1
                note_diff(Difference(t, "flow", "recorded sample has no replayed counterpart"))
            continue
        flow_compared += 1
        a, b = _sample_key(rec), _sample_key(replayed[t])
        if a != b:
            flow_mismatches += 1
            note_diff(Difference(t, "flow", _diff_dicts(a, b)))
        # Guidance sees the recorded compute time, as it did in flight.
        replayed[t] = dataclasses.replace(replayed[t], compute_time_s=rec.compute_time_s)
    if frames == 0:
        notes.append("no prepared frames recorded: guidance replayed on the recorded flow samples")
        replayed = dict(recorded)
    samples_t = sorted(replayed)

    # Phase 2: guidance, on the replayed samples and the recorded telemetry.
    telemetry: dict[float, VehicleState] = {}
    tel_times: list[float] = []
    guidance: _Guidance | None = None
    outputs: list[GuidanceOutput] = []
    ticks = mismatches = decision_changes = 0
    yaw_deltas: list[tuple[float, float]] = []
    climb_deltas: list[tuple[float, float]] = []
    prev_tick: float | None = None
    topics = [codec.TOPIC_TELEMETRY, codec.TOPIC_GUIDANCE, codec.TOPIC_WAYPOINTS, codec.TOPIC_EVENT]
    for e in reader.entries(topics):
        v = e.value
        if isinstance(v, VehicleState):
            telemetry[v.time_s] = v
            if not tel_times or v.time_s >= tel_times[-1]:
                tel_times.append(v.time_s)
            else:
                bisect.insort(tel_times, v.time_s)
        elif isinstance(v, Waypoints):
            guidance = make_guid(config.guidance, v.waypoints, v.origin_down_m)
        elif isinstance(v, Event) and v.name == RESET_EVENT and guidance is not None:
            origin = v.fields.get("origin_down_m")
            guidance.reset(origin_down_m=None if origin is None else float(origin))
        elif isinstance(v, GuidanceRecord) and v.veto:
            # The daemon held before guidance saw the tick (its ``guidance.reset`` event
            # resets guidance): its decision, as recorded; the samples were consumed.
            ticks += 1
            prev_tick = v.output.time_s
            outputs.append(v.output)
        elif isinstance(v, GuidanceRecord):
            if guidance is None:
                route, why = _fallback_route(meta)
                notes.append(why)
                guidance = make_guid(config.guidance, route, 0.0)
            t = v.output.time_s
            if v.sample_t_curr_s is not None:
                samples = [replayed[s] for s in v.sample_t_curr_s if s in replayed]
            else:
                lo = bisect.bisect_right(samples_t, prev_tick) if prev_tick is not None else 0
                hi = bisect.bisect_right(samples_t, t)
                samples = [replayed[s] for s in samples_t[lo:hi]]
            prev_tick = t
            vehicle = v.vehicle
            if vehicle is None and v.vehicle_time_s is not None:
                vehicle = telemetry.get(v.vehicle_time_s)
            if vehicle is None:
                i = bisect.bisect_right(tel_times, t)
                vehicle = telemetry[tel_times[i - 1]] if i else None
            ticks += 1
            if vehicle is None:
                mismatches += 1
                note_diff(Difference(t, "guidance", "no telemetry before the tick: not replayed"))
                continue
            out = guidance.step(t_s=t, samples=samples, vehicle=vehicle)
            outputs.append(out)
            a = {k: val for k, val in v.raw.items() if k != "inputs"}
            b = codec.loads(codec.dumps(codec.guidance_to_dict(out)))
            if a != b:
                mismatches += 1
                if _decision(a) != _decision(b):
                    decision_changes += 1
                    detail = f"{_decision(a)} -> {_decision(b)}"
                else:
                    detail = _guidance_diff(a, b)
                if a["kind"] == b["kind"] == "command":  # a hold has no rates to compare
                    yaw_deltas.append((abs(b["yaw_rate_rad_s"] - a["yaw_rate_rad_s"]), t))
                    climb_deltas.append((abs(b["climb_rate_m_s"] - a["climb_rate_m_s"]), t))
                note_diff(Difference(t, "guidance", detail))
            elif a["kind"] == "command":
                yaw_deltas.append((0.0, t))
                climb_deltas.append((0.0, t))
    if frames == 0 and ticks == 0:
        raise ReplayError(f"{reader.path}: nothing to replay (no prepared frames, no guidance)")
    return ReplayReport(
        frames=frames,
        flow_samples=len(replayed) if frames else 0,
        flow_compared=flow_compared,
        flow_mismatches=flow_mismatches,
        guidance_ticks=ticks,
        guidance_mismatches=mismatches,
        decision_changes=decision_changes,
        differences=tuple(diffs["flow"] + diffs["guidance"]),
        outputs=tuple(outputs),
        notes=tuple(notes),
        config_changes=tuple(changes),
        yaw_rate_delta_rad_s=_delta_stats(yaw_deltas),
        climb_rate_delta_m_s=_delta_stats(climb_deltas),
    )


def _delta_stats(deltas: list[tuple[float, float]]) -> tuple[float, float, float] | None:
    finite = [(d, t) for d, t in deltas if math.isfinite(d)]
    if not finite:
        return None
    worst = max(finite)
    return (sum(d for d, _ in finite) / len(finite), worst[0], worst[1])


__all__ = [
    "FLOW_RESET_EVENT",
    "RESET_EVENT",
    "Difference",
    "LogError",
    "ReplayConfig",
    "ReplayError",
    "ReplayReport",
    "config_changes",
    "replay_log",
]
