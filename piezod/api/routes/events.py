"""GET /v1/events: the daemon's events as Server-Sent Events, with a backlog for Last-Event-ID."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Header
from fastapi.sse import EventSourceResponse, ServerSentEvent

from piezod.api.routes import Context
from piezod.jobs.states import FINISHED, JobState

#: the longest Last-Event-ID that can be an id of ours (2**63 has 19 digits)
MAX_ID_DIGITS = 19
ACTIVE_STATES = [state for state in JobState if state not in FINISHED]


def router(context: Context) -> APIRouter:
    manager = context.manager
    routes = APIRouter(tags=["watching"])

    @routes.get("/v1/events", response_class=EventSourceResponse)
    async def events(
        last_event_id: Annotated[str | None, Header(description="resume after this event id")] = None,
    ) -> AsyncIterator[ServerSentEvent]:
        """Server-Sent Events: ``job`` (state changes), ``progress`` (10 a second per running job), ``robot``,
        ``replan`` (a closed loop's).

        Every event has an id, unique and increasing across restarts. A new stream starts with a
        snapshot (each robot's state, and each job not finished, in the shape of later events, all
        with the id of the newest event); a reconnecting one (Last-Event-ID) gets what it missed
        instead, as far as the last thousand events go back, and a snapshot where that is not
        enough (an id of an earlier run, an unknown or malformed one).
        """
        bus = manager.bus
        after = _event_id(last_event_id)
        replay = after is not None and bus.can_replay(after)
        with bus.subscribe(after if replay else None) as queue:
            if not replay:
                for event in _snapshot(context, bus.last_id):
                    yield ServerSentEvent(data=event, event=event["type"], id=str(event["id"]))
            closed = asyncio.ensure_future(bus.closed.wait())
            getting: asyncio.Future[dict[str, Any]] | None = None
            try:
                while True:
                    getting = asyncio.ensure_future(queue.get())
                    await asyncio.wait({getting, closed}, return_when=asyncio.FIRST_COMPLETED)
                    if not getting.done():
                        return  # the daemon is stopping: end the stream so the server can
                    event = getting.result()
                    yield ServerSentEvent(data=event, event=event["type"], id=str(event["id"]))
            finally:  # the client went away, or the daemon stops: nothing of ours is left pending
                closed.cancel()
                if getting is not None:
                    getting.cancel()

    return routes


def _event_id(header: str | None) -> int | None:
    """Last-Event-ID as one of our ids, or None for anything else ('\\xb2' passes isdigit(), not int())."""
    if header is None or not header.isascii() or not header.isdigit() or len(header) > MAX_ID_DIGITS:
        return None
    return int(header)


def _snapshot(context: Context, last_id: int) -> list[dict[str, Any]]:
    manager, now = context.manager, time.time()
    events = [{"id": last_id, "type": "robot", "at": now, **manager.robot_event(name)} for name in manager.slots]
    for view in manager.views(states=ACTIVE_STATES, limit=1000)[0]:
        job = view.job
        events.append({"id": last_id, "type": "job", "at": now, "job": job.id, "robot": job.robot,
                       "state": str(job.state), "reason": job.reason})  # fmt: skip
    return events
