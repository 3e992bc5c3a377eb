"""Reduce the flow samples since the previous guidance tick to one set of window figures.

Flow runs at the camera's rate (8 Hz by default), guidance at 1 Hz: each tick receives every
``FlowSample`` produced since the previous one. A sample is *used* when, checked in this order,

1. it is ``valid`` (the flow step trusted it);
2. every number in it is finite;
3. it is fresh: ``t_s - t_curr_s <= max_sample_age_s`` (age of its newer frame at the tick);
4. its ``quality >= min_quality``.

Invalid, stale and low-quality samples are left out and the rest are used. A sample that
claims to be valid but holds NaN or inf is not left out quietly: the flow step broke its
contract, so the whole tick holds (``flow samples non-finite``) whatever the other samples say.

The used samples are reduced to their arithmetic **mean**, field by field (each sample counts
the same; at 8 Hz and 1 Hz that averages about eight frame pairs, which also smooths the noise
a single pair carries). If no sample is used the tick holds: with no samples at all the reason
is ``no flow samples``; otherwise it is the reason the *last* sample in the sequence (the
newest, as the flow worker delivers them in order) was left out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from enum import StrEnum

from ofpilot.guidance.config import GuidanceConfig
from ofpilot.messages import FlowSample, WindowFigures


class HoldReason(StrEnum):
    """Why guidance returned ``Hold``: the ``Hold.reason`` strings, stable for logs and tests."""

    NON_FINITE_INPUT = "non-finite input"
    """The tick time or the vehicle state holds NaN or inf."""
    VEHICLE_STATE_STALE = "vehicle state stale"
    """The vehicle state is older than ``max_vehicle_state_age_s`` at the tick."""
    TIME_NOT_ADVANCING = "tick time not after previous tick"
    """``t_s`` is not later than the previous tick's."""
    GOAL_REACHED = "goal reached"
    """The last waypoint was reached."""
    NO_FLOW = "no flow samples"
    """No flow sample arrived since the previous tick."""
    FLOW_INVALID = "flow samples invalid"
    """The flow step marked the newest sample invalid (``FlowSample.reason`` says why)."""
    FLOW_NON_FINITE = "flow samples non-finite"
    """A sample marked valid holds NaN or inf (the whole tick holds)."""
    FLOW_STALE = "flow samples stale"
    """The newest sample is older than ``max_sample_age_s``."""
    FLOW_LOW_QUALITY = "flow quality below gate"
    """The newest sample's quality is below ``min_quality``."""
    LOW_TEXTURE = "texture below gate"
    """Too little of the horizontal window is textured to trust its flow (texture gate)."""
    NON_FINITE_OUTPUT = "non-finite guidance output"
    """The law produced NaN or inf (gains or inputs far outside physical ranges)."""


@dataclass(frozen=True, slots=True)
class FlowAggregate:
    """The mean of the used samples' window figures, and how old the newest of them is."""

    figures: WindowFigures
    newest_age_s: float
    """Age of the newest used sample's newer frame at the tick, s."""


@dataclass(frozen=True, slots=True)
class AggregateResult:
    """The aggregate (``None`` when nothing was usable), the reason, and what was left out."""

    aggregate: FlowAggregate | None
    reason: HoldReason | None
    n_samples: int
    n_used: int
    n_invalid: int
    n_non_finite: int
    n_stale: int
    n_low_quality: int


def _is_finite_number(value: object) -> bool:
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def _rejection(sample: FlowSample, *, t_s: float, config: GuidanceConfig) -> HoldReason | None:
    if not sample.valid:
        return HoldReason.FLOW_INVALID
    numbers = [getattr(sample.figures, f.name) for f in fields(WindowFigures)]
    numbers += [sample.t_prev_s, sample.t_curr_s, sample.compute_time_s]
    if not all(_is_finite_number(v) for v in numbers):
        return HoldReason.FLOW_NON_FINITE
    if t_s - sample.t_curr_s > config.max_sample_age_s:
        return HoldReason.FLOW_STALE
    if sample.figures.quality < config.min_quality:
        return HoldReason.FLOW_LOW_QUALITY
    return None


def mean_figures(figures: Sequence[WindowFigures]) -> WindowFigures:
    """The field-by-field arithmetic mean of one or more sets of window figures."""
    n = len(figures)
    return WindowFigures(
        *(sum(float(getattr(x, f.name)) for x in figures) / n for f in fields(WindowFigures))
    )


def aggregate_samples(
    samples: Sequence[FlowSample], *, t_s: float, config: GuidanceConfig
) -> AggregateResult:
    """Filter and average the flow samples of one tick (see the module docstring).

    Parameters
    ----------
    samples
        Every ``FlowSample`` since the previous tick, oldest first.
    t_s
        The tick time, s, on the same clock as the samples' stamps.
    config
        Supplies ``max_sample_age_s`` and ``min_quality``.
    """
    used: list[FlowSample] = []
    counts = dict.fromkeys(HoldReason, 0)
    last_reason: HoldReason | None = None
    for sample in samples:
        last_reason = _rejection(sample, t_s=t_s, config=config)
        if last_reason is None:
            used.append(sample)
        else:
            counts[last_reason] += 1
    reason: HoldReason | None = None
    aggregate: FlowAggregate | None = None
    if not samples:
        reason = HoldReason.NO_FLOW
    elif counts[HoldReason.FLOW_NON_FINITE]:
        reason = HoldReason.FLOW_NON_FINITE
        used = []
    elif not used:
        reason = last_reason
    else:
        newest = max(s.t_curr_s for s in used)
        aggregate = FlowAggregate(mean_figures([s.figures for s in used]), t_s - newest)
    return AggregateResult(
        aggregate=aggregate,
        reason=reason,
        n_samples=len(samples),
        n_used=len(used),
        n_invalid=counts[HoldReason.FLOW_INVALID],
        n_non_finite=counts[HoldReason.FLOW_NON_FINITE],
        n_stale=counts[HoldReason.FLOW_STALE],
        n_low_quality=counts[HoldReason.FLOW_LOW_QUALITY],
    )
