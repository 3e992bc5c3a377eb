"""``ofpilot log plot``: the figures a person looks at after a flight (headless matplotlib).

In the spirit of the paper's Figs 9, 11, 13 and 17: the trajectory from above and from the side
(with the world's obstacles when the log came from a simulated world), and against time η_sum
with the sigmoid thresholds, the three weights σ_rl/σ_eta/σ_wp, the flow differences
M_left−M_right and M_down−M_up, commanded vs measured yaw rate, and altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: never needs a display
import matplotlib.pyplot as plt
from matplotlib.patches import Polygon

from ofpilot.messages import Command, FlowSample, Hold, Setpoint, VehicleState
from ofpilot.record import codec
from ofpilot.record.reader import Event, GuidanceRecord, LogReader, Waypoints

WORLD_METADATA = "ofpilot.world"


@dataclass
class _Series:
    telemetry: list[VehicleState] = field(default_factory=list)
    setpoints: list[Setpoint] = field(default_factory=list)
    flow: list[FlowSample] = field(default_factory=list)
    guidance: list[GuidanceRecord] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    waypoints: Waypoints | None = None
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
            s.waypoints = v
        elif e.topic == codec.TOPIC_CONFIG and not s.config and isinstance(v, dict):
            s.config = v
    return s


def world_polygons(
    meta: dict[str, dict[str, str]],
) -> tuple[list[list[tuple[float, float]]], list[list[tuple[float, float]]], str | None]:
    """(top-view (north, east) polygons, side-view (north, up) polygons, problem or None)."""
    world = meta.get(WORLD_METADATA)
    if not world or "toml" not in world:
        return [], [], None
    try:
        from ofpilot.sim.world import parse_world_toml

        w = parse_world_toml(world["toml"])
        return w.top_view_polygons(), w.side_view_polygons(), None
    except Exception as e:  # any failure only costs the obstacles, never the plot
        return [], [], f"world in the log not drawn ({type(e).__name__}: {e})"


def plot_log(reader: LogReader, out_dir: Path) -> tuple[list[Path], list[str]]:
    """Write ``<stem>-trajectory.png`` and ``<stem>-timeseries.png`` into ``out_dir``.

    Returns the files written and notes (e.g. why obstacles are missing)."""
    s = _load(reader)
    meta = reader.metadata()
    top, side, problem = world_polygons(meta)
    notes = [problem] if problem else []
    if not s.telemetry and not s.flow and not s.guidance:
        notes.append("no telemetry, flow or guidance in the log: nothing to plot")
        return [], notes
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = reader.path.stem
    paths = []
    if s.telemetry:
        paths.append(_trajectory(s, top, side, out_dir / f"{stem}-trajectory.png"))
    else:
        notes.append("no telemetry: no trajectory figure")
    paths.append(_timeseries(s, out_dir / f"{stem}-timeseries.png"))
    return paths, notes


def _trajectory(
    s: _Series,
    top: list[list[tuple[float, float]]],
    side: list[list[tuple[float, float]]],
    path: Path,
) -> Path:
    fig, (ax_top, ax_side) = plt.subplots(
        2, 1, figsize=(8, 10), gridspec_kw={"height_ratios": [3, 1.4]}
    )
    n = [v.north_m for v in s.telemetry]
    e = [v.east_m for v in s.telemetry]
    up = [v.altitude_m for v in s.telemetry]
    for poly in top:
        ax_top.add_patch(
            Polygon([(pe, pn) for pn, pe in poly], closed=True, fc="0.75", ec="0.4", lw=0.8)
        )
    for poly in side:
        ax_side.add_patch(Polygon(poly, closed=True, fc="0.75", ec="0.4", lw=0.8, alpha=0.4))
    ax_top.plot(e, n, "-", color="C0", lw=1.6, label="vehicle")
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
    if s.waypoints and s.waypoints.waypoints:
        wps = s.waypoints.waypoints
        ax_top.plot(
            [w.east_m for w in wps],
            [w.north_m for w in wps],
            "*",
            ms=12,
            color="C4",
            label="waypoints",
        )
        ax_side.plot([w.north_m for w in wps], [-w.down_m for w in wps], "*", ms=12, color="C4")
    ax_top.set_xlabel("east (m)")
    ax_top.set_ylabel("north (m)")
    ax_top.set_title("trajectory, top view")
    ax_top.set_aspect("equal", adjustable="datalim")
    ax_top.grid(True, lw=0.3)
    ax_top.legend(loc="best", fontsize=8)
    ax_side.plot(n, up, "-", color="C0", lw=1.6)
    ax_side.set_xlabel("north (m)")
    ax_side.set_ylabel("altitude (m)")
    ax_side.set_title("trajectory, side view")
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
    gt = [r.output.time_s for r in g]
    ft = [f.t_curr_s for f in s.flow]
    gcfg = s.config.get("guidance", {}) if isinstance(s.config, dict) else {}

    ax_eta.plot(
        ft, [f.eta_sum_1_s for f in s.flow], "-", color="0.6", lw=0.8, label="η_sum per flow sample"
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
        ft, [f.m_left_rad_s - f.m_right_rad_s for f in s.flow], "-", lw=1, label="M_left − M_right"
    )
    ax_m.plot(ft, [f.m_down_rad_s - f.m_up_rad_s for f in s.flow], "-", lw=1, label="M_down − M_up")
    ax_m.axhline(0.0, color="0.3", lw=0.5)
    ax_m.set_ylabel("flow (rad/s)")
    ax_m.set_title("balance differences")

    cmd = [r.output for r in g if isinstance(r.output, Command)]
    ax_yaw.step(
        [c.time_s for c in cmd],
        [c.yaw_rate_rad_s for c in cmd],
        where="post",
        color="C1",
        label="commanded",
    )
    ax_yaw.plot(
        [v.time_s for v in s.telemetry],
        [v.yaw_rate_rad_s for v in s.telemetry],
        "-",
        color="C0",
        lw=0.8,
        label="measured",
    )
    ax_yaw.set_ylabel("yaw rate (rad/s)")
    ax_yaw.set_title("commanded vs measured yaw rate (positive = right)")

    ax_alt.plot(
        [v.time_s for v in s.telemetry],
        [v.altitude_m for v in s.telemetry],
        "-",
        color="C0",
        label="altitude",
    )
    if s.setpoints:
        ax_alt.plot(
            [p.time_s for p in s.setpoints],
            [-p.down_m for p in s.setpoints],
            ".",
            ms=2,
            color="C1",
            label="setpoint",
        )
    ax_alt.set_ylabel("altitude (m)")
    ax_alt.set_xlabel("time (s)")
    ax_alt.set_title("altitude")

    holds = [r.output.time_s for r in g if isinstance(r.output, Hold)]
    faults = [ev for ev in s.events if ev.name.split(".")[0] == "fault"]
    for ax in axes:
        for t in holds:
            ax.axvline(t, color="C3", alpha=0.15, lw=3)
        for ev in faults:
            ax.axvline(ev.time_s, color="k", ls=":", lw=1)
        ax.grid(True, lw=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
