"""Blocking calls off the event loop, in threads that never keep the daemon from exiting.

Standard library only.
"""

from __future__ import annotations

import asyncio
import contextlib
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

    threading.Thread(target=run, name=getattr(function, "__name__", "device call"), daemon=True).start()
    try:
        async with asyncio.timeout(timeout_s):
            return await asyncio.shield(future)
    except BaseException:
        future.cancel()
        raise
