"""GET /v1/events: the daemon's events as Server-Sent Events, with a backlog for Last-Event-ID."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Header
from fastapi.sse import EventSourceResponse, ServerSentEvent

from piezod.api.routes import Context
from piezod.api.views import robot_brief


def router(context: Context) -> APIRouter:
    manager = context.manager
    routes = APIRouter(tags=["watching"])

    @routes.get("/v1/events", response_class=EventSourceResponse)
    async def events(
        last_event_id: Annotated[str | None, Header(description="resume after this event id")] = None,
    ) -> AsyncIterator[ServerSentEvent]:
        """Server-Sent Events: ``job`` (state changes), ``progress`` (5 a second per running job), ``robot``.

        A new stream starts with each robot's state; a reconnecting one (Last-Event-ID) gets what it
        missed first, as far as the last thousand events go back.
        """
        bus = manager.bus
        after = int(last_event_id) if last_event_id is not None and last_event_id.isdigit() else None
        with bus.subscribe(after) as queue:
            if after is None:
                for view in manager.robot_views():  # where things stand, first, in the shape of later robot events
                    snapshot = {"id": bus.last_id, "type": "robot", "at": time.time(), **robot_brief(view.robot)}
                    yield ServerSentEvent(data=snapshot, event="robot")
            closed = asyncio.ensure_future(bus.closed.wait())
            try:
                while True:
                    getting = asyncio.ensure_future(queue.get())
                    await asyncio.wait({getting, closed}, return_when=asyncio.FIRST_COMPLETED)
                    if not getting.done():
                        getting.cancel()
                        return  # the daemon is stopping: end the stream so the server can
                    event = getting.result()
                    yield ServerSentEvent(data=event, event=event["type"], id=str(event["id"]))
            finally:
                closed.cancel()

    return routes
