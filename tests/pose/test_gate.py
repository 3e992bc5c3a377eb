"""The relay's gate, stepped through time by hand: the rate cap, each pose once, staleness."""

from __future__ import annotations

import itertools

import pytest

from ofpilot.messages import ExternalPose
from ofpilot.pose.gate import PoseGate


def pose(t: float) -> ExternalPose:
    return ExternalPose(t, t + 0.002, t, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0)


def test_a_faster_source_is_capped_at_the_rate_and_the_newest_pose_goes_out() -> None:
    g = PoseGate(rate_hz=50.0, stale_s=0.5, start_s=0.0)
    sent: list[ExternalPose] = []
    t = 0.0
    for i in range(200):  # 200 Hz for 1 s, the sender checking on every arrival
        t = i * 0.005
        g.offer(pose(t))
        p = g.take(t + 0.002)
        if p is not None:
            sent.append(p)
        # and when the gate says the held pose's turn comes, before the next arrival
        nxt = g.next_check_s(t + 0.002)
        if nxt < t + 0.005:
            p = g.take(nxt)
            if p is not None:
                sent.append(p)
    assert 48 <= len(sent) <= 51
    times = [p.time_s for p in sent]
    assert len(set(times)) == len(times)  # never a pose twice
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert min(gaps) >= 0.02 - 1e-9
    assert g.superseded > 100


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
