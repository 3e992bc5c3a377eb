"""Procedural, seeded, tileable textures: brick-like, band-limited noise, checker.

Each texture is a square periodic tile (``TILE_PX`` texels a side) covering ``tile_m`` metres,
stored at ``MIP_LEVELS`` blur levels of the same size so the renderer can pick, per pixel, a
version no finer than the pixel's footprint (a poor man's mip-map: it keeps thin mortar lines
from aliasing into spurious flow at a distance).
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ofpilot.sim.world import TextureSpec

TILE_PX = 512
"""Texels per tile side (a power of two: the renderer wraps with a bit mask)."""
MIP_LEVELS = 5
"""Blur levels: level k is blurred to a texel footprint of 2**k texels."""


@dataclass(frozen=True, slots=True)
class TextureTile:
    """``levels``: (MIP_LEVELS, TILE_PX, TILE_PX) uint8; ``tile_m``: tile side, metres."""

    levels: np.ndarray
    tile_m: float

    @property
    def texel_m(self) -> float:
        return self.tile_m / TILE_PX


def _periodic_noise(rng: np.random.Generator, n: int, feature_px: float) -> np.ndarray:
    """Zero-mean, unit-SD periodic noise whose features are about ``feature_px`` texels."""
    white = rng.standard_normal((n, n))
    f = np.fft.fftfreq(n)
    fx, fy = np.meshgrid(f, f)
    rad = np.hypot(fx, fy)
    # Gaussian low-pass at the feature size: energy at wavelengths >= feature_px.
    spectrum = np.fft.fft2(white) * np.exp(-0.5 * (rad * feature_px * 1.2) ** 2)
    out = np.real(np.fft.ifft2(spectrum))
    out -= out.mean()
    sd = out.std()
    return np.asarray(out / sd if sd > 0 else out)


def _brick(spec: TextureSpec, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    n = TILE_PX
    bricks_across, rows = 8, 20
    tile_m = bricks_across * spec.scale_m
    row_h = n / rows
    brick_w = n / bricks_across
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    row = np.floor(yy / row_h).astype(int)
    shift = (row % 2) * (brick_w / 2)
    col = np.floor((xx + shift) / brick_w).astype(int) % bricks_across
    shade = rng.uniform(-1.0, 1.0, size=(rows, bricks_across))[row, col] * 0.22
    fine = _periodic_noise(rng, n, 3.0) * 0.06 + _periodic_noise(rng, n, 12.0) * 0.05
    fy = yy / row_h - row
    fx = (xx + shift) / brick_w - np.floor((xx + shift) / brick_w)
    mortar_y = 0.09
    mortar_x = mortar_y * row_h / brick_w
    mortar = (fy < mortar_y) | (fx < mortar_x)
    img = spec.brightness + spec.contrast * (shade + fine)
    img = np.where(mortar, spec.brightness - 0.28 * spec.contrast + fine * 0.5, img)
    return img, tile_m


def _noise(spec: TextureSpec, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    n = TILE_PX
    tile_m = 32 * spec.scale_m
    feature_px = n / 32
    img = (
        _periodic_noise(rng, n, feature_px) * 0.6
        + _periodic_noise(rng, n, feature_px * 2.5) * 0.6
        + _periodic_noise(rng, n, feature_px * 0.4) * 0.3
    )
    img = img / img.std() * 0.17 * spec.contrast + spec.brightness
    return img, tile_m


def _checker(spec: TextureSpec, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    n = TILE_PX
    squares = 8
    tile_m = squares * spec.scale_m
    yy, xx = np.mgrid[0:n, 0:n]
    sq = n // squares
    parity = ((yy // sq) + (xx // sq)) % 2
    img = spec.brightness + spec.contrast * (0.25 * (2 * parity - 1))
    img = img + _periodic_noise(rng, n, 6.0) * 0.04 * spec.contrast
    return img, tile_m


TILE_CACHE_VERSION = 1
"""Part of every cached tile's key: raise it when a tile's generator changes."""


def tile_cache_dir() -> Path:
    """Where built tiles are kept between processes: ``$XDG_CACHE_HOME/ofpilot/textures``
    (``~/.cache`` without it)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ofpilot" / "textures"


def _cache_path(spec: TextureSpec) -> Path:
    key = f"{TILE_CACHE_VERSION}:{TILE_PX}:{MIP_LEVELS}:{spec.model_dump_json()}"
    return tile_cache_dir() / f"{hashlib.sha256(key.encode()).hexdigest()[:32]}.npz"


@lru_cache(maxsize=64)
def make_tile(spec: TextureSpec) -> TextureTile:
    """The texture tile of ``spec``: deterministic in ``spec.seed``, built once and kept on
    disk (``tile_cache_dir``; building a world's tiles costs a daemon ~0.2 CPU s each) and
    per process; the tile is read-only. A cache that cannot be read or written is rebuilt
    or skipped."""
    path = _cache_path(spec)
    try:
        with np.load(path) as f:
            levels, tile_m = f["levels"], float(f["tile_m"])
        if levels.shape == (MIP_LEVELS, TILE_PX, TILE_PX) and levels.dtype == np.uint8:
            levels.flags.writeable = False
            return TextureTile(levels, tile_m)
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile):
        pass  # not built yet, or unreadable: built again below
    tile = _build_tile(spec)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        np.savez(tmp, levels=tile.levels, tile_m=tile.tile_m)
        tmp.replace(path)  # whole or not at all, whoever else builds it at the same time
    except OSError:
        pass  # a read-only home: every process builds its own
    return tile


def _build_tile(spec: TextureSpec) -> TextureTile:
    rng = np.random.default_rng(spec.seed)
    maker = {"brick": _brick, "noise": _noise, "checker": _checker}[spec.kind]
    img, tile_m = maker(spec, rng)
    base_f = np.fft.fft2(np.clip(img * 255.0, 0, 255))
    f = np.fft.fftfreq(TILE_PX)
    rad2 = f[None, :] ** 2 + f[:, None] ** 2
    levels = np.empty((MIP_LEVELS, TILE_PX, TILE_PX), dtype=np.uint8)
    for k in range(MIP_LEVELS):
        # Level k: Gaussian-blurred to a footprint of 2**k texels (sigma ~ footprint / 2), in
        # the Fourier domain so the tile stays periodic.
        sigma = 0.5 * (2.0**k) if k else 0.6
        blurred = np.real(np.fft.ifft2(base_f * np.exp(-2.0 * (np.pi * sigma) ** 2 * rad2)))
        levels[k] = np.clip(blurred + 0.5, 0, 255).astype(np.uint8)
    levels.flags.writeable = False
    return TextureTile(levels, tile_m)
