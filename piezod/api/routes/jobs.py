"""Jobs and plans: dry runs, submission, history, one job, its plan and plot, cancel, pause, resume."""

from __future__ import annotations

import asyncio
import time
from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query, Response

from piezod.api.routes import Context
from piezod.api.schemas import JobListOut, JobOut, PlanOut
from piezod.api.views import job_out, plan_out
from piezod.errors import InputError, JobNotFoundError
from piezod.jobs.model import JobRequest
from piezod.jobs.states import JobState
from piezod.jobs.views import JobView
from piezod.plotting import plan_png

JobId = Annotated[int, Path(ge=1, le=2**63 - 1, description="the job's id")]


def router(context: Context) -> APIRouter:
    manager = context.manager
    routes = APIRouter(tags=["jobs"])

    @routes.post("/v1/plan", response_model=PlanOut, dependencies=list(context.changes))
    async def dry_run(request: JobRequest, legs: bool = True) -> PlanOut:
        """Plan a job without moving anything: legs, segments, n, status, estimated duration."""
        try:
            plan, summary = await manager.dry_run(request)
        except JobNotFoundError as err:
            raise InputError(str(err), field="robot") from err
        return plan_out(plan, summary, legs)

    @routes.post("/v1/jobs", status_code=201, response_model=JobOut, dependencies=list(context.changes))
    async def submit(request: JobRequest, response: Response) -> JobOut:
        """Accept a job for its robot's queue; it is stored before this returns."""
        try:  # the checks sample the curve and the store waits for the disk: both off the event loop
            job = await asyncio.to_thread(manager.accept, request)
        except JobNotFoundError as err:  # an unknown robot is the body's fault
            raise InputError(str(err), field="robot") from err
        manager.announce(job)
        response.headers["Location"] = f"/v1/jobs/{job.id}"
        return job_out(manager.view(job.id))

    @routes.get("/v1/jobs", response_model=JobListOut)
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
            manager.robot_view(robot)
        views, total = manager.views(robot=robot, states=state, since=since, until=until, limit=limit, offset=offset)
        return JobListOut(jobs=[job_out(v) for v in views], total=total, limit=limit, offset=offset)

    @routes.get("/v1/jobs/{job_id}", response_model=JobOut)
    async def get_job(job_id: JobId) -> JobOut:
        return job_out(manager.view(job_id))

    @routes.get("/v1/jobs/{job_id}/plan", response_model=PlanOut)
    async def get_plan(job_id: JobId, legs: bool = True) -> PlanOut:
        job = manager.get(job_id)
        plan = manager.plan_of(job_id)
        if plan is None:
            raise HTTPException(409, f"job {job_id} is {job.state} and has no plan yet")
        return plan_out(plan, job.plan_summary or {}, legs)

    @routes.get(
        "/v1/jobs/{job_id}/plot.png",
        response_class=Response,
        responses={200: {"content": {"image/png": {}}, "description": "planned path, tube and executed path"}},
    )
    async def plot(job_id: JobId) -> Response:
        """The curve, its ε-tube, the planned legs by sector, and the path executed so far."""
        job = manager.get(job_id)
        plan = manager.plan_of(job_id)
        if plan is None:
            raise HTTPException(409, f"job {job_id} is {job.state} and has no plan yet")
        trace = manager.trace_of(job_id)
        png = await context.plotters.run(
            plan_png,
            job.request.build_curve,
            plan,
            title=f"job {job_id} ({job.robot}): {job.state}",
            unit="µm",
            executed=trace if len(trace) > 1 else None,
        )
        return Response(png, media_type="image/png")

    @routes.post("/v1/jobs/{job_id}/cancel", response_model=JobOut, dependencies=list(context.changes))
    async def cancel(job_id: JobId) -> JobOut:
        """Cancel a job: a running one stops where it is. 503 if its new state could not be stored (yet)."""
        await manager.cancel(job_id)
        view = await _settled(context, job_id)
        await manager.stored(job_id, "cancelled")
        return job_out(view)

    @routes.post("/v1/jobs/{job_id}/pause", response_model=JobOut, dependencies=list(context.changes))
    async def pause(job_id: JobId) -> JobOut:
        """Pause (HOLD) a running job where it is."""
        await manager.pause(job_id)
        await manager.stored(job_id, "paused")
        return job_out(manager.view(job_id))

    @routes.post("/v1/jobs/{job_id}/resume", response_model=JobOut, dependencies=list(context.changes))
    async def resume(job_id: JobId) -> JobOut:
        """Resume a paused job."""
        await manager.resume(job_id)
        await manager.stored(job_id, "resumed")
        return job_out(manager.view(job_id))

    return routes


async def _settled(context: Context, job_id: int, timeout_s: float = 3.0) -> JobView:
    """A cancelled job as it ends (a running one ends when the board confirms its STOP)."""
    deadline = time.monotonic() + timeout_s
    view = context.manager.view(job_id)
    while not view.job.state.is_finished and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
        view = context.manager.view(job_id)
    return view
