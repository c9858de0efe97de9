"""Reports of a blocked event loop: what the loop's thread was doing when it stopped turning.

Streaming, heartbeats, the watchdog and the API all run on one event loop, so anything that
holds it (a slow disk under a commit, a long computation that should be in a worker) delays
them all. A watcher thread notices when the loop has not turned for ``threshold_s`` and logs
the loop thread's stack at that moment, once per stall.
"""

from __future__ import annotations

import asyncio
import logging
import sys
import threading
import time
import traceback

log = logging.getLogger(__name__)


class StallReporter:
    """Start in the loop's thread; ``stop`` when done. Costs a timer every ``threshold_s / 4``."""

    def __init__(self, threshold_s: float) -> None:
        self.threshold_s = threshold_s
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
            stack = "".join(traceback.format_stack(frame, limit=12))
            cause = ""
            if frame.f_code.co_name == "select":  # idle in its selector, yet it did not run
                cause = " (idle in select: the process got no CPU, or another thread held the GIL)"
            log.warning("the event loop has been blocked for %.0f ms%s, in:\n%s", blocked_s * 1e3, cause, stack)
