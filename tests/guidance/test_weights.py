"""Sigmoid weights (eqs 25-27): ½ at the thresholds, monotone, σ_rl + σ_eta = 1."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ofpilot.guidance import GuidanceConfig, sigmoid_weights

DEFAULT = GuidanceConfig()
PAPER_LIKE = GuidanceConfig(k_eta=20.0, eta_eta0_1_s=3.0, k_wp=20.0, eta_wp0_1_s=2.0)
eta = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@pytest.mark.parametrize("cfg", [DEFAULT, PAPER_LIKE], ids=["default", "paper"])
def test_half_at_the_thresholds(cfg: GuidanceConfig) -> None:
    at_eta = sigmoid_weights(eta_sum_1_s=cfg.eta_eta0_1_s, config=cfg)
    assert at_eta.sigma_rl == pytest.approx(0.5)
    assert at_eta.sigma_eta == pytest.approx(0.5)
    assert sigmoid_weights(eta_sum_1_s=cfg.eta_wp0_1_s, config=cfg).sigma_wp == pytest.approx(0.5)


def test_three_regimes_of_figure_6() -> None:
    clear = sigmoid_weights(eta_sum_1_s=0.0, config=DEFAULT)
    near = sigmoid_weights(eta_sum_1_s=0.30, config=DEFAULT)
    ahead = sigmoid_weights(eta_sum_1_s=0.7, config=DEFAULT)
    assert clear.sigma_rl > 0.99
    assert clear.sigma_wp > 0.95
    assert near.sigma_rl > 0.7
    assert near.sigma_wp < 0.3
    assert ahead.sigma_eta > 0.99
    assert ahead.sigma_wp < 1e-3


@given(a=eta, b=eta)
def test_monotone_in_eta_sum(a: float, b: float) -> None:
    lo, hi = sorted((a, b))
    w_lo = sigmoid_weights(eta_sum_1_s=lo, config=DEFAULT)
    w_hi = sigmoid_weights(eta_sum_1_s=hi, config=DEFAULT)
    assert w_hi.sigma_eta >= w_lo.sigma_eta
    assert w_hi.sigma_rl <= w_lo.sigma_rl
    assert w_hi.sigma_wp <= w_lo.sigma_wp


@given(x=eta)
def test_balance_and_frontal_weights_sum_to_one_and_stay_in_range(x: float) -> None:
    w = sigmoid_weights(eta_sum_1_s=x, config=DEFAULT)
    assert w.sigma_rl + w.sigma_eta == pytest.approx(1.0, abs=1e-12)
    for v in (w.sigma_rl, w.sigma_eta, w.sigma_wp):
        assert 0.0 <= v <= 1.0
        assert math.isfinite(v)


def test_strictly_increasing_near_the_threshold() -> None:
    xs = [DEFAULT.eta_eta0_1_s + d for d in (-0.1, -0.05, 0.0, 0.05, 0.1)]
    ws = [sigmoid_weights(eta_sum_1_s=x, config=DEFAULT).sigma_eta for x in xs]
    assert all(b > a for a, b in itertools.pairwise(ws))
