"""Structured logging set-up (structlog). Called once by ``main``; libraries only log."""

from __future__ import annotations

import contextlib
import enum
import logging
import sys
import threading
from collections.abc import Callable
from contextlib import AbstractContextManager

import structlog

LineGuard = Callable[[], AbstractContextManager[None]]
_line_guard: LineGuard | None = None


def set_line_guard(guard: LineGuard | None) -> None:
    """Wrap every log line written from now on in ``guard()`` (None: no wrapping): a status
    line on the same terminal clears itself for it and is drawn again under it."""
    global _line_guard
    _line_guard = guard


class _GuardedPrintLogger(structlog.PrintLogger):
    def msg(self, message: str) -> None:
        guard = _line_guard
        with guard() if guard is not None else contextlib.nullcontext():
            super().msg(message)

    log = debug = info = warn = warning = msg
    fatal = failure = err = error = critical = exception = msg


def _stderr_logger(*_args: object) -> structlog.PrintLogger:
    return _GuardedPrintLogger(file=sys.stderr)


def _plain_enums(
    _logger: object, _method: str, event_dict: structlog.types.EventDict
) -> structlog.types.EventDict:
    """Enum fields as their values: ``reason=no flow samples``, not the repr
    ``<HoldReason.NO_FLOW: 'no flow samples'>`` the console renderer makes of some."""
    for key, value in event_dict.items():
        if isinstance(value, enum.Enum):
            event_dict[key] = value.value
    return event_dict


def configure_logging(*, level: str = "info", json: bool = False) -> None:
    """Route structlog to stderr, as key=value lines (or JSON lines for journald/machines)."""
    lvl = logging.getLevelNamesMapping().get(level.upper(), logging.INFO)
    renderer: structlog.types.Processor = (
        structlog.processors.JSONRenderer() if json else structlog.dev.ConsoleRenderer(colors=False)
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.StackInfoRenderer(),
            structlog.processors.format_exc_info,
            _plain_enums,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(lvl),
        # sys.stderr looked up per logger, not bound once: it may be replaced (tests, redirects).
        logger_factory=_stderr_logger,
        cache_logger_on_first_use=False,
    )


class RepeatLimiter:
    """Says whether a line may be logged: the first of its text, then at most once per
    ``period_s``; the repeats held back in between are counted and handed to the next one
    logged. Thread-safe (MAVSDK logs from its own threads); time is an argument."""

    def __init__(self, *, period_s: float, max_lines: int = 256) -> None:
        self.period_s = period_s
        self.max_lines = max_lines
        self._lines: dict[str, tuple[float, int]] = {}  # text -> (logged at, held back since)
        self._lock = threading.Lock()

    def admit(self, line: str, *, now_s: float) -> int | None:
        """None: hold ``line`` back; else log it, with this many repeats held back before."""
        with self._lock:
            seen = self._lines.get(line)
            if seen is not None and now_s - seen[0] < self.period_s:
                self._lines[line] = (seen[0], seen[1] + 1)
                return None
            if seen is None and len(self._lines) >= self.max_lines:
                self._lines.pop(next(iter(self._lines)))
            self._lines[line] = (now_s, 0)
            return 0 if seen is None else seen[1]
