"""Robots and safety: every robot's state, ESTOP (all or one), clearing a latched fault, a robot's queue, its origin."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Request, Response

from piezod.api.routes import Context, client_of
from piezod.api.schemas import CalibrationListOut, EstopOut, JobOut, RobotListOut, RobotOut
from piezod.api.views import calibrations_out, job_document, robot_out
from piezod.jobs.model import CalibrationSpec, JobRequest

JSON = "application/json"


def router(context: Context) -> APIRouter:
    manager = context.manager
    routes = APIRouter(tags=["robots"])

    @routes.post(
        "/v1/estop", response_model=EstopOut, dependencies=list(context.changes if context.estop_needs_key else ())
    )
    async def estop(robot: str | None = None) -> EstopOut:
        """Emergency stop of every robot, or of ``?robot=NAME``: sent at once, ahead of everything.

        Each robot stays latched until its fault is cleared, and its queue held until it is resumed.
        """
        names = manager.estop(robot)  # first of all (an unknown name is refused before anything is sent)
        return EstopOut(estopped=names, not_connected=[n for n in names if not manager.slots[n].robot.connected])

    @routes.post("/v1/robots/{name}/clear-fault", response_model=RobotOut, dependencies=list(context.changes))
    async def clear_fault(name: str) -> RobotOut:
        """Release a latched ESTOP or fault on the board (refused while a fault's cause persists).

        The robot's queue stays held: nothing starts until POST /v1/robots/{name}/queue/resume.
        """
        manager.robot_view(name)
        await manager.clear_fault(name)
        return robot_out(manager.robot_view(name))

    @routes.post("/v1/robots/{name}/queue/resume", response_model=RobotOut, dependencies=list(context.changes))
    async def resume_queue(name: str) -> RobotOut:
        """Run the robot's queue again (after an ESTOP or a fault): its ``next_job`` starts from where it stands.

        409 while the robot cannot take a job (estopped, faulted, not connected).
        """
        manager.robot_view(name)
        manager.resume_queue(name)
        return robot_out(manager.robot_view(name))

    @routes.post("/v1/robots/{name}/queue/hold", response_model=RobotOut, dependencies=list(context.changes))
    async def hold_queue(name: str) -> RobotOut:
        """Hold the robot's queue: the job running now goes on, nothing more starts until it is resumed."""
        manager.robot_view(name)
        manager.hold_queue(name)
        return robot_out(manager.robot_view(name))

    @routes.post("/v1/robots/{name}/zero", response_model=RobotOut, dependencies=list(context.changes))
    async def zero(name: str) -> RobotOut:
        """Make the robot's current measured position the origin of its job frame (stored: it survives restarts).

        409 without a tracker, with nothing current from it, or while a job runs.
        """
        manager.zero(name)
        return robot_out(manager.robot_view(name))

    @routes.post(
        "/v1/robots/{name}/calibrate", response_model=JobOut, status_code=201, dependencies=list(context.changes)
    )
    async def calibrate(name: str, http: Request, spec: CalibrationSpec | None = None) -> Response:
        """Queue a calibration job: each sector driven for short moves, in turn, repeated, measured by the robot's
        tracker; the fitted directions and speeds are put in force (and stored) when it completes.

        It waits in the robot's queue like any job, can be cancelled, and reports its progress over
        GET /v1/events. 409 without a tracker.
        """
        manager.robot_view(name)
        request = JobRequest(robot=name, calibration=spec or CalibrationSpec(), name=f"calibration of {name}")
        job = await manager.accept(request, client=client_of(http))
        manager.announce(job)
        headers = {"Location": f"/v1/jobs/{job.id}"}
        return Response(job_document(manager.view(job.id)), status_code=201, media_type=JSON, headers=headers)

    @routes.get("/v1/robots/{name}/calibrations", response_model=CalibrationListOut)
    async def calibrations(name: str) -> CalibrationListOut:
        """The robot's measured calibrations, newest first; ``active`` is the one in force."""
        manager.robot_view(name)
        return calibrations_out(name, await asyncio.to_thread(manager.calibration_history, name))

    @routes.delete("/v1/robots/{name}/calibration", response_model=RobotOut, dependencies=list(context.changes))
    async def reset_calibration(name: str) -> RobotOut:
        """The configuration's calibration again (the measured ones stay in the history). 409 while a job runs."""
        manager.reset_calibration(name)
        return robot_out(manager.robot_view(name))

    @routes.get("/v1/robots", response_model=RobotListOut)
    async def robots() -> RobotListOut:
        return RobotListOut(robots=[robot_out(view) for view in manager.robot_views()])

    @routes.get("/v1/robots/{name}", response_model=RobotOut)
    async def robot(name: str) -> RobotOut:
        return robot_out(manager.robot_view(name))

    return routes
