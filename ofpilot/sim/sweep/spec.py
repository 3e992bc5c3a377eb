"""A sweep file: which settings to vary, how to pick their values, and the protocol each point
is flown on.

A sweep file is TOML::

    [sweep]
    method = "sobol"          # "grid" (default), "random", "sobol" or "lhs" (Latin hypercube)
    samples = 16              # points drawn by random / sobol / lhs
    seed = 0                  # the sampler's seed
    baseline = true           # point 0 is the base configuration itself
    preset = "kinematic-tuned"  # optional: start from a preset ...
    config = "my-sim.toml"      # ... and/or a sim config file (relative to the sweep file)

    [base]                    # settings every point gets, by dotted path
    "sim.time_limit_s" = 60

    [protocol]                # what each point is flown on: worlds x seeds x conditions
    worlds = ["l-shape", "t-junction"]
    seeds = 10                # seeds seed0 .. seed0 + 9, or a list of seeds
    seed0 = 0

    [protocol.conditions]     # optional; default one condition, "nominal", with no change
    nominal = {}
    "gyro noise" = { "sim.gyro_noise_sd_rad_s" = 0.03 }

    [parameters]              # what varies, by dotted path
    "guidance.k_p_rl" = [1.0, 2.0, 3.0]                      # these values (grid) / choices
    "guidance.eta_eta0_1_s" = { low = 0.25, high = 0.45 }    # a range (grid: add steps = N)
    "guidance.k_p_eta" = { low = 0.5, high = 3.0, log = true }
    "flow.iterations" = { low = 20, high = 80, integer = true }

Every point is a pure function of the file: a grid is the product of the value lists in the
order the parameters are written; random, Sobol and Latin-hypercube points come from
``scipy.stats.qmc`` / numpy seeded with ``sweep.seed``, scaled onto the ranges (a value list is
a set of choices, taken uniformly), rounded to 6 significant digits.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ofpilot.config import format_validation_error, read_toml
from ofpilot.errors import ConfigError
from ofpilot.sim.config import SimConfig, load_sim_config, nest_dotted

Method = Literal["grid", "random", "sobol", "lhs"]
_RANGE_KEYS = frozenset({"low", "high", "steps", "log", "integer"})


class RangeSpec(BaseModel):
    """A parameter's range: ``low`` .. ``high`` (inclusive), linear or logarithmic."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    low: float
    high: float
    steps: int | None = Field(None, ge=2, description="Grid points over the range (grid only).")
    log: bool = Field(False, description="Spread the values logarithmically (low > 0).")
    integer: bool = Field(False, description="Round the values to integers.")

    @model_validator(mode="after")
    def _ordered(self) -> RangeSpec:
        if not self.high > self.low:
            raise ValueError(f"high ({self.high}) must be above low ({self.low})")
        if self.log and self.low <= 0:
            raise ValueError(f"log = true needs low > 0 (got {self.low})")
        return self

    def at(self, u: float) -> float | int:
        """The value at the fraction ``u`` (0..1) of the range."""
        if self.log:
            v = math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        else:
            v = self.low + u * (self.high - self.low)
        return round(v) if self.integer else _round(v)

    def grid(self) -> list[float | int]:
        assert self.steps is not None
        values = [self.at(float(u)) for u in np.linspace(0.0, 1.0, self.steps)]
        return list(dict.fromkeys(values))  # integer rounding can repeat a value


class SweepSettings(BaseModel):
    """The ``[sweep]`` table."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    method: Method = "grid"
    samples: int | None = Field(None, ge=1, description="Points drawn (random, sobol, lhs).")
    seed: int = Field(0, ge=0, description="The sampler's seed.")
    baseline: bool = Field(False, description="Point 0 is the base configuration itself.")
    preset: str | None = None
    config: str | None = None


def _nominal_only() -> dict[str, dict[str, Any]]:
    return {"nominal": {}}


class Protocol(BaseModel):
    """The ``[protocol]`` table: what every point is flown on."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    worlds: list[str] = Field(min_length=1)
    seeds: int | list[int] = 10
    seed0: int = Field(0, ge=0)
    conditions: dict[str, dict[str, Any]] = Field(default_factory=_nominal_only)

    @model_validator(mode="after")
    def _some_seeds(self) -> Protocol:
        if isinstance(self.seeds, int) and self.seeds < 1:
            raise ValueError(f"seeds must be at least 1 (got {self.seeds})")
        if isinstance(self.seeds, list) and not self.seeds:
            raise ValueError("seeds: an empty list flies nothing")
        if isinstance(self.seeds, list) and min(self.seeds) < 0:
            raise ValueError(f"seeds: a seed is a non-negative integer (got {min(self.seeds)})")
        if not self.conditions:
            raise ValueError("conditions: an empty table flies nothing (leave it out instead)")
        return self

    def seed_list(self) -> list[int]:
        if isinstance(self.seeds, int):
            return list(range(self.seed0, self.seed0 + self.seeds))
        return list(dict.fromkeys(self.seeds))


class SweepFile(BaseModel):
    """A whole sweep file, parameters flattened to dotted paths."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sweep: SweepSettings = Field(default_factory=SweepSettings)
    base: dict[str, Any] = Field(default_factory=dict)
    protocol: Protocol
    parameters: dict[str, list[Any] | RangeSpec] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _sampling_fits(self) -> SweepFile:
        for name, spec in self.parameters.items():
            if isinstance(spec, list) and not spec:
                raise ValueError(f"parameters.{name}: an empty list of values")
        if self.sweep.method == "grid":
            for name, spec in self.parameters.items():
                if isinstance(spec, RangeSpec) and spec.steps is None:
                    raise ValueError(
                        f"parameters.{name}: a grid needs steps = N in a range (or a list)"
                    )
            if self.sweep.samples is not None:
                raise ValueError("sweep.samples: a grid has no samples (method = 'random'?)")
        else:
            if self.sweep.samples is None:
                raise ValueError(f"sweep.samples: method {self.sweep.method!r} needs samples = N")
            if not self.parameters:
                raise ValueError(f"parameters: method {self.sweep.method!r} has nothing to draw")
            n = self.sweep.samples
            if self.sweep.method == "sobol" and n & (n - 1):
                raise ValueError(
                    f"sweep.samples: Sobol points are balanced only in powers of two (got {n}; "
                    f"use {1 << (n.bit_length() - 1)} or {1 << n.bit_length()}, or method 'lhs')"
                )
        return self


@dataclass(frozen=True, slots=True)
class Point:
    """One set of parameter values, in the order the file names the parameters."""

    index: int
    values: tuple[tuple[str, Any], ...]

    def overrides(self) -> dict[str, Any]:
        return nest_dotted(dict(self.values))


@dataclass(frozen=True, slots=True)
class Flight:
    """One flight of a sweep: a point under a condition, in a world, with a seed."""

    point: int
    condition: str
    world: str
    seed: int
    config_digest: str

    @property
    def key(self) -> tuple[str, str, int]:
        """What identifies a flight's result: the same config, world and seed fly the same."""
        return (self.config_digest, self.world, self.seed)


@dataclass(frozen=True)
class Sweep:
    """A sweep file resolved: its points, their configurations and the flights."""

    path: Path
    spec: SweepFile
    base: SimConfig
    points: tuple[Point, ...]
    point_configs: tuple[SimConfig, ...]
    point_digests: tuple[str, ...]
    flights: tuple[Flight, ...]
    configs: Mapping[str, SimConfig]
    """config digest -> the configuration flown."""

    @property
    def parameter_names(self) -> list[str]:
        return list(self.spec.parameters)

    def flights_of(self, point: int) -> list[Flight]:
        return self._by_point.get(point, [])

    @cached_property
    def _by_point(self) -> dict[int, list[Flight]]:
        out: dict[int, list[Flight]] = {}
        for f in self.flights:
            out.setdefault(f.point, []).append(f)
        return out


def config_digest(config: SimConfig) -> str:
    """SHA-256 of the canonical resolved configuration (JSON, keys sorted, no spaces)."""
    canonical = json.dumps(config.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


def _round(v: float) -> float:
    return float(f"{v:.6g}")


def _flatten_parameters(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``[parameters]`` with nested tables (``[parameters.guidance]``) as dotted paths; a
    value list or a range table (``low``, ``high``, ...) ends a path."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping) and not (set(value) & _RANGE_KEYS):
            out.update(_flatten_parameters(value, prefix=f"{path}."))
        else:
            out[path] = value
    return out


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Settings written as nested tables or dotted keys, all as dotted paths."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        if isinstance(value, Mapping):
            out.update(_flatten(value, prefix=f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def expand_points(spec: SweepFile) -> list[Point]:
    """Every point of the sweep, in order (point 0 the baseline when ``sweep.baseline``)."""
    names = list(spec.parameters)
    specs = list(spec.parameters.values())
    rows: list[tuple[Any, ...]]
    if spec.sweep.method == "grid":
        axes = [s.grid() if isinstance(s, RangeSpec) else list(s) for s in specs]
        rows = list(itertools.product(*axes)) if names else []
    else:
        n = spec.sweep.samples
        assert n is not None
        unit = _unit_samples(spec.sweep.method, n=n, d=len(names), seed=spec.sweep.seed)
        rows = [
            tuple(_from_unit(s, float(u)) for s, u in zip(specs, row, strict=True)) for row in unit
        ]
    points = [Point(0, ())] if spec.sweep.baseline else []
    for row in rows:
        points.append(Point(len(points), tuple(zip(names, row, strict=True))))
    return points or [Point(0, ())]


def _unit_samples(method: Method, *, n: int, d: int, seed: int) -> np.ndarray:
    """(n, d) points in the unit cube."""
    from scipy.stats import qmc

    if method == "random":
        return np.random.default_rng(seed).random((n, d))
    if method == "sobol":
        return qmc.Sobol(d, scramble=True, rng=seed).random_base2(int(math.log2(n)))
    return qmc.LatinHypercube(d, rng=seed).random(n)


def _from_unit(spec: list[Any] | RangeSpec, u: float) -> Any:
    if isinstance(spec, RangeSpec):
        return spec.at(u)
    return spec[min(int(u * len(spec)), len(spec) - 1)]


def read_sweep_file(path: Path | str) -> SweepFile:
    """Read and check a sweep file's shape; ``ConfigError`` names the file and every bad key."""
    p = Path(path)
    return parse_sweep(read_toml(p), origin=str(p))


def parse_sweep(data: dict[str, Any], *, origin: str) -> SweepFile:
    """A sweep file's tables (as ``tomllib`` reads them) checked for shape; ``ConfigError``
    lines start with ``origin``."""
    data = dict(data)
    if isinstance(data.get("parameters"), Mapping):
        data["parameters"] = _flatten_parameters(data["parameters"])
    if isinstance(data.get("base"), Mapping):
        data["base"] = _flatten(data["base"])
    protocol = data.get("protocol")
    if isinstance(protocol, Mapping):
        protocol = data["protocol"] = dict(protocol)
        if isinstance(protocol.get("conditions"), Mapping):
            protocol["conditions"] = {
                name: _flatten(c) if isinstance(c, Mapping) else c
                for name, c in protocol["conditions"].items()
            }
    try:
        return SweepFile.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, origin=origin)) from None


def load_sweep(path: Path | str) -> Sweep:
    """A sweep file resolved and validated before anything flies: every parameter, base
    setting and condition must name a setting of the simulator configuration and every point's
    configuration must be valid, and every world must load. ``ConfigError`` otherwise, its
    lines naming the file, the table and the field."""
    p = Path(path)
    return resolve_sweep(read_sweep_file(p), path=p)


def resolve_sweep(spec: SweepFile, *, path: Path, points: Sequence[Point] | None = None) -> Sweep:
    """A sweep file already read (``path`` is where it lives: a relative ``sweep.config`` is
    found from there and error lines start with it) resolved as ``load_sweep`` resolves it;
    ``points`` flies those points instead of the file's (``expand_points``), each a set of
    settings by dotted path, point ``i`` at index ``i``."""
    from ofpilot.sim.world import WorldError, load_world

    p = path
    base = base_config(spec, path=p)

    # Each parameter and condition on its own first, so that a misspelt name is one line.
    problems: list[str] = []
    for name, values in spec.parameters.items():
        first = values.low if isinstance(values, RangeSpec) else values[0]
        problems += _problems(base, {name: first}, origin=f"{p} [parameters]")
    for cname, settings in spec.protocol.conditions.items():
        problems += _problems(base, settings, origin=f"{p} [protocol.conditions.{cname}]")
    if problems:
        raise ConfigError("\n".join(dict.fromkeys(problems)))

    for w in spec.protocol.worlds:
        try:
            load_world(w)
        except WorldError as e:
            raise ConfigError(f"{p} [protocol] worlds: {e}") from None

    points = list(expand_points(spec) if points is None else points)
    if [pt.index for pt in points] != list(range(len(points))):
        raise ValueError("points: point i must have index i")
    point_configs: list[SimConfig] = []
    configs: dict[str, SimConfig] = {}
    flights: list[Flight] = []
    conditions = {
        c: nest_dotted(s, origin=f"{p} [protocol.conditions.{c}]")
        for c, s in spec.protocol.conditions.items()
    }
    seeds = spec.protocol.seed_list()
    for pt in points:
        cfg = base.with_overrides(pt.overrides(), origin=f"{p} point {pt.index}")
        point_configs.append(cfg)
        for cname, cond in conditions.items():
            flown = cfg.with_overrides(cond, origin=f"{p} point {pt.index}, condition {cname!r}")
            digest = config_digest(flown)
            configs.setdefault(digest, flown)
            for w in spec.protocol.worlds:
                for seed in seeds:
                    flights.append(Flight(pt.index, cname, w, seed, digest))
    return Sweep(
        path=p,
        spec=spec,
        base=base,
        points=tuple(points),
        point_configs=tuple(point_configs),
        point_digests=tuple(config_digest(c) for c in point_configs),
        flights=tuple(flights),
        configs=configs,
    )


def base_config(spec: SweepFile, *, path: Path) -> SimConfig:
    """The configuration every point of ``spec`` starts from: the shipped defaults, then
    ``sweep.preset`` and ``sweep.config`` (relative to ``path``'s directory), then ``[base]``."""
    config_file = None
    if spec.sweep.config is not None:
        config_file = Path(spec.sweep.config)
        if not config_file.is_absolute():
            config_file = path.parent / config_file
    base = load_sim_config(preset=spec.sweep.preset, path=config_file)
    origin = f"{path} [base]"
    return base.with_overrides(nest_dotted(spec.base, origin=origin), origin=origin)


def _problems(base: SimConfig, settings: Mapping[str, Any], *, origin: str) -> list[str]:
    try:
        base.with_overrides(nest_dotted(settings, origin=origin), origin=origin)
    except ConfigError as e:
        return str(e).splitlines()
    return []
