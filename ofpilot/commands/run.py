"""``ofpilot run``: the daemon."""

from __future__ import annotations

import argparse
import asyncio
import signal
import time
from pathlib import Path
from typing import Any

import structlog

from ofpilot.config import OfpilotConfig, load_config

log = structlog.get_logger("ofpilot.run")


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "run",
        help="run the daemon: camera -> flow -> guidance -> autopilot, logged to MCAP",
        description="Fly the configured mission with optical-flow obstacle avoidance. By "
        "default ofpilot never arms or takes off: it streams hold-here setpoints and starts "
        "commanding when the operator switches the vehicle into OFFBOARD (PX4) or GUIDED "
        "(ArduPilot), and stops the moment the operator switches away. SIGTERM or Ctrl-C: "
        "hold, finish the log, exit 0.",
    )
    p.add_argument("--config", type=Path, help="TOML configuration file")
    p.add_argument("--no-record", action="store_true", help="do not write an MCAP log")
    p.set_defaults(func=run)


async def _serve(config: OfpilotConfig, *, record: bool) -> int:
    from ofpilot.daemon.supervisor import run_daemon
    from ofpilot.record import ThreadedRecorder

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    recorder = None
    if record and config.record.enabled:
        recorder = ThreadedRecorder.open(
            config.record.directory,
            config=config.record,
            resolved_config=config.model_dump(mode="json"),
            clock=time.monotonic,
        )
        log.info("recording", directory=config.record.directory)
    # A task, not a bare coroutine: a link that fails before the daemon awaits it must not
    # leave a never-awaited coroutine behind.
    shutdown = asyncio.create_task(stop.wait(), name="shutdown-signal")
    try:
        return await run_daemon(
            config, shutdown=shutdown, clock=time.monotonic, recorder=recorder
        )
    finally:
        shutdown.cancel()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)


def run(args: argparse.Namespace) -> int:
    # Bad configuration fails here, before anything connects (ConfigError -> exit 2).
    config = load_config(args.config)
    return asyncio.run(_serve(config, record=not args.no_record))
