"""``source = "motioncapture"``: a motion-capture server through the ``motioncapture`` library
(libmotioncapture; an optional extra: ``pip install 'ofpilot[mocap]'``).

The library blocks (``connect`` until the server answers, ``waitForNextFrame`` until the next
frame), so it runs in a thread of its own for as long as ``poses()`` is iterated, handing
each frame's pose to the event loop. It gives no capture stamp: a pose is stamped when its
frame is handed over. A lost or unreachable server is retried every ``reconnect_s``; the
relay's staleness fault covers the gap.
"""

from __future__ import annotations

import asyncio
import math
import threading
from collections import Counter
from collections.abc import AsyncIterator, Callable
from typing import Any

import structlog

from ofpilot.messages import ExternalPose
from ofpilot.pose.config import MotionCaptureConfig, PoseFrame
from ofpilot.pose.frames import normalized
from ofpilot.pose.source import Mailbox, PoseError, Stamper

log = structlog.get_logger("ofpilot.pose")

_LOG_EVERY = 50
"""Repeated connection failures are logged on the 1st, 2nd, ... and then every this many."""


def import_motioncapture() -> Any:
    """The ``motioncapture`` module, or a ``PoseError`` saying how to install it."""
    try:
        import motioncapture  # the optional extra
    except ImportError as e:
        raise PoseError(
            "pose source motioncapture: the motioncapture package is not installed "
            "(pip install 'ofpilot[mocap]')"
        ) from e
    return motioncapture


class MotionCaptureSource:
    """Poses of one rigid body from a motion-capture server.

    ``rejected`` counts frames without a usable pose of the body (``rigid_body_missing``,
    ``not_finite``, ``quaternion_not_unit``) and failed connections (``connect_failed``,
    ``connection_lost``); ``frames`` every frame received.
    """

    name = "motioncapture"

    def __init__(
        self,
        config: MotionCaptureConfig,
        *,
        frame: PoseFrame,
        clock: Callable[[], float],
        library: Any = None,
    ) -> None:
        """``library``: the ``motioncapture`` module (default: imported when iterated)."""
        self.config = config
        self._clock = clock
        self._library = library
        self._stamper = Stamper(frame=frame)
        self._mailbox = Mailbox()
        self.rejected: Counter[str] = Counter()
        self.frames = 0
        self.connected = False

    @property
    def dropped(self) -> int:
        return self._mailbox.dropped

    async def poses(self) -> AsyncIterator[ExternalPose]:
        lib = self._library if self._library is not None else import_motioncapture()
        loop = asyncio.get_running_loop()
        stop = threading.Event()
        thread = threading.Thread(
            target=self._run, args=(lib, loop, stop), name="ofpilot-motioncapture", daemon=True
        )
        thread.start()
        try:
            while True:
                for pose in await self._mailbox.get_all():
                    yield pose
        finally:
            # Not joined: the library may block until its next frame (or forever, with the
            # server gone); the thread ends at its next return and holds nothing.
            stop.set()

    # -- the library's thread ----------------------------------------------------------------

    def _run(self, lib: Any, loop: asyncio.AbstractEventLoop, stop: threading.Event) -> None:
        cfg = self.config
        settings = {"hostname": cfg.hostname, **cfg.options}
        failures = 0

        def later(fn: Callable[..., None], *args: Any) -> bool:
            try:
                loop.call_soon_threadsafe(fn, *args)
            except RuntimeError:  # the loop is closed: the daemon is gone
                stop.set()
                return False
            return True

        while not stop.is_set():
            try:
                mocap = lib.connect(cfg.type, settings)
            except Exception as e:  # the library raises RuntimeError with its own words
                failures += 1
                if not later(self._reject, "connect_failed"):
                    return
                if failures <= 2 or failures % _LOG_EVERY == 0:
                    log.warning(
                        "motioncapture_connect_failed",
                        type=cfg.type,
                        hostname=cfg.hostname,
                        error=str(e),
                        attempts=failures,
                        retry_s=cfg.reconnect_s,
                    )
                stop.wait(cfg.reconnect_s)
                continue
            failures = 0
            later(self._set_connected, True)
            log.info("motioncapture_connected", type=cfg.type, hostname=cfg.hostname)
            while not stop.is_set():
                try:
                    mocap.waitForNextFrame()
                    body = mocap.rigidBodies.get(cfg.rigid_body)
                    reading = None if body is None else (body.position, body.rotation)
                except Exception as e:
                    later(self._reject, "connection_lost")
                    later(self._set_connected, False)
                    log.warning("motioncapture_connection_lost", error=str(e))
                    break
                now = self._clock()
                if not later(self._frame, reading, now):
                    return
            if not stop.is_set():
                stop.wait(cfg.reconnect_s)

    # -- on the event loop ---------------------------------------------------------------------

    def _set_connected(self, connected: bool) -> None:
        self.connected = connected

    def _reject(self, reason: str) -> None:
        self.rejected[reason] += 1

    def _frame(self, reading: tuple[Any, Any] | None, now: float) -> None:
        self.frames += 1
        if reading is None:
            self._reject("rigid_body_missing")
            return
        position, rotation = reading
        try:
            x, y, z = (float(v) for v in position)
            q = normalized(
                (float(rotation.w), float(rotation.x), float(rotation.y), float(rotation.z))
            )
        except (TypeError, ValueError, AttributeError):
            self._reject("not_a_pose")
            return
        if not all(math.isfinite(v) for v in (x, y, z)):
            self._reject("not_finite")
            return
        if q is None:
            self._reject("quaternion_not_unit")
            return
        self._mailbox.put(self._stamper.pose(x_m=x, y_m=y, z_m=z, q=q, received_s=now))
