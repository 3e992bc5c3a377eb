"""``ofpilot run``: the daemon."""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog

from ofpilot.commands.config import load_checked_config
from ofpilot.config import OfpilotConfig
from ofpilot.errors import ConfigError

if TYPE_CHECKING:
    from ofpilot.daemon.status import TerminalStatus
    from ofpilot.record import ThreadedRecorder
    from ofpilot.record.live import LiveView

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
    p.add_argument(
        "--live",
        nargs="?",
        const="",
        default=None,
        metavar="HOST:PORT",
        help="serve the flight live to Foxglove (WebSocket; default record.live_host:"
        "live_port, 127.0.0.1:8765): the channels the log has, as they are written",
    )
    p.add_argument(
        "--no-status",
        action="store_true",
        help="no status line on the terminal (it is shown only when stdout is a terminal "
        "and never under systemd; daemon.status_line = false turns it off too)",
    )
    p.set_defaults(func=run)


def _open_recorder(
    config: OfpilotConfig, *, origin: str, live: LiveView | None = None
) -> ThreadedRecorder:
    """The MCAP log, opened (its first file created) before anything connects: a log
    directory that cannot be created or written is bad configuration, not a crash."""
    from ofpilot.record import ThreadedRecorder

    directory = config.record.directory
    try:
        recorder = ThreadedRecorder.open(
            directory,
            config=config.record,
            resolved_config=config.model_dump(mode="json"),
            clock=time.monotonic,
            live=live,
        )
    except OSError as e:
        raise ConfigError(
            f"{origin}: record.directory: cannot write logs to {directory!r}: "
            f"{e.strerror or e} (choose another directory, or run with --no-record)"
        ) from None
    log.info("recording", directory=directory)
    return recorder


def _live_only_recorder(config: OfpilotConfig, live: LiveView) -> ThreadedRecorder:
    """Recording off and the live view on: a recorder that writes to nowhere but the view
    (the null device; kept open to the end of the process)."""
    from ofpilot.record import Recorder, ThreadedRecorder

    rec = Recorder(
        open(os.devnull, "wb"),  # noqa: SIM115
        config=config.record,
        resolved_config=config.model_dump(mode="json"),
        live=live,
    )
    return ThreadedRecorder(rec, clock=time.monotonic, queue_size=config.record.queue_size)


def _start_live(config: OfpilotConfig, cli: str | None) -> LiveView | None:
    """The live view, if asked for (``record.live`` or ``--live [HOST:PORT]``). One that
    cannot start is one warning line, and the daemon flies without it."""
    from ofpilot.record.encode import channel_spec, recorded_topics
    from ofpilot.record.live import LiveView, LiveViewError, parse_address

    rc = config.record
    if cli is None and not rc.live:
        return None
    try:
        host, port = parse_address(cli or "", host=rc.live_host, port=rc.live_port)
    except ValueError as e:
        raise ConfigError(f"--live: {e}") from None
    try:
        channels = [channel_spec(topic) for topic in recorded_topics()]
        live = LiveView.start(host=host, port=port, channels=channels)
    except LiveViewError as e:
        log.warning("live_view_unavailable", error=str(e), message="flying on without it")
        return None
    log.info("live_view", url=live.url, layout="foxglove/ofpilot-layout.json")
    return live


def _open_status(config: OfpilotConfig, *, wanted: bool) -> TerminalStatus | None:
    """The status line on stdout, when there is a person's terminal there; log lines (on
    stderr, often the same terminal) clear it and have it drawn again under them."""
    from ofpilot.daemon.status import TerminalStatus, status_wanted
    from ofpilot.logs import set_line_guard

    if not status_wanted(sys.stdout, os.environ, enabled=wanted and config.daemon.status_line):
        return None
    status = TerminalStatus(sys.stdout)
    set_line_guard(status.around_log_line)
    return status


def _close_status(status: TerminalStatus | None) -> None:
    from ofpilot.logs import set_line_guard

    if status is not None:
        set_line_guard(None)
        status.close()


async def _serve(
    config: OfpilotConfig,
    *,
    record: bool,
    origin: str,
    status_line: bool = True,
    live_address: str | None = None,
) -> int:
    from ofpilot.daemon.notify import ServiceNotifier
    from ofpilot.daemon.supervisor import run_daemon

    live = _start_live(config, live_address)
    recorder: ThreadedRecorder | None = None
    try:
        if record and config.record.enabled:
            recorder = _open_recorder(config, origin=origin, live=live)
        elif live is not None:
            recorder = _live_only_recorder(config, live)
    except BaseException:
        if live is not None:
            live.close()
        raise
    status = _open_status(config, wanted=status_line)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    # A task, not a bare coroutine: a link that fails before the daemon awaits it must not
    # leave a never-awaited coroutine behind.
    shutdown = asyncio.create_task(stop.wait(), name="shutdown-signal")
    notifier = ServiceNotifier.from_environ(os.environ)  # systemd's Type=notify, WatchdogSec
    try:
        return await run_daemon(
            config,
            shutdown=shutdown,
            clock=time.monotonic,
            recorder=recorder,
            status=status,
            notifier=notifier,
        )
    finally:
        if notifier is not None:
            notifier.close()
        _close_status(status)
        if live is not None:
            live.close()  # run_daemon has closed the recorder: nothing more to serve
        shutdown.cancel()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)


def run(args: argparse.Namespace) -> int:
    # Bad configuration fails here, before anything connects (ConfigError -> exit 2).
    # So does a log directory that cannot be written (opened first thing in _serve).
    config = load_checked_config(args.config)
    origin = "defaults" if args.config is None else str(args.config)
    return asyncio.run(
        _serve(
            config,
            record=not args.no_record,
            origin=origin,
            status_line=not args.no_status,
            live_address=args.live,
        )
    )
