"""A forward pinhole camera rendered by ray casting (a numba kernel; NumPy reference).

Frames: the camera is x right, y down, z forward; the body is FRD (x forward, y right, z down);
the world is local NED. The camera sits at the body origin, pitched up by ``mount_pitch_rad``
about the body y axis; the vehicle's roll / pitch / yaw (ZYX) rotate it, so tilt from
acceleration is seen in the image.

Every solid is an oriented box, so one slab test per box and axis (in the box's local frame)
finds each ray's entry distance; floors and ceilings are half-spaces. Per world the renderer
precomputes the box arrays, the per-face shading and the texture atlas; per camera the ray
directions. Per frame the kernel first leaves out, for each 16 x 12 pixel tile, the boxes that
lie wholly outside the tile's cone of rays, then casts the tile's rays together against its
boxes in index order and the planes: the frame is the one the plain all-rays x all-boxes test
gives, to the bit. The texels are read in a second pass over the frame, from an atlas stored
in 8 x 8 texel blocks (see ``atlas_in_blocks``).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from ofpilot.flow.attitude import rotation_ned_from_body
from ofpilot.messages import CameraIntrinsics
from ofpilot.sim.textures import MIP_LEVELS, TILE_PX, make_tile
from ofpilot.sim.world import TextureSpec, World

_LIGHT = np.array([0.35, 0.55, 0.76])
"""Direction (NED) *towards* which faces are darkest; faces are shaded 0.7..1.0 by it."""
BACKGROUND = 0


def rotation_body_from_camera(*, mount_pitch_rad: float) -> np.ndarray:
    """(3, 3) FRD-body-from-camera rotation for a forward camera pitched up by the mount angle."""
    # Camera axes in body coordinates: x right = body y, y down = body z, z forward = body x.
    axes = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    c, s = math.cos(mount_pitch_rad), math.sin(mount_pitch_rad)
    # Nose-up about body y: forward (1, 0, 0) -> (c, 0, -s).
    pitch_up = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return pitch_up @ axes


class Renderer:
    """Renders 8-bit grayscale frames of ``world`` as seen by a camera with ``intrinsics``.

    Parameters
    ----------
    world : World
        The world to render.
    intrinsics : CameraIntrinsics
        Pinhole intrinsics at the render size (``width_px`` x ``height_px``).
    mount_pitch_rad : float
        Camera mount pitch, rad, positive nose-up.
    """

    def __init__(
        self, world: World, *, intrinsics: CameraIntrinsics, mount_pitch_rad: float = 0.0
    ) -> None:
        self.world = world
        self.intrinsics = intrinsics
        self.r_body_cam = rotation_body_from_camera(mount_pitch_rad=mount_pitch_rad)
        k = intrinsics
        jj, ii = np.meshgrid(np.arange(k.width_px), np.arange(k.height_px))
        d = np.stack(
            [(jj - k.cx_px) / k.fx_px, (ii - k.cy_px) / k.fy_px, np.ones_like(jj, float)], -1
        ).reshape(-1, 3)
        self._dirs_cam = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float64)
        # Angle one pixel subtends, rad: with the hit distance it gives the pixel's footprint.
        self._pixel_rad = 1.0 / k.fx_px

        names = sorted(world.spec.textures)
        tex_index = {n: i for i, n in enumerate(names)}
        tiles = [make_tile(world.spec.textures[n]) for n in names]
        # (T, L, S, S) uint8 and the same in 8 x 8 blocks, made once per set of textures.
        self._atlas, self._atlas_blocks = _atlases(tuple(world.spec.textures[n] for n in names))
        self._texels_per_m = np.array([TILE_PX / t.tile_m for t in tiles], dtype=np.float64)
        self._texel_m = np.array([t.texel_m for t in tiles], dtype=np.float64)

        solids = world.solids
        self._n_box = len(solids)
        self._centres = np.zeros((0, 3), dtype=np.float64)
        self._rots = np.zeros((0, 3, 3), dtype=np.float64)
        self._halves = np.zeros((0, 3), dtype=np.float64)
        self._box_tex = np.zeros(0, dtype=np.int64)
        self._shade = np.zeros((0, 3, 2), dtype=np.float64)
        if solids:
            self._centres = np.array([s.centre_ned for s in solids], dtype=np.float64)
            rots = np.array([s.rotation for s in solids], dtype=np.float64)  # (B, 3, 3)
            self._rots = rots
            # d_local = R^T d for every box at once: d @ [R_0 | R_1 | ...]  (3, 3B).
            self._rot_cat = np.concatenate(list(rots), axis=1)
            self._halves = np.array([s.half_m for s in solids], dtype=np.float64)
            self._box_tex = np.array([tex_index[s.texture] for s in solids], dtype=np.int64)
            # Shade of each face: (B, 3 axes, 2 signs); the face normal is +-R[:, axis].
            shade = np.empty((len(solids), 3, 2), dtype=np.float64)
            for b, r in enumerate(rots):
                for a in range(3):
                    for si, sign in enumerate((-1.0, 1.0)):
                        n = sign * r[:, a]
                        shade[b, a, si] = 0.85 - 0.15 * float(n @ _LIGHT)
            self._shade = shade
        planes = world.planes
        self._plane_down = np.array([p.down_m for p in planes], dtype=np.float64)
        self._plane_floor = np.array([p.kind == "floor" for p in planes])
        self._plane_tex = np.array([tex_index[p.texture] for p in planes], dtype=np.int64)
        self._plane_shade = np.where(self._plane_floor, 0.85 - 0.15, 0.85 + 0.15).astype(np.float64)

    def camera_rotation(self, *, roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
        """(3, 3) NED-from-camera rotation for a body attitude."""
        r_nb = rotation_ned_from_body(roll_rad=roll_rad, pitch_rad=pitch_rad, yaw_rad=yaw_rad)
        return np.asarray(r_nb @ self.r_body_cam)

    def render(
        self,
        *,
        north_m: float,
        east_m: float,
        down_m: float,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
    ) -> np.ndarray:
        """The frame seen from a body pose (NED metres, ZYX Euler radians).

        Returns
        -------
        numpy.ndarray
            (height_px, width_px) uint8 grayscale.

        Raises
        ------
        ValueError
            If any pose value is NaN or infinite (named).
        """
        for name, value in (
            ("north_m", north_m),
            ("east_m", east_m),
            ("down_m", down_m),
            ("roll_rad", roll_rad),
            ("pitch_rad", pitch_rad),
            ("yaw_rad", yaw_rad),
        ):
            if not math.isfinite(value):
                raise ValueError(f"render: {name} must be finite, got {value!r}")
        k = self.intrinsics
        r_wc = self.camera_rotation(roll_rad=roll_rad, pitch_rad=pitch_rad, yaw_rad=yaw_rad)
        origin = np.array([north_m, east_m, down_m], dtype=np.float64)
        out = np.empty(k.width_px * k.height_px, dtype=np.uint8)
        _cast(
            self._dirs_cam,
            r_wc,
            origin,
            self._centres,
            self._rots,
            self._halves,
            self._box_tex,
            self._shade,
            self._plane_down,
            self._plane_floor,
            self._plane_tex,
            self._plane_shade,
            self._atlas_blocks,
            self._texels_per_m,
            self._texel_m,
            self._pixel_rad,
            k.width_px,
            out,
        )
        return out.reshape(k.height_px, k.width_px)

    def render_reference(
        self,
        *,
        north_m: float,
        east_m: float,
        down_m: float,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
    ) -> np.ndarray:
        """The same frame as ``render`` by whole-array NumPy passes (the reference the fast
        kernel is tested against); (height_px, width_px) uint8."""
        k = self.intrinsics
        r_wc = self.camera_rotation(roll_rad=roll_rad, pitch_rad=pitch_rad, yaw_rad=yaw_rad)
        dirs = self._dirs_cam @ r_wc.T.astype(np.float64)  # (N, 3) NED
        origin = np.array([north_m, east_m, down_m], dtype=np.float64)
        n_rays = dirs.shape[0]
        rows = np.arange(n_rays)

        t_best = np.full(n_rays, np.inf, dtype=np.float64)
        u = np.zeros(n_rays, dtype=np.float64)
        v = np.zeros(n_rays, dtype=np.float64)
        tex = np.zeros(n_rays, dtype=np.int64)
        shade = np.ones(n_rays, dtype=np.float64)
        cos_inc = np.ones(n_rays, dtype=np.float64)

        if self._n_box:
            nb = self._n_box
            d_loc = (dirs @ self._rot_cat).reshape(n_rays, nb, 3)
            o_loc = np.einsum("bj,bji->bi", origin - self._centres, self._rots)  # (B, 3)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / d_loc
                ta = (-self._halves - o_loc) * inv
                tb = (self._halves - o_loc) * inv
            t_near = np.fmin(ta, tb).max(axis=2)
            t_far = np.fmax(ta, tb).min(axis=2)
            hit = (t_near <= t_far) & (t_far > 0)
            t_hit = np.where(hit, np.maximum(t_near, 0.0), np.inf)
            box = t_hit.argmin(axis=1)
            t_box = t_hit[rows, box]
            got = np.isfinite(t_box)
            if got.any():
                idx = np.nonzero(got)[0]
                b = box[idx]
                t = t_box[idx]
                p_loc = o_loc[b] + t[:, None] * d_loc[idx, b]
                h = self._halves[b]
                axis = np.abs(p_loc / h).argmax(axis=1)
                sign = (np.take_along_axis(p_loc, axis[:, None], 1)[:, 0] > 0).astype(np.int64)
                # Face coordinates from the corner: x-faces (y, up), y-faces (x, up),
                # z-faces (x, y); "up" is -z so brick rows stay horizontal on walls.
                q = p_loc + h
                up = 2 * h[:, 2] - q[:, 2]
                u[idx] = np.where(axis == 0, q[:, 1], q[:, 0])
                v[idx] = np.where(axis == 2, q[:, 1], up)
                tex[idx] = self._box_tex[b]
                shade[idx] = self._shade[b, axis, sign]
                cos_inc[idx] = np.abs(np.take_along_axis(d_loc[idx, b], axis[:, None], 1)[:, 0])
                t_best[idx] = t

        if len(self._plane_down):
            dd = dirs[:, 2:3]  # (N, 1) down component
            with np.errstate(divide="ignore", invalid="ignore"):
                t_pl = (self._plane_down[None, :] - origin[2]) / dd  # (N, P)
            # A floor is seen looking down from above it, a ceiling looking up from below.
            above = origin[2] < self._plane_down
            ok = np.where(self._plane_floor, (dd > 0) & above, (dd < 0) & ~above) & (t_pl > 0)
            t_pl = np.where(ok, t_pl, np.inf)
            pi = t_pl.argmin(axis=1)
            tp = t_pl[rows, pi]
            closer = tp < t_best
            if closer.any():
                idx = np.nonzero(closer)[0]
                t = tp[idx]
                hit_pt = origin[None, :2] + t[:, None] * dirs[idx, :2]
                u[idx] = hit_pt[:, 0]
                v[idx] = hit_pt[:, 1]
                tex[idx] = self._plane_tex[pi[idx]]
                shade[idx] = self._plane_shade[pi[idx]]
                cos_inc[idx] = np.abs(dirs[idx, 2])
                t_best[idx] = t

        seen = np.isfinite(t_best)
        # Texture level: the pixel's footprint on the surface in texels, as a power of two.
        footprint_m = np.where(seen, t_best, 0.0) * self._pixel_rad / np.maximum(cos_inc, 0.15)
        with np.errstate(divide="ignore"):
            level = np.log2(np.maximum(footprint_m / self._texel_m[tex], 1e-6))
        level = np.clip(np.rint(level), 0, MIP_LEVELS - 1).astype(np.int64)
        scale = self._texels_per_m[tex]
        mask = TILE_PX - 1
        iu = np.floor(u * scale).astype(np.int64) & mask
        iv = np.floor(v * scale).astype(np.int64) & mask
        val = self._atlas[tex, level, iv, iu].astype(np.float64) * shade
        img = np.where(seen, val, BACKGROUND)
        return np.clip(img, 0, 255).astype(np.uint8).reshape(k.height_px, k.width_px)


ATLAS_BLOCK_PX = 8
"""Side of the square texel blocks the ray caster reads the atlas in (64 texels: a cache line)."""


@functools.lru_cache(maxsize=8)
def _atlases(specs: tuple[TextureSpec, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The texture atlas of ``specs`` (T, L, S, S) and ``atlas_in_blocks`` of it, read-only
    (cached: every flight in a world renders from the same 6.5 MB)."""
    atlas = np.stack([make_tile(spec).levels for spec in specs])
    blocks = atlas_in_blocks(atlas)
    atlas.flags.writeable = False
    blocks.flags.writeable = False
    return atlas, blocks


def atlas_in_blocks(atlas: np.ndarray) -> np.ndarray:
    """(T, L, S, S) texels -> (T, L, S/8, S/8, 8, 8): the same texels with every 8 x 8 block
    contiguous. A pixel's texel is a few texels from its neighbours' in both directions, so
    rows of the frame then share cache lines instead of each row of texels being 512 B apart
    (the 6.5 MB atlas does not fit in cache; the values read are the same)."""
    t, lv, sv, su = atlas.shape
    b = ATLAS_BLOCK_PX
    blocks = atlas.reshape(t, lv, sv // b, b, su // b, b).transpose(0, 1, 2, 4, 3, 5)
    return np.ascontiguousarray(blocks)


TILE_W = 16
TILE_H = 12
"""Pixels per tile of the ray caster's culling (160x120 frames: 10 x 10 tiles)."""
_CULL_MARGIN = 1e-6
"""How far outside a tile's cone (relative to the corner's size, m) every corner of a box must
lie for the box to be left out: far above rounding, so a box that could be hit never is."""


@njit(cache=True)
def _box_corners_camera(
    r_wc: np.ndarray, origin: np.ndarray, centres: np.ndarray, rots: np.ndarray, halves: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled
    """(B, 8, 3): every box's corners in the camera frame, relative to the camera."""
    nb = centres.shape[0]
    out = np.empty((nb, 8, 3))
    w = np.empty(3)
    for b in range(nb):
        for c in range(8):
            sx = 1.0 if c & 1 else -1.0
            sy = 1.0 if c & 2 else -1.0
            sz = 1.0 if c & 4 else -1.0
            for j in range(3):
                w[j] = (
                    centres[b, j]
                    + rots[b, j, 0] * sx * halves[b, 0]
                    + rots[b, j, 1] * sy * halves[b, 1]
                    + rots[b, j, 2] * sz * halves[b, 2]
                    - origin[j]
                )
            for i in range(3):
                out[b, c, i] = r_wc[0, i] * w[0] + r_wc[1, i] * w[1] + r_wc[2, i] * w[2]
    return out


@njit(cache=True)
def _tile_candidates(
    dirs_cam: np.ndarray, width: int, corners: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """The boxes each tile's rays can hit, in index order: (tiles, B) indices and (tiles,)
    counts. A tile's rays lie in the cone of its four corner rays (a pinhole grid); a box with
    every corner outside one face of that cone is hit by none of them."""
    nb = corners.shape[0]
    height = dirs_cam.shape[0] // width
    tiles_x = (width + TILE_W - 1) // TILE_W
    tiles_y = (height + TILE_H - 1) // TILE_H
    cand = np.empty((tiles_x * tiles_y, nb), dtype=np.int64)
    count = np.zeros(tiles_x * tiles_y, dtype=np.int64)
    normals = np.empty((4, 3))
    ks = np.empty(4, dtype=np.int64)
    for ty in range(tiles_y):
        r0 = ty * TILE_H
        r1 = min(r0 + TILE_H, height) - 1
        for tx in range(tiles_x):
            c0 = tx * TILE_W
            c1 = min(c0 + TILE_W, width) - 1
            ks[0] = r0 * width + c0
            ks[1] = r0 * width + c1
            ks[2] = r1 * width + c1
            ks[3] = r1 * width + c0
            km = ((r0 + r1) // 2) * width + (c0 + c1) // 2
            for e in range(4):
                a = ks[e]
                b = ks[(e + 1) % 4]
                nx = dirs_cam[a, 1] * dirs_cam[b, 2] - dirs_cam[a, 2] * dirs_cam[b, 1]
                ny = dirs_cam[a, 2] * dirs_cam[b, 0] - dirs_cam[a, 0] * dirs_cam[b, 2]
                nz = dirs_cam[a, 0] * dirs_cam[b, 1] - dirs_cam[a, 1] * dirs_cam[b, 0]
                norm = math.sqrt(nx * nx + ny * ny + nz * nz)
                if norm > 0.0:  # a one-pixel-wide tile has two faces that are no plane
                    if nx * dirs_cam[km, 0] + ny * dirs_cam[km, 1] + nz * dirs_cam[km, 2] < 0.0:
                        norm = -norm  # the face's normal points into the cone
                    nx /= norm
                    ny /= norm
                    nz /= norm
                normals[e, 0] = nx
                normals[e, 1] = ny
                normals[e, 2] = nz
            tile = ty * tiles_x + tx
            for bx in range(nb):
                culled = False
                for e in range(4):
                    if normals[e, 0] == 0.0 and normals[e, 1] == 0.0 and normals[e, 2] == 0.0:
                        continue
                    outside = True
                    for c in range(8):
                        x = corners[bx, c, 0]
                        y = corners[bx, c, 1]
                        z = corners[bx, c, 2]
                        inner = normals[e, 0] * x + normals[e, 1] * y + normals[e, 2] * z
                        if inner >= -_CULL_MARGIN * (1.0 + abs(x) + abs(y) + abs(z)):
                            outside = False
                            break
                    if outside:
                        culled = True
                        break
                if not culled:
                    cand[tile, count[tile]] = bx
                    count[tile] += 1
    return cand, count


_HALF_WAY_TOLERANCE = 1e-9
"""Relative distance from a half-way ratio 2**(k + 1/2) within which ``_mip_level`` asks the
logarithm: far above its rounding error (1e-16), so outside it a comparison gives the same
level."""


@njit(cache=True, inline="always")
def _mip_level(ratio: float, n_levels: int, top_ratio: float) -> int:  # pragma: no cover
    """The texture level of a footprint of ``ratio`` texels: rint(log2(ratio)) clipped to
    [0, n_levels - 1], by comparing with the half-way ratios 2**(k + 1/2) instead of taking
    the logarithm of every pixel; within ``_HALF_WAY_TOLERANCE`` of one the logarithm decides,
    so the level is the one the logarithm gives, to the bit."""
    if ratio >= top_ratio:
        return n_levels - 1
    if not ratio > 1.0:  # log2 <= 0 (and NaN: the level 0 the logarithm gave)
        return 0
    level = 0
    half_way = math.sqrt(2.0)
    while level < n_levels - 1:
        if ratio < half_way * (1.0 - _HALF_WAY_TOLERANCE):
            return level
        if ratio <= half_way * (1.0 + _HALF_WAY_TOLERANCE):
            lf = np.rint(np.log2(ratio))
            exact = int(lf) if lf > 0 else 0
            return exact if exact < n_levels - 1 else n_levels - 1
        level += 1
        half_way *= 2.0
    return level


@njit(cache=True, inline="always", error_model="numpy")
def _slab_m(o: float, dl: float, h: float, io: float) -> tuple[float, float]:  # pragma: no cover
    """Where a ray at ``o`` moving ``dl`` per metre along one axis of a box's local frame is
    inside the slab [-h, h] of that axis: (entry, exit), m; parallel to it, (-inf, inf) inside
    and (inf, -inf) outside (``io``: inf if -h <= o <= h, else -inf). Without a branch."""
    q = dl if dl != 0.0 else 1.0
    ta = (-h - o) / q
    tb = (h - o) / q
    lo, hi = (ta, tb) if ta < tb else (tb, ta)
    return (lo, hi) if dl != 0.0 else (-io, io)


@njit(cache=True, error_model="numpy")
def _nearest_boxes(
    d0: np.ndarray,
    d1: np.ndarray,
    d2: np.ndarray,
    boxes: np.ndarray,
    n_boxes: int,
    rots: np.ndarray,
    o_loc: np.ndarray,
    halves: np.ndarray,
    t_best: np.ndarray,
    best_b: np.ndarray,
    plane_down: np.ndarray,
    plane_floor: np.ndarray,
    down_m: float,
) -> None:  # pragma: no cover - compiled
    """The nearest of ``boxes[:n_boxes]``, then of the planes, each ray (d0, d1, d2) (NED) hits:
    its distance into ``t_best`` (inf: none) and which into ``best_b`` (box b: b, plane p:
    -2 - p, none: -1); equal distances go to the box of lower index. Every ray meets every
    slab (``_slab_m``) without a branch, so a tile's rays fill
    vector lanes (1.7-1.9x the per-ray loop that left a box at the first axis ruling it out;
    the same distances, so the same frame to the bit)."""
    for i in range(d0.shape[0]):
        t_best[i] = np.inf
        best_b[i] = -1
    for ci in range(n_boxes):
        b = boxes[ci]
        r00, r01, r02 = rots[b, 0, 0], rots[b, 0, 1], rots[b, 0, 2]
        r10, r11, r12 = rots[b, 1, 0], rots[b, 1, 1], rots[b, 1, 2]
        r20, r21, r22 = rots[b, 2, 0], rots[b, 2, 1], rots[b, 2, 2]
        o0, o1, o2 = o_loc[b, 0], o_loc[b, 1], o_loc[b, 2]
        h0, h1, h2 = halves[b, 0], halves[b, 1], halves[b, 2]
        in0 = np.inf if -h0 <= o0 <= h0 else -np.inf
        in1 = np.inf if -h1 <= o1 <= h1 else -np.inf
        in2 = np.inf if -h2 <= o2 <= h2 else -np.inf
        for i in range(d0.shape[0]):
            dl0 = r00 * d0[i] + r10 * d1[i] + r20 * d2[i]
            dl1 = r01 * d0[i] + r11 * d1[i] + r21 * d2[i]
            dl2 = r02 * d0[i] + r12 * d1[i] + r22 * d2[i]
            lo0, hi0 = _slab_m(o0, dl0, h0, in0)
            lo1, hi1 = _slab_m(o1, dl1, h1, in1)
            lo2, hi2 = _slab_m(o2, dl2, h2, in2)
            t_near = max(lo0, lo1, lo2)
            t_far = min(hi0, hi1, hi2)
            t = t_near if t_near > 0.0 else 0.0
            take = t_near <= t_far and t_far > 0.0 and t < t_best[i]
            t_best[i] = t if take else t_best[i]
            best_b[i] = b if take else best_b[i]
    for p in range(plane_down.shape[0]):
        # A floor is seen looking down from above it, a ceiling looking up from below.
        above = down_m < plane_down[p]
        floor = plane_floor[p]
        for i in range(d0.shape[0]):
            dd = d2[i]
            ok = (dd > 0.0 and above) if floor else (dd < 0.0 and not above)
            t = (plane_down[p] - down_m) / (dd if dd != 0.0 else 1.0)
            take = ok and t > 0.0 and t < t_best[i]
            t_best[i] = t if take else t_best[i]
            best_b[i] = -2 - p if take else best_b[i]


@njit(cache=True)
def _cast(
    dirs_cam: np.ndarray,
    r_wc: np.ndarray,
    origin: np.ndarray,
    centres: np.ndarray,
    rots: np.ndarray,
    halves: np.ndarray,
    box_tex: np.ndarray,
    box_shade: np.ndarray,
    plane_down: np.ndarray,
    plane_floor: np.ndarray,
    plane_tex: np.ndarray,
    plane_shade: np.ndarray,
    atlas: np.ndarray,
    texels_per_m: np.ndarray,
    texel_m: np.ndarray,
    pixel_rad: float,
    width: int,
    out: np.ndarray,
) -> None:  # pragma: no cover - compiled
    nb = centres.shape[0]
    mask = atlas.shape[2] * atlas.shape[4] - 1
    n_levels = atlas.shape[1]
    # log2(ratio) <= 0 for ratio <= 1 and >= n_levels - 1 from 2 ** (n_levels - 1) on, both
    # exactly: the level is known there without the logarithm.
    top_ratio = 2.0 ** (n_levels - 1)
    # Camera origin in every box's local frame, once per frame.
    o_loc = np.empty((nb, 3))
    for b in range(nb):
        for i in range(3):
            acc = 0.0
            for j in range(3):
                acc += rots[b, j, i] * (origin[j] - centres[b, j])
            o_loc[b, i] = acc
    corners = _box_corners_camera(r_wc, origin, centres, rots, halves)
    cand, n_cand = _tile_candidates(dirs_cam, width, corners)
    height = dirs_cam.shape[0] // width
    tiles_x = (width + TILE_W - 1) // TILE_W
    # Pass 1 (geometry) leaves each pixel's texel (a flat index into the atlas, -1: nothing
    # seen) and shade; pass 2 reads the texels. Apart, the texel reads (mostly cache misses:
    # the atlas is 6.5 MB) are independent loads the CPU overlaps, instead of each waiting
    # behind the next pixel's box tests (measured 1.2-1.5x the one-pass kernel; per row, or
    # with the level and index in pass 2 too, was slower).
    atlas_flat = atlas.reshape(-1)
    blocks_v = atlas.shape[2]
    blocks_u = atlas.shape[3]
    texel_of = np.empty(dirs_cam.shape[0], np.int64)
    shade_of = np.empty(dirs_cam.shape[0])
    d = np.empty((3, TILE_W * TILE_H))  # a tile's rays, NED
    t_box = np.empty(TILE_W * TILE_H)
    b_box = np.empty(TILE_W * TILE_H, np.int64)
    for tile in range(n_cand.shape[0]):
        r0 = tile // tiles_x * TILE_H
        c0 = tile % tiles_x * TILE_W
        r1 = min(r0 + TILE_H, height)
        c1 = min(c0 + TILE_W, width)
        i = 0
        for row in range(r0, r1):
            for n in range(row * width + c0, row * width + c1):
                for j in range(3):
                    d[j, i] = (
                        r_wc[j, 0] * dirs_cam[n, 0]
                        + r_wc[j, 1] * dirs_cam[n, 1]
                        + r_wc[j, 2] * dirs_cam[n, 2]
                    )
                i += 1
        _nearest_boxes(
            d[0, :i], d[1, :i], d[2, :i], cand[tile], n_cand[tile], rots, o_loc, halves,
            t_box, b_box, plane_down, plane_floor, origin[2],
        )  # fmt: skip
        i = -1
        for row in range(r0, r1):
            for n in range(row * width + c0, row * width + c1):
                i += 1
                d0, d1, d2 = d[0, i], d[1, i], d[2, i]
                t_best = t_box[i]
                b = b_box[i]
                u = 0.0
                v = 0.0
                tex = 0
                shade = 1.0
                cos_inc = 1.0
                if b >= 0:
                    bd0 = rots[b, 0, 0] * d0 + rots[b, 1, 0] * d1 + rots[b, 2, 0] * d2
                    bd1 = rots[b, 0, 1] * d0 + rots[b, 1, 1] * d1 + rots[b, 2, 1] * d2
                    bd2 = rots[b, 0, 2] * d0 + rots[b, 1, 2] * d1 + rots[b, 2, 2] * d2
                    qx = o_loc[b, 0] + t_best * bd0 + halves[b, 0]
                    qy = o_loc[b, 1] + t_best * bd1 + halves[b, 1]
                    qz = o_loc[b, 2] + t_best * bd2 + halves[b, 2]
                    up = 2.0 * halves[b, 2] - qz
                    # The face from the hit point (the slab axis can tie at edges).
                    px = abs(qx - halves[b, 0]) / halves[b, 0]
                    py = abs(qy - halves[b, 1]) / halves[b, 1]
                    pz = abs(qz - halves[b, 2]) / halves[b, 2]
                    if px >= py and px >= pz:
                        a = 0
                    elif py >= pz:
                        a = 1
                    else:
                        a = 2
                    if a == 0:
                        u = qy
                        v = up
                        sgn = 1 if qx - halves[b, 0] > 0 else 0
                    elif a == 1:
                        u = qx
                        v = up
                        sgn = 1 if qy - halves[b, 1] > 0 else 0
                    else:
                        u = qx
                        v = qy
                        sgn = 1 if qz - halves[b, 2] > 0 else 0
                    tex = box_tex[b]
                    shade = box_shade[b, a, sgn]
                    cos_inc = abs(bd0 if a == 0 else bd1 if a == 1 else bd2)
                elif b < -1:
                    p = -2 - b
                    u = origin[0] + t_best * d0
                    v = origin[1] + t_best * d1
                    tex = plane_tex[p]
                    shade = plane_shade[p]
                    cos_inc = abs(d2)
                if t_best == np.inf:
                    texel_of[n] = -1
                    continue
                if cos_inc < 0.15:
                    cos_inc = 0.15
                footprint = t_best * pixel_rad / cos_inc
                ratio = footprint / texel_m[tex]
                level = _mip_level(ratio, n_levels, top_ratio)
                scale = texels_per_m[tex]
                iu = int(np.floor(u * scale)) & mask
                iv = int(np.floor(v * scale)) & mask
                # atlas[tex, level, iv >> 3, iu >> 3, iv & 7, iu & 7], flat
                block = ((tex * n_levels + level) * blocks_v + (iv >> 3)) * blocks_u + (iu >> 3)
                texel_of[n] = block * 64 + (iv & 7) * 8 + (iu & 7)
                shade_of[n] = shade
    for n in range(dirs_cam.shape[0]):
        if texel_of[n] < 0:
            out[n] = BACKGROUND
            continue
        val = atlas_flat[texel_of[n]] * shade_of[n]
        if val > 255.0:
            val = 255.0
        out[n] = np.uint8(val)
