"""Heavy work on the event loop one step at a time, so that the robots' tasks run between every two steps.

asyncio runs every task that is ready in one turn of the loop, in order: twenty large requests
each with a few milliseconds of work ready made one turn last 60 ms and more, and an ESTOP's
request waited for all of them. Work that must be done on the loop (making jobs of a thousand
rows, the chunks of a 27 MB plan) goes through one ``Pacer`` instead: one step at a time, and
the loop turns once between two steps, whoever asked for them.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


class Pacer:
    def __init__(self) -> None:
        self._turn = asyncio.Lock()

    async def step(self, work: Callable[[], T]) -> T:
        """``work()`` (a few milliseconds at most), when no other step is running; the loop turns after it."""
        async with self._turn:
            result = work()
            await asyncio.sleep(0)  # the lock is still held: the loop turns before the next step begins
        return result
