"""``ofpilot bench record`` runs and reports its figures (no timing is asserted)."""

from __future__ import annotations

import json

import pytest

from ofpilot.cli import main


def test_bench_record_reports_cpu_share_and_bytes_per_minute(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["bench", "record", "--seconds", "2", "--latency-seconds", "0.5", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    rows = {r["variant"]: r for r in report["variants"]}
    default = rows["direct, zstd (default)"]
    assert default["bytes_per_minute"] > 0
    assert default["dropped"] == 0
    # Leaving the prepared frames out must show up as fewer bytes.
    assert (
        rows["direct, zstd, no prepared frames"]["bytes_per_minute"] < default["bytes_per_minute"]
    )
    assert rows["direct, no compression"]["bytes_per_minute"] >= default["bytes_per_minute"]
    assert set(report["caller_latency"]) == {"direct", "threaded"}
