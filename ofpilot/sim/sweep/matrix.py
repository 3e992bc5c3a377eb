"""The robustness matrix: a configuration flown across conditions it was not tuned in, and
its success rate in each.

A matrix file is a sweep file (``ofpilot.sim.sweep.spec``) whose ``[parameters]`` are the
matrix's axes, each a list of values (or a range with ``steps``), plus a ``[matrix]`` table::

    [matrix]
    target = 0.9                 # the success rate a cell should reach
    [matrix.groups]              # world groups the table gives a column each
    paper = ["l-shape", "t-junction", "ramp", "complex"]

By default the axes are varied one at a time: a cell per axis value, every other axis at the
base configuration's value. ``full`` makes a cell of every combination (their product, a
grid). A cell is a point of a sweep, flown by the sweep engine: resumable, keyed by (config
digest, world, seed), so the base configuration's cell, which every axis has, is flown once.
``ofpilot/sim/sweep/robustness.toml`` is the matrix ``ofpilot sim matrix`` flies by default.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ofpilot.config import format_validation_error, read_toml
from ofpilot.errors import ConfigError
from ofpilot.sim.config import PAPER_WORLDS, SimConfig
from ofpilot.sim.sweep.spec import (
    Point,
    RangeSpec,
    Sweep,
    base_config,
    expand_points,
    parse_sweep,
    resolve_sweep,
)
from ofpilot.sim.sweep.store import summary_of_row
from ofpilot.sim.table import RunSummary, map_stats

DEFAULT_MATRIX = Path(__file__).with_name("robustness.toml")
"""The matrix ``ofpilot sim matrix`` flies without a file."""

STATUSES: tuple[str, ...] = ("goal", "collision", "timeout")


class MatrixSettings(BaseModel):
    """The ``[matrix]`` table."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    target: float = Field(
        0.9, gt=0, le=1, description="The success rate (0..1) every cell should reach."
    )
    groups: dict[str, list[str]] = Field(
        default_factory=dict,
        description="World groups, a column each in the table (default: a column per world).",
    )


@dataclass(frozen=True, slots=True)
class Axis:
    """One axis of the matrix: a setting by dotted path and the values it takes."""

    setting: str
    values: tuple[Any, ...]
    base: Any
    """The base configuration's value (every other axis's cells hold this one)."""

    @property
    def name(self) -> str:
        """The setting's last part (``cruise_speed_m_s``): what ``--axes`` and the table
        call it."""
        return self.setting.rsplit(".", 1)[-1]


@dataclass(frozen=True, slots=True)
class Cell:
    """One cell: a point of the sweep, with every axis's value."""

    point: int
    values: tuple[tuple[str, Any], ...]
    varied: str | None
    """The axis this cell varies alone (one at a time); None in a full matrix."""


@dataclass(frozen=True)
class Matrix:
    """A matrix file resolved: its axes, cells, world groups and the sweep that flies it."""

    path: Path
    settings: MatrixSettings
    axes: tuple[Axis, ...]
    cells: tuple[Cell, ...]
    full: bool
    groups: Mapping[str, tuple[str, ...]]
    """Group name -> the worlds flown in it (``other``: worlds flown in no group)."""
    sweep: Sweep

    @property
    def worlds(self) -> list[str]:
        return list(self.sweep.spec.protocol.worlds)

    @property
    def seeds(self) -> list[int]:
        return self.sweep.spec.protocol.seed_list()


def load_matrix(
    path: Path | str = DEFAULT_MATRIX,
    *,
    worlds: Sequence[str] | None = None,
    runs: int | None = None,
    seed0: int | None = None,
    axes: Sequence[str] | None = None,
    full: bool = False,
) -> Matrix:
    """A matrix file resolved and checked whole before anything flies.

    ``worlds``, ``runs`` and ``seed0`` replace the file's protocol (``all`` = every built-in
    world, the paper's four first); ``axes`` keeps only those axes (by setting or by its last
    part); ``full`` makes a cell of every combination of the axes' values instead of varying
    one at a time. ``ConfigError``, its lines naming the file and the field (or the option),
    on anything that would not fly.
    """
    from ofpilot.sim.world import WorldError, expand_world_names, load_world

    p = Path(path)
    data = read_toml(p)
    table = data.pop("matrix", {})
    try:
        settings = MatrixSettings.model_validate(table)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, origin=str(p), prefix="matrix")) from None
    if runs is not None and runs < 1:
        raise ConfigError(f"--runs: at least one run a world (got {runs})")
    protocol = data.setdefault("protocol", {})
    if isinstance(protocol, Mapping):
        protocol = data["protocol"] = dict(protocol)
        if worlds is not None:
            for w in expand_world_names(worlds, first=PAPER_WORLDS):
                try:
                    load_world(w)
                except WorldError as e:
                    raise ConfigError(f"--worlds: {e}") from None
            protocol["worlds"] = list(worlds)
        if isinstance(protocol.get("worlds"), list):
            protocol["worlds"] = expand_world_names(protocol["worlds"], first=PAPER_WORLDS)
        if runs is not None:
            protocol["seeds"] = runs
        if seed0 is not None:
            protocol["seed0"] = seed0
    spec = parse_sweep(data, origin=str(p))
    if spec.sweep.method != "grid":
        raise ConfigError(
            f"{p}: sweep.method: a matrix's axes are lists of values, not "
            f"{spec.sweep.method!r} samples (leave method out)"
        )
    if spec.sweep.baseline:
        raise ConfigError(
            f"{p}: sweep.baseline: a matrix has no baseline point (each axis's base value is a "
            "cell of its own)"
        )
    if not spec.parameters:
        raise ConfigError(f"{p}: parameters: a matrix needs at least one axis")
    selected = _select_axes(list(spec.parameters), axes, origin=p)
    spec = spec.model_copy(
        update={"parameters": {k: v for k, v in spec.parameters.items() if k in selected}}
    )
    for group, members in settings.groups.items():
        for w in members:
            try:
                load_world(w)
            except WorldError as e:
                raise ConfigError(f"{p}: matrix.groups.{group}: {e}") from None

    base = base_config(spec, path=p)
    matrix_axes = tuple(
        Axis(
            name,
            tuple(s.grid() if isinstance(s, RangeSpec) else s),
            _setting(base, name),
        )
        for name, s in spec.parameters.items()
    )
    base_values = {a.setting: a.base for a in matrix_axes}
    cells: list[Cell] = []
    if full:
        for pt in expand_points(spec):
            values = tuple((base_values | dict(pt.values)).items())
            cells.append(Cell(pt.index, values, None))
    else:
        for axis in matrix_axes:
            for v in axis.values:
                values = tuple((base_values | {axis.setting: v}).items())
                cells.append(Cell(len(cells), values, axis.setting))
    sweep = resolve_sweep(spec, path=p, points=[Point(c.point, c.values) for c in cells])
    return Matrix(
        path=p,
        settings=settings,
        axes=matrix_axes,
        cells=tuple(cells),
        full=full,
        groups=_groups(settings.groups, spec.protocol.worlds),
        sweep=sweep,
    )


def _select_axes(settings: list[str], wanted: Sequence[str] | None, *, origin: Path) -> list[str]:
    """The axes ``--axes`` names, each by its setting or the setting's last part."""
    if not wanted:
        return settings
    short: dict[str, list[str]] = {}
    for s in settings:
        short.setdefault(s.rsplit(".", 1)[-1], []).append(s)
    chosen: list[str] = []
    for name in wanted:
        if name in settings:
            chosen.append(name)
        elif len(short.get(name, [])) == 1:
            chosen.append(short[name][0])
        else:
            what = "names more than one axis" if name in short else "is not an axis"
            raise ConfigError(
                f"--axes: {name!r} {what} of {origin}; its axes: " + ", ".join(settings)
            )
    return [s for s in settings if s in chosen]


def _setting(config: SimConfig, dotted: str) -> Any:
    """The value of a setting by dotted path (None when there is no such setting: the sweep
    check names it then)."""
    node: Any = config.model_dump(mode="json")
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _groups(groups: Mapping[str, list[str]], worlds: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """The groups as flown: each keeps the worlds flown, in flight order; an empty group is
    dropped and the worlds in none make ``other``. No groups: a group per world."""
    if not groups:
        return {w: (w,) for w in worlds}
    out: dict[str, tuple[str, ...]] = {}
    for name, members in groups.items():
        kept = tuple(w for w in worlds if w in members)
        if kept:
            out[name] = kept
    grouped = {w for ws in out.values() for w in ws}
    rest = tuple(w for w in worlds if w not in grouped)
    if rest:
        out["other"] = rest
    return out


# -- results ----------------------------------------------------------------------------


def _brief(runs: Sequence[RunSummary]) -> dict[str, Any]:
    n = len(runs)
    return {
        "runs": n,
        "success_rate": sum(r.status == "goal" for r in runs) / n if n else 0.0,
        "statuses": {s: sum(r.status == s for r in runs) for s in STATUSES},
    }


def _figures(matrix: Matrix, runs: Sequence[RunSummary]) -> dict[str, Any]:
    """``sim table``'s figures over ``runs``, ``meets_target``, and success per group and per
    world."""
    stats = map_stats(runs, paper=None)
    stats.pop("paper")
    stats["meets_target"] = stats["success_rate"] >= matrix.settings.target
    stats["groups"] = {
        g: _brief([r for r in runs if r.world in ws]) for g, ws in matrix.groups.items()
    }
    stats["worlds"] = {w: _brief([r for r in runs if r.world == w]) for w in matrix.worlds}
    return stats


def matrix_stats(matrix: Matrix, table: pa.Table) -> dict[str, Any]:
    """The matrix's figures from the sweep's table, as JSON-ready data.

    ``rows``: one per axis value, over its flights. One at a time a row is that value's cell;
    in a full matrix it is every cell with that value (the others' values all taken). Each row
    has ``sim table``'s figures, ``meets_target``, ``groups`` and ``worlds`` (success rate,
    runs and status counts of each). ``cells``: every distinct cell with its values and the
    same figures; ``cells_meeting_target`` of them, and ``world_cells_meeting_target`` of the
    ``world_cells`` (cell, world) pairs.
    """
    by_point: dict[int, list[RunSummary]] = {}
    for row in table.to_pylist():
        by_point.setdefault(int(row["point"]), []).append(summary_of_row(row))
    # One at a time, the base values are a cell of every axis: the same cell, counted once.
    distinct = {c.values: c for c in reversed(matrix.cells)}
    cells = [
        {
            "point": c.point,
            "values": dict(c.values),
            **_figures(matrix, by_point.get(c.point, [])),
        }
        for c in sorted(distinct.values(), key=lambda c: c.point)
    ]
    rows: list[dict[str, Any]] = []
    for axis in matrix.axes:
        for v in axis.values:
            if matrix.full:
                points = [c.point for c in matrix.cells if dict(c.values)[axis.setting] == v]
            else:
                points = [
                    c.point
                    for c in matrix.cells
                    if c.varied == axis.setting and dict(c.values)[axis.setting] == v
                ]
            runs = [r for pt in points for r in by_point.get(pt, [])]
            rows.append(
                {
                    "axis": axis.setting,
                    "value": v,
                    "base": v == axis.base,
                    "cells": len(points),
                    **_figures(matrix, runs),
                }
            )
    target = matrix.settings.target
    return {
        "matrix": str(matrix.path),
        "mode": "full" if matrix.full else "one at a time",
        "target": matrix.settings.target,
        "worlds": matrix.worlds,
        "seeds": matrix.seeds,
        "groups": {g: list(ws) for g, ws in matrix.groups.items()},
        "axes": {a.setting: list(a.values) for a in matrix.axes},
        "base": {a.setting: a.base for a in matrix.axes},
        "cells_meeting_target": sum(c["meets_target"] for c in cells),
        "world_cells_meeting_target": sum(
            c["worlds"][w]["success_rate"] >= target for c in cells for w in matrix.worlds
        ),
        "world_cells": len(cells) * len(matrix.worlds),
        "rows": rows,
        "cells": cells,
    }


def _value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _count(n: int, what: str) -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


def format_matrix(stats: Mapping[str, Any]) -> str:
    """The rows as a text table: success per world group and overall, and the status counts;
    then how many cells reach the target (and, in a full matrix, the worst cells)."""
    groups = list(stats["groups"])
    rows: list[Mapping[str, Any]] = stats["rows"]
    width = max(len("axis"), *(len(r["axis"].rsplit(".", 1)[-1]) for r in rows))
    vwidth = max(len("value"), *(len(_value(r["value"])) + 2 for r in rows))
    cols = [max(len(g), 5) + 2 for g in groups]
    head = "axis".ljust(width) + "value".rjust(vwidth + 2)
    head += "".join(g.rjust(c) for g, c in zip(groups, cols, strict=True))
    head += "all".rjust(7) + "goal".rjust(7) + "coll.".rjust(7) + "t/o".rjust(6)
    full = stats["mode"] == "full"
    target = stats["target"]
    lines = [
        f"success [%] per cell ({stats['mode']}; {_count(len(stats['worlds']), 'world')} x "
        f"{_count(len(stats['seeds']), 'seed')}"
        + (" each value, over every cell with it" if full else " a cell")
        + f"; * base value; ! under the {100 * target:.0f} % target)",
        head,
    ]
    last_axis = None
    for r in rows:
        name = r["axis"].rsplit(".", 1)[-1]
        label = (name if r["axis"] != last_axis else "").ljust(width)
        last_axis = r["axis"]
        value = _value(r["value"]) + (" *" if r["base"] else "  ")
        line = label + value.rjust(vwidth + 2)
        line += "".join(
            f"{100 * r['groups'][g]['success_rate']:.0f}".rjust(c)
            for g, c in zip(groups, cols, strict=True)
        )
        mark = " " if r["meets_target"] else "!"
        line += f"{100 * r['success_rate']:.0f}{mark}".rjust(7)
        st = r["statuses"]
        line += f"{st['goal']:7d}{st['collision']:7d}{st['timeout']:6d}"
        lines.append(line)
    cells = stats["cells"]
    lines.append(
        f"cells at {100 * target:.0f} % or more: {stats['cells_meeting_target']} of "
        f"{len(cells)}; cell x world: {stats['world_cells_meeting_target']} of "
        f"{stats['world_cells']}"
    )
    if full:
        worst = sorted(cells, key=lambda c: (c["success_rate"], c["point"]))[:5]
        lines.append("worst cells:")
        for c in worst:
            values = ", ".join(
                f"{k.rsplit('.', 1)[-1]}={_value(v)}" for k, v in c["values"].items()
            )
            lines.append(f"  {100 * c['success_rate']:3.0f} %  {values}")
    return "\n".join(lines)


def plot_matrix(stats: Mapping[str, Any], path: Path) -> Path:
    """A heat map: a row per axis value, a column per world and one for all of them; colour
    and number = the success rate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows: list[Mapping[str, Any]] = stats["rows"]
    worlds: list[str] = stats["worlds"]
    grid = np.array(
        [[100 * r["worlds"][w]["success_rate"] for w in worlds] + [100 * r["success_rate"]]
         for r in rows]
    )  # fmt: skip
    ncols = len(worlds) + 1
    fig, ax = plt.subplots(figsize=(2.8 + 0.55 * ncols, 1.6 + 0.34 * len(rows)))
    im = ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=100, aspect="auto")
    for i in range(len(rows)):
        for j in range(ncols):
            ax.text(j, i, f"{grid[i, j]:.0f}", ha="center", va="center", fontsize=7)
    labels = [
        f"{r['axis'].rsplit('.', 1)[-1]} = {_value(r['value'])}" + (" *" if r["base"] else "")
        for r in rows
    ]
    ax.set_yticks(range(len(rows)), labels, fontsize=8)
    ax.set_xticks(range(ncols), [*worlds, "all"], rotation=60, ha="right", fontsize=8)
    for i in range(1, len(rows)):
        if rows[i]["axis"] != rows[i - 1]["axis"]:
            ax.axhline(i - 0.5, color="black", lw=1.2)
    ax.axvline(len(worlds) - 0.5, color="black", lw=1.2)
    fig.colorbar(im, ax=ax, label="success [%]", fraction=0.03, pad=0.02)
    how = "each value over every cell with it" if stats["mode"] == "full" else "one axis at a time"
    ax.set_title(
        f"success [%], {how}; {_count(len(stats['seeds']), 'seed')} a world; * base value",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
