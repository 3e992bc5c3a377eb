"""Recorder: everything to MCAP (readable in Foxglove), and reading it back for review/replay.

Names are imported lazily so that ``ofpilot.record.config`` (loaded with every configuration)
does not pull in OpenCV, foxglove-sdk and protobuf.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ofpilot.record.reader import Entry, Event, Frame, GuidanceRecord, LogError, LogReader
    from ofpilot.record.threaded import ThreadedRecorder
    from ofpilot.record.writer import Recorder

_EXPORTS = {
    "Recorder": "ofpilot.record.writer",
    "ThreadedRecorder": "ofpilot.record.threaded",
    "LogReader": "ofpilot.record.reader",
    "LogError": "ofpilot.record.reader",
    "Entry": "ofpilot.record.reader",
    "Event": "ofpilot.record.reader",
    "Frame": "ofpilot.record.reader",
    "GuidanceRecord": "ofpilot.record.reader",
}

__all__ = [
    "Entry",
    "Event",
    "Frame",
    "GuidanceRecord",
    "LogError",
    "LogReader",
    "Recorder",
    "ThreadedRecorder",
]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'ofpilot.record' has no attribute {name!r}")
