"""A PNG of a simulated flight: the trajectory over the map, plus distance, altitude and weights."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Polygon

from ofpilot.sim.loop import RunResult
from ofpilot.sim.world import World


def plot_flights(
    world: World, results: Sequence[RunResult], path: str | Path, *, title: str | None = None
) -> Path:
    """Write a PNG: top view (east right, north up) with every trajectory; below it the
    distance to the nearest obstacle, the altitude and (for a single flight) the sigmoid weights
    against time. Returns the path written."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    single = len(results) == 1
    fig = plt.figure(figsize=(11, 8.5), dpi=100)
    gs = fig.add_gridspec(3, 2, width_ratios=[1.25, 1], hspace=0.45, wspace=0.25)
    ax = fig.add_subplot(gs[:, 0])
    for solid, poly in zip(world.solids, world.top_view_polygons(), strict=True):
        # Obstacles the vehicle could fly over (top below 2.5 m) light and hatched.
        top_m = -float(solid.corners_ned()[:, 2].min())
        low = top_m < 2.5
        ax.add_patch(
            Polygon(
                [(e, n) for n, e in poly],
                closed=True,
                fc="0.85" if low else "0.55",
                ec="0.2",
                lw=0.8,
                hatch="//" if low else None,
            )
        )
    for r in results:
        tr = r.trajectory
        color = {"goal": "tab:green", "collision": "tab:red", "timeout": "tab:orange"}[
            r.status.value
        ]
        ax.plot(tr[:, 2], tr[:, 1], color=color, lw=1.2 if single else 0.8)
        ax.plot(tr[0, 2], tr[0, 1], "o", color=color, ms=4)
        if r.collided:
            ax.plot(tr[-1, 2], tr[-1, 1], "x", color="tab:red", ms=9, mew=2)
    for wp in world.waypoints:
        ax.add_patch(
            Circle(
                (wp.east_m, wp.north_m),
                wp.acceptance_radius_m,
                fc="none",
                ec="tab:blue",
                lw=1.2,
                ls="--",
            )
        )
        ax.plot(wp.east_m, wp.north_m, "*", color="tab:blue", ms=10)
    lo, hi = world.bounds_ned()
    ax.set_xlim(lo[1] - 0.5, hi[1] + 0.5)
    ax.set_ylim(lo[0] - 0.5, hi[0] + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(alpha=0.3)
    if title is None:
        if single:
            r = results[0]
            title = (
                f"{world.name} seed {r.seed}: {r.status.value}, "
                f"min distance {r.min_distance_m:.2f} m"
            )
        else:
            ok = sum(not r.collided for r in results)
            title = f"{world.name}: {ok}/{len(results)} without collision"
    ax.set_title(title)

    ax_d = fig.add_subplot(gs[0, 1])
    ax_h = fig.add_subplot(gs[1, 1], sharex=ax_d)
    ax_w = fig.add_subplot(gs[2, 1], sharex=ax_d if single else None)
    for r in results:
        tr = r.trajectory
        ax_d.plot(tr[:, 0], tr[:, 5], lw=0.9)
        ax_h.plot(tr[:, 0], -tr[:, 3], lw=0.9)
    ax_d.axhline(world.collision_radius_m, color="tab:red", ls="--", lw=1)
    ax_d.set_ylabel("distance [m]")
    ax_h.set_xlabel("time [s]")
    ax_d.set_ylim(bottom=0)
    ax_h.set_ylabel("altitude [m]")
    if single:
        r = results[0]
        t = [tk.time_s for tk in r.ticks]
        for name, attr in (("σ_rl", "sigma_rl"), ("σ_eta", "sigma_eta"), ("σ_wp", "sigma_wp")):
            ax_w.plot(t, [getattr(tk, attr) for tk in r.ticks], ".-", lw=0.9, ms=3, label=name)
        ax_y = ax_w.twinx()
        ax_y.plot(
            t, [math.degrees(tk.yaw_rate_cmd_rad_s) for tk in r.ticks], color="0.4", lw=0.8, ls=":"
        )
        ax_y.set_ylabel("yaw rate cmd [deg/s]", fontsize=8)
        ax_w.legend(fontsize=7, loc="upper left", ncol=3)
        ax_w.set_ylim(-0.05, 1.05)
        ax_w.set_ylabel("weight")
    else:
        md = np.array([r.min_distance_m for r in results])
        ax_w.hist(md, bins=min(20, max(5, len(md))), color="tab:blue")
        ax_w.axvline(world.collision_radius_m, color="tab:red", ls="--")
        ax_w.set_xlabel("min distance [m]")
    ax_w.set_xlabel("time [s]" if single else "min distance [m]")
    fig.savefig(out)
    plt.close(fig)
    return out
