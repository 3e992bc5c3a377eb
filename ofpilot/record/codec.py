"""How ofpilot's messages become MCAP channel payloads and back.

Own messages travel as JSON (``message_encoding="json"`` with a JSON Schema generated from the
dataclass fields, so Foxglove plots every field by name). Non-finite floats are written as
``null`` (JSON has no NaN) and read back as NaN. Foxglove's well-known types (images, poses,
transforms, annotations) travel as protobuf, encoded by foxglove-sdk.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar, get_args, get_origin

from ofpilot.messages import (
    Attitude,
    BodyRates,
    BodyVelocity,
    Command,
    FlowSample,
    GuidanceOutput,
    Hold,
    RelayedPose,
    Setpoint,
    VehicleState,
    Waypoint,
    WindowFigures,
)

# Topics. One channel per topic; the names are what Foxglove and `ofpilot log` show.
TOPIC_CONFIG = "/ofpilot/config"
TOPIC_FRAME = "/camera/image"
TOPIC_PREPARED = "/flow/prepared"
TOPIC_BODY_RATES = "/flow/body_rates"
TOPIC_FLOW = "/flow/sample"
TOPIC_OVERLAY = "/flow/overlay"
TOPIC_GUIDANCE = "/guidance/output"
TOPIC_WAYPOINTS = "/guidance/waypoints"
TOPIC_TELEMETRY = "/vehicle/state"
TOPIC_TRUTH = "/vehicle/truth"
TOPIC_POSE = "/vehicle/pose"
TOPIC_TF = "/tf"
TOPIC_SETPOINT = "/setpoint"
TOPIC_EVENT = "/events"
TOPIC_RELAYED_POSE = "/pose/relayed"
TOPIC_EXTERNAL_POSE = "/pose/external"

# Reference frames (Foxglove 3D panel): the autopilot's local NED frame hangs under an ENU
# "world" (z up, as the panel's grid expects); the body frame is FRD.
FRAME_WORLD = "world"
FRAME_NED = "local_ned"
FRAME_BODY = "base_link"
FRAME_CAMERA = "camera"

T = TypeVar("T")

_FLAT = (WindowFigures,)
"""Message parts stored flat: their fields sit beside the fields of the message that holds
them, as they did before they were one type (old logs read the same, CSV columns stay)."""


def time_ns(t_s: float) -> int:
    """Seconds on the injected clock -> MCAP nanoseconds (uint64)."""
    if not math.isfinite(t_s) or t_s < 0.0:
        raise ValueError(f"time must be a finite, non-negative number of seconds, got {t_s!r}")
    return round(t_s * 1e9)


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    """A dataclass's field names, looked up once per class (telemetry is encoded at its
    stream's rate, tens of messages a second)."""
    return tuple(f.name for f in dataclasses.fields(cls))


def _clean(value: Any) -> Any:
    """JSON-safe copy: non-finite floats -> None, tuples -> lists, dataclasses -> dicts."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bool | int | str) or value is None:
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out: dict[str, Any] = {}
        for name in _field_names(type(value)):
            v = getattr(value, name)
            if isinstance(v, _FLAT):
                out.update(_clean(v))
            else:
                out[name] = _clean(v)
        return out
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if hasattr(value, "item"):  # numpy scalar
        return _clean(value.item())
    return str(value)


def dumps(value: Any) -> bytes:
    """Compact JSON bytes of ``value`` with non-finite floats as null."""
    return json.dumps(_clean(value), separators=(",", ":"), allow_nan=False).encode()


def loads(data: bytes) -> Any:
    return json.loads(data)


def to_dict(obj: Any) -> dict[str, Any]:
    """A frozen message as the JSON-ready dict that is written to the log."""
    out: dict[str, Any] = _clean(obj)
    return out


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def from_dict(cls: type[T], data: Mapping[str, Any]) -> T:
    """Rebuild a flat message dataclass; ``None`` in a float field reads as NaN.

    Unknown keys (written by a newer ofpilot) are ignored; missing keys take the default.
    """
    hints = _hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if hints[f.name] in _FLAT:
            kwargs[f.name] = from_dict(hints[f.name], data)
            continue
        if f.name not in data:
            continue
        v = data[f.name]
        if hints[f.name] is float:
            # JSON has no NaN (written as null) and may shorten 1.0 to 1.
            v = math.nan if v is None else float(v)
        kwargs[f.name] = v
    return cls(**kwargs)


def guidance_to_dict(output: GuidanceOutput) -> dict[str, Any]:
    """A guidance tick: the command or the hold reason, and every term by name."""
    if isinstance(output, Command):
        return {
            "kind": "command",
            "time_s": output.time_s,
            "reason": None,
            "yaw_rate_rad_s": output.yaw_rate_rad_s,
            "climb_rate_m_s": output.climb_rate_m_s,
            "setpoint": to_dict(output.setpoint),
            "terms": _clean(output.terms),
        }
    if isinstance(output, Hold):
        return {
            "kind": "hold",
            "time_s": output.time_s,
            "reason": output.reason,
            "yaw_rate_rad_s": None,
            "climb_rate_m_s": None,
            "setpoint": None,
            "terms": _clean(output.terms),
        }
    raise TypeError(f"guidance output must be Command or Hold, got {type(output).__name__}")


def _float(v: Any) -> float:
    return math.nan if v is None else float(v)


def _terms(data: Mapping[str, Any]) -> dict[str, float]:
    return {k: _float(v) for k, v in data.items()}


def guidance_from_dict(data: Mapping[str, Any]) -> GuidanceOutput:
    if data["kind"] == "command":
        return Command(
            time_s=float(data["time_s"]),
            yaw_rate_rad_s=_float(data["yaw_rate_rad_s"]),
            climb_rate_m_s=_float(data["climb_rate_m_s"]),
            setpoint=from_dict(Setpoint, data["setpoint"]),
            terms=_terms(data.get("terms", {})),
        )
    if data["kind"] == "hold":
        return Hold(
            time_s=float(data["time_s"]), reason=str(data["reason"]), terms=_terms(data["terms"])
        )
    raise ValueError(f"unknown guidance record kind {data['kind']!r}")


# --- JSON Schemas -------------------------------------------------------------------------


def _json_type(tp: Any) -> dict[str, Any]:
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return {"type": "integer"}
    if tp is float:
        return {"type": ["number", "null"]}
    if tp is str:
        return {"type": "string"}
    if get_origin(tp) is Literal:
        return {"type": "string", "enum": list(get_args(tp))}
    args = [a for a in get_args(tp) if a is not type(None)]
    if get_origin(tp) in (typing.Union, types.UnionType) and len(args) == 1:
        inner = _json_type(args[0])
        t = inner["type"]
        inner["type"] = [*(t if isinstance(t, list) else [t]), "null"]
        return inner
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return dataclass_schema(tp)
    return {}


def dataclass_schema(cls: type, *, title: str | None = None) -> dict[str, Any]:
    """JSON Schema of a flat message dataclass, with each field's unit-bearing name."""
    hints = _hints(cls)
    props: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        props.update(
            dataclass_schema(hint)["properties"] if hint in _FLAT else {f.name: _json_type(hint)}
        )
    schema: dict[str, Any] = {"type": "object", "properties": props}
    if title:
        schema["title"] = title
    return schema


SETPOINT_SCHEMA = dataclass_schema(Setpoint)

GUIDANCE_SCHEMA: dict[str, Any] = {
    "title": "ofpilot.GuidanceOutput",
    "type": "object",
    "properties": {
        "kind": {"type": "string", "enum": ["command", "hold"]},
        "time_s": {"type": "number"},
        "reason": {"type": ["string", "null"]},
        "yaw_rate_rad_s": {"type": ["number", "null"]},
        "climb_rate_m_s": {"type": ["number", "null"]},
        "setpoint": {**SETPOINT_SCHEMA, "type": ["object", "null"]},
        "terms": {"type": "object", "additionalProperties": {"type": ["number", "null"]}},
        "inputs": {
            "type": "object",
            "description": "Which flow samples (t_curr_s) and which telemetry sample (time_s) "
            "the tick consumed.",
            "properties": {
                "sample_t_curr_s": {"type": "array", "items": {"type": "number"}},
                "vehicle_time_s": {"type": ["number", "null"]},
                "vehicle": {**dataclass_schema(VehicleState), "type": ["object", "null"]},
            },
        },
    },
}

EVENT_SCHEMA: dict[str, Any] = {
    "title": "ofpilot.Event",
    "type": "object",
    "properties": {
        "time_s": {"type": "number"},
        "name": {"type": "string"},
        "fields": {"type": "object"},
    },
}

CONFIG_SCHEMA: dict[str, Any] = {
    "title": "ofpilot.Config",
    "type": "object",
    "description": "The whole resolved configuration of the run.",
}

BODY_RATES_SCHEMA: dict[str, Any] = {
    "title": "ofpilot.FlowInput",
    "type": "object",
    "description": "What the flow step was handed with the prepared frame at t_s (either "
    "may be absent).",
    "properties": {
        "t_s": {"type": "number"},
        "body_rates": dataclass_schema(BodyRates),
        "body_velocity": dataclass_schema(BodyVelocity),
        "attitude": dataclass_schema(Attitude),
    },
}

WAYPOINTS_SCHEMA: dict[str, Any] = {
    "title": "ofpilot.Waypoints",
    "type": "object",
    "properties": {
        "time_s": {"type": "number"},
        "origin_down_m": {"type": "number"},
        "waypoints": {"type": "array", "items": dataclass_schema(Waypoint)},
        "frame_origin": {
            "type": "object",
            "description": "The local-frame point (the pose at engage) the waypoints are "
            "relative to; absent: they are in the local frame.",
            "properties": {
                "north_m": {"type": "number"},
                "east_m": {"type": "number"},
                "down_m": {"type": "number"},
            },
        },
    },
}


def _message_channel(cls: type) -> tuple[str, dict[str, Any]]:
    """(schema name, JSON Schema) of a channel carrying the flat message ``cls``."""
    name = f"ofpilot.{cls.__name__}"
    return name, dataclass_schema(cls, title=name)


JSON_CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    TOPIC_CONFIG: ("ofpilot.Config", CONFIG_SCHEMA),
    TOPIC_FLOW: _message_channel(FlowSample),
    TOPIC_BODY_RATES: ("ofpilot.FlowInput", BODY_RATES_SCHEMA),
    TOPIC_GUIDANCE: ("ofpilot.GuidanceOutput", GUIDANCE_SCHEMA),
    TOPIC_WAYPOINTS: ("ofpilot.Waypoints", WAYPOINTS_SCHEMA),
    TOPIC_TELEMETRY: _message_channel(VehicleState),
    TOPIC_TRUTH: _message_channel(VehicleState),
    TOPIC_SETPOINT: _message_channel(Setpoint),
    TOPIC_EVENT: ("ofpilot.Event", EVENT_SCHEMA),
    TOPIC_RELAYED_POSE: _message_channel(RelayedPose),
}
"""Topic -> (schema name, JSON Schema) of every JSON channel."""
