"""``ofpilot config``: validate and show the resolved configuration."""

from __future__ import annotations

import argparse
import json
from typing import Any

from ofpilot.config import load_config


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "config",
        help="validate a config file and print the resolved configuration",
        description="Validate a TOML config file (plus OFPILOT_* environment overrides) and print "
        "the resolved configuration as JSON. Exits 2 naming every bad field.",
    )
    p.add_argument("file", nargs="?", help="TOML config file (default: built-in defaults)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.file)
    print(json.dumps(cfg.model_dump(mode="json"), indent=2))
    return 0
