"""The shipped Foxglove layout names only what the recorder writes: every topic is one of its
channels, every field one of that channel's, every frame one of its frames."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from ofpilot.guidance.terms import TERMS
from ofpilot.record import codec
from ofpilot.record.encode import channel_spec, recorded_topics

LAYOUT = Path(__file__).resolve().parents[2] / "foxglove" / "ofpilot-layout.json"


@pytest.fixture(scope="module")
def layout() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(LAYOUT.read_text(encoding="utf-8"))
    return data


def _leaves(node: Any) -> Iterator[str]:
    if isinstance(node, str):
        yield node
    else:
        yield from _leaves(node["first"])
        yield from _leaves(node["second"])


def _message_paths(panels: dict[str, Any]) -> Iterator[tuple[str, str]]:
    """(panel, message path) of every series, axis and raw-message path."""
    for pid, cfg in panels.items():
        for series in cfg.get("paths", []):
            yield pid, series["value"]
            if "xValuePath" in series:
                yield pid, series["xValuePath"]
        if "xAxisPath" in cfg:
            yield pid, cfg["xAxisPath"]["value"]
        if "topicPath" in cfg:
            yield pid, cfg["topicPath"]


def test_the_file_is_a_layout_the_app_imports(layout: dict[str, Any]) -> None:
    assert {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"} <= set(layout)
    leaves = list(_leaves(layout["layout"]))
    assert len(leaves) == len(set(leaves)), "a panel shown twice"
    assert set(leaves) == set(layout["configById"]), "panels without a place, or places without"
    kinds = {pid.split("!")[0] for pid in leaves}
    assert {"Image", "3D", "Plot", "StateTransitions", "RawMessages"} <= kinds


def test_every_topic_is_a_channel_the_recorder_writes(layout: dict[str, Any]) -> None:
    panels = layout["configById"]
    recorded = set(recorded_topics())
    named: set[str] = set()
    for cfg in panels.values():
        mode = cfg.get("imageMode", {})
        if "imageTopic" in mode:
            assert channel_spec(mode["imageTopic"]).schema_name == "foxglove.CompressedImage"
            named.add(mode["imageTopic"])
        for topic in mode.get("annotations", {}):
            assert channel_spec(topic).schema_name == "foxglove.ImageAnnotations"
            named.add(topic)
        for topic in cfg.get("topics", {}):
            assert channel_spec(topic).schema_name == "foxglove.PoseInFrame"
            named.add(topic)
    named |= {path.split(".")[0] for _, path in _message_paths(panels)}
    assert named <= recorded, f"not written by the recorder: {sorted(named - recorded)}"
    # What the layout is for: camera, flow overlay, trajectory, weights, events.
    assert {
        codec.TOPIC_FRAME,
        codec.TOPIC_OVERLAY,
        codec.TOPIC_TELEMETRY,
        codec.TOPIC_GUIDANCE,
        codec.TOPIC_EVENT,
    } <= named


def _has_field(schema: dict[str, Any], fields: list[str]) -> bool:
    for i, f in enumerate(fields):
        props = schema.get("properties")
        if props is None:
            return bool(schema.get("additionalProperties")) and i == len(fields) - 1
        if f not in props:
            return False
        schema = props[f]
    return True


def test_every_field_is_one_its_channel_has(layout: dict[str, Any]) -> None:
    for pid, path in _message_paths(layout["configById"]):
        topic, *fields = path.split(".")
        if not fields:
            continue
        if topic == codec.TOPIC_GUIDANCE and fields[0] == "terms":
            assert fields[1] in TERMS, f"{pid}: no guidance term {fields[1]!r}"
            continue
        _, schema = codec.JSON_CHANNELS[topic]
        assert _has_field(schema, fields), f"{pid}: {topic} has no field {'.'.join(fields)}"


def test_the_frames_are_the_recorders(layout: dict[str, Any]) -> None:
    frames = {codec.FRAME_WORLD, codec.FRAME_NED, codec.FRAME_BODY}
    for pid, cfg in layout["configById"].items():
        for key in ("fixedFrame", "followTf"):
            if key in cfg:
                assert cfg[key] in frames, pid
        for layer in cfg.get("layers", {}).values():
            assert layer.get("frameId", codec.FRAME_WORLD) in frames, pid
