"""Events for people watching: job transitions and progress, robot state changes, fanned out to subscribers.

The API streams them as Server-Sent Events. Publishing never blocks and never fails: a
subscriber that falls behind loses its oldest events (and is told how many), so a slow
browser tab cannot slow a robot down. Every event has an id, unique and increasing across
restarts: ids come from blocks the job store reserves (``EventBus.number_from``), so a client
that reconnects after a restart with an id of the previous run is told it missed events.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

log = logging.getLogger(__name__)

Event = dict[str, Any]

#: ids reserved at a time; a new block is reserved when one runs out
ID_BLOCK = 1_000_000


class EventBus:
    def __init__(self, max_queue: int = 1000, backlog: int = 1000) -> None:
        self.max_queue = max_queue
        self._subscribers: set[asyncio.Queue[Event]] = set()
        self._next_id = 1
        self._reserved_to: int | None = None  # the last id of the block in use; None: ids are not reserved
        self._reserve: Callable[[int], int] | None = None
        self._backlog: deque[Event] = deque(maxlen=backlog)  # for subscribers that reconnect (Last-Event-ID)
        self.published = 0
        self.closed = asyncio.Event()

    def number_from(self, reserve: Callable[[int], int]) -> None:
        """Take ids from blocks ``reserve(count)`` hands out (its first id), so that they never repeat.

        Raises what ``reserve`` raises (StoreError: the daemon cannot promise unique ids).
        """
        self._reserve = reserve
        self._next_id = reserve(ID_BLOCK)
        self._reserved_to = self._next_id + ID_BLOCK - 1

    def publish(self, kind: str, **fields: Any) -> None:
        event: Event = {"id": self._take_id(), "type": kind, "at": time.time(), **fields}
        self.published += 1
        self._backlog.append(event)
        for queue in self._subscribers:
            if queue.full():
                queue.get_nowait()  # drop the oldest: the newest state matters more
                queue.put_nowait({**event, "dropped_before": True})  # this subscriber's copy only
            else:
                queue.put_nowait(event)

    def _take_id(self) -> int:
        taken, self._next_id = self._next_id, self._next_id + 1
        if self._reserved_to is not None and taken >= self._reserved_to and self._reserve is not None:
            try:
                self._next_id = self._reserve(ID_BLOCK)
                self._reserved_to = self._next_id + ID_BLOCK - 1
            except Exception as err:  # the store's trouble: keep numbering on, and try again at the next block
                log.error("cannot reserve event ids (%s): ids after %d may repeat after a restart", err, taken)
                self._reserved_to += ID_BLOCK
        return taken

    def can_replay(self, after_id: int) -> bool:
        """Does the backlog hold every event after ``after_id``? (False for an id of another run, or unknown.)"""
        if after_id > self.last_id:
            return False  # an id this run never gave out
        if not self._backlog:
            return after_id == self.last_id
        oldest: int = self._backlog[0]["id"]
        return after_id >= oldest - 1

    @contextlib.contextmanager
    def subscribe(self, after_id: int | None = None) -> Iterator[asyncio.Queue[Event]]:
        """A queue of every event from now on, preceded by those after ``after_id`` (see ``can_replay``)."""
        queue: asyncio.Queue[Event] = asyncio.Queue(self.max_queue)
        if after_id is not None:
            for event in list(self._backlog)[-self.max_queue :]:
                if event["id"] > after_id:
                    queue.put_nowait(event)
        self._subscribers.add(queue)
        try:
            yield queue
        finally:
            self._subscribers.discard(queue)

    @property
    def subscribers(self) -> int:
        return len(self._subscribers)

    @property
    def last_id(self) -> int:
        """The id of the newest event (one less than the next, before there is any)."""
        return self._next_id - 1

    def close(self) -> None:
        """The daemon is stopping: every open stream ends, so the server can shut down."""
        self.closed.set()
