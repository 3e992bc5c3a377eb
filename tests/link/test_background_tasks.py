"""A backend's own tasks (heartbeats out, link health) run beside the daemon's task tree: a
crash in one must end the subscriptions that depend on it, not leave them waiting forever."""

from __future__ import annotations

import asyncio

import pytest

from ofpilot.link import LinkError, SetpointStreamer, open_link
from ofpilot.link.mavlink_backend import MavlinkLink
from ofpilot.link.topic import Topic

from .conftest import Rig


async def test_a_failed_topic_raises_in_every_subscription_now_and_later() -> None:
    topic: Topic[int] = Topic("t")
    early = topic.subscribe()
    pending = asyncio.ensure_future(anext(early))
    await asyncio.sleep(0)
    topic.publish(1)
    assert await pending == 1
    topic.fail(LinkError("TASK_FAILED", "link-heartbeat"))
    with pytest.raises(LinkError, match="link-heartbeat"):
        await anext(early)
    with pytest.raises(LinkError, match="link-heartbeat"):
        await anext(topic.subscribe())


async def test_a_crashed_heartbeat_loop_ends_the_stream_with_a_link_error(
    px4_rig: Rig, monkeypatch: pytest.MonkeyPatch
) -> None:
    async def heartbeat_crashes(self: MavlinkLink) -> None:
        await asyncio.sleep(0.3)
        raise RuntimeError("heartbeat encoder broke")

    monkeypatch.setattr(MavlinkLink, "_heartbeat_loop", heartbeat_crashes)
    config = px4_rig.link_config(backend="pymavlink")
    loop = asyncio.get_running_loop()
    async with open_link(config, clock=loop.time) as link:
        streamer = SetpointStreamer(link, config, clock=loop.time)
        async with asyncio.timeout(20):  # a bound on a hang (the defect), not a rate
            with pytest.raises(ExceptionGroup) as failed:
                await streamer.run()
            with pytest.raises(LinkError) as health:
                async for _ in link.link_healths():
                    pass
    # Each of the streamer's stages reading the link ends with the one error.
    errors = {id(e): e for e in failed.value.exceptions}
    (error,) = errors.values()
    assert isinstance(error, LinkError)
    assert (error.result, error.origin) == ("TASK_FAILED", "link-heartbeat")
    assert "heartbeat encoder broke" in str(error)
    assert health.value is error
