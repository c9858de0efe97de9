"""Whether a robot may take a job now, and how its board is made ready for one: the daemon's policy.

A board left running (by a previous job or a previous host) is stopped first; a watchdog fault
that a silent host left behind is cleared, since nothing went wrong on the board; an ESTOP and
every other fault stay latched until a person clears them.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from firmware_protocol import BoardState, ClearFault, FaultCode, Status, Stop
from piezod.errors import BoardUnavailableError

if TYPE_CHECKING:
    from piezod.streaming.robot import Robot

log = logging.getLogger(__name__)

WATCHDOG_ONLY = 1 << (FaultCode.WATCHDOG - 1)  # the faults bit field of a board whose only fault is its watchdog


def is_watchdog_fault(status: Status) -> bool:
    """A FAULT a silent host caused, which the host may clear by itself."""
    return status.state is BoardState.FAULT and int(status.faults) == WATCHDOG_ONLY


def can_take_job(robot: Robot) -> bool:
    """Connected, not estopped, and at most a watchdog fault (the job's preparation clears that)."""
    if not robot.connected or robot.estopped:
        return False
    status = robot.session.status
    if status is None or status.state is BoardState.ESTOP:
        return False
    return status.state is not BoardState.FAULT or is_watchdog_fault(status)


async def prepare_board(robot: Robot) -> None:
    """Before a job: a board left running is stopped; a watchdog fault from a host crash is cleared.

    Raises:
        BoardUnavailableError: no status yet, estopped, or another fault (a person must clear it).
    """
    status = robot.session.status
    if status is None:
        raise BoardUnavailableError(f"robot {robot.name}: no status from the board yet")
    if robot.estopped or status.state is BoardState.ESTOP:
        raise BoardUnavailableError(f"robot {robot.name} is estopped: clear the fault first")
    if status.state is BoardState.FAULT:
        if not is_watchdog_fault(status):
            raise BoardUnavailableError(f"robot {robot.name} is in FAULT ({status.faults!r}): clear the fault first")
        log.info("robot %s: clearing the watchdog fault left by a silent host", robot.name)
        await robot.command(ClearFault)
        await robot.status_shows(lambda state: state is not BoardState.FAULT, "the fault cleared")
    if robot.needs_stop or status.state is not BoardState.IDLE or status.queue_depth:
        await robot.command(Stop)
        robot.needs_stop = False
