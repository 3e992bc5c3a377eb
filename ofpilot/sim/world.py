"""Simulated worlds as data files: textured boxes, ramps and floor/ceiling planes.

A world is a TOML file validated with pydantic on load; a bad file raises ``WorldError`` naming
the offending field (``boxes.3.size_m: ...``). Coordinates in the file are local north / east /
**up** in metres (people describe rooms by height above the floor); internally, and everywhere a
world meets the vehicle, positions are NED (down = -up).

Primitives:

* ``[[boxes]]``: a box given by ``center_m`` + ``size_m`` (north, east, up) or by ``min_m`` /
  ``max_m`` corners, optionally rotated by ``yaw_deg`` (about up, clockwise from north seen from
  above, as NED yaw), ``pitch_deg`` (nose-up positive) and ``roll_deg``;
* ``[[ramps]]``: a sloped slab whose top surface rises from ``start_up_m`` at ``start_m`` to
  ``end_up_m`` at ``end_m`` (both (north, east) points), ``width_m`` wide; it is stored as a
  pitched and yawed box, so rendering and distance treat every solid the same way;
* ``[[planes]]``: an infinite ``floor`` or ``ceiling`` at ``up_m``.

Every solid names a texture from ``[textures.NAME]`` (procedural, seeded: ``brick``, ``noise``,
``checker``, with a ``scale_m``). ``[start]`` gives the start pose and its Gaussian spread in the
start frame (x along the start yaw, y to its right, z up); ``[[waypoints]]`` the goal(s);
``time_limit_s`` and ``collision_radius_m`` complete the run; ``[paper]`` optionally holds the
paper's Table 1 values for this map.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from numba import njit
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from ofpilot.errors import OfpilotError
from ofpilot.flow.attitude import rotation_ned_from_body
from ofpilot.messages import Waypoint

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]


class WorldError(OfpilotError, ValueError):
    """A world file is missing, not TOML, or fails validation; the message names the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class TextureSpec(_Strict):
    """A procedural texture. ``scale_m`` is the brick length, the noise feature size or the
    checker square, metres."""

    kind: Literal["brick", "noise", "checker"] = Field(
        description="Pattern: brick (bricks and mortar), noise (band-limited random), checker."
    )
    scale_m: float = Field(
        0.4,
        gt=0.005,
        le=20.0,
        description="Brick length, noise feature size or checker square, m.",
    )
    seed: int = Field(0, ge=0, description="Seed of the pattern: same seed, same texture.")
    contrast: float = Field(
        1.0,
        gt=0,
        le=2.0,
        description="Contrast multiplier (1 = nominal; 0.05 reads as a blank wall).",
    )
    brightness: float = Field(0.5, ge=0.05, le=0.95, description="Mean intensity, 0..1.")


class BoxSpec(_Strict):
    """A solid box: ``center_m`` + ``size_m`` or ``min_m`` + ``max_m``, optionally rotated."""

    name: str = Field("", description="Label for plots and error messages.")
    center_m: Vec3 | None = Field(None, description="Centre (north, east, up), m.")
    size_m: Vec3 | None = Field(
        None, description="Size along (north, east, up) before rotation, m."
    )
    min_m: Vec3 | None = Field(None, description="Corner with the smallest (north, east, up), m.")
    max_m: Vec3 | None = Field(None, description="Corner with the largest (north, east, up), m.")
    yaw_deg: float = Field(
        0.0, description="Rotation about up, clockwise from north seen from above, deg."
    )
    pitch_deg: float = Field(0.0, description="Rotation about the box's east axis, nose-up, deg.")
    roll_deg: float = Field(0.0, description="Rotation about the box's north axis, deg.")
    texture: str = Field(description="Name of a [textures.NAME] table.")
    collide: bool = Field(True, description="Counts for collision and minimum distance.")

    @model_validator(mode="after")
    def _one_geometry(self) -> BoxSpec:
        by_centre = self.center_m is not None and self.size_m is not None
        by_corners = self.min_m is not None and self.max_m is not None
        if by_centre == by_corners:
            raise ValueError("give either center_m + size_m or min_m + max_m")
        if self.size_m is not None and min(self.size_m) <= 0:
            raise ValueError(f"size_m must be positive, got {self.size_m}")
        if (
            self.min_m is not None
            and self.max_m is not None
            and any(lo >= hi for lo, hi in zip(self.min_m, self.max_m, strict=True))
        ):
            raise ValueError(f"min_m {self.min_m} must be below max_m {self.max_m}")
        return self

    def centre_size(self) -> tuple[list[float], list[float]]:
        if self.center_m is not None and self.size_m is not None:
            return list(self.center_m), list(self.size_m)
        assert self.min_m is not None
        assert self.max_m is not None
        c = [(a + b) / 2 for a, b in zip(self.min_m, self.max_m, strict=True)]
        s = [b - a for a, b in zip(self.min_m, self.max_m, strict=True)]
        return c, s


class RampSpec(_Strict):
    """A sloped slab whose top surface rises from ``start_up_m`` to ``end_up_m``."""

    name: str = Field("", description="Label for plots and error messages.")
    start_m: Vec2 = Field(description="(north, east) where the slope starts, m.")
    end_m: Vec2 = Field(description="(north, east) where the slope ends, m.")
    start_up_m: float = Field(0.0, description="Height of the top surface at start_m, m.")
    end_up_m: float = Field(description="Height of the top surface at end_m, m.")
    width_m: float = Field(gt=0, description="Width across the slope, m.")
    thickness_m: float = Field(0.3, gt=0, description="Slab thickness under the surface, m.")
    texture: str = Field(description="Name of a [textures.NAME] table.")
    collide: bool = Field(True, description="Counts for collision and minimum distance.")

    @model_validator(mode="after")
    def _has_length(self) -> RampSpec:
        if math.hypot(self.end_m[0] - self.start_m[0], self.end_m[1] - self.start_m[1]) < 1e-3:
            raise ValueError("start_m and end_m must differ")
        return self


class PlaneSpec(_Strict):
    """An infinite horizontal floor (solid below) or ceiling (solid above)."""

    name: str = Field("", description="Label for plots and error messages.")
    kind: Literal["floor", "ceiling"] = Field(
        description="floor (solid below up_m) or ceiling (solid above up_m)."
    )
    up_m: float = Field(description="Height of the plane, m.")
    texture: str = Field(description="Name of a [textures.NAME] table.")
    collide: bool = Field(True, description="Counts for collision and minimum distance.")


class StartSpec(_Strict):
    """Start pose (mean) and its Gaussian spread in the start frame (x forward, y right, z up)."""

    north_m: float = Field(0.0, description="Mean start position north, m.")
    east_m: float = Field(0.0, description="Mean start position east, m.")
    up_m: float = Field(1.5, gt=0, description="Mean start height, m.")
    yaw_deg: float = Field(0.0, description="Start heading, clockwise from north, deg.")
    sd_x_m: float = Field(0.0, ge=0, description="Spread along the start heading (SD), m.")
    sd_y_m: float = Field(0.0, ge=0, description="Spread to the right of it (SD), m.")
    sd_z_m: float = Field(0.0, ge=0, description="Spread in height (SD), m.")
    sd_yaw_deg: float = Field(0.0, ge=0, description="Spread of the heading (SD), deg.")


class WaypointSpec(_Strict):
    """A goal; the flight succeeds on reaching the last one."""

    north_m: float = Field(description="Goal north, m.")
    east_m: float = Field(description="Goal east, m.")
    up_m: float = Field(gt=0, description="Goal height, m.")
    acceptance_radius_m: float = Field(
        0.75, gt=0, description="Reached within this distance (3-D), m."
    )


class PaperSpec(_Strict):
    """The paper's Table 1 values for this map (reference only)."""

    success_rate: float = Field(ge=0, le=1, description="The paper's success rate, 0..1.")
    min_distance_mean_m: float = Field(ge=0, description="The paper's mean minimum distance, m.")
    min_distance_sd_m: float = Field(ge=0, description="Its standard deviation, m.")


class WorldSpec(_Strict):
    """A whole world file."""

    name: str = Field(
        description='The world\'s name, shown by "sim worlds", in tables and in logs '
        '(one line, e.g. name = "my-room").'
    )
    description: str = Field("", description="One line on what the world tests.")
    time_limit_s: float = Field(60.0, gt=0, description="A flight times out after this, s.")
    collision_radius_m: float = Field(
        0.499,
        gt=0,
        description="A collision when the vehicle centre comes this close to a surface, m.",
    )
    textures: dict[str, TextureSpec] = Field(
        min_length=1, description="The textures, one [textures.NAME] table each."
    )
    boxes: list[BoxSpec] = Field(default_factory=list, description="Solid boxes ([[boxes]]).")
    ramps: list[RampSpec] = Field(default_factory=list, description="Ramps ([[ramps]]).")
    planes: list[PlaneSpec] = Field(
        default_factory=list, description="Floors and ceilings ([[planes]])."
    )
    start: StartSpec = Field(
        default_factory=StartSpec, description="Start pose and its spread ([start])."
    )
    waypoints: list[WaypointSpec] = Field(
        min_length=1, description="The goal(s), in order ([[waypoints]], at least one)."
    )
    paper: PaperSpec | None = Field(None, description="The paper's Table 1 row ([paper]).")

    @field_validator("name")
    @classmethod
    def _one_line_name(cls, v: str) -> str:
        if not v or v != v.strip() or any(c in v for c in "\n\r\t") or len(v) > 40:
            raise ValueError(
                "a world name is one line of 1-40 characters, no leading or trailing space "
                '(e.g. name = "my-room")'
            )
        return v

    @model_validator(mode="after")
    def _textures_exist(self) -> WorldSpec:
        groups: tuple[tuple[str, Sequence[BoxSpec | RampSpec | PlaneSpec]], ...] = (
            ("boxes", self.boxes),
            ("ramps", self.ramps),
            ("planes", self.planes),
        )
        for group, items in groups:
            for i, it in enumerate(items):
                if it.texture not in self.textures:
                    raise _FieldProblem(
                        (group, i, "texture"),
                        f"unknown texture {it.texture!r}: define it as [textures.{it.texture}] "
                        f"(defined: {', '.join(sorted(self.textures))})",
                    )
        if not (self.boxes or self.ramps or self.planes):
            raise ValueError("a world needs at least one [[boxes]], [[ramps]] or [[planes]] entry")
        return self


class _FieldProblem(ValueError):
    """A whole-file check that belongs to one field: ``loc`` names it in the error message."""

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(message)
        self.loc = loc


_SECTION_MODELS: dict[str, tuple[type[BaseModel], bool]] = {
    # top-level key -> (model of its entries, whether an index / table name comes first)
    "textures": (TextureSpec, True),
    "boxes": (BoxSpec, True),
    "ramps": (RampSpec, True),
    "planes": (PlaneSpec, True),
    "waypoints": (WaypointSpec, True),
    "start": (StartSpec, False),
    "paper": (PaperSpec, False),
}


def _model_owning(loc: tuple[str | int, ...]) -> type[BaseModel]:
    """The model whose key is ``loc[-1]`` (``("boxes", 3, "texture")`` -> ``BoxSpec``)."""
    if len(loc) >= 2 and isinstance(loc[0], str) and loc[0] in _SECTION_MODELS:
        model, keyed = _SECTION_MODELS[loc[0]]
        if len(loc) == (3 if keyed else 2):
            return model
    return WorldSpec


def _table_name(loc: tuple[str | int, ...]) -> str:
    if len(loc) <= 1:
        return "the top level"
    if loc[0] == "textures":
        return f"[textures.{loc[1]}]"
    if isinstance(loc[1], int):
        return f"[[{loc[0]}]]"
    return f"[{loc[0]}]"


def format_world_errors(err: ValidationError, *, origin: str) -> str:
    """One line per problem, each naming its key: what is missing (and what it means), which
    key is unknown (and which the table takes), or what is wrong with a value."""
    lines = []
    for e in err.errors():
        loc: tuple[str | int, ...] = tuple(e["loc"])
        problem = (e.get("ctx") or {}).get("error")
        if isinstance(problem, _FieldProblem):
            loc, text = problem.loc, str(problem)
        elif e["type"] == "missing" and loc:
            info = _model_owning(loc).model_fields.get(str(loc[-1]))
            what = f": {info.description}" if info is not None and info.description else ""
            text = f"required key missing{what}"
        elif e["type"] == "extra_forbidden" and loc:
            keys = ", ".join(_model_owning(loc).model_fields)
            text = f"unknown key; {_table_name(loc)} takes {keys}"
        else:
            got = repr(e.get("input"))
            if len(got) > 60:
                got = got[:57] + "..."
            text = f"{e['msg'].removeprefix('Value error, ')} (got {got})"
        where = ".".join(str(p) for p in loc) or "(file)"
        lines.append(f"{origin}: {where}: {text}")
    return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class Solid:
    """An oriented box in NED: ``centre_ned`` (3,), ``rotation`` (3, 3) world-from-local,
    ``half_m`` (3,) half extents along local (forward, right, down) axes."""

    name: str
    centre_ned: np.ndarray
    rotation: np.ndarray
    half_m: np.ndarray
    texture: str
    collide: bool

    def corners_ned(self) -> np.ndarray:
        """The 8 corners, (8, 3) NED metres."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return np.asarray(self.centre_ned + (signs * self.half_m) @ self.rotation.T)


@dataclass(frozen=True, slots=True)
class Plane:
    """A horizontal plane at ``down_m`` (NED); ``kind`` says which side is solid."""

    name: str
    kind: Literal["floor", "ceiling"]
    down_m: float
    texture: str
    collide: bool


@dataclass(frozen=True, slots=True)
class StartPose:
    north_m: float
    east_m: float
    down_m: float
    yaw_rad: float


def _hull(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Convex hull, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(set(points))
    if len(pts) <= 2:
        return pts

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 1e-12:
            lower.pop()
        lower.append(p)
    upper: list[tuple[float, float]] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 1e-12:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


class World:
    """A validated world: solids and planes in NED, textures, start distribution, waypoints.

    Build with ``parse_world_toml`` or ``load_world``; ``source_text`` keeps the file text so a
    log can carry the world it was flown in.
    """

    def __init__(self, spec: WorldSpec, *, source_text: str = "") -> None:
        self.spec = spec
        self.source_text = source_text
        solids: list[Solid] = []
        for b in spec.boxes:
            c, s = b.centre_size()
            solids.append(
                Solid(
                    b.name,
                    np.array([c[0], c[1], -c[2]]),
                    # File pitch is nose-up positive; NED pitch about the east axis is too.
                    rotation_ned_from_body(
                        roll_rad=math.radians(b.roll_deg),
                        pitch_rad=math.radians(b.pitch_deg),
                        yaw_rad=math.radians(b.yaw_deg),
                    ),
                    np.array(s) / 2.0,
                    b.texture,
                    b.collide,
                )
            )
        for r in spec.ramps:
            dn, de = r.end_m[0] - r.start_m[0], r.end_m[1] - r.start_m[1]
            run = math.hypot(dn, de)
            rise = r.end_up_m - r.start_up_m
            slope_len = math.hypot(run, rise)
            pitch = math.atan2(rise, run)
            yaw = math.atan2(de, dn)
            rot = rotation_ned_from_body(roll_rad=0.0, pitch_rad=pitch, yaw_rad=yaw)
            # Top-surface midpoint, then half a thickness down along the slab's local "down".
            top_mid = np.array(
                [
                    (r.start_m[0] + r.end_m[0]) / 2,
                    (r.start_m[1] + r.end_m[1]) / 2,
                    -(r.start_up_m + r.end_up_m) / 2,
                ]
            )
            centre = top_mid + rot @ np.array([0.0, 0.0, r.thickness_m / 2])
            solids.append(
                Solid(
                    r.name,
                    centre,
                    rot,
                    np.array([slope_len / 2, r.width_m / 2, r.thickness_m / 2]),
                    r.texture,
                    r.collide,
                )
            )
        self.solids: tuple[Solid, ...] = tuple(solids)
        self.planes: tuple[Plane, ...] = tuple(
            Plane(p.name, p.kind, -p.up_m, p.texture, p.collide) for p in spec.planes
        )
        self.waypoints: tuple[Waypoint, ...] = tuple(
            Waypoint(w.north_m, w.east_m, -w.up_m, w.acceptance_radius_m) for w in spec.waypoints
        )
        # Arrays for the vectorised distance query (collide=True only).
        cs = [s for s in self.solids if s.collide]
        self._centres = np.array([s.centre_ned for s in cs]).reshape(-1, 3)
        self._rots = np.array([s.rotation for s in cs]).reshape(-1, 3, 3)
        self._halves = np.array([s.half_m for s in cs]).reshape(-1, 3)
        self._floors = np.array([p.down_m for p in self.planes if p.collide and p.kind == "floor"])
        self._ceilings = np.array(
            [p.down_m for p in self.planes if p.collide and p.kind == "ceiling"]
        )
        # float64 copies for the kernel (an empty list makes a float64 array too, but say so).
        self._floors_down_m = np.asarray(self._floors, dtype=np.float64)
        self._ceilings_down_m = np.asarray(self._ceilings, dtype=np.float64)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def time_limit_s(self) -> float:
        return self.spec.time_limit_s

    @property
    def collision_radius_m(self) -> float:
        return self.spec.collision_radius_m

    def distance_m(self, north_m: float, east_m: float, down_m: float) -> float:
        """Distance from a point (NED, m) to the nearest colliding surface, m.

        Negative inside a solid (minus the depth). Exact for every primitive: each solid is an
        oriented box (distance in its local frame), each plane a half-space. A compiled kernel
        (the loop asks once per physics step); the same figure as ``distance_reference_m`` to
        the bit.
        """
        if not (math.isfinite(north_m) and math.isfinite(east_m) and math.isfinite(down_m)):
            return self.distance_reference_m(north_m, east_m, down_m)  # NaN / inf as NumPy has it
        return _distance_to_surfaces_m(
            north_m,
            east_m,
            down_m,
            self._centres,
            self._rots,
            self._halves,
            self._floors_down_m,
            self._ceilings_down_m,
        )

    def distance_reference_m(self, north_m: float, east_m: float, down_m: float) -> float:
        """``distance_m`` by whole-array NumPy passes (the reference the kernel is tested
        against)."""
        p = np.array([north_m, east_m, down_m])
        best = math.inf
        if len(self._centres):
            local = np.abs(np.einsum("bji,bj->bi", self._rots, p - self._centres)) - self._halves
            outside = np.linalg.norm(np.maximum(local, 0.0), axis=1)
            inside = np.minimum(local.max(axis=1), 0.0)
            best = float((outside + inside).min())
        if len(self._floors):
            # A floor at down_f is solid below it (down > down_f): distance = down_f - down.
            best = min(best, float((self._floors - down_m).min()))
        if len(self._ceilings):
            best = min(best, float((down_m - self._ceilings).min()))
        return best

    def distances_m(self, points_ned: np.ndarray) -> np.ndarray:
        """``distance_m`` of many points at once: (N, 3) NED metres in, (N,) metres out."""
        p = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3)
        best = np.full(len(p), math.inf)
        for centre, rot, half in zip(self._centres, self._rots, self._halves, strict=True):
            local = np.abs((p - centre) @ rot) - half
            outside = np.linalg.norm(np.maximum(local, 0.0), axis=1)
            inside = np.minimum(local.max(axis=1), 0.0)
            best = np.minimum(best, outside + inside)
        for down_f in self._floors:
            best = np.minimum(best, down_f - p[:, 2])
        for down_c in self._ceilings:
            best = np.minimum(best, p[:, 2] - down_c)
        return best

    def sample_start(self, rng: np.random.Generator) -> StartPose:
        """Draw a start pose: x, y (start frame) and z (up) Gaussian around the mean."""
        s = self.spec.start
        yaw = math.radians(s.yaw_deg)
        dx = rng.normal(0.0, s.sd_x_m) if s.sd_x_m > 0 else 0.0
        dy = rng.normal(0.0, s.sd_y_m) if s.sd_y_m > 0 else 0.0
        dz = rng.normal(0.0, s.sd_z_m) if s.sd_z_m > 0 else 0.0
        dyaw = rng.normal(0.0, math.radians(s.sd_yaw_deg)) if s.sd_yaw_deg > 0 else 0.0
        north = s.north_m + dx * math.cos(yaw) - dy * math.sin(yaw)
        east = s.east_m + dx * math.sin(yaw) + dy * math.cos(yaw)
        return StartPose(north, east, -(s.up_m + dz), yaw + dyaw)

    def mean_start(self) -> StartPose:
        s = self.spec.start
        return StartPose(s.north_m, s.east_m, -s.up_m, math.radians(s.yaw_deg))

    def top_view_polygons(self) -> list[list[tuple[float, float]]]:
        """Each solid seen from above: convex outline as (north_m, east_m) vertices."""
        out = []
        for s in self.solids:
            c = s.corners_ned()
            out.append(_hull([(float(n), float(e)) for n, e, _ in c]))
        return out

    def bounds_ned(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of all solids, ((3,), (3,)) NED metres."""
        if not self.solids:
            return np.full(3, -10.0), np.full(3, 10.0)
        allc = np.concatenate([s.corners_ned() for s in self.solids])
        return allc.min(axis=0), allc.max(axis=0)


def world_problems(world: World, *, resolution_m: float = 0.2) -> list[str]:
    """What makes a world unfit to fly, as sentences (empty: none found).

    Free space is every point farther than the collision radius from every surface, sampled on
    a ``resolution_m`` grid over the solids' bounds (plus 1 m). The checks: the mean start pose
    and the start spread's 2-SD extremes (along and across the start heading, and in height)
    lie in free space; every waypoint has free space within its acceptance radius; and the free
    space connects the mean start to it. A passage narrower than about two grid steps of free
    space can be missed.
    """
    r = world.collision_radius_m
    problems: list[str] = []
    s = world.spec.start
    start = world.mean_start()
    yaw = start.yaw_rad
    origin = np.array([start.north_m, start.east_m, start.down_m])
    named = [("start mean pose", origin)]
    for sd, axis, label in (
        (s.sd_x_m, np.array([math.cos(yaw), math.sin(yaw), 0.0]), "x"),
        (s.sd_y_m, np.array([-math.sin(yaw), math.cos(yaw), 0.0]), "y"),
        (s.sd_z_m, np.array([0.0, 0.0, -1.0]), "z"),
    ):
        if sd > 0:
            named.append((f"start +2 SD in {label}", origin + 2 * sd * axis))
            named.append((f"start -2 SD in {label}", origin - 2 * sd * axis))
    for label, p in named:
        d = world.distance_m(*p)
        if d <= r:
            problems.append(
                f"{label} ({_where(p)}) is {d:.2f} m from a surface, inside the collision "
                f"radius {r} m"
            )
    free, axes = _free_grid(world, resolution_m)
    seed = tuple(int(np.abs(ax - c).argmin()) for ax, c in zip(axes, origin, strict=True))
    reach = _reachable(free, seed) if not problems else np.zeros_like(free)
    n, e, d = np.meshgrid(*axes, indexing="ij", sparse=True)
    for i, w in enumerate(world.waypoints):
        near = (n - w.north_m) ** 2 + (e - w.east_m) ** 2 + (d - w.down_m) ** 2
        sphere = near <= w.acceptance_radius_m**2
        p = np.array([w.north_m, w.east_m, w.down_m])
        if not (free & sphere).any():
            problems.append(
                f"waypoint {i} ({_where(p)}): nothing within its acceptance radius "
                f"{w.acceptance_radius_m} m is farther than the collision radius {r} m from "
                "every surface"
            )
        elif not problems and not (reach & sphere).any():
            problems.append(
                f"waypoint {i} ({_where(p)}) is not reachable from the start through free space"
            )
    return problems


def _where(p_ned: np.ndarray) -> str:
    return f"north {p_ned[0]:.2f}, east {p_ned[1]:.2f}, up {-p_ned[2]:.2f} m"


def _free_grid(world: World, step_m: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """Free-space voxels, bool (N, E, D), over the solids' bounds, the start and the waypoints
    plus 1 m; and the NED coordinates of the grid along each axis."""
    lo, hi = world.bounds_ned()
    start = world.mean_start()
    for q in [(start.north_m, start.east_m, start.down_m)] + [
        (w.north_m, w.east_m, w.down_m) for w in world.waypoints
    ]:
        lo, hi = np.minimum(lo, q), np.maximum(hi, q)
    axes = [np.arange(a - 1.0, b + 1.0 + step_m / 2, step_m) for a, b in zip(lo, hi, strict=True)]
    n, e, d = np.meshgrid(*axes, indexing="ij")
    dist = world.distances_m(np.stack([n.ravel(), e.ravel(), d.ravel()], axis=1))
    return (dist > world.collision_radius_m).reshape(n.shape), axes


def _reachable(free: np.ndarray, seed: tuple[int, ...]) -> np.ndarray:
    """Voxels of ``free`` face-connected to ``seed`` (flood fill by repeated dilation)."""
    reach = np.zeros_like(free)
    if not free[seed]:
        return reach
    reach[seed] = True
    while True:
        grown = reach.copy()
        grown[1:] |= reach[:-1]
        grown[:-1] |= reach[1:]
        grown[:, 1:] |= reach[:, :-1]
        grown[:, :-1] |= reach[:, 1:]
        grown[:, :, 1:] |= reach[:, :, :-1]
        grown[:, :, :-1] |= reach[:, :, 1:]
        grown &= free
        if np.array_equal(grown, reach):
            return reach
        reach = grown


def parse_world_toml(text: str, *, origin: str = "<world>") -> World:
    """Parse and validate a world from TOML text; ``WorldError`` names every bad field."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise WorldError(f"{origin}: not valid TOML: {e}") from None
    try:
        spec = WorldSpec.model_validate(data)
    except ValidationError as e:
        raise WorldError(format_world_errors(e, origin=origin)) from None
    return World(spec, source_text=text)


def builtin_world_names() -> list[str]:
    """Names of the worlds shipped inside the package."""
    root = resources.files("ofpilot.sim") / "worlds"
    return sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml"))


def expand_world_names(names: Sequence[str], *, first: Sequence[str] = ()) -> list[str]:
    """World names as flown: ``all`` becomes every built-in world, those in ``first`` first
    (in that order), then the rest by name; duplicates are dropped, the order kept."""
    out: list[str] = []
    for name in names:
        if name == "all":
            builtins = builtin_world_names()
            expanded = [w for w in first if w in builtins]
            expanded += [w for w in builtins if w not in first]
        else:
            expanded = [name]
        out += [w for w in expanded if w not in out]
    return out


def load_world(name_or_path: str | Path) -> World:
    """A built-in world by name (``l-shape``) or a world file by path."""
    s = str(name_or_path)
    root = resources.files("ofpilot.sim") / "worlds"
    builtin = root / f"{s}.toml"
    if "/" not in s and not s.endswith(".toml") and builtin.is_file():
        return parse_world_toml(builtin.read_text(encoding="utf-8"), origin=f"{s}.toml")
    p = Path(s)
    if not p.is_file():
        raise WorldError(
            f"{s}: not a built-in world and no such world file; built-in worlds: "
            + ", ".join(builtin_world_names())
        )
    return parse_world_toml(p.read_text(encoding="utf-8"), origin=str(p))


def world_problem(name_or_path: str) -> str | None:
    """Why ``load_world(name_or_path)`` fails, as a sentence (None: it loads). Asked of a
    ``sim:WORLD`` camera source before anything connects to the vehicle."""
    builtin = builtin_world_names()
    if name_or_path not in builtin and not Path(name_or_path).is_file():
        return (
            f"unknown world {name_or_path!r}: neither a built-in world ({', '.join(builtin)}) "
            "nor a world file"
        )
    try:
        load_world(name_or_path)
    except (OSError, ValueError) as e:  # WorldError is a ValueError, as a decoding error is
        return str(e)
    return None


@njit(cache=True)
def _distance_to_surfaces_m(
    north_m: float,
    east_m: float,
    down_m: float,
    centres: np.ndarray,
    rots: np.ndarray,
    halves: np.ndarray,
    floors_down_m: np.ndarray,
    ceilings_down_m: np.ndarray,
) -> float:  # pragma: no cover - compiled
    """``World.distance_reference_m`` as one loop: per box the point in its local frame
    (R^T (p - c), summed in NumPy's order), the distance outside it (the norm of the positive
    parts) plus the depth inside it (the largest negative part); floors and ceilings as
    half-spaces. The operations are NumPy's, in its order, so the figure is the same bit for
    bit."""
    p = (north_m, east_m, down_m)
    best = math.inf
    for b in range(centres.shape[0]):
        sq = 0.0
        largest = -math.inf
        for i in range(3):
            acc = 0.0
            for j in range(3):
                acc += rots[b, j, i] * (p[j] - centres[b, j])
            local = abs(acc) - halves[b, i]
            if local > largest:
                largest = local
            pos = local if local > 0.0 else 0.0
            sq += pos * pos
        inside = largest if largest < 0.0 else 0.0
        d = math.sqrt(sq) + inside
        if d < best:
            best = d
    for f in range(floors_down_m.shape[0]):
        d = floors_down_m[f] - down_m
        if d < best:
            best = d
    for c in range(ceilings_down_m.shape[0]):
        d = down_m - ceilings_down_m[c]
        if d < best:
            best = d
    return best
