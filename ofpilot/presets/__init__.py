"""Named configuration presets shipped with ofpilot (TOML files in this package).

``paper`` and ``paper-flight`` hold the paper's own guidance numbers (simulation and indoor
flight). They are references for comparison, not portable settings: see the files' headers.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from ofpilot.guidance.config import GuidanceConfig


def preset_names() -> tuple[str, ...]:
    """The names of the shipped presets, sorted."""
    root = resources.files(__package__)
    return tuple(
        sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))
    )


def preset_path(name: str) -> Path:
    """The TOML file of preset ``name``; ``ValueError`` naming the known ones if there is none."""
    path = Path(str(resources.files(__package__).joinpath(f"{name}.toml")))
    if not path.is_file():
        raise ValueError(f"unknown preset {name!r}; known presets: {', '.join(preset_names())}")
    return path


def guidance_preset(name: str) -> GuidanceConfig:
    """Only the ``[guidance]`` section of preset ``name``, over the guidance defaults."""
    data = tomllib.loads(preset_path(name).read_text(encoding="utf-8"))
    return GuidanceConfig.model_validate(data.get("guidance", {}))
