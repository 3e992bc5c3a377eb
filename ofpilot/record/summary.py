"""``ofpilot log info``: what a log holds, in one pass."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from ofpilot.record import codec
from ofpilot.record.reader import Event, GuidanceRecord, LogReader, config_digest

FAULT_PREFIX = "fault"


@dataclass
class ChannelInfo:
    topic: str
    schema: str
    encoding: str
    count: int = 0
    first_s: float = 0.0
    last_s: float = 0.0
    bytes: int = 0

    @property
    def rate_hz(self) -> float:
        span = self.last_s - self.first_s
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass
class LogInfo:
    path: str
    size_bytes: int
    complete: bool
    truncated_at: int | None
    chunks: int
    channels: dict[str, ChannelInfo] = field(default_factory=dict)
    config: dict[str, Any] | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    decisions: Counter[str] = field(default_factory=Counter)

    @property
    def start_s(self) -> float:
        return min((c.first_s for c in self.channels.values() if c.count), default=0.0)

    @property
    def end_s(self) -> float:
        return max((c.last_s for c in self.channels.values() if c.count), default=0.0)

    @property
    def faults(self) -> list[Event]:
        return [e for e in self.events if is_fault(e)]

    def format(self, *, max_faults: int = 10) -> str:
        state = (
            "complete"
            if self.complete
            else f"truncated at byte {self.truncated_at}: read up to its last complete chunk"
        )
        lines = [
            f"file: {self.path} ({self.size_bytes / 1048576:.2f} MiB, {state})",
            f"chunks: {self.chunks}",
            f"duration: {self.end_s - self.start_s:.3f} s "
            f"(log time {self.start_s:.3f} .. {self.end_s:.3f} s)",
        ]
        if self.config is not None:
            lines.append(f"config digest: {config_digest(self.config)}")
        else:
            lines.append("config: none recorded")
        for name, data in sorted(self.metadata.items()):
            shown = {k: (v if len(v) <= 40 else f"<{len(v)} chars>") for k, v in data.items()}
            lines.append(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in shown.items()))
        lines.append("channels:")
        lines.append(f"  {'topic':<22} {'schema':<26} {'count':>7} {'rate Hz':>8} {'KiB':>9}")
        for c in sorted(self.channels.values(), key=lambda c: c.topic):
            lines.append(
                f"  {c.topic:<22} {c.schema:<26} {c.count:>7} {c.rate_hz:>8.2f} "
                f"{c.bytes / 1024:>9.1f}"
            )
        if self.decisions:
            cmds = self.decisions.get("command", 0)
            holds = {k: v for k, v in self.decisions.items() if k != "command"}
            why = ", ".join(f"{k}: {v}" for k, v in sorted(holds.items()))
            lines.append(
                f"guidance: {sum(self.decisions.values())} ticks, {cmds} command, "
                f"{sum(holds.values())} hold" + (f" ({why})" if why else "")
            )
        names = Counter(e.name for e in self.events)
        lines.append(
            f"events: {len(self.events)}"
            + (
                " (" + ", ".join(f"{k}: {v}" for k, v in sorted(names.items())) + ")"
                if names
                else ""
            )
        )
        faults = self.faults
        lines.append(f"faults: {len(faults)}")
        for e in faults[:max_faults]:
            lines.append(f"  t={e.time_s:.3f} s {e.name} {e.fields}")
        if len(faults) > max_faults:
            lines.append(f"  ... {len(faults) - max_faults} more")
        return "\n".join(lines)


def is_fault(event: Event) -> bool:
    """A fault: the daemon's own (``fault.*``: camera, flow worker, a stage that failed) and
    the engage machine's (``engage.fault``: stale or NaN telemetry, link lost, pose stale)."""
    return event.name.split(".")[0] == FAULT_PREFIX or event.name == "engage.fault"


def summarize(reader: LogReader) -> LogInfo:
    """Count, time and size every channel; collect config, metadata, events, decisions."""
    info = LogInfo(
        path=str(reader.path),
        size_bytes=reader.size_bytes,
        complete=reader.complete,
        truncated_at=None,
        chunks=0,
    )
    resets: list[tuple[float, str]] = []  # the daemon's holds, as guidance.reset events said
    vetoes: set[tuple[float, str]] = set()  # ... and as /guidance/output records them
    for schema, ch, msg in reader.messages():
        c = info.channels.get(ch.topic)
        t = msg.log_time * 1e-9
        if c is None:
            c = info.channels[ch.topic] = ChannelInfo(
                ch.topic, schema.name if schema else "", ch.message_encoding, first_s=t
            )
        if ch.topic == codec.TOPIC_CONFIG:
            if info.config is None:
                info.config = codec.loads(msg.data)
        elif ch.topic in (codec.TOPIC_EVENT, codec.TOPIC_GUIDANCE):
            e = reader.decode(ch, schema, msg.data)
            if isinstance(e, Event):
                info.events.append(e)
                if e.name == "guidance.reset" and e.fields.get("reason"):
                    # A tick the daemon held before guidance saw it (fence, telemetry).
                    resets.append((e.time_s, str(e.fields["reason"])))
            elif isinstance(e, GuidanceRecord):
                d = e.raw
                info.decisions["command" if d["kind"] == "command" else str(d["reason"])] += 1
                if e.veto:
                    vetoes.add((e.output.time_s, str(d["reason"])))
        c.count += 1
        c.first_s = min(c.first_s, t)
        c.last_s = max(c.last_s, t)
        c.bytes += len(msg.data)
    for t, reason in resets:  # a log written before the vetoes were on /guidance/output
        if (t, reason) not in vetoes:
            info.decisions[reason] += 1
    info.chunks = reader.chunks
    info.truncated_at = reader.truncated_at
    info.metadata = reader.metadata()
    return info
