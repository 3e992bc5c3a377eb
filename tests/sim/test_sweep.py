"""``ofpilot sim sweep``: points from a sweep file, the file checked before anything flies,
resumable runs, and the same table on one process, a local pool and a Dask cluster."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ofpilot.cli import main
from ofpilot.errors import ConfigError
from ofpilot.sim.config import load_sim_config
from ofpilot.sim.sweep import config_digest, expand_points, load_sweep, run_sweep
from ofpilot.sim.sweep.report import pareto_front, point_stats
from ofpilot.sim.sweep.spec import read_sweep_file
from ofpilot.sim.table import fly_summary

TINY = """
[sweep]
method = "grid"

[base]
"sim.time_limit_s" = 2.0

[protocol]
worlds = ["l-shape", "ramp"]
seeds = 1
seed0 = 3

[parameters]
"guidance.k_p_rl" = [1.0, 2.5]
"""
"""2 points x 2 worlds x 1 seed of 2 s: the flights the run tests fly."""


def _write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write(tmp_path_factory.mktemp("tiny"), TINY)


@pytest.fixture(scope="module")
def reference(tiny: Path, tmp_path_factory: pytest.TempPathFactory) -> pa.Table:
    """The tiny sweep flown uninterrupted in this process."""
    return run_sweep(load_sweep(tiny), out=tmp_path_factory.mktemp("ref"), workers=1).table


# -- points ------------------------------------------------------------------------------


def test_a_grid_is_the_product_of_the_values_in_file_order(tmp_path: Path) -> None:
    spec = read_sweep_file(
        _write(
            tmp_path,
            """
[sweep]
baseline = true
[protocol]
worlds = ["l-shape"]
[parameters]
"guidance.k_p_rl" = [1.0, 2.0]
"flow.derotate" = [true, false]
[parameters.guidance]
eta_eta0_1_s = { low = 0.3, high = 0.4, steps = 3 }
""",
        )
    )
    points = expand_points(spec)
    assert points[0].values == ()  # the baseline: the base configuration itself
    assert len(points) == 1 + 2 * 2 * 3
    assert [p.index for p in points] == list(range(13))
    assert [dict(p.values) for p in points[1:4]] == [
        {"guidance.k_p_rl": 1.0, "flow.derotate": True, "guidance.eta_eta0_1_s": v}
        for v in (0.3, 0.35, 0.4)
    ]
    assert dict(points[-1].values) == {
        "guidance.k_p_rl": 2.0,
        "flow.derotate": False,
        "guidance.eta_eta0_1_s": 0.4,
    }
    assert points[6].overrides() == {
        "guidance": {"k_p_rl": 1.0, "eta_eta0_1_s": 0.4},
        "flow": {"derotate": False},
    }


def test_an_integer_range_on_a_grid_keeps_each_value_once(tmp_path: Path) -> None:
    spec = read_sweep_file(
        _write(
            tmp_path,
            """
[protocol]
worlds = ["l-shape"]
[parameters]
"flow.iterations" = { low = 1, high = 3, steps = 5, integer = true }
""",
        )
    )
    assert [dict(p.values)["flow.iterations"] for p in expand_points(spec)] == [1, 2, 3]


SAMPLED = """
[sweep]
method = "{method}"
samples = 8
seed = {seed}
[protocol]
worlds = ["l-shape"]
[parameters]
"guidance.k_p_rl" = {{ low = 0.5, high = 3.0 }}
"guidance.k_p_eta" = {{ low = 0.1, high = 10.0, log = true }}
"flow.iterations" = {{ low = 20, high = 80, integer = true }}
"guidance.default_turn" = ["left", "right"]
"""


@pytest.mark.parametrize("method", ["random", "sobol", "lhs"])
def test_sampled_points_are_a_function_of_the_file(tmp_path: Path, method: str) -> None:
    def points(seed: int) -> list[dict[str, Any]]:
        path = _write(tmp_path, SAMPLED.format(method=method, seed=seed), f"{method}{seed}.toml")
        return [dict(p.values) for p in expand_points(read_sweep_file(path))]

    first = points(1)
    assert first == points(1)
    assert first != points(2)
    assert len(first) == 8
    for p in first:
        assert 0.5 <= p["guidance.k_p_rl"] <= 3.0
        assert 0.1 <= p["guidance.k_p_eta"] <= 10.0
        assert isinstance(p["flow.iterations"], int)
        assert 20 <= p["flow.iterations"] <= 80
        assert p["guidance.default_turn"] in ("left", "right")
    assert len({p["guidance.default_turn"] for p in first}) == 2
    # The log range spreads over its decades, not bunched at the top as a linear one would.
    assert min(p["guidance.k_p_eta"] for p in first) < 1.0


def test_a_latin_hypercube_puts_one_point_in_each_stratum(tmp_path: Path) -> None:
    path = _write(tmp_path, SAMPLED.format(method="lhs", seed=0))
    ks = sorted(dict(p.values)["guidance.k_p_rl"] for p in expand_points(read_sweep_file(path)))
    strata = [math.floor((k - 0.5) / (2.5 / 8)) for k in ks]
    assert strata == list(range(8))


def test_sobol_points_come_in_powers_of_two(tmp_path: Path) -> None:
    path = _write(tmp_path, SAMPLED.format(method="sobol", seed=0).replace("= 8", "= 12"))
    with pytest.raises(ConfigError, match=r"powers of two \(got 12; use 8 or 16"):
        read_sweep_file(path)


# -- the file is checked before anything flies --------------------------------------------


def test_a_misspelt_parameter_is_one_line_naming_it(tmp_path: Path) -> None:
    path = _write(tmp_path, TINY.replace("guidance.k_p_rl", "guidance.k_p_rll"))
    with pytest.raises(ConfigError) as e:
        load_sweep(path)
    lines = str(e.value).splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"{path} [parameters]: guidance.k_p_rll: ")


def test_bad_base_and_condition_settings_name_their_table(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        TINY.replace('"sim.time_limit_s" = 2.0', '"sim.time_limit" = 2.0'),
        "base.toml",
    )
    with pytest.raises(ConfigError, match=r"\[base\]: sim.time_limit: Extra inputs"):
        load_sweep(path)
    path = _write(
        tmp_path,
        TINY + '[protocol.conditions]\nnoisy = { "sim.noise_sd" = -1.0 }\n',
        "cond.toml",
    )
    with pytest.raises(ConfigError, match=r"\[protocol.conditions.noisy\]: sim.noise_sd: "):
        load_sweep(path)


def test_a_bad_value_at_one_point_names_the_point(tmp_path: Path) -> None:
    path = _write(tmp_path, TINY.replace("[1.0, 2.5]", '[1.0, 2.5]\n"flow.iterations" = [5, 0]'))
    with pytest.raises(ConfigError, match=r"point 1: flow.iterations: Input should be greater"):
        load_sweep(path)


def test_the_command_exits_2_on_a_bad_field_and_flies_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _write(tmp_path, TINY.replace("guidance.k_p_rl", "guidnace.k_p_rl"))
    out = tmp_path / "out"
    assert main(["sim", "sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("ofpilot: invalid configuration: ")
    assert "guidnace" in err[0]
    assert not out.exists()


def test_an_unknown_world_is_bad_configuration(tmp_path: Path) -> None:
    path = _write(tmp_path, TINY.replace('"ramp"', '"no-such-world"'))
    with pytest.raises(ConfigError, match="no-such-world"):
        load_sweep(path)


# -- digests, flights and scores -----------------------------------------------------------


def test_the_digest_is_of_the_resolved_configuration() -> None:
    base = load_sim_config()
    assert config_digest(base) == config_digest(load_sim_config())
    same = base.with_overrides({"guidance": {"k_p_rl": base.guidance.k_p_rl}})
    assert config_digest(same) == config_digest(base)
    assert config_digest(base.with_overrides({"guidance": {"k_p_rl": 1.5}})) != config_digest(base)


def test_a_condition_is_part_of_each_flights_config(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        TINY
        + "[protocol.conditions]\nnominal = {}\ngyro = { sim = { gyro_noise_sd_rad_s = 0.03 } }\n",
    )
    sweep = load_sweep(path)
    assert len(sweep.flights) == 2 * 2 * 2
    assert {f.condition for f in sweep.flights} == {"nominal", "gyro"}
    gyro = next(f for f in sweep.flights if f.condition == "gyro")
    assert sweep.configs[gyro.config_digest].sim.gyro_noise_sd_rad_s == 0.03
    assert len(set(sweep.configs)) == 4
    # The point digest is the point's own configuration, the same under every condition.
    assert sweep.point_digests[0] != gyro.config_digest


def test_rows_are_sorted_and_scored_as_sim_table_scores_them(
    tiny: Path, reference: pa.Table
) -> None:
    rows = reference.to_pylist()
    assert [(r["point"], r["world"], r["seed"]) for r in rows] == [
        (0, "l-shape", 3),
        (0, "ramp", 3),
        (1, "l-shape", 3),
        (1, "ramp", 3),
    ]
    assert [r["guidance.k_p_rl"] for r in rows] == [1.0, 1.0, 2.5, 2.5]
    sweep = load_sweep(tiny)
    for row in rows:
        cfg = sweep.configs[row["config_digest"]]
        assert cfg.guidance.k_p_rl == row["guidance.k_p_rl"]
        want = fly_summary(row["world"], row["seed"], cfg.model_dump_json())
        assert row["status"] == want.status
        assert row["success"] == (want.status == "goal")
        assert row["min_distance_m"] == want.min_distance_m
        assert row["flight_time_s"] == want.flight_time_s
        assert row["jitter_per_min"] == want.yaw_rate_sign_changes_per_min


def test_the_pareto_front_keeps_the_points_nothing_beats_on_both() -> None:
    def s(point: int, d: float, t: float | None) -> dict[str, Any]:
        return {"point": point, "min_distance_mean_m": d, "time_to_goal_mean_s": t}

    stats = [s(0, 0.6, 30.0), s(1, 0.7, 35.0), s(2, 0.55, 32.0), s(3, 0.5, 25.0), s(4, 0.9, None)]
    assert pareto_front(stats) == {0, 1, 3}  # 2 is slower and closer than 0; 4 never arrived


# -- runs: resume, executors ----------------------------------------------------------------


class _Stop(Exception):
    pass


def test_an_interrupted_sweep_resumes_without_flying_finished_points_again(
    tiny: Path, reference: pa.Table, tmp_path: Path
) -> None:
    sweep = load_sweep(tiny)
    out = tmp_path / "out"

    def stop(point: int) -> None:
        raise _Stop(point)

    with pytest.raises(_Stop):
        run_sweep(sweep, out=out, workers=1, on_point=stop)
    assert len(list((out / "parts").glob("*.parquet"))) == 1
    assert not (out / "flights.parquet").exists()

    flown: list[tuple[int, str, int]] = []
    run = run_sweep(
        sweep, out=out, workers=1, on_flight=lambda f, r: flown.append((f.point, f.world, f.seed))
    )
    assert flown == [(1, "l-shape", 3), (1, "ramp", 3)]
    assert (run.flown, run.reused) == (2, 2)
    assert run.table.equals(reference)
    assert pq.read_table(out / "flights.parquet").equals(reference)

    again = run_sweep(sweep, out=out, workers=1, on_flight=lambda f, r: flown.append((-1, "", 0)))
    assert (again.flown, again.reused) == (0, 4)
    assert len(flown) == 2
    assert again.table.equals(reference)


def test_a_local_pool_gives_the_same_table(tiny: Path, reference: pa.Table, tmp_path: Path) -> None:
    run = run_sweep(load_sweep(tiny), out=tmp_path, workers=2)
    assert run.workers == 2
    assert run.table.equals(reference)


def test_a_dask_cluster_gives_the_same_table(
    tiny: Path, reference: pa.Table, tmp_path: Path
) -> None:
    distributed = pytest.importorskip(
        "distributed", reason="Dask distributed is not installed (pip install 'ofpilot[cluster]')"
    )
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        run = run_sweep(load_sweep(tiny), out=tmp_path, cluster=cluster.scheduler_address)
    assert run.workers == 2
    assert run.flown == 4
    assert run.table.equals(reference)


def test_no_scheduler_at_the_address_is_bad_configuration(
    tiny: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("distributed", reason="Dask distributed is not installed")
    import socket

    from ofpilot.sim.sweep import runner

    monkeypatch.setattr(runner, "CLUSTER_TIMEOUT_S", 1.0)

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConfigError, match="no Dask scheduler answers"):
        run_sweep(load_sweep(tiny), out=tmp_path, cluster=f"tcp://127.0.0.1:{port}")


def test_the_command_writes_the_table_summary_and_plots(
    tiny: Path, reference: pa.Table, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main(["sim", "sweep", str(tiny), "--out", str(out), "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert text.splitlines()[0].split()[:3] == ["rank", "point", "k_p_rl"]
    assert "= 4 flights: 4 flown" in text
    assert pq.read_table(out / "flights.parquet").equals(reference)
    summary = json.loads((out / "summary.json").read_text())
    assert [s["rank"] for s in summary] == [1, 2]
    assert {s["point"] for s in summary} == {0, 1}
    assert summary[0]["runs"] == 2
    assert set(summary[0]["worlds"]) == {"l-shape", "ramp"}
    assert (out / "success.png").stat().st_size > 5_000
    assert (out / "pareto.png").stat().st_size > 5_000
    assert main(["sim", "sweep", str(tiny), "--out", str(out), "--no-plots"]) == 0
    assert "0 flown, 4 already in" in capsys.readouterr().out


def test_ranking_puts_success_first_then_distance() -> None:
    # point_stats on a hand-made table: point 1 reaches the goal once, point 0 never.
    from ofpilot.sim.sweep.spec import Flight, Point, Sweep, SweepFile
    from ofpilot.sim.sweep.store import rows_table

    spec = SweepFile.model_validate({"protocol": {"worlds": ["l-shape"], "seeds": 2}})
    cfg = load_sim_config()
    digest = config_digest(cfg)
    sweep = Sweep(
        path=Path("x.toml"),
        spec=spec,
        base=cfg,
        points=(Point(0, ()), Point(1, ())),
        point_configs=(cfg, cfg),
        point_digests=(digest, digest),
        flights=tuple(Flight(p, "nominal", "l-shape", s, digest) for p in (0, 1) for s in (0, 1)),
        configs={digest: cfg},
    )

    def row(point: int, seed: int, status: str, d: float) -> dict[str, Any]:
        return {
            "point": point, "condition": "nominal", "world": "l-shape", "seed": seed,
            "status": status, "success": status == "goal", "min_distance_m": d,
            "time_to_goal_s": 20.0 if status == "goal" else None, "flight_time_s": 20.0,
            "jitter_per_min": 1.0, "u_turns": 0, "config_digest": digest, "point_digest": digest,
        }  # fmt: skip

    table = rows_table(
        [row(0, 0, "timeout", 0.9), row(0, 1, "timeout", 0.9), row(1, 0, "goal", 0.6),
         row(1, 1, "collision", 0.4)],
        [],
    )  # fmt: skip
    stats = point_stats(sweep, table)
    assert [(s["point"], s["rank"]) for s in stats] == [(1, 1), (0, 2)]
    assert stats[0]["success_rate"] == 0.5
    assert stats[0]["time_to_goal_mean_s"] == 20.0
    assert stats[1]["time_to_goal_mean_s"] is None
    assert stats[0]["pareto"]
    assert not stats[1]["pareto"]


def test_bench_sweep_reports_rates_and_the_same_table(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["bench", "sweep", "--worlds", "ramp", "--seeds", "2", "--flight-s", "1"]
    assert main([*args, "--workers", "1", "2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["same_table"] is True
    assert [r["workers"] for r in report["runs"]] == [1, 2]
    for r in report["runs"]:
        assert r["flights"] == 2
        assert r["flights_per_s"] > 0
        assert r["sim_s_per_wall_s"] > 0
    assert report["runs"][0]["speedup_vs_one"] == 1.0
    model = report["cluster_model"]
    if importlib.util.find_spec("distributed") is None:
        assert model is None
        return
    assert 0.0 < model["task_overhead_ms"] < 1000.0
    assert model["half_efficiency_workers"] == pytest.approx(
        model["flight_wall_s"] / (model["task_overhead_ms"] * 1e-3)
    )
    speedups = [model["speedup"][k] for k in sorted(model["speedup"], key=int)]
    assert speedups == sorted(speedups), "more workers never fly fewer flights a second"


def test_the_cluster_model_saturates_at_the_schedulers_rate() -> None:
    from ofpilot.bench.sweep import modelled_speedup

    # 1 s flights, 1 ms a task: linear while N tau << T, half efficiency at N = 1000,
    # never more than T / tau = 1000 flights per flight-time.
    assert modelled_speedup(1, flight_s=1.0, task_overhead_s=0.0) == 1.0
    assert modelled_speedup(10, flight_s=1.0, task_overhead_s=1e-3) == pytest.approx(9.90, abs=0.01)
    assert modelled_speedup(1000, flight_s=1.0, task_overhead_s=1e-3) == pytest.approx(500.0)
    assert modelled_speedup(10**6, flight_s=1.0, task_overhead_s=1e-3) < 1000.0


def test_a_killed_sweep_keeps_its_finished_points_and_resumes(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    n = 16
    values = ", ".join(str(1.0 + 0.1 * i) for i in range(n))
    path = _write(
        tmp_path,
        TINY.replace('["l-shape", "ramp"]', '["ramp"]').replace("[1.0, 2.5]", f"[{values}]"),
    )
    out = tmp_path / "out"
    parts = out / "parts"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen(
        [sys.executable, "-m", "ofpilot", "sim", "sweep", str(path), "--out", str(out),
         "--workers", "2", "--no-plots"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (parts.is_dir() and any(parts.glob("*.parquet"))):
            assert proc.poll() is None, "the sweep ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.01)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the process and its pool, mid-flight
        proc.wait()
    kept = len(list(parts.glob("*.parquet")))
    assert 1 <= kept < n
    assert not (out / "flights.parquet").exists()

    sweep = load_sweep(path)
    flown: list[int] = []
    run = run_sweep(sweep, out=out, workers=1, on_flight=lambda f, r: flown.append(f.point))
    assert len(flown) == n - kept
    assert run.reused == kept
    whole = run_sweep(sweep, out=tmp_path / "whole", workers=1).table
    assert run.table.equals(whole)


def test_a_config_file_is_found_beside_the_sweep_file(tmp_path: Path) -> None:
    (tmp_path / "sim.toml").write_text("[guidance]\nk_p_eta = 2.5\n")
    path = _write(tmp_path, '[sweep]\nconfig = "sim.toml"\n' + TINY.replace("[sweep]\n", ""))
    sweep = load_sweep(path)
    assert sweep.base.guidance.k_p_eta == 2.5
    assert sweep.base.sim.time_limit_s == 2.0  # [base] on top of the file
    assert {sweep.configs[f.config_digest].guidance.k_p_rl for f in sweep.flights} == {1.0, 2.5}


def test_a_setting_under_one_already_set_to_a_value_is_one_line(tmp_path: Path) -> None:
    base = '"sim.time_limit_s" = 2.0'
    text = TINY.replace(base, base + '\n"sim.vehicle" = 1\n"sim.vehicle.mpc_xy_p" = 2.0')
    with pytest.raises(ConfigError, match=r"\[base\]: 'sim.vehicle.mpc_xy_p': sim.vehicle is"):
        load_sweep(_write(tmp_path, text))
