"""Every window figure is carried through: the flow step, the log, aggregation, the terms.

``WindowFigures`` is the one list of them; these fail when a field is added to it and some
place does not carry it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ofpilot.flow.windows import window_statistics
from ofpilot.guidance import TERMS, Guidance, GuidanceConfig, aggregate_samples
from ofpilot.guidance.aggregate import mean_figures
from ofpilot.messages import FlowSample, WindowFigures
from ofpilot.record import codec
from tests.flow import synth
from tests.flow._config import flow_config
from tests.guidance.helpers import state

FIELDS = [f.name for f in dataclasses.fields(WindowFigures)]


def distinct(offset: float = 0.0) -> WindowFigures:
    """Figures that all differ, so a dropped or swapped one shows."""
    return WindowFigures(*(0.5 + 0.01 * i + offset for i in range(len(FIELDS))))


def test_the_flow_step_fills_every_figure() -> None:
    # An expansion about the principal point plus a drift, in an image textured everywhere.
    k = synth.intrinsics(160, 120)
    xs, ys = synth.grid(160, 120)
    u = (0.1 * (xs - k.cx_px) + 0.3).astype(np.float32)
    v = (0.1 * (ys - k.cy_px) + 0.2).astype(np.float32)
    g = np.full_like(u, 100.0)
    figures = window_statistics(
        u, v, g, g, dt_s=0.125, config=flow_config(), intrinsics=k, omega_cam_rad_s=None
    )
    assert [n for n in FIELDS if getattr(figures, n) == 0.0] == []


def test_the_log_stores_every_figure_flat_and_reads_it_back() -> None:
    sample = FlowSample(10.0, 10.125, distinct(), compute_time_s=0.01)
    record = codec.loads(codec.dumps(sample))
    assert "figures" not in record
    assert {n: record[n] for n in FIELDS} == dataclasses.asdict(sample.figures)
    assert set(codec.dataclass_schema(FlowSample)["properties"]) == set(record)
    assert codec.from_dict(FlowSample, record) == sample


def test_a_log_written_before_a_figure_existed_reads_its_default() -> None:
    record = codec.to_dict(FlowSample(10.0, 10.125, distinct()))
    later = [f for f in dataclasses.fields(WindowFigures) if f.default is not dataclasses.MISSING]
    for f in later:
        del record[f.name]
    figures = codec.from_dict(FlowSample, record).figures
    assert all(getattr(figures, f.name) == f.default for f in later)


def test_the_aggregate_of_identical_samples_is_their_figures() -> None:
    figures = distinct()
    result = aggregate_samples(
        [FlowSample(0.875, 1.0, figures)] * 8, t_s=1.0, config=GuidanceConfig()
    )
    assert result.aggregate is not None
    assert dataclasses.asdict(result.aggregate.figures) == pytest.approx(
        dataclasses.asdict(figures)
    )
    midpoint = mean_figures([distinct(), distinct(0.2)])
    assert dataclasses.asdict(midpoint) == pytest.approx(dataclasses.asdict(distinct(0.1)))


def test_guidance_logs_every_figure_of_the_mean_as_a_documented_term() -> None:
    figures = distinct()
    out = Guidance(GuidanceConfig(), []).step(
        t_s=1.0, samples=[FlowSample(0.875, 1.0, figures)] * 8, vehicle=state(1.0)
    )
    assert {n: out.terms[n] for n in FIELDS} == pytest.approx(dataclasses.asdict(figures))
    assert set(FIELDS) <= set(TERMS)
