"""The relay's gate, stepped through time by hand: the rate cap, each pose once, staleness."""

from __future__ import annotations

import itertools
import random

import pytest

from ofpilot.messages import ExternalPose
from ofpilot.pose.gate import BURST, PoseGate


def pose(t: float) -> ExternalPose:
    return ExternalPose(t, t + 0.002, t, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0)


def test_a_faster_source_is_thinned_to_the_rate_each_pose_sent_as_it_arrives() -> None:
    g = PoseGate(rate_hz=50.0, stale_s=0.5, start_s=0.0)
    sent: list[tuple[float, ExternalPose]] = []
    for i in range(200):  # 200 Hz for 1 s, the sender looking on every arrival
        t = i * 0.005
        g.offer(pose(t))
        p = g.take(t + 0.001)
        if p is not None:
            sent.append((t + 0.001, p))
        assert g.take(t + 0.004) is None  # looked at: never sent later
    assert 49 <= len(sent) <= 52
    times = [p.time_s for _, p in sent]
    assert len(set(times)) == len(times)  # never a pose twice
    assert all(at - p.time_s <= 0.0011 for at, p in sent)  # sent on arrival, never held
    # No more than the rate in any stretch: n poses take at least (n - BURST) periods.
    for i, j in itertools.combinations(range(len(times)), 2):
        assert times[j] - times[i] >= (j - i - BURST) * 0.02 - 0.006
    assert g.skipped == 200 - len(sent)


def test_a_source_at_the_rate_with_jitter_is_relayed_whole_and_at_once() -> None:
    g = PoseGate(rate_hz=100.0, stale_s=0.5, start_s=0.0)
    rng = random.Random(3)
    sent = 0
    for i in range(1, 501):  # 100 Hz, +-3 ms of jitter
        t = i * 0.01 + rng.uniform(-0.003, 0.003)
        g.offer(pose(t))
        if g.take(t) is not None:
            sent += 1
    assert sent == 500
    assert g.skipped == 0


def test_a_slower_source_is_relayed_pose_by_pose_never_twice() -> None:
    g = PoseGate(rate_hz=50.0, stale_s=0.5, start_s=0.0)
    out = []
    for i in range(30):  # 30 Hz, the sender ticking at 1 kHz
        g.offer(pose(i / 30))
        for k in range(33):
            p = g.take(i / 30 + k / 1000)
            if p is not None:
                out.append(p.time_s)
    assert out == [i / 30 for i in range(30)]


def test_stale_after_stale_s_without_a_pose_and_fresh_with_the_next() -> None:
    g = PoseGate(rate_hz=50.0, stale_s=0.5, start_s=10.0)
    assert g.check(10.4) == []
    assert g.next_check_s(10.4) == pytest.approx(10.5, abs=1e-5)
    [e] = g.check(10.51)
    assert e.name == "stale"
    assert e.detail["reason"] == "no pose received yet"
    assert g.check(10.6) == []  # said once
    g.offer(pose(10.7))
    [e] = g.check(10.71)
    assert e.name == "fresh"
    assert e.detail["stale_for_s"] == pytest.approx(0.2)
    assert g.check(11.1) == []
    [e] = g.check(11.25)  # 0.55 s since the capture at 10.7
    assert e.name == "stale"
    assert e.detail["age_s"] == pytest.approx(0.55)


def test_an_old_pose_does_not_end_staleness() -> None:
    g = PoseGate(rate_hz=50.0, stale_s=0.5, start_s=0.0)
    g.offer(pose(0.1))
    assert g.check(0.7)[0].name == "stale"
    g.offer(pose(0.15))  # newer, yet captured 0.6 s ago
    assert g.check(0.75) == []
    assert g.stale


def test_a_pose_no_newer_than_the_newest_is_dropped() -> None:
    g = PoseGate(rate_hz=50.0, stale_s=0.5, start_s=0.0)
    assert g.offer(pose(1.0))
    assert not g.offer(pose(1.0))
    assert not g.offer(pose(0.9))
    assert g.out_of_order == 2
    assert g.take(1.0) is not None
    assert g.take(2.0) is None  # sent already


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="positive"):
        PoseGate(rate_hz=0.0, stale_s=0.5, start_s=0.0)
