"""``ofpilot log export``: the scalar channels as CSV, one file per channel."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from ofpilot.record import codec
from ofpilot.record.reader import Event, GuidanceRecord, LogReader

CSV_NAMES = {
    codec.TOPIC_FLOW: "flow_sample.csv",
    codec.TOPIC_GUIDANCE: "guidance.csv",
    codec.TOPIC_TELEMETRY: "vehicle_state.csv",
    codec.TOPIC_TRUTH: "vehicle_truth.csv",
    codec.TOPIC_SETPOINT: "setpoint.csv",
    codec.TOPIC_EVENT: "events.csv",
    codec.TOPIC_RELAYED_POSE: "relayed_pose.csv",
}


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and k != "fields":
            out.update(_flat(v, f"{key}."))
        elif isinstance(v, dict | list):
            out[key] = json.dumps(v, separators=(",", ":"))
        else:
            out[key] = v
    return out


def export_csv(reader: LogReader, out_dir: Path) -> dict[str, int]:
    """Write ``out_dir/<channel>.csv`` (first column ``log_time_s``, then every field; guidance
    terms as ``terms.<name>``, setpoint as ``setpoint.<field>``; empty cell = NaN or absent).
    Returns rows written per file name."""
    rows: dict[str, list[dict[str, Any]]] = {name: [] for name in CSV_NAMES.values()}
    for e in reader.entries(list(CSV_NAMES)):
        v = e.value
        if isinstance(v, GuidanceRecord):
            d = dict(v.raw)
        elif isinstance(v, Event):
            d = {"time_s": v.time_s, "name": v.name, "fields": v.fields}
        else:
            d = codec.to_dict(v)
        rows[CSV_NAMES[e.topic]].append({"log_time_s": e.log_time_s, **_flat(d)})
    out_dir.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    for name, rs in rows.items():
        if not rs:
            continue
        columns: dict[str, None] = {}
        for r in rs:
            columns.update(dict.fromkeys(r))
        with (out_dir / name).open("w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=list(columns), restval="")
            w.writeheader()
            for r in rs:
                w.writerow({k: ("" if val is None else val) for k, val in r.items()})
        counts[name] = len(rs)
    return counts
