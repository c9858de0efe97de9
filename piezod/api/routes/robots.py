"""Robots and safety: every robot's state, ESTOP (all or one), clearing a latched fault."""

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
        """Emergency stop of every robot, or of ``?robot=NAME``: sent at once, ahead of everything."""
        if robot is not None:
            manager.robot_view(robot)
        names = manager.estop(robot)
        return EstopOut(estopped=names, not_connected=[n for n in names if not manager.robot_view(n).robot.connected])

    @routes.post("/v1/robots/{name}/clear-fault", response_model=RobotOut, dependencies=list(context.changes))
    async def clear_fault(name: str) -> RobotOut:
        """Release a latched ESTOP or fault (refused while a fault's cause persists)."""
        manager.robot_view(name)
        await manager.clear_fault(name)
        return robot_out(manager.robot_view(name))

    @routes.get("/v1/robots", response_model=RobotListOut)
    async def robots() -> RobotListOut:
        return RobotListOut(robots=[robot_out(view) for view in manager.robot_views()])

    @routes.get("/v1/robots/{name}", response_model=RobotOut)
    async def robot(name: str) -> RobotOut:
        return robot_out(manager.robot_view(name))

    return routes
