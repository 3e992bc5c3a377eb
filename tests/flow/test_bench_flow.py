"""``ofpilot bench flow --json`` runs and prints the documented object (tiny sizes)."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import pytest

from ofpilot.bench import flow as bench
from ofpilot.cli import main


class _FakeTimer:
    """``time`` as the bench reads it: ``perf_counter`` is whatever the timed work advanced."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def perf_counter(self) -> float:
        return self.now_s

    def taking(self, fn: Callable[..., Any], ms: float) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            self.now_s += ms * 1e-3
            return fn(*args, **kwargs)

        return timed


def test_best_ms_is_the_fastest_repeat_after_the_warm_up(monkeypatch: pytest.MonkeyPatch) -> None:
    timer = _FakeTimer()
    monkeypatch.setattr(bench, "time", timer)
    durations_ms = iter([50.0, 3.0, 2.0, 4.0])  # warm-up (compilation), then three repeats

    def work() -> None:
        timer.now_s += next(durations_ms) * 1e-3

    assert bench._best_ms(work, 3) == pytest.approx(2.0)


def test_speed_ratios_divide_the_right_times(monkeypatch: pytest.MonkeyPatch) -> None:
    """The ratios are of what each kernel took on the clock, the slower over the faster:
    NumPy 12 ms against the fast kernel's 1.5 ms is 8x; undistortion 1 ms of a 4 ms step."""
    timer = _FakeTimer()
    monkeypatch.setattr(bench, "time", timer)
    monkeypatch.setattr(bench, "horn_schunck", timer.taking(bench.horn_schunck, 1.5))
    monkeypatch.setattr(bench, "horn_schunck_numpy", timer.taking(bench.horn_schunck_numpy, 12.0))
    row = bench.bench_size(
        32,
        24,
        iterations=3,
        repeats=2,
        peer_repeats=1,
        bandwidth_gb_s=10.0,
        flop_rate_gflops=10.0,
    )
    assert row["fast_ms"] == pytest.approx(1.5)
    assert row["numpy_ms"] == pytest.approx(12.0)
    assert row["fast_vs_numpy"] == pytest.approx(8.0)

    monkeypatch.setattr(bench, "prepare_frame", timer.taking(bench.prepare_frame, 4.0))
    monkeypatch.setattr(bench, "undistort", timer.taking(bench.undistort, 1.0))
    step = bench.bench_step(iterations=3, repeats=2)
    assert step["step_ms"] == pytest.approx(4.0)
    assert step["undistort_ms"] == pytest.approx(1.0)
    assert step["undistort_vs_step"] == pytest.approx(0.25)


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
        for key in (
            "fast_ms",
            "second_order_ms",
            "second_order_vs_fast",
            "numpy_ms",
            "dis_ms",
            "roofline_ms",
            "fast_vs_numpy",
        ):
            assert row[key] > 0
        assert row["max_abs_diff_px"] < 1e-4
    assert res["step_ms_320x240"] > 0
    assert res["step_single_scale_ms_320x240"] > 0
    assert res["step_undistort_ms_320x240"] > 0
    assert res["undistort_vs_step_320x240"] > 0
