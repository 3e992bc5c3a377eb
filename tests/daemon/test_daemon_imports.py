"""The daemon's own process with a real camera loads neither numba nor LLVM (~220 MB resident
between them on x86-64); the flow worker loads them and chooses the CPU features every other
process chooses, so it loads the kernels the warm-up cached."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

# The daemon's start as `ofpilot run` makes it (the command's parser, the config checked, the
# supervisor imported), then what it has loaded.
_DAEMON_START = """
import json, sys
from ofpilot import cli
from ofpilot.commands.config import load_checked_config
import ofpilot.daemon.supervisor
cli.build_parser(("run",))
load_checked_config(sys.argv[1])
print(json.dumps({m: m in sys.modules for m in ("numba", "llvmlite", "ofpilot.flow.sample")}))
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
    assert loaded == {"numba": False, "llvmlite": False, "ofpilot.flow.sample": False}


def test_a_daemon_with_the_simulated_camera_loads_its_kernels(tmp_path: Path) -> None:
    loaded = json.loads(_python(_DAEMON_START, str(_config(tmp_path, "sim:l-shape"))))
    assert loaded["numba"] is True  # the rendered camera's kernels run in the daemon


def test_the_flow_worker_chooses_the_cpu_features_the_command_does() -> None:
    # Started by a daemon that did not choose (a real camera), the worker chooses itself,
    # and as the `ofpilot` command and the warm-up do: the same numba cache keys.
    assert _python(_WORKER_FEATURES) == _python(_CLI_FEATURES)
