"""The live view: the recorder's channels served to Foxglove as they are written, checked with
a WebSocket client speaking Foxglove's protocol; a port that cannot be had costs one log line."""

from __future__ import annotations

import asyncio
import base64
import io
import json
import socket
import struct
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
from structlog.testing import capture_logs

pytest.importorskip("websockets")
from websockets.asyncio.client import ClientConnection, connect

from ofpilot.config import OfpilotConfig
from ofpilot.guidance import Guidance
from ofpilot.record import LogReader, Recorder, ThreadedRecorder
from ofpilot.record.config import RecordConfig
from ofpilot.record.encode import channel_spec, recorded_topics
from ofpilot.record.live import LiveView, LiveViewError, parse_address
from ofpilot.record.summary import summarize
from tests.record._flight import CONFIG, WAYPOINTS, estimator, fly

SUBPROTOCOL = "foxglove.sdk.v1"


@pytest.fixture
async def live() -> AsyncIterator[LiveView]:
    view = LiveView.start(host="127.0.0.1", port=0)  # an ephemeral port
    try:
        yield view
    finally:
        view.close()


async def _viewer(view: LiveView) -> ClientConnection:
    ws = await connect(view.url, subprotocols=[SUBPROTOCOL])  # type: ignore[list-item]
    info = json.loads(await asyncio.wait_for(ws.recv(), 5))
    assert info["op"] == "serverInfo"
    return ws


async def _advertised(ws: ClientConnection, topics: set[str]) -> dict[str, dict[str, Any]]:
    """The channels advertised until every one of ``topics`` has been, by topic."""
    seen: dict[str, dict[str, Any]] = {}
    while not topics <= set(seen):
        msg = await asyncio.wait_for(ws.recv(), 5)
        if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
            for ch in json.loads(msg)["channels"]:
                seen[ch["topic"]] = ch
    return seen


async def _messages(ws: ClientConnection, n: int) -> list[tuple[int, int, bytes]]:
    """The next ``n`` message-data frames: (subscription id, log time ns, payload)."""
    out = []
    while len(out) < n:
        msg = await asyncio.wait_for(ws.recv(), 5)
        if isinstance(msg, bytes) and msg[0] == 1:  # opcode 1: message data
            sub, t_ns = struct.unpack_from("<IQ", msg, 1)
            out.append((sub, t_ns, msg[13:]))
    return out


async def test_a_viewer_sees_every_channel_the_log_has_with_its_schema(
    live: LiveView, tmp_path: Path
) -> None:
    ws = await _viewer(live)
    path = tmp_path / "flight.mcap"
    rec = ThreadedRecorder.open(
        path, config=RecordConfig(), resolved_config=CONFIG.model_dump(mode="json"), live=live
    )
    fly(rec, estimator=estimator(), guidance=Guidance(CONFIG.guidance, WAYPOINTS), seconds=2)
    rec.close()
    logged = summarize(LogReader(path)).channels
    channels = await _advertised(ws, set(logged))
    assert set(channels) == set(logged)
    for topic, ch in channels.items():
        assert ch["schemaName"] == logged[topic].schema, topic
    # Protobuf schemas travel base64-encoded, JSON schemas as text: both as the log has them.
    assert channels["/vehicle/pose"]["encoding"] == "protobuf"
    assert base64.b64decode(channels["/vehicle/pose"]["schema"])
    assert json.loads(channels["/vehicle/state"]["schema"])["title"] == "ofpilot.VehicleState"
    await ws.close()


async def test_a_viewer_subscribing_as_channels_appear_gets_every_one_of_them(
    tmp_path: Path,
) -> None:
    """The Foxglove app subscribes to a channel as soon as it is advertised, once. foxglove-sdk
    refuses such a subscription to a channel created while the viewer is connected now and
    then; channels declared at start are advertised to it on connecting instead."""
    specs = [channel_spec(t) for t in recorded_topics()]
    view = LiveView.start(host="127.0.0.1", port=0, channels=specs)
    try:
        ws = await _viewer(view)
        channels = await _advertised(ws, {s.topic for s in specs})
        subs = [{"id": ch["id"], "channelId": ch["id"]} for ch in channels.values()]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        await asyncio.sleep(0.3)
        path = tmp_path / "flight.mcap"
        rec = ThreadedRecorder.open(
            path, config=RecordConfig(), resolved_config=CONFIG.model_dump(mode="json"), live=view
        )
        guidance = Guidance(CONFIG.guidance, WAYPOINTS)
        fly(rec, estimator=estimator(), guidance=guidance, seconds=2)
        rec.close()
        logged = set(summarize(LogReader(path)).channels)
        topic_of = {ch["id"]: topic for topic, ch in channels.items()}
        got: set[str] = set()
        refused: list[str] = []
        while got != logged:
            msg = await asyncio.wait_for(ws.recv(), 5)
            if isinstance(msg, bytes) and msg[0] == 1:
                got.add(topic_of[struct.unpack_from("<I", msg, 1)[0]])
            elif isinstance(msg, str) and json.loads(msg)["op"] == "status":
                refused.append(json.loads(msg)["message"])
        assert not refused
        await ws.close()
    finally:
        view.close()


async def test_a_subscriber_gets_the_logged_bytes_and_a_late_one_the_configuration(
    live: LiveView,
) -> None:
    rec = Recorder(io.BytesIO(), config=RecordConfig(), resolved_config={"k": 1}, live=live)
    from tests.record._flight import vehicle_state

    rec.telemetry(vehicle_state(10.0))  # the configuration goes first, then the state
    ws = await _viewer(live)  # a viewer that connects after the configuration was sent
    channels = await _advertised(ws, {"/vehicle/state", "/ofpilot/config"})
    subs = {"/vehicle/state": 1, "/ofpilot/config": 2}
    await ws.send(
        json.dumps(
            {
                "op": "subscribe",
                "subscriptions": [
                    {"id": sid, "channelId": channels[t]["id"]} for t, sid in subs.items()
                ],
            }
        )
    )
    await asyncio.sleep(0.3)
    rec.telemetry(vehicle_state(10.5))
    rec.telemetry(vehicle_state(11.2))  # past the latch period: the configuration again
    got = await _messages(ws, 3)
    states = [json.loads(p) for s, _, p in got if s == 1]
    assert [s["time_s"] for s in states] == [10.5, 11.2]
    assert [t for s, t, _ in got if s == 1] == [10_500_000_000, 11_200_000_000]  # log time
    assert [json.loads(p) for s, _, p in got if s == 2] == [{"k": 1}]
    rec.close()
    await ws.close()


def test_a_taken_port_is_an_error_naming_it() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(LiveViewError, match=f"127.0.0.1:{port}"):
            LiveView.start(host="127.0.0.1", port=port)


async def test_the_daemon_flies_on_when_the_live_view_cannot_start() -> None:
    from ofpilot.commands.run import _start_live

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        config = OfpilotConfig.model_validate({"record": {"live": True, "live_port": port}})
        with capture_logs() as logs:
            assert _start_live(config, None) is None
    assert [e["event"] for e in logs] == ["live_view_unavailable"]
    assert logs[0]["log_level"] == "warning"


async def test_off_by_default_and_on_localhost_when_asked() -> None:
    from ofpilot.commands.run import _start_live

    assert _start_live(OfpilotConfig(), None) is None
    config = OfpilotConfig.model_validate({"record": {"live_port": 0}})
    view = _start_live(config, "")  # --live with no address
    assert view is not None
    try:
        assert view.host == "127.0.0.1"
        assert view.url == f"ws://127.0.0.1:{view.port}"
    finally:
        view.close()


@pytest.mark.parametrize(
    ("text", "address"),
    [
        ("", ("127.0.0.1", 8765)),
        ("0.0.0.0:9000", ("0.0.0.0", 9000)),
        (":9000", ("127.0.0.1", 9000)),
        ("9000", ("127.0.0.1", 9000)),
        ("192.168.1.5", ("192.168.1.5", 8765)),
        ("[::1]:9000", ("::1", 9000)),
    ],
)
def test_live_addresses(text: str, address: tuple[str, int]) -> None:
    assert parse_address(text, host="127.0.0.1", port=8765) == address


@pytest.mark.parametrize("text", ["host:port", "1.2.3.4:70000", "[::1"])
def test_bad_live_addresses(text: str) -> None:
    with pytest.raises(ValueError, match=r"port|HOST:PORT"):
        parse_address(text, host="127.0.0.1", port=8765)
