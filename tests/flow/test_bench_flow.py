"""``ofpilot bench flow --json`` runs and prints the documented object (tiny sizes)."""

from __future__ import annotations

import json

import pytest

from ofpilot.cli import main


def test_bench_flow_json_has_every_figure(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        [
            "bench",
            "flow",
            "--json",
            "--sizes",
            "32x24,48x36",
            "--iterations",
            "3",
            "--repeats",
            "1",
            "--peer-repeats",
            "1",
            "--bandwidth-mib",
            "4",
        ]
    )
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["machine"]["bandwidth_gb_s"] > 0
    assert res["machine"]["flop_rate_gflops"] > 0
    assert set(res["sizes"]) == {"32x24", "48x36"}
    for row in res["sizes"].values():
        for key in ("fast_ms", "numpy_ms", "dis_ms", "roofline_ms", "fast_vs_numpy"):
            assert row[key] > 0
        assert row["max_abs_diff_px"] < 1e-4
        assert row["fast_vs_numpy"] == pytest.approx(row["numpy_ms"] / row["fast_ms"], rel=0.02)
    assert res["step_ms_320x240"] > 0
    assert res["step_single_scale_ms_320x240"] > 0
    assert res["step_undistort_ms_320x240"] > 0
    assert res["undistort_vs_step_320x240"] == pytest.approx(
        res["step_undistort_ms_320x240"] / res["step_ms_320x240"], rel=0.02
    )
