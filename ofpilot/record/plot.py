"""``ofpilot log plot``: the figures a person looks at after a flight (headless matplotlib).

In the spirit of the paper's Figs 9, 11, 13 and 17: the trajectory from above and along the
path flown (with the world's obstacles when the log came from a rendered world, and every
mission's waypoints in the autopilot's local frame), and against time from the log's start
η_sum with the sigmoid thresholds, the three weights σ_rl/σ_eta/σ_wp, the flow differences
M_left−M_right and M_down−M_up, commanded vs measured yaw rate, and altitude, with the holds
shaded by reason and engages, takeovers and faults marked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")  # headless: never needs a display
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Patch, Polygon

from ofpilot.messages import Command, FlowSample, Hold, Setpoint, VehicleState, Waypoint
from ofpilot.record import codec
from ofpilot.record.reader import Event, GuidanceRecord, LogReader, Waypoints
from ofpilot.record.summary import is_fault

if TYPE_CHECKING:
    from ofpilot.sim.world import World

WORLD_METADATA = "ofpilot.world"
_HOLD_COLORS = ("C3", "C1", "C4", "C5", "C6", "C8", "C9")


@dataclass
class _Series:
    telemetry: list[VehicleState] = field(default_factory=list)
    setpoints: list[Setpoint] = field(default_factory=list)
    flow: list[FlowSample] = field(default_factory=list)
    guidance: list[GuidanceRecord] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    waypoints: list[Waypoints] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)


def _load(reader: LogReader) -> _Series:
    s = _Series()
    topics = [
        codec.TOPIC_CONFIG,
        codec.TOPIC_TELEMETRY,
        codec.TOPIC_SETPOINT,
        codec.TOPIC_FLOW,
        codec.TOPIC_GUIDANCE,
        codec.TOPIC_EVENT,
        codec.TOPIC_WAYPOINTS,
    ]
    for e in reader.entries(topics):
        v = e.value
        if isinstance(v, VehicleState):
            s.telemetry.append(v)
        elif isinstance(v, Setpoint):
            s.setpoints.append(v)
        elif isinstance(v, FlowSample):
            s.flow.append(v)
        elif isinstance(v, GuidanceRecord):
            s.guidance.append(v)
        elif isinstance(v, Event):
            s.events.append(v)
        elif isinstance(v, Waypoints):
            s.waypoints.append(v)
        elif e.topic == codec.TOPIC_CONFIG and not s.config and isinstance(v, dict):
            s.config = v
    return s


@dataclass(frozen=True)
class WaypointSet:
    """One mission as flown: its waypoints in the autopilot's local frame (NED, m)."""

    time_s: float
    waypoints: tuple[Waypoint, ...]
    engagement: int


def waypoint_sets(s: _Series) -> list[WaypointSet]:
    """Every mission the log started, in the local frame, once each (rotated files repeat
    it). Waypoints relative to the engage pose are moved by it: the pose the record carries,
    or, in logs from before it did, the ``engage.engaged`` event before it (with
    ``link.setpoint_frame = "engage"``)."""
    frame = s.config.get("link", {}).get("setpoint_frame", "engage") if s.config else "engage"
    engages = sorted((e for e in s.events if e.name == "engage.engaged"), key=lambda e: e.time_s)
    out: list[WaypointSet] = []
    seen: set[tuple[float, ...]] = set()  # a set drawn once: rotated files repeat it
    for rec in sorted(s.waypoints, key=lambda w: w.time_s):
        origin = rec.frame_origin_ned_m
        if origin is None and frame == "engage":
            before = [e for e in engages if e.time_s <= rec.time_s]
            if before:
                f = before[-1].fields
                origin = (
                    float(f.get("origin_north_m", 0.0)),
                    float(f.get("origin_east_m", 0.0)),
                    float(f.get("origin_down_m", 0.0)),
                )
        n0, e0, d0 = origin if origin is not None else (0.0, 0.0, 0.0)
        local = tuple(
            Waypoint(w.north_m + n0, w.east_m + e0, w.down_m + d0, w.acceptance_radius_m)
            for w in rec.waypoints
        )
        key = tuple(round(c, 2) for w in local for c in (w.north_m, w.east_m, w.down_m))
        if not local or key in seen:
            continue
        seen.add(key)
        out.append(WaypointSet(rec.time_s, local, len(out) + 1))
    return out


def time_origin(s: _Series) -> float:
    """The first sample time in the log, s: the figures' time axis starts there."""
    times = [
        *(x.time_s for x in s.telemetry[:1]),
        *(f.t_prev_s for f in s.flow[:1]),
        *(g.output.time_s for g in s.guidance[:1]),
        *(p.time_s for p in s.setpoints[:1]),
    ]
    return min(times) if times else 0.0


def hold_spans(s: _Series) -> list[tuple[float, float, str]]:
    """(start, end, reason) of every hold: guidance's own and the daemon's vetoes (fence,
    telemetry; ``guidance.reset`` events), each from its tick to the next tick (or one
    guidance period)."""
    rate = float(s.config.get("guidance", {}).get("rate_hz", 1.0)) if s.config else 1.0
    period = 1.0 / rate if rate > 0 else 1.0
    ticks: list[tuple[float, str | None]] = [
        (r.output.time_s, str(r.output.reason) if isinstance(r.output, Hold) else None)
        for r in s.guidance
    ]
    seen = set(ticks)  # a veto is on /guidance/output too (logs written before: events only)
    ticks += [
        tick
        for e in s.events
        if e.name == "guidance.reset"
        and (tick := (e.time_s, str(e.fields.get("reason", "held")))) not in seen
    ]
    ticks.sort(key=lambda t: t[0])
    spans = []
    for i, (t, reason) in enumerate(ticks):
        if reason is None:
            continue
        end = ticks[i + 1][0] if i + 1 < len(ticks) else t + period
        spans.append((t, min(end, t + period * 1.5), reason))
    return spans


_MARKS = {
    "engage.engaged": ("engaged", "C2"),
    "engage.takeover": ("takeover", "C1"),
    "engage.disarmed": ("disarmed", "C1"),
    "engage.fault": ("fault", "C3"),
    "engage.fault_cleared": ("fault cleared", "0.4"),
    "mission.restarted": ("mission restarted", "C4"),
}


def event_marks(s: _Series) -> list[tuple[float, str, str]]:
    """(time, label, colour) of the events worth a line across the time series: engages,
    takeovers, faults (the daemon's ``fault.*`` and the engage machine's), restarts."""
    out = []
    for e in s.events:
        if e.name in _MARKS:
            label, color = _MARKS[e.name]
            reason = e.fields.get("reason")
            if reason:
                label = f"{label}: {reason}"
            out.append((e.time_s, label, color))
        elif is_fault(e):
            out.append((e.time_s, e.name.removeprefix("fault."), "C3"))
    return sorted(out)


def path_distance_m(north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
    """Horizontal distance flown along the path up to each point, m."""
    step = np.hypot(np.diff(north_m), np.diff(east_m))
    return np.concatenate([[0.0], np.cumsum(step)])


def section_along_path(
    world: World, north_m: np.ndarray, east_m: np.ndarray, *, step_m: float = 0.05
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The world cut along the flown path: (distance along the path (D,), heights up (H,),
    solid (H, D) bool), sampled every ``step_m`` -- what a side view must show when the path
    turns (one looking east folds an L's east leg onto the north axis)."""
    dist = path_distance_m(north_m, east_m)
    d = np.arange(0.0, max(float(dist[-1]), step_m) + step_m / 2, step_m * 2)
    n = np.interp(d, dist, north_m)
    e = np.interp(d, dist, east_m)
    lo, hi = world.bounds_ned()
    planes = [-p.down_m for p in world.planes]
    bottom = min([-float(hi[2]), *planes, 0.0]) - 0.2
    top = max([-float(lo[2]), *planes]) + 0.2
    up = np.arange(bottom, top + step_m / 2, step_m)
    pts = np.stack(
        [
            np.broadcast_to(n, (up.size, d.size)),
            np.broadcast_to(e, (up.size, d.size)),
            np.broadcast_to(-up[:, None], (up.size, d.size)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    solid = (world.distances_m(pts) < 0.0).reshape(up.size, d.size)
    return d, up, solid


def _world(meta: dict[str, dict[str, str]]) -> tuple[World | None, str | None]:
    """The world a log was flown in (from its metadata), or why it is not drawn."""
    world = meta.get(WORLD_METADATA)
    if not world or "toml" not in world:
        return None, None
    try:
        from ofpilot.sim.world import parse_world_toml

        return parse_world_toml(world["toml"]), None
    except Exception as e:  # any failure only costs the obstacles, never the plot
        return None, f"world in the log not drawn ({type(e).__name__}: {e})"


def plot_log(reader: LogReader, out_dir: Path) -> tuple[list[Path], list[str]]:
    """Write ``<stem>-trajectory.png`` and ``<stem>-timeseries.png`` into ``out_dir``.

    Returns the files written and notes (e.g. why obstacles are missing)."""
    s = _load(reader)
    world, problem = _world(reader.metadata())
    notes = [problem] if problem else []
    if not s.telemetry and not s.flow and not s.guidance:
        notes.append("no telemetry, flow or guidance in the log: nothing to plot")
        return [], notes
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = reader.path.stem
    paths = []
    if s.telemetry:
        paths.append(_trajectory(s, world, out_dir / f"{stem}-trajectory.png"))
    else:
        notes.append("no telemetry: no trajectory figure")
    paths.append(_timeseries(s, out_dir / f"{stem}-timeseries.png"))
    return paths, notes


_WAYPOINT_MARKERS = ("*", "P", "X", "D", "^", "v")


def _trajectory(s: _Series, world: World | None, path: Path) -> Path:
    fig, (ax_top, ax_side) = plt.subplots(
        2, 1, figsize=(8, 10), gridspec_kw={"height_ratios": [3, 1.4]}
    )
    n = np.array([v.north_m for v in s.telemetry])
    e = np.array([v.east_m for v in s.telemetry])
    up = np.array([v.altitude_m for v in s.telemetry])
    ok = np.isfinite(n) & np.isfinite(e) & np.isfinite(up)
    n, e, up = n[ok], e[ok], up[ok]
    if world is not None:
        for poly in world.top_view_polygons():
            ax_top.add_patch(
                Polygon([(pe, pn) for pn, pe in poly], closed=True, fc="0.75", ec="0.4", lw=0.8)
            )
    ax_top.plot(e, n, "-", color="C0", lw=1.6, label="vehicle")
    if n.size:
        ax_top.plot(e[0], n[0], "o", color="C2", label="start")
        ax_top.plot(e[-1], n[-1], "s", color="C3", label="end")
    guided = [p for p in s.setpoints if p.kind == "guidance"]
    if guided:
        ax_top.plot(
            [p.east_m for p in guided],
            [p.north_m for p in guided],
            ".",
            ms=2,
            color="C1",
            label="setpoints",
        )
    dist = path_distance_m(n, e) if n.size else np.zeros(0)
    if world is not None and n.size > 1:
        d, heights, solid = section_along_path(world, n, e)
        ax_side.imshow(
            np.where(solid, 1.0, np.nan),
            extent=(float(d[0]), float(d[-1]), float(heights[0]), float(heights[-1])),
            origin="lower",
            aspect="auto",
            cmap="Greys",
            vmin=0.0,
            vmax=2.0,
            interpolation="nearest",
        )
    sets = waypoint_sets(s)
    for ws in sets:
        label = "waypoints" if len(sets) == 1 else f"waypoints, engage {ws.engagement}"
        marker = _WAYPOINT_MARKERS[(ws.engagement - 1) % len(_WAYPOINT_MARKERS)]
        color = f"C{(ws.engagement + 3) % 10}"
        ax_top.plot(
            [w.east_m for w in ws.waypoints],
            [w.north_m for w in ws.waypoints],
            marker,
            ls="none",
            ms=12,
            color=color,
            label=label,
        )
        for w in ws.waypoints:
            ax_top.add_patch(
                Circle((w.east_m, w.north_m), w.acceptance_radius_m, fc="none", ec=color, ls="--")
            )
            if dist.size:
                # On the side view: at the path's closest approach, if it came near at all.
                gap = np.hypot(n - w.north_m, e - w.east_m)
                i = int(np.argmin(gap))
                if gap[i] <= 3.0:
                    ax_side.plot(dist[i], -w.down_m, marker, ms=12, color=color)
    ax_top.set_xlabel("east (m)")
    ax_top.set_ylabel("north (m)")
    ax_top.set_title("trajectory, top view (the autopilot's local frame)")
    ax_top.set_aspect("equal", adjustable="datalim")
    ax_top.grid(True, lw=0.3)
    ax_top.legend(loc="best", fontsize=8)
    ax_side.plot(dist, up, "-", color="C0", lw=1.6)
    ax_side.set_xlabel("distance flown along the path (m)")
    ax_side.set_ylabel("altitude (m)")
    ax_side.set_title(
        "side view along the path" + (" (grey: solid above and below)" if world else "")
    )
    ax_side.grid(True, lw=0.3)
    ax_top.autoscale_view()
    ax_side.autoscale_view()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _term(rec: GuidanceRecord, name: str) -> float:
    return rec.output.terms.get(name, math.nan)


def _timeseries(s: _Series, path: Path) -> Path:
    fig, axes = plt.subplots(5, 1, figsize=(10, 13), sharex=True)
    ax_eta, ax_w, ax_m, ax_yaw, ax_alt = axes
    g = s.guidance
    t0 = time_origin(s)
    gt = [r.output.time_s - t0 for r in g]
    ft = [f.t_curr_s - t0 for f in s.flow]
    fw = [f.figures for f in s.flow]
    gcfg = s.config.get("guidance", {}) if isinstance(s.config, dict) else {}

    ax_eta.plot(
        ft, [w.eta_sum_1_s for w in fw], "-", color="0.6", lw=0.8, label="η_sum per flow sample"
    )
    ax_eta.plot(
        gt,
        [_term(r, "eta_sum_1_s") for r in g],
        "o-",
        color="C0",
        ms=3,
        label="η_sum at guidance tick",
    )
    for key, label, color in (("eta_eta0_1_s", "η_eta,0", "C3"), ("eta_wp0_1_s", "η_wp,0", "C2")):
        if key in gcfg:
            ax_eta.axhline(float(gcfg[key]), ls="--", color=color, lw=1, label=label)
    ax_eta.set_ylabel("EOF (1/s)")
    ax_eta.set_title("expansion of flow η_sum and the sigmoid thresholds")

    for name, label in (("sigma_rl", "σ_rl"), ("sigma_eta", "σ_eta"), ("sigma_wp", "σ_wp")):
        ax_w.plot(gt, [_term(r, name) for r in g], "o-", ms=3, label=label)
    ax_w.set_ylim(-0.05, 1.05)
    ax_w.set_ylabel("weight")
    ax_w.set_title("strategy weights (eqs 25-27)")

    ax_m.plot(
        ft, [w.m_left_rad_s - w.m_right_rad_s for w in fw], "-", lw=1, label="M_left − M_right"
    )
    ax_m.plot(ft, [w.m_down_rad_s - w.m_up_rad_s for w in fw], "-", lw=1, label="M_down − M_up")
    ax_m.axhline(0.0, color="0.3", lw=0.5)
    ax_m.set_ylabel("flow (rad/s)")
    ax_m.set_title("balance differences")

    cmd = [r.output for r in g if isinstance(r.output, Command)]
    ax_yaw.step(
        [c.time_s - t0 for c in cmd],
        [c.yaw_rate_rad_s for c in cmd],
        where="post",
        color="C1",
        label="commanded",
    )
    ax_yaw.plot(
        [v.time_s - t0 for v in s.telemetry],
        [v.yaw_rate_rad_s for v in s.telemetry],
        "-",
        color="C0",
        lw=0.8,
        label="measured",
    )
    ax_yaw.set_ylabel("yaw rate (rad/s)")
    ax_yaw.set_title("commanded vs measured yaw rate (positive = right)")

    ax_alt.plot(
        [v.time_s - t0 for v in s.telemetry],
        [v.altitude_m for v in s.telemetry],
        "-",
        color="C0",
        label="altitude",
    )
    if s.setpoints:
        ax_alt.plot(
            [p.time_s - t0 for p in s.setpoints],
            [-p.down_m for p in s.setpoints],
            ".",
            ms=2,
            color="C1",
            label="setpoint",
        )
    ax_alt.set_ylabel("altitude (m)")
    ax_alt.set_xlabel(f"time since the log began (s; log clock {t0:.1f} s)")
    ax_alt.set_title("altitude")

    spans = hold_spans(s)
    reasons = sorted({r for _, _, r in spans})
    colors = {r: _HOLD_COLORS[i % len(_HOLD_COLORS)] for i, r in enumerate(reasons)}
    counts = {r: sum(1 for _, _, q in spans if q == r) for r in reasons}
    marks = event_marks(s)
    for ax in axes:
        for a, b, reason in spans:
            ax.axvspan(a - t0, b - t0, color=colors[reason], alpha=0.18, lw=0)
        for t, _, color in marks:
            ax.axvline(t - t0, color=color, ls="--", lw=1)
        ax.grid(True, lw=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8)
    top = axes[0]
    for t, label, color in marks:
        top.annotate(
            label,
            xy=(t - t0, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(2, 2),
            textcoords="offset points",
            rotation=60,
            fontsize=7,
            color=color,
            va="bottom",
        )
    if reasons:
        handles = [
            Patch(color=colors[r], alpha=0.35, label=f"hold: {r} ({counts[r]} ticks)")
            for r in reasons
        ]
        fig.legend(handles=handles, loc="lower center", ncol=min(3, len(handles)), fontsize=8)
    fig.tight_layout(rect=(0.0, 0.03 if reasons else 0.0, 1.0, 0.97 if marks else 1.0))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
