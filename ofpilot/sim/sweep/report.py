"""A sweep's table read back: figures per point, their ranking, the Pareto front of safety
against speed, and the plots.

Per point, over all its flights (every condition, world and seed), the figures of
``ofpilot sim table`` (``map_stats``) plus the mean time to the goal over the flights that
reached it. Points rank by success rate (highest first), then mean minimum distance (largest
first), then mean time to the goal (shortest first), then point number. The Pareto front is
the points that no other point beats on both mean minimum distance (safety, larger is better)
and mean time to the goal (speed, smaller is better); a point that reached no goal has no time
and is on no front.
"""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa

from ofpilot.sim.sweep.spec import Sweep
from ofpilot.sim.sweep.store import summary_of_row
from ofpilot.sim.table import map_stats


def point_stats(sweep: Sweep, table: pa.Table) -> list[dict[str, Any]]:
    """One dict per point, ranked (``rank`` 1 is the best), with its parameters, its digest,
    the table's figures over all its flights and per world, ``time_to_goal_mean_s`` (None
    without a goal) and ``pareto``."""
    rows_by_point: dict[int, list[dict[str, Any]]] = {}
    for row in table.to_pylist():
        rows_by_point.setdefault(int(row["point"]), []).append(row)
    out: list[dict[str, Any]] = []
    for pt in sweep.points:
        rows = rows_by_point.get(pt.index, [])
        runs = [summary_of_row(r) for r in rows]
        times = [r["time_to_goal_s"] for r in rows if r["time_to_goal_s"] is not None]
        stats = map_stats(runs, paper=None)
        stats.pop("paper")
        by_world: dict[str, Any] = {}
        for w in sweep.spec.protocol.worlds:
            wr = [r for r in runs if r.world == w]
            by_world[w] = {k: v for k, v in map_stats(wr, paper=None).items() if k != "paper"}
        out.append(
            {
                "point": pt.index,
                "parameters": dict(pt.values),
                "point_digest": sweep.point_digests[pt.index],
                **stats,
                "time_to_goal_mean_s": statistics.fmean(times) if times else None,
                "worlds": by_world,
            }
        )
    front = pareto_front(out)
    for s in out:
        s["pareto"] = s["point"] in front
    out.sort(key=_rank_key)
    for rank, s in enumerate(out, start=1):
        s["rank"] = rank
    return out


def _rank_key(s: Mapping[str, Any]) -> tuple[float, float, float, int]:
    t = s["time_to_goal_mean_s"]
    return (-s["success_rate"], -s["min_distance_mean_m"], math.inf if t is None else t, s["point"])


def pareto_front(stats: Sequence[Mapping[str, Any]]) -> set[int]:
    """Points no other point dominates on (mean minimum distance up, mean time to goal down)."""
    cands = [
        (s["point"], s["min_distance_mean_m"], s["time_to_goal_mean_s"])
        for s in stats
        if s["time_to_goal_mean_s"] is not None
    ]
    front: set[int] = set()
    for p, d, t in cands:
        dominated = any(d2 >= d and t2 <= t and (d2 > d or t2 < t) for q, d2, t2 in cands if q != p)
        if not dominated:
            front.add(p)
    return front


def _value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return json.dumps(v) if not isinstance(v, str) else v


def format_summary(stats: Sequence[Mapping[str, Any]], names: Sequence[str], *, top: int) -> str:
    """The ranked points as a text table (the best ``top``)."""
    cols = [n.rsplit(".", 1)[-1] for n in names]
    widths = [max(len(c), 8) for c in cols]
    head = (
        "rank".rjust(4)
        + "point".rjust(7)
        + "".join(c.rjust(w + 2) for c, w in zip(cols, widths, strict=True))
    )
    head += "success %".rjust(11) + "min d [m]".rjust(11) + "to goal [s]".rjust(13)
    head += "jitter/min".rjust(12) + "flights".rjust(9) + "  pareto"
    lines = [head]
    for s in list(stats)[:top]:
        t = s["time_to_goal_mean_s"]
        line = f"{s['rank']:4d}{s['point']:7d}"
        line += "".join(
            _value(s["parameters"].get(n, "-")).rjust(w + 2)
            for n, w in zip(names, widths, strict=True)
        )
        line += f"{100 * s['success_rate']:11.0f}{s['min_distance_mean_m']:11.2f}"
        line += f"{t:13.1f}" if t is not None else "-".rjust(13)
        line += f"{s['yaw_rate_sign_changes_per_min_mean']:12.1f}{s['runs']:9d}"
        line += "  *" if s["pareto"] else ""
        lines.append(line)
    if len(stats) > top:
        lines.append(f"({len(stats) - top} more points in summary.json)")
    return "\n".join(lines)


def plot_success(stats: Sequence[Mapping[str, Any]], names: Sequence[str], path: Path) -> Path:
    """Success rate of every point against each parameter, one panel per parameter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(names))
    ncols = min(n, 3)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.4 * nrows), squeeze=False)
    for ax, name in zip(axes.flat, names or ["(no parameter)"], strict=False):
        pts = [s for s in stats if name in s["parameters"]]
        xs = [s["parameters"][name] for s in pts]
        ys = [100 * s["success_rate"] for s in pts]
        if xs and not all(isinstance(x, int | float) and not isinstance(x, bool) for x in xs):
            labels = list(dict.fromkeys(_value(x) for x in xs))
            xs = [labels.index(_value(x)) for x in xs]
            ax.set_xticks(range(len(labels)), labels)
        ax.scatter(xs, ys, s=28, alpha=0.75)
        base = [s for s in stats if not s["parameters"]]
        for b in base:
            ax.axhline(100 * b["success_rate"], color="grey", ls="--", lw=1, label="baseline")
        if base:
            ax.legend(loc="lower right", fontsize=8)
        ax.set_xlabel(name)
        ax.set_ylabel("success [%]")
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_pareto(stats: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """Safety (mean minimum distance) against speed (mean time to goal), every point that
    reached a goal coloured by its success rate, the Pareto front joined and numbered, the
    baseline ringed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [s for s in stats if s["time_to_goal_mean_s"] is not None]
    fig, ax = plt.subplots(figsize=(6.5, 4.8))
    if pts:
        sc = ax.scatter(
            [s["time_to_goal_mean_s"] for s in pts],
            [s["min_distance_mean_m"] for s in pts],
            c=[100 * s["success_rate"] for s in pts],
            cmap="viridis",
            vmin=0,
            vmax=100,
            s=36,
        )
        fig.colorbar(sc, ax=ax, label="success [%]")
        front = sorted((s for s in pts if s["pareto"]), key=lambda s: s["time_to_goal_mean_s"])
        ax.plot(
            [s["time_to_goal_mean_s"] for s in front],
            [s["min_distance_mean_m"] for s in front],
            color="crimson",
            lw=1.2,
            label="Pareto front",
        )
        for s in front:
            ax.annotate(
                str(s["point"]),
                (s["time_to_goal_mean_s"], s["min_distance_mean_m"]),
                textcoords="offset points",
                xytext=(4, 4),
                fontsize=8,
            )
        for s in pts:
            if not s["parameters"]:
                ax.scatter(
                    [s["time_to_goal_mean_s"]],
                    [s["min_distance_mean_m"]],
                    s=140,
                    facecolors="none",
                    edgecolors="black",
                    label=f"baseline (point {s['point']})",
                )
        ax.legend(loc="lower right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no point reached a goal", ha="center", transform=ax.transAxes)
    ax.set_xlabel("mean time to goal [s] (faster: left)")
    ax.set_ylabel("mean minimum distance [m] (safer: up)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
