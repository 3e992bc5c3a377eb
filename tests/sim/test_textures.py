"""Texture tiles are built once and kept on disk; a bad cache file is built again."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ofpilot.sim import textures
from ofpilot.sim.world import TextureSpec

SPEC = TextureSpec(kind="noise", scale_m=0.3, seed=7)


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    textures.make_tile.cache_clear()
    yield tmp_path / "ofpilot" / "textures"
    textures.make_tile.cache_clear()


def test_a_tile_comes_back_from_disk_as_it_was_built(
    cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    built = textures.make_tile(SPEC)
    files = list(cache.glob("*.npz"))
    assert len(files) == 1
    textures.make_tile.cache_clear()

    def no_building(spec: TextureSpec) -> textures.TextureTile:
        raise AssertionError("built again despite the file on disk")

    monkeypatch.setattr(textures, "_build_tile", no_building)
    loaded = textures.make_tile(SPEC)
    assert np.array_equal(loaded.levels, built.levels)
    assert loaded.tile_m == built.tile_m
    assert not loaded.levels.flags.writeable
    # Another texture is another file.
    monkeypatch.undo()
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache.parent.parent))
    textures.make_tile(TextureSpec(kind="noise", scale_m=0.3, seed=8))
    assert len(list(cache.glob("*.npz"))) == 2


@pytest.mark.parametrize("damage", [b"", b"not a zip file", b"PK\x03\x04broken"])
def test_a_damaged_cache_file_is_built_again(cache: Path, damage: bytes) -> None:
    built = textures.make_tile(SPEC)
    (path,) = cache.glob("*.npz")
    path.write_bytes(damage)
    textures.make_tile.cache_clear()
    again = textures.make_tile(SPEC)
    assert np.array_equal(again.levels, built.levels)
    with np.load(path) as f:  # and written whole again
        assert np.array_equal(f["levels"], built.levels)


def test_an_unwritable_cache_still_gives_the_tile(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache directory would go")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    textures.make_tile.cache_clear()
    try:
        tile = textures.make_tile(SPEC)
    finally:
        textures.make_tile.cache_clear()
    assert tile.levels.shape == (textures.MIP_LEVELS, textures.TILE_PX, textures.TILE_PX)
