"""Health and metrics: GET /healthz for people and service managers, GET /metrics for Prometheus."""

from __future__ import annotations

from fastapi import APIRouter, Response

from piezod import __version__
from piezod.api.routes import Context
from piezod.api.schemas import HealthOut


def router(context: Context) -> APIRouter:
    manager = context.manager
    routes = APIRouter(tags=["watching"])

    @routes.get("/healthz", response_model=HealthOut)
    async def health() -> HealthOut:
        """The daemon, its database (``degraded`` while changes cannot be stored), each robot's link, board and
        tracker (``degraded`` while a tracker's source is down)."""
        database = manager.database_problem or "ok"
        robots = {name: manager.robot_event(name) for name in manager.slots}
        healthy = database == "ok" and all(
            r["connected"] and not r["estopped"] and (r["tracker"] is None or r["tracker"]["connected"])
            for r in robots.values()
        )
        return HealthOut(status="ok" if healthy else "degraded", version=__version__, database=database, robots=robots,
                         api_key_required=context.api_key_required,
                         estop_needs_key=context.estop_needs_key)  # fmt: skip

    @routes.get("/metrics", response_class=Response)
    async def prometheus() -> Response:
        """Prometheus text format: jobs by state, segments, retransmissions, link errors, ESTOPs, latencies."""
        body, content_type = context.metrics.render()
        return Response(body, media_type=content_type)

    return routes
