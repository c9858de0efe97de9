"""The REST API: jobs, plans, robots, ESTOP, events, health and metrics, over FastAPI.

Every error a request can cause is a 4xx with a sentence a person understands and, where
there is one, the field it is about: ``{"detail": "...", "field": "curve.expr"}``. Planning
and plots run in worker processes, curve checks and the store's fsyncs in threads, so a large
request never stalls the robots.
Endpoints that change anything need the API key (header ``X-API-Key``) when one is set.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import time
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping
from typing import Annotated, Any, Literal

from fastapi import Depends, FastAPI, Header, HTTPException, Path, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.security import APIKeyHeader
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from piezod import __version__
from piezod.daemon import Daemon
from piezod.errors import (
    BoardError,
    InputError,
    JobNotFoundError,
    JobStateError,
    OffloadError,
    PiezodError,
    PlanningError,
    StoreError,
)
from piezod.jobs.model import Job, JobRequest, JobState
from piezod.metrics import Metrics
from piezod.offload import ChildPool
from piezod.planning.plan import Plan
from piezod.plotting import plan_png
from piezod.streaming import Robot

log = logging.getLogger(__name__)

API_KEY_HEADER = "X-API-Key"
JobId = Annotated[int, Path(ge=1, le=2**63 - 1, description="the job's id")]

# --- response bodies ------------------------------------------------------------------------------


class ErrorBody(BaseModel):
    detail: str = Field(description="what is wrong, for a person")
    field: str | None = Field(default=None, description="the request field it is about, if one")


class ProgressOut(BaseModel):
    segments_total: int | None
    segments_sent: int
    segments_acked: int = Field(description="in the board's queue or executed")
    segments_done: int = Field(description="executed to their end")
    leg: int = Field(description="the leg of the last segment executed")
    position_um: list[float] | None = Field(description="the robot's estimated position")
    planning_fraction: float | None = Field(description="while planning: the part of the curve covered")


class TimingsOut(BaseModel):
    created_at: float
    updated_at: float
    started_at: float | None = Field(description="when it started running")
    finished_at: float | None
    estimated_duration_s: float | None = Field(description="excitation and dead time of its segments")
    running_s: float | None = Field(description="time since it started (until it finished)")


class JobOut(BaseModel):
    id: int
    robot: str
    state: JobState
    reason: str
    name: str | None
    request: JobRequest
    progress: ProgressOut
    timings: TimingsOut
    plan: dict[str, Any] | None = Field(description="the plan's summary once planned")


class JobListOut(BaseModel):
    jobs: list[JobOut]
    total: int
    limit: int
    offset: int


class LegOut(BaseModel):
    i: int
    sector: int
    start: list[float]
    end: list[float]
    length: float


class PlanOut(BaseModel):
    status: str
    reason: str
    method: str
    switching_points: int = Field(description="n, the number of legs")
    epsilon_um: float
    alpha_deg: float
    sectors: int
    length_um: float
    segments: int | None
    estimated_duration_s: float | None
    expected_end_um: list[float] | None
    short_leg_count: int = Field(description="legs shorter than the shortest segment (carried to the next)")
    short_legs: list[dict[str, float]] = Field(description="the first 100 of them")
    warnings: list[str]
    legs: list[LegOut] | None = Field(description="omitted with ?legs=false")


class LinkStatsOut(BaseModel):
    frames_sent: int
    frames_received: int
    crc_errors: int
    decode_errors: int
    reconnects: int
    segments_sent: int
    retransmissions: int
    timeouts: int
    nacks: int
    rtt_ms: float | None


class RobotOut(BaseModel):
    name: str
    node_id: int
    link: str
    connected: bool
    problem: str
    board_state: str | None
    faults: int | None
    queue_depth: int | None
    boot_id: int | None
    protocol: str | None
    firmware: str | None
    acked_seq: int | None
    done_seq: int | None
    position_um: list[float]
    board_position_um: list[float] | None
    busy: bool
    estopped: bool
    emulated: bool
    current_job: int | None
    link_stats: LinkStatsOut


class RobotListOut(BaseModel):
    robots: list[RobotOut]


class EstopOut(BaseModel):
    estopped: list[str] = Field(description="robots the ESTOP was sent to, at once")
    not_connected: list[str] = Field(description="of those, the ones whose board does not answer now")


class HealthOut(BaseModel):
    status: Literal["ok", "degraded"]
    version: str
    database: str
    robots: dict[str, dict[str, Any]]


ERRORS: dict[int | str, dict[str, Any]] = {code: {"model": ErrorBody} for code in (400, 401, 404, 409, 413, 422, 503)}

# --- the app --------------------------------------------------------------------------------------------


def create_app(daemon: Daemon, *, api_key: str | None = None, max_body_bytes: int = 2_000_000) -> FastAPI:
    """The API for ``daemon`` (already started by the caller)."""
    manager, store = daemon.manager, daemon.store
    metrics = Metrics(daemon)
    plotters = ChildPool(1, preload=["piezod.plotting"])  # matplotlib is CPU-bound Python too
    app = FastAPI(
        title="piezod",
        version=__version__,
        description="Plan and run trajectories of mobile piezorobots by the switching leg method. "
        "Lengths in µm. Endpoints that change anything need the API key in the X-API-Key header.",
        responses=ERRORS,
    )
    app.add_middleware(_BodyLimit, max_bytes=max_body_bytes)
    key_header = APIKeyHeader(name=API_KEY_HEADER, auto_error=False, description="the daemon's API key")

    # the default-value form: annotations are strings here, and key_header is not a module name
    async def require_key(given: str | None = Depends(key_header)) -> None:
        if api_key is None:
            return
        if given is None:
            raise HTTPException(401, f"this needs the API key in the {API_KEY_HEADER} header")
        if not secrets.compare_digest(given.encode(), api_key.encode()):
            raise HTTPException(401, "wrong API key")

    changes = [Depends(require_key)]

    app.add_middleware(_Timing, metrics=metrics)

    _install_error_handlers(app)

    def job_out(job: Job) -> JobOut:
        live = manager.live.get(job.id)
        events = store.events(job.id)
        started = next((e.at for e in events if e.state is JobState.RUNNING), None)
        finished = events[-1].at if job.state.is_finished and events else None
        p = job.progress
        sent, acked, done, leg, position = p.segments_sent, p.segments_done, p.segments_done, p.legs_done, p.position_um
        if job.state.is_finished:
            acked = p.segments_sent if job.state is JobState.COMPLETED else p.segments_done
        if live is not None and live.progress is not None and not job.state.is_finished:
            lp = live.progress
            sent, acked, done, leg, position = (lp.segments_sent, lp.segments_acked, lp.segments_done, lp.leg,
                                                lp.position_um)  # fmt: skip
        end = finished if finished is not None else time.time()
        return JobOut(
            id=job.id,
            robot=job.robot,
            state=job.state,
            reason=job.reason,
            name=job.request.name,
            request=job.request,
            progress=ProgressOut(
                segments_total=p.segments_total,
                segments_sent=sent,
                segments_acked=acked,
                segments_done=done,
                leg=leg,
                position_um=list(position) if position is not None else None,
                planning_fraction=live.planning_fraction
                if live is not None and job.state is JobState.PLANNING
                else None,
            ),
            timings=TimingsOut(
                created_at=job.created_at,
                updated_at=job.updated_at,
                started_at=started,
                finished_at=finished,
                estimated_duration_s=(job.plan_summary or {}).get("duration_s"),
                running_s=end - started if started is not None else None,
            ),
            plan=job.plan_summary,
        )

    def robot_out(robot: Robot) -> RobotOut:
        slot = manager.slots[robot.name]
        return RobotOut.model_validate(
            {**robot.telemetry(), "emulated": slot.emulator is not None, "current_job": slot.current}
        )

    def get_robot(name: str) -> Robot:
        robot = daemon.robots.get(name)
        if robot is None:
            raise HTTPException(404, f"no robot named {name!r} (robots: {', '.join(sorted(daemon.robots))})")
        return robot

    # --- planning and jobs ---------------------------------------------------------------------------

    @app.post("/v1/plan", response_model=PlanOut, dependencies=changes, tags=["jobs"])
    async def dry_run(request: JobRequest, legs: bool = True) -> PlanOut:
        """Plan a job without moving anything: legs, segments, n, status, estimated duration."""
        try:
            plan, summary = await manager.dry_run(request)
        except JobNotFoundError as err:
            raise InputError(str(err), field="robot") from err
        return plan_out(plan, summary, legs)

    @app.post("/v1/jobs", status_code=201, response_model=JobOut, dependencies=changes, tags=["jobs"])
    async def submit(request: JobRequest, response: Response) -> JobOut:
        """Accept a job for its robot's queue; it is stored before this returns."""
        try:  # the checks sample the curve and the store waits for the disk: both off the event loop
            job = await asyncio.to_thread(manager.accept, request)
        except JobNotFoundError as err:  # an unknown robot is the body's fault
            raise InputError(str(err), field="robot") from err
        manager.announce(job)
        response.headers["Location"] = f"/v1/jobs/{job.id}"
        return job_out(job)

    @app.get("/v1/jobs", response_model=JobListOut, tags=["jobs"])
    async def list_jobs(
        robot: str | None = None,
        state: Annotated[list[JobState] | None, Query()] = None,
        since: float | None = None,
        until: float | None = None,
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    ) -> JobListOut:
        """Jobs, newest first, filtered by robot, state and creation time."""
        if robot is not None:
            get_robot(robot)
        jobs = store.list_jobs(robot=robot, states=state, since=since, until=until, limit=limit, offset=offset)
        total = store.count_jobs(robot=robot, states=state, since=since, until=until)
        return JobListOut(jobs=[job_out(j) for j in jobs], total=total, limit=limit, offset=offset)

    @app.get("/v1/jobs/{job_id}", response_model=JobOut, tags=["jobs"])
    async def get_job(job_id: JobId) -> JobOut:
        return job_out(store.get(job_id))

    @app.get("/v1/jobs/{job_id}/plan", response_model=PlanOut, tags=["jobs"])
    async def get_plan(job_id: JobId, legs: bool = True) -> PlanOut:
        job = store.get(job_id)
        plan = manager.plan_of(job_id)
        if plan is None:
            raise HTTPException(409, f"job {job_id} is {job.state} and has no plan yet")
        return plan_out(plan, job.plan_summary or {}, legs)

    @app.get(
        "/v1/jobs/{job_id}/plot.png",
        response_class=Response,
        responses={200: {"content": {"image/png": {}}, "description": "planned path, tube and executed path"}},
        tags=["jobs"],
    )
    async def plot(job_id: JobId) -> Response:
        """The curve, its ε-tube, the planned legs by sector, and the path executed so far."""
        job = store.get(job_id)
        plan = manager.plan_of(job_id)
        if plan is None:
            raise HTTPException(409, f"job {job_id} is {job.state} and has no plan yet")
        trace = store.load_trace(job_id)

        png = await plotters.run(
            plan_png,
            job.request.build_curve,
            plan,
            title=f"job {job_id} ({job.robot}): {job.state}",
            unit="µm",
            executed=trace if len(trace) > 1 else None,
        )
        return Response(png, media_type="image/png")

    @app.post("/v1/jobs/{job_id}/cancel", response_model=JobOut, dependencies=changes, tags=["jobs"])
    async def cancel(job_id: JobId) -> JobOut:
        await manager.cancel(job_id)
        return job_out(await _settled(store, job_id))

    @app.post("/v1/jobs/{job_id}/pause", response_model=JobOut, dependencies=changes, tags=["jobs"])
    async def pause(job_id: JobId) -> JobOut:
        return job_out(await manager.pause(job_id))

    @app.post("/v1/jobs/{job_id}/resume", response_model=JobOut, dependencies=changes, tags=["jobs"])
    async def resume(job_id: JobId) -> JobOut:
        return job_out(await manager.resume(job_id))

    # --- robots ----------------------------------------------------------------------------------------

    @app.post("/v1/estop", response_model=EstopOut, dependencies=changes, tags=["robots"])
    async def estop(robot: str | None = None) -> EstopOut:
        """Emergency stop of every robot, or of ``?robot=NAME``: sent at once, ahead of everything."""
        if robot is not None:
            get_robot(robot)
        names = manager.estop(robot)
        return EstopOut(estopped=names, not_connected=[n for n in names if not daemon.robots[n].connected])

    @app.post("/v1/robots/{name}/clear-fault", response_model=RobotOut, dependencies=changes, tags=["robots"])
    async def clear_fault(name: str) -> RobotOut:
        """Release a latched ESTOP or fault (refused while a fault's cause persists)."""
        robot = get_robot(name)
        await manager.clear_fault(name)
        return robot_out(robot)

    @app.get("/v1/robots", response_model=RobotListOut, tags=["robots"])
    async def robots() -> RobotListOut:
        return RobotListOut(robots=[robot_out(r) for r in daemon.robots.values()])

    @app.get("/v1/robots/{name}", response_model=RobotOut, tags=["robots"])
    async def robot(name: str) -> RobotOut:
        return robot_out(get_robot(name))

    # --- watching ----------------------------------------------------------------------------------------

    @app.get("/v1/events", response_class=EventSourceResponse, tags=["watching"])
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
                for r in daemon.robots.values():  # where things stand, first, in the shape of later robot events
                    snapshot = {"id": bus.last_id, "type": "robot", "at": time.time(), **_robot_brief(r)}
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

    @app.get("/healthz", response_model=HealthOut, tags=["watching"])
    async def health() -> HealthOut:
        """The daemon, its database, and each robot's link and board."""
        try:
            store.count_jobs()
            database = "ok"
        except StoreError as err:
            database = str(err)
        robots = {name: _robot_brief(r) for name, r in daemon.robots.items()}
        healthy = database == "ok" and all(r["connected"] and not r["estopped"] for r in robots.values())
        return HealthOut(status="ok" if healthy else "degraded", version=__version__, database=database, robots=robots)

    @app.get("/metrics", response_class=Response, tags=["watching"])
    async def prometheus() -> Response:
        """Prometheus text format: jobs by state, segments, retransmissions, link errors, ESTOPs, latencies."""
        body, content_type = metrics.render()
        return Response(body, media_type=content_type)

    def plan_out(plan: Plan, summary: dict[str, Any], with_legs: bool) -> PlanOut:
        s = plan.settings
        return PlanOut(
            status=str(plan.status),
            reason=plan.reason,
            method=s.method,
            switching_points=plan.switching_points,
            epsilon_um=s.epsilon,
            alpha_deg=s.alpha_deg,
            sectors=s.sectors,
            length_um=plan.total_length,
            segments=summary.get("segments"),
            estimated_duration_s=summary.get("duration_s"),
            expected_end_um=summary.get("expected_end_um"),
            short_leg_count=summary.get("short_leg_count", 0),
            short_legs=summary.get("short_legs", []),
            warnings=list(plan.warnings),
            legs=[LegOut(**leg.to_dict()) for leg in plan.iter_legs()] if with_legs else None,
        )

    return app


def _robot_brief(robot: Robot) -> dict[str, Any]:
    state = robot.board_state
    return {
        "robot": robot.name,
        "connected": robot.connected,
        "board_state": state.name.lower() if state is not None else None,
        "estopped": robot.estopped,
        "link": robot.port.link.name,
        "link_error": robot.port.last_error,
    }


async def _settled(store: Any, job_id: int, timeout_s: float = 3.0) -> Job:
    """A cancelled job as it ends (a running one ends when the board confirms its STOP)."""
    deadline = time.monotonic() + timeout_s
    job: Job = store.get(job_id)
    while not job.state.is_finished and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
        job = store.get(job_id)
    return job


# --- errors -------------------------------------------------------------------------------------------


def _install_error_handlers(app: FastAPI) -> None:
    def body(status: int, detail: str, field: str | None = None) -> JSONResponse:
        return JSONResponse({"detail": detail, "field": field}, status_code=status)

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, err: RequestValidationError) -> JSONResponse:
        problems = list(err.errors())
        first: dict[str, Any] = dict(problems[0]) if problems else {"loc": (), "msg": "invalid request", "type": ""}
        if first.get("type") == "json_invalid":
            return body(400, f"the body is not valid JSON: {first.get('ctx', {}).get('error', first['msg'])}")
        field = _field_name(first.get("loc", ()))
        message = str(first["msg"]).removeprefix("Value error, ")
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        return body(422, f"{field}: {message}{more}" if field else f"{message}{more}", field)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, err: StarletteHTTPException) -> JSONResponse:
        response = body(err.status_code, str(err.detail))
        if err.status_code == 401:
            response.headers["WWW-Authenticate"] = API_KEY_HEADER
        if err.status_code == 405:  # every method of the path, not only the first route's
            allowed: set[str] = set()
            for route in request.app.router.routes:
                if getattr(route, "methods", None) and route.matches(request.scope)[0] is not Match.NONE:
                    allowed |= route.methods
            response.headers["Allow"] = ", ".join(sorted(allowed))
        return response

    handlers: list[tuple[type[Exception], int]] = [
        (JobNotFoundError, 404),
        (JobStateError, 409),
        (BoardError, 409),
        (InputError, 422),
        (PlanningError, 422),
        (StoreError, 503),
        (OffloadError, 503),  # a worker process died: the daemon is fine, the request may be repeated
    ]
    for kind, status in handlers:

        async def piezod_error(request: Request, err: Exception, status: int = status) -> JSONResponse:
            return body(status, str(err), getattr(err, "field", None))

        app.add_exception_handler(kind, piezod_error)  # type: ignore[arg-type]

    @app.exception_handler(PiezodError)
    async def other(request: Request, err: PiezodError) -> JSONResponse:
        return body(409, str(err))

    @app.exception_handler(Exception)
    async def unexpected(request: Request, err: Exception) -> JSONResponse:
        log.exception("unexpected error in %s %s", request.method, request.url.path)
        return body(500, f"internal error ({type(err).__name__}); the daemon logged the details")


def _field_name(loc: tuple[Any, ...] | list[Any]) -> str | None:
    """pydantic's location as a dotted field, without FastAPI's 'body'/'query' prefix and union members.

    ('body', 'curve', 'polyline', 'points', 1) is curve.points[1]: the tag after 'curve' and
    the type names pydantic gives the members of other unions ("list[float]") are dropped.
    """
    parts = list(loc)
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    named: list[str] = []
    for index, part in enumerate(parts):
        if isinstance(part, int):
            named.append(f"[{part}]")
        elif (index > 0 and parts[index - 1] == "curve" and part in _CURVE_TAGS) or "[" in part:
            continue
        else:
            named.append(str(part))
    return ".".join(named).replace(".[", "[") or None


_CURVE_TAGS = {"function", "parametric", "polyline", "points"}


# --- body size ----------------------------------------------------------------------------------------

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]


class _Timing:
    """Each request's duration into the metrics, by route template (plain ASGI: Starlette's
    BaseHTTPMiddleware costs a task group per request)."""

    def __init__(self, app: Callable[[Scope, Receive, Send], Awaitable[None]], metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        try:
            await self.app(scope, receive, send)
        finally:
            route = scope.get("route")
            self.metrics.observe_request(
                getattr(route, "path", "unmatched"), scope["method"], time.perf_counter() - started
            )


class _BodyLimit:
    """Refuse a request body over ``max_bytes`` with 413, whether it declares its length or streams it."""

    def __init__(self, app: Callable[[Scope, Receive, Send], Awaitable[None]], max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("method") in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._refuse(send)
            return
        # read the whole body first (it is small, by the limit), then hand it on
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._refuse(send)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        delivered = False

        async def replay() -> Message:
            nonlocal delivered
            if not delivered:
                delivered = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _refuse(self, send: Send) -> None:
        detail = f'{{"detail": "the request body is larger than {self.max_bytes} bytes", "field": null}}'.encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(detail)).encode())]
        await send({"type": "http.response.start", "status": 413, "headers": headers})
        await send({"type": "http.response.body", "body": detail})
