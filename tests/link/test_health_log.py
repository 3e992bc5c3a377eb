"""How the link's health changes are logged."""

from __future__ import annotations

import math


def test_the_link_coming_up_is_news_and_going_down_a_warning() -> None:
    import structlog

    from ofpilot.link.topic import TelemetryTopics

    link = TelemetryTopics()
    with structlog.testing.capture_logs() as logs:
        link._publish_health(
            link._health_sample(1.0, connected=True, heartbeat_age_s=0.2, bad_frames=0)
        )
        link._publish_health(
            link._health_sample(5.0, connected=False, heartbeat_age_s=math.inf, bad_frames=0)
        )
    assert [(e["event"], e["log_level"], e["heartbeat_age_s"]) for e in logs] == [
        ("link_up", "info", 0.2),
        ("link_lost", "warning", None),
    ]
