"""Events for people watching: job transitions and progress, robot state changes, fanned out to subscribers.

The API streams them as Server-Sent Events. Publishing never blocks and never fails: a
subscriber that falls behind loses its oldest events (and is told how many), so a slow
browser tab cannot slow a robot down.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import time
from collections import deque
from collections.abc import Iterator
from typing import Any

Event = dict[str, Any]


class EventBus:
    def __init__(self, max_queue: int = 1000, backlog: int = 1000) -> None:
        self.max_queue = max_queue
        self._subscribers: set[asyncio.Queue[Event]] = set()
        self._ids = itertools.count(1)
        self._backlog: deque[Event] = deque(maxlen=backlog)  # for subscribers that reconnect (Last-Event-ID)
        self.published = 0
        self.closed = asyncio.Event()

    def publish(self, kind: str, **fields: Any) -> None:
        event: Event = {"id": next(self._ids), "type": kind, "at": time.time(), **fields}
        self.published += 1
        self._backlog.append(event)
        for queue in self._subscribers:
            if queue.full():
                queue.get_nowait()  # drop the oldest: the newest state matters more
                event = {**event, "dropped_before": True}
            queue.put_nowait(event)

    @contextlib.contextmanager
    def subscribe(self, after_id: int | None = None) -> Iterator[asyncio.Queue[Event]]:
        """A queue of every event from now on, preceded by those after ``after_id`` still in the backlog."""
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
        return self._backlog[-1]["id"] if self._backlog else 0

    def close(self) -> None:
        """The daemon is stopping: every open stream ends, so the server can shut down."""
        self.closed.set()
