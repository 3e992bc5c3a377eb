"""Opt-in SITL checks: skipped unless OFPILOT_SITL=1 (they need a simulator you started)."""

from __future__ import annotations

import os

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get("OFPILOT_SITL") == "1":
        return
    skip = pytest.mark.skip(reason="needs a running SITL: set OFPILOT_SITL=1 (see sitl/README.md)")
    for item in items:
        if "sitl" in item.keywords:
            item.add_marker(skip)
