"""A SIGKILLed writer leaves a log that reads back up to its last complete chunk."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile
from mcap.records import Message
from mcap.stream_reader import StreamReader

from ofpilot.record import LogError, LogReader, codec

WRITER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from ofpilot.messages import Setpoint
    from ofpilot.record import Recorder
    from ofpilot.record.config import RecordConfig
    from tests.record._flight import texture, vehicle_state

    path = sys.argv[1]
    rec = Recorder.open(path, config=RecordConfig(chunk_size_kib=8), resolved_config={"x": 1})
    rec.metadata("ofpilot.run", {"seed": "5"})
    frame = texture(5)
    i = 0
    announced = False
    while True:  # until killed
        t = i / 16
        rec.telemetry(vehicle_state(t))
        rec.setpoint(Setpoint(t, 1.0, 2.0, -1.5, 0.0))
        if i % 2 == 0:
            rec.frame(t, frame)
        i += 1
        if not announced and rec._stream.tell() > 1_500_000:
            print("ready", flush=True)
            announced = True
    """
)


@pytest.fixture(scope="module")
def killed_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("crash") / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)],
        stdout=subprocess.PIPE,
        cwd=Path(__file__).parents[2],
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    return path


def test_the_mcap_library_reads_a_killed_log_up_to_its_last_chunk(killed_log: Path) -> None:
    messages = []
    with killed_log.open("rb") as f:
        try:
            # No footer, no summary: read the data section linearly until it breaks off.
            for record in StreamReader(f, record_size_limit=1 << 28).records:
                if isinstance(record, Message):
                    messages.append(record)
        except EndOfFile:
            pass
    assert len(messages) > 100
    sequences: dict[int, list[int]] = {}
    for m in messages:
        sequences.setdefault(m.channel_id, []).append(m.sequence)
    for seq in sequences.values():  # a prefix of what was written: nothing missing before the cut
        assert seq == list(range(seq[0], seq[0] + len(seq)))


def test_ofpilot_refuses_it_plainly_and_recovers_it_on_request(killed_log: Path) -> None:
    with pytest.raises(LogError, match=r"truncated.*--recover"):
        LogReader(killed_log)
    reader = LogReader(killed_log, recover=True)
    assert not reader.complete
    entries = list(reader.entries())
    assert reader.truncated_at is not None
    assert reader.chunks > 10
    assert entries[0].topic == codec.TOPIC_CONFIG
    assert entries[0].value == {"x": 1}
    assert reader.metadata() == {"ofpilot.run": {"seed": "5"}}
    times = [e.value.time_s for e in entries if e.topic == codec.TOPIC_TELEMETRY]
    assert times == [i / 16 for i in range(len(times))]
    assert len(times) > 50
    frames = [e.value for e in entries if e.topic == codec.TOPIC_FRAME]
    assert frames[-1].image().shape == (240, 640, 3)
