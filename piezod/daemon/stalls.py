"""Reports of a blocked event loop: what the loop's thread was doing when it stopped turning.

Streaming, heartbeats, the watchdog and the API all run on one event loop, so anything that
holds it (a slow disk under a commit, a long computation that should be in a worker) delays
them all. A watcher thread notices when the loop has not turned for ``threshold_s`` and logs
one line per stall: how long, and the innermost of piezod's own frames at that moment (the
whole stack of the loop's thread with ``piezod serve --debug``).
"""

from __future__ import annotations

import asyncio
import logging
import os
import sys
import threading
import time
import traceback
from types import FrameType

log = logging.getLogger(__name__)


class StallReporter:
    """Start in the loop's thread; ``stop`` when done. Costs a timer every ``threshold_s / 4``."""

    def __init__(self, threshold_s: float, *, with_stack: bool = False) -> None:
        self.threshold_s = threshold_s
        self.with_stack = with_stack
        self.stalls = 0
        self._turned_at = time.monotonic()
        self._stopped = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread = 0
        self._handle: asyncio.TimerHandle | None = None

    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        self._tick()
        threading.Thread(target=self._watch, name="stall reporter", daemon=True).start()

    def stop(self) -> None:
        self._stopped.set()
        if self._handle is not None:
            self._handle.cancel()

    def _tick(self) -> None:
        self._turned_at = time.monotonic()
        assert self._loop is not None
        self._handle = self._loop.call_later(self.threshold_s / 4, self._tick)

    def _watch(self) -> None:
        reported = 0.0
        while not self._stopped.wait(self.threshold_s / 4):
            turned_at = self._turned_at
            blocked_s = time.monotonic() - turned_at
            if blocked_s < self.threshold_s or turned_at == reported:
                continue
            reported = turned_at
            frame = sys._current_frames().get(self._loop_thread)
            if frame is None:
                continue
            self.stalls += 1
            cause = ""
            if frame.f_code.co_name == "select":  # idle in its selector, yet it did not run
                cause = " (idle in select: the process got no CPU, or another thread held the GIL)"
            if self.with_stack:
                stack = "".join(traceback.format_stack(frame, limit=12))
                log.warning("the event loop has been blocked for %.0f ms%s, in:\n%s", blocked_s * 1e3, cause, stack)
            else:
                log.warning(
                    "the event loop has been blocked for %.0f ms%s, at %s", blocked_s * 1e3, cause, _where(frame)
                )


def _where(frame: FrameType) -> str:
    """The innermost frame of piezod's own code (else the innermost of all), as ``file:line in function``."""
    seen: FrameType | None = frame
    while seen is not None and f"{os.sep}piezod{os.sep}" not in seen.f_code.co_filename:
        seen = seen.f_back
    chosen = seen or frame
    name = chosen.f_code.co_filename
    if f"{os.sep}piezod{os.sep}" in name:
        name = "piezod" + name.rsplit(f"{os.sep}piezod", 1)[1]
    return f"{name}:{chosen.f_lineno} in {chosen.f_code.co_name}"
