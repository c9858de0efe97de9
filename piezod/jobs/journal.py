"""The daemon's writes to the job store: in order, off the event loop, and retried until they are stored.

A transition, a progress update or a trace chunk that cannot be written (the disk is full, the
database is locked by another program) is not lost and not skipped: the journal keeps it and
tries again with backoff, and everything behind it waits its turn, so the database converges to
what happened, in order, once the disk is back. Meanwhile ``problem`` says why (``/healthz`` is
degraded) and the job manager shows jobs as they are in memory. The loop only hands writes in;
one thread of the journal's own does them (the store's writer connection is the journal's and
``add``'s), so a slow disk or a lock held elsewhere never stalls streaming or HTTP.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Hashable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

from piezod.errors import JobError, StoreError
from piezod.jobs.store import JobStore

log = logging.getLogger(__name__)

#: the first retry of a write that failed, and the longest wait between retries
RETRY_FIRST_S, RETRY_MAX_S = 0.1, 2.0

Write = Callable[[JobStore], Any]


@dataclass
class _Entry:
    what: str  # for the log: "moving job 7 to cancelled"
    write: Write
    key: Hashable | None  # entries of one key replace each other while they wait (progress: only the last matters)
    job_id: int | None
    done: Future[Any] = field(default_factory=Future)


class Journal:
    """Writes handed in on the loop, done in order in the journal's thread."""

    def __init__(self, store: JobStore) -> None:
        self.store = store
        self.problem = ""  # why writes fail now; empty while they succeed
        self.failed_since: float | None = None
        self._entries: deque[_Entry] = deque()
        self._pending_by_job: dict[int, int] = {}
        self._lock = threading.Condition()
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._on_stored: list[Callable[[int], None]] = []
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._thread = threading.Thread(target=self._run, name="job store writer", daemon=True)
        self._thread.start()

    def on_stored(self, callback: Callable[[int], None]) -> None:
        """``callback(job_id)`` on the loop once every write of that job handed in so far is stored."""
        self._on_stored.append(callback)

    @property
    def waiting(self) -> int:
        """Writes not stored yet."""
        with self._lock:
            return len(self._entries)

    def has_pending(self, job_id: int) -> bool:
        with self._lock:
            return self._pending_by_job.get(job_id, 0) > 0

    def write(self, what: str, write: Write, *, job_id: int | None = None, key: Hashable | None = None) -> Future[Any]:
        """Hand a write in; it is done after every write handed in before it. Never blocks, never fails."""
        entry = _Entry(what, write, key, job_id)
        with self._lock:
            if key is not None and self._entries and self._entries[-1].key == key and len(self._entries) > 1:
                # the newer one of the same kind supersedes the one waiting (not the one being written now)
                replaced = self._entries.pop()
                self._settled(replaced, None)
                replaced.done.set_result(None)
            self._entries.append(entry)
            if job_id is not None:
                self._pending_by_job[job_id] = self._pending_by_job.get(job_id, 0) + 1
            self._lock.notify()
        return entry.done

    async def flushed(self, timeout_s: float, job_id: int | None = None) -> bool:
        """Wait until the writes handed in so far (of ``job_id``, or all) are stored; False after ``timeout_s``."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while (self.has_pending(job_id) if job_id is not None else self.waiting) and loop.time() < deadline:
            await asyncio.sleep(0.005)
        return not (self.has_pending(job_id) if job_id is not None else self.waiting)

    async def close(self, timeout_s: float) -> int:
        """Store what can be stored within ``timeout_s``, then stop; returns how many writes were lost."""
        await self.flushed(timeout_s)
        with self._lock:
            self._stopping = True
            lost = list(self._entries)
            self._lock.notify()
        if lost:
            log.error(
                "%d changes could not be stored in %s before the daemon stopped (%s), the first: %s",
                len(lost), self.store.path, self.problem or "the disk was too slow", lost[0].what,
            )  # fmt: skip
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 1.0)
        return len(lost)

    # --- the journal's thread -----------------------------------------------------------------------

    def _run(self) -> None:
        delay_s = RETRY_FIRST_S
        while True:
            with self._lock:
                while not self._entries and not self._stopping:
                    self._lock.wait()
                if self._stopping:
                    return
                entry = self._entries[0]
            try:
                result = entry.write(self.store)
            except StoreError as err:
                if not self.problem:
                    log.error("job store: %s failed, and will be tried again until it is stored: %s", entry.what, err)
                    self.failed_since = time.time()
                self.problem = str(err)
                with self._lock:
                    self._lock.wait(delay_s)  # a stop ends the wait
                delay_s = min(2 * delay_s, RETRY_MAX_S)
                continue
            except (JobError, ValueError) as err:  # not the disk's fault: trying again would not help
                log.error("job store: %s was refused: %s", entry.what, err)
                self._finish(entry, None, err)
                continue
            if self.problem:
                log.info("job store: writes succeed again after %.1f s", time.time() - (self.failed_since or 0))
                self.problem, self.failed_since = "", None
            delay_s = RETRY_FIRST_S
            self._finish(entry, result, None)

    def _finish(self, entry: _Entry, result: Any, error: BaseException | None) -> None:
        with self._lock:
            if self._entries and self._entries[0] is entry:
                self._entries.popleft()
            stored_job = self._settled(entry, error)
        if error is not None:
            entry.done.set_exception(error)
        else:
            entry.done.set_result(result)
        if stored_job is not None and self._loop is not None:
            with contextlib.suppress(RuntimeError):  # the loop is closed: nobody listens any more
                self._loop.call_soon_threadsafe(self._told, stored_job)

    def _settled(self, entry: _Entry, error: BaseException | None) -> int | None:
        """Count the entry out (under the lock); the job whose writes are now all stored, if one is."""
        if entry.job_id is None:
            return None
        left = self._pending_by_job.get(entry.job_id, 1) - 1
        if left > 0:
            self._pending_by_job[entry.job_id] = left
            return None
        self._pending_by_job.pop(entry.job_id, None)
        return entry.job_id

    def _told(self, job_id: int) -> None:
        for callback in self._on_stored:
            callback(job_id)
