"""Blocking calls off the event loop, in threads that never keep the daemon from exiting.

The threads are daemon threads, kept once started and reused: starting a thread makes the
caller wait until it runs, and on a loaded machine that wait was a stall of the event loop.
Standard library only.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import queue
import threading
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


async def in_daemon_thread(
    function: Callable[[], T], *, timeout_s: float | None = None, discard: Callable[[T], object] | None = None
) -> T:
    """``function()`` in a thread of its own, for a blocking call into a device that may never return.

    Not the loop's default executor: its threads are joined when the interpreter exits, so one
    call stuck on a dead port (python-can's slcan writes and drains on open and close) would
    keep the daemon from ever exiting. A daemon thread is abandoned instead. If the caller stops
    waiting (timeout, cancellation) and the call returns later, ``discard`` gets its result.

    Raises:
        TimeoutError: after ``timeout_s``; and whatever ``function`` raised.
    """
    loop = asyncio.get_running_loop()
    future: asyncio.Future[T] = loop.create_future()

    def settle(result: T | None, error: BaseException | None) -> None:
        if future.done():  # nobody waits any more
            if error is None and discard is not None:
                with contextlib.suppress(Exception):
                    discard(result)  # type: ignore[arg-type]
            return
        if error is not None:
            future.set_exception(error)
        else:
            future.set_result(result)  # type: ignore[arg-type]

    def run() -> None:
        try:
            result = function()
        except BaseException as err:  # handed to the waiting task, which re-raises it
            outcome: tuple[T | None, BaseException | None] = (None, err)
        else:
            outcome = (result, None)
        with contextlib.suppress(RuntimeError):  # the loop is closed: the process is exiting
            loop.call_soon_threadsafe(settle, *outcome)

    _SPARE.run(run)
    try:
        async with asyncio.timeout(timeout_s):
            return await asyncio.shield(future)
    except BaseException:
        future.cancel()
        raise


class _SpareThreads:
    """Daemon threads that wait for work; one more is started only when every one of them is busy."""

    def __init__(self) -> None:
        self._work: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._idle = 0
        self._lock = threading.Lock()

    def run(self, work: Callable[[], None]) -> None:
        with self._lock:
            grow = self._idle == 0
            if not grow:
                self._idle -= 1
        self._work.put(work)
        if grow:
            threading.Thread(target=self._serve, name="blocking call", daemon=True).start()

    def start(self, count: int) -> None:
        """Have ``count`` more threads waiting (at the daemon's start, not under load)."""
        with self._lock:
            self._idle += count
        for _ in range(count):
            threading.Thread(target=self._serve, name="blocking call", daemon=True).start()

    def _serve(self) -> None:
        while True:
            work = self._work.get()
            work()
            with self._lock:
                self._idle += 1


_SPARE = _SpareThreads()


def start_spare_threads(count: int) -> None:
    """Start ``count`` threads for ``in_daemon_thread`` now, so that calls under load find one waiting."""
    _SPARE.start(count)


def start_executor_threads(loop: asyncio.AbstractEventLoop, count: int) -> None:
    """The loop's default executor (``asyncio.to_thread``) with ``count`` threads started now, not one per
    call at the moment of load (each start makes the loop wait for the new thread to run)."""
    executor = concurrent.futures.ThreadPoolExecutor(count, thread_name_prefix="asyncio")
    barrier = threading.Barrier(count)
    for _ in range(count):
        executor.submit(barrier.wait, 5.0)  # all at once: the executor starts a thread for each
    loop.set_default_executor(executor)
