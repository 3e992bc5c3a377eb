"""The daemon's own process with a real camera loads neither numba nor LLVM (~220 MB resident
between them on x86-64); with the simulator's camera it chooses numba's CPU features before
the first kernel, as every other process does; the flow worker loads them and chooses those
features itself, so each process loads the kernels the warm-up cached."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ofpilot.cpu import _may_have_avx512

# `ofpilot run` as the command line starts it (cli.main: the parser, the CPU-feature choice),
# its command swapped for one that does what the real one does before connecting (the config
# checked) and imports every module the daemon loads later, then says what is loaded.
_DAEMON_START = """
import json, os, sys
import ofpilot.commands.run as command

def run(args):
    command.load_checked_config(args.config)
    import ofpilot.daemon.notify, ofpilot.daemon.status, ofpilot.daemon.supervisor
    import ofpilot.link.mavlink_backend, ofpilot.link.mavsdk_backend
    import ofpilot.pose.autopilot_truth, ofpilot.pose.mocap, ofpilot.pose.udp_json
    import ofpilot.record, ofpilot.record.encode, ofpilot.record.live
    loaded = {m: m in sys.modules for m in ("numba", "llvmlite", "ofpilot.flow.sample")}
    print(json.dumps({**loaded, "features": os.environ.get("NUMBA_CPU_FEATURES")}))
    return 0

command.run = run
from ofpilot import cli
sys.exit(cli.main(["run", "--config", sys.argv[1]]))
"""

_WORKER_FEATURES = """
import json, os
from ofpilot.camera.config import CameraConfig
from ofpilot.daemon.flow_worker import _init_worker
from ofpilot.flow.config import FlowConfig
_init_worker(FlowConfig().model_dump_json(), CameraConfig().intrinsics(), 0.0)
print(json.dumps(os.environ.get("NUMBA_CPU_FEATURES")))
"""

_CLI_FEATURES = """
import json, os
from ofpilot.cpu import prefer_512_bit_vectors
prefer_512_bit_vectors()
print(json.dumps(os.environ.get("NUMBA_CPU_FEATURES")))
"""


def _python(code: str, *args: str) -> str:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CPU_FEATURES"}
    out = subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1]


def _config(tmp_path: Path, source: str) -> Path:
    path = tmp_path / "ofpilot.toml"
    path.write_text(f'[camera]\nsource = "{source}"\n')
    return path


def test_a_daemon_with_a_real_camera_loads_no_numba_and_no_llvm(tmp_path: Path) -> None:
    loaded = json.loads(_python(_DAEMON_START, str(_config(tmp_path, "/dev/video0"))))
    assert loaded == {
        "numba": False,
        "llvmlite": False,
        "ofpilot.flow.sample": False,
        "features": None,
    }


def test_a_daemon_with_the_simulated_camera_chooses_the_features_its_kernels_need(
    tmp_path: Path,
) -> None:
    loaded = json.loads(_python(_DAEMON_START, str(_config(tmp_path, "sim:l-shape"))))
    assert loaded["numba"] is True  # the rendered camera's kernels run in the daemon
    # Chosen before they loaded, as the command and the warm-up choose: the cached kernels.
    assert loaded["features"] == json.loads(_python(_CLI_FEATURES))


@pytest.mark.skipif(
    not _may_have_avx512(), reason="no AVX-512 here: every process keeps numba's default features"
)
def test_the_flow_worker_chooses_the_cpu_features_the_command_does() -> None:
    # Started by a daemon that did not choose (a real camera), the worker chooses itself,
    # and as the `ofpilot` command and the warm-up do: the same numba cache keys.
    features = _python(_WORKER_FEATURES)
    assert json.loads(features) is not None
    assert features == _python(_CLI_FEATURES)
