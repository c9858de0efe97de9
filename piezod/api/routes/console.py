"""The web console: the page at ``/`` and its assets under ``/console/``, all from the package.

Nothing is fetched from elsewhere: the Content-Security-Policy lets the page load and connect
to this daemon only, so a lab machine without internet shows the same page as one with it.
The page itself uses the public API (``/v1/...``) like any other client.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.types import Message, Receive, Scope, Send

from piezod.api.routes import Context

#: the browser may load, run, draw and connect to this origin only
POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; connect-src 'self'; "
    "font-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'self'"
)
HEADERS = {"Content-Security-Policy": POLICY, "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer"}


def assets_dir() -> Path:
    return Path(str(resources.files("piezod") / "console"))


class _Assets(StaticFiles):
    """The console's files with the policy's headers, revalidated on every load (a new piezod, a new page)."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                headers += [(k.lower().encode(), v.encode()) for k, v in HEADERS.items()]
                headers.append((b"cache-control", b"no-cache"))
                message = {**message, "headers": headers}
            await send(message)

        await super().__call__(scope, receive, with_headers)


def router(context: Context) -> APIRouter:
    routes = APIRouter(tags=["console"])
    index = assets_dir() / "index.html"

    @routes.api_route("/", methods=["GET", "HEAD"], response_class=FileResponse, include_in_schema=False)
    async def page() -> Response:
        """The console's page (robots, the live job, jobs, submit)."""
        return FileResponse(index, media_type="text/html", headers={**HEADERS, "Cache-Control": "no-cache"})

    @routes.get("/console", include_in_schema=False)
    async def to_page() -> Response:
        return RedirectResponse("/")

    return routes


def assets() -> StaticFiles:
    """The files under /console/ (an app mounts them: a router's mounts are not included with it)."""
    return _Assets(directory=assets_dir())
