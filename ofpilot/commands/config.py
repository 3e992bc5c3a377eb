"""``ofpilot config``: validate and show the resolved configuration."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ofpilot.errors import ConfigError

if TYPE_CHECKING:
    from pydantic import BaseModel

    from ofpilot.config import OfpilotConfig


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "config",
        help="validate a config file and print the resolved configuration",
        description="Validate a TOML config file (plus OFPILOT_* environment overrides) and print "
        "the resolved configuration as a TOML file to copy and edit: every key with its value "
        "and its description; keys with no value (optional) are commented out. Exits 2 naming "
        "every bad field.",
    )
    p.add_argument("file", nargs="?", help="TOML config file (default: built-in defaults)")
    p.add_argument("--json", action="store_true", help="print JSON instead of TOML")
    p.set_defaults(func=run)


def _table(model: BaseModel) -> Any:
    """One TOML table of ``model``'s fields, each described by a comment above it."""
    import textwrap

    import tomlkit

    table = tomlkit.table()
    values = model.model_dump(mode="json")
    for name, field in type(model).model_fields.items():
        for line in textwrap.wrap(field.description or "", width=96):
            table.add(tomlkit.comment(line))
        value = values[name]
        if value is None:
            table.add(tomlkit.comment(f"{name} =   (not set)"))
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            array = tomlkit.array()
            array.multiline(True)
            for entry in value:
                inline = tomlkit.inline_table()
                inline.update(entry)
                array.append(inline)
            table.add(name, array)
        else:
            table.add(name, value)
    return table


def config_toml(config: BaseModel) -> str:
    """``config`` as a TOML document that reads back to the same configuration."""
    import tomlkit

    doc = tomlkit.document()
    doc.add(tomlkit.comment("ofpilot configuration: every key, resolved (file + environment)."))
    for section in type(config).model_fields:
        doc.add(tomlkit.nl())
        doc.add(section, _table(getattr(config, section)))
    return tomlkit.dumps(doc)


def load_checked_config(path: Path | str | None) -> OfpilotConfig:
    """``load_config(path)``, and a ``sim:WORLD`` camera's world loaded: ``ConfigError`` names
    what is wrong, before anything connects to the vehicle."""
    from ofpilot.config import load_config

    config = load_config(path)
    source = config.camera.source
    if source.startswith("sim:"):
        from ofpilot.cpu import prefer_512_bit_vectors

        prefer_512_bit_vectors()  # the rendered camera's kernels run in this process
        from ofpilot.sim.world import world_problem

        if (problem := world_problem(source.removeprefix("sim:"))) is not None:
            origin = "defaults" if path is None else str(path)
            raise ConfigError(f"{origin}: camera.source: {problem} (got {source!r})")
    return config


def run(args: argparse.Namespace) -> int:
    import json

    cfg = load_checked_config(args.file)
    if args.json:
        print(json.dumps(cfg.model_dump(mode="json"), indent=2))
    else:
        print(config_toml(cfg), end="")
    return 0
