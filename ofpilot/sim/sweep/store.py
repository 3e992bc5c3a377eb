"""A sweep's results on disk: one Parquet part file per finished point, merged into one table.

``OUT/parts/point-NNNNN-DIGEST.parquet`` holds the flights of one point, written (atomically:
a temporary file renamed) as soon as the last of them lands, so that a sweep killed part-way
loses only the points in flight. A run reads every part first and flies only the flights no
part holds, matched by (config digest, world, seed): the same configuration, world and seed
fly the same flight. ``OUT/flights.parquet`` is the merged table, one row per flight of the
sweep as the file now reads, sorted by (point, condition, world, seed).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ofpilot import __version__
from ofpilot.sim.sweep.spec import Flight, Sweep
from ofpilot.sim.table import RunSummary

FlightKey = tuple[str, str, int]

_SCHEMA_BASE: tuple[tuple[str, pa.DataType], ...] = (
    ("point", pa.int64()),
    ("condition", pa.string()),
    ("world", pa.string()),
    ("seed", pa.int64()),
)
_SCHEMA_SCORES: tuple[tuple[str, pa.DataType], ...] = (
    ("status", pa.string()),
    ("success", pa.bool_()),
    ("min_distance_m", pa.float64()),
    ("time_to_goal_s", pa.float64()),
    ("flight_time_s", pa.float64()),
    ("jitter_per_min", pa.float64()),
    ("u_turns", pa.int64()),
    ("config_digest", pa.string()),
    ("point_digest", pa.string()),
)
"""The scores of a flight, as ``ofpilot sim table`` computes them: success (the goal reached
with no collision), minimum distance to any obstacle surface, time to the goal (null when it
was not reached), flight time, heading-rate jitter (commanded yaw-rate sign changes per
minute) and U-turns; then the digests of its configuration and point."""


def flight_row(sweep: Sweep, flight: Flight, result: RunSummary) -> dict[str, Any]:
    """One row of the table: who flew (point, condition, world, seed, the point's parameter
    values) and how it went."""
    goal = result.status == "goal"
    row: dict[str, Any] = {
        "point": flight.point,
        "condition": flight.condition,
        "world": flight.world,
        "seed": flight.seed,
    }
    row.update(dict(sweep.points[flight.point].values))
    row.update(
        status=result.status,
        success=goal,
        min_distance_m=result.min_distance_m,
        time_to_goal_s=result.flight_time_s if goal else None,
        flight_time_s=result.flight_time_s,
        jitter_per_min=result.yaw_rate_sign_changes_per_min,
        u_turns=result.u_turns,
        config_digest=flight.config_digest,
        point_digest=sweep.point_digests[flight.point],
    )
    return row


def summary_of_row(row: Mapping[str, Any]) -> RunSummary:
    """A row back as the table's per-flight record (its wall time is not kept: the table is
    the same whoever flew it)."""
    return RunSummary(
        world=row["world"],
        seed=int(row["seed"]),
        status=row["status"],
        min_distance_m=float(row["min_distance_m"]),
        flight_time_s=float(row["flight_time_s"]),
        u_turns=int(row["u_turns"]),
        yaw_rate_sign_changes_per_min=float(row["jitter_per_min"]),
        wall_time_s=0.0,
    )


def rows_table(rows: Sequence[Mapping[str, Any]], parameters: Sequence[str]) -> pa.Table:
    """Rows as an Arrow table with a fixed schema; a parameter column takes the type of its
    values (JSON text when they mix types)."""
    columns: dict[str, pa.Array] = {}
    for name, typ in _SCHEMA_BASE:
        columns[name] = pa.array([r[name] for r in rows], type=typ)
    for name in parameters:
        values = [r.get(name) for r in rows]
        try:
            columns[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            columns[name] = pa.array([json.dumps(v) for v in values], type=pa.string())
    for name, typ in _SCHEMA_SCORES:
        columns[name] = pa.array([r[name] for r in rows], type=typ)
    return pa.table(columns)


class ResultStore:
    """The part files under ``directory/parts`` and the merged ``flights.parquet``."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.parts = directory / "parts"

    @property
    def table_path(self) -> Path:
        return self.directory / "flights.parquet"

    def load(self) -> dict[FlightKey, RunSummary]:
        """Every flight some part file holds, by (config digest, world, seed)."""
        done: dict[FlightKey, RunSummary] = {}
        if not self.parts.is_dir():
            return done
        for path in sorted(self.parts.glob("*.parquet")):
            for row in pq.read_table(path).to_pylist():
                key = (row["config_digest"], row["world"], int(row["seed"]))
                done.setdefault(key, summary_of_row(row))
        return done

    def write_part(self, sweep: Sweep, point: int, results: Mapping[FlightKey, RunSummary]) -> Path:
        """The flights of ``point``, as one part file."""
        rows = [flight_row(sweep, f, results[f.key]) for f in sweep.flights_of(point)]
        path = self.parts / f"point-{point:05d}-{sweep.point_digests[point][:12]}.parquet"
        self.parts.mkdir(parents=True, exist_ok=True)
        _write_atomic(rows_table(rows, sweep.parameter_names), path, sweep=sweep)
        return path

    def write_table(self, sweep: Sweep, results: Mapping[FlightKey, RunSummary]) -> pa.Table:
        """The merged table of every flight of ``sweep``, sorted by (point, condition, world,
        seed) in the order the sweep file gives them."""
        table = merged_table(sweep, results)
        _write_atomic(table, self.table_path, sweep=sweep)
        return table


def merged_table(sweep: Sweep, results: Mapping[FlightKey, RunSummary]) -> pa.Table:
    """Every flight of ``sweep`` as one table; ``sweep.flights`` is already in table order."""
    rows = [flight_row(sweep, f, results[f.key]) for f in sweep.flights]
    return rows_table(rows, sweep.parameter_names)


def _write_atomic(table: pa.Table, path: Path, *, sweep: Sweep) -> None:
    meta = {
        b"ofpilot.version": __version__.encode(),
        b"ofpilot.sweep_file": sweep.path.read_text(encoding="utf-8").encode(),
    }
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(table.replace_schema_metadata(meta), tmp)
    os.replace(tmp, path)


def missing(sweep: Sweep, done: Iterable[FlightKey]) -> list[Flight]:
    """The flights of ``sweep`` no result is held for, one per key, in table order."""
    have = set(done)
    out: dict[FlightKey, Flight] = {}
    for f in sweep.flights:
        if f.key not in have:
            out.setdefault(f.key, f)
    return list(out.values())
