"""Robots and safety: every robot's state, ESTOP (all or one), clearing a latched fault, a robot's queue."""

from __future__ import annotations

from fastapi import APIRouter

from piezod.api.routes import Context
from piezod.api.schemas import EstopOut, RobotListOut, RobotOut
from piezod.api.views import robot_out


def router(context: Context) -> APIRouter:
    manager = context.manager
    routes = APIRouter(tags=["robots"])

    @routes.post("/v1/estop", response_model=EstopOut, dependencies=list(context.changes))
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

    @routes.get("/v1/robots", response_model=RobotListOut)
    async def robots() -> RobotListOut:
        return RobotListOut(robots=[robot_out(view) for view in manager.robot_views()])

    @routes.get("/v1/robots/{name}", response_model=RobotOut)
    async def robot(name: str) -> RobotOut:
        return robot_out(manager.robot_view(name))

    return routes
