"""The REST API's application: FastAPI with piezod's routers, middleware, error handlers and the API key.

Planning and plots run in worker processes, curve checks and the store's fsyncs in threads, so a
large request never stalls the robots. Endpoints that change anything need the API key (header
``X-API-Key``) when one is set.
"""

from __future__ import annotations

import secrets

from fastapi import Depends, FastAPI, HTTPException
from fastapi.security import APIKeyHeader
from fastapi_offline import FastAPIOffline

from piezod import __version__
from piezod.api.errors import API_KEY_HEADER, install_error_handlers
from piezod.api.middleware import BodyLimit, Timing
from piezod.api.routes import Context, console, events, geometry, health, jobs, robots
from piezod.api.schemas import ERRORS
from piezod.daemon.daemon import Daemon
from piezod.daemon.metrics import Metrics


def create_app(
    daemon: Daemon, *, api_key: str | None = None, max_body_bytes: int = 2_000_000, estop_needs_key: bool = True
) -> FastAPI:
    """The API for ``daemon`` (already started by the caller); without ``estop_needs_key`` anyone may stop
    the robots, with or without the key."""
    metrics = Metrics(daemon)
    # the docs' assets (Swagger UI, ReDoc) come from the package, not from a CDN: labs work offline
    app = FastAPIOffline(
        title="piezod",
        version=__version__,
        description="Plan and run trajectories of mobile piezorobots by the switching leg method. "
        "Lengths in µm. Endpoints that change anything need the API key in the X-API-Key header.",
        responses=ERRORS,
    )
    app.add_middleware(BodyLimit, max_bytes=max_body_bytes)
    app.add_middleware(Timing, metrics=metrics)
    install_error_handlers(app)
    key_header = APIKeyHeader(name=API_KEY_HEADER, auto_error=False, description="the daemon's API key")

    # the default-value form: annotations are strings here, and key_header is not a module name
    async def require_key(given: str | None = Depends(key_header)) -> None:
        if api_key is None:
            return
        if given is None:
            raise HTTPException(401, f"this needs the API key in the {API_KEY_HEADER} header")
        if not secrets.compare_digest(given.encode(), api_key.encode()):
            raise HTTPException(401, "wrong API key")

    context = Context(
        daemon, daemon.manager, [Depends(require_key)], metrics, daemon.plotters, daemon.manager.pacer,
        api_key_required=api_key is not None, estop_needs_key=estop_needs_key and api_key is not None,
    )  # fmt: skip
    for area in (jobs, geometry, robots, events, health, console):
        app.include_router(area.router(context))
    app.mount("/console", console.assets(), name="console")
    return app
