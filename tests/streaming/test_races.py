"""A cancel that meets an ESTOP at the board: the job is recorded as what really happened to it.

The ESTOP comes from elsewhere (another host, the board's own ESTOP input) while the host's STOP
is on its way. The board then refuses the STOP (NACK STATE) and its STATUS says ESTOP; which of
the two the host hears first depends on timing. Either way the job ended estopped, never
"failed: the board refused STOP".
"""

from __future__ import annotations

import asyncio

import pytest

from firmware_protocol import BoardState, Estop, Stop
from piezod.links.loopback import LoopbackLink
from piezod.streaming import Outcome

from .harness import rig, steady

pytestmark = pytest.mark.timeout(30)


def estop_arrives_with_the_stop(host: LoopbackLink, board: LoopbackLink, node_id: int, *, first: bool) -> None:
    """Deliver an ESTOP to the board beside the host's next STOP: just before it (same step) or just after."""
    transmit = host._transmit

    def with_estop(frame):  # type: ignore[no-untyped-def]
        _, message = frame
        if isinstance(message, Stop) and first:
            board._deliver(node_id, Estop(200))
        transmit(frame)
        if isinstance(message, Stop) and not first:
            board._deliver(node_id, Estop(200))

    host._transmit = with_estop  # type: ignore[method-assign]


@pytest.mark.parametrize("estop_first", [True, False], ids=["estop-then-stop", "stop-then-estop"])
async def test_a_cancel_racing_an_estop_at_the_board_is_recorded_by_what_the_board_did(estop_first: bool) -> None:
    async with rig(execution_speed=1.0) as r:
        job = asyncio.ensure_future(r.robot.stream(steady(400, 10_000)))
        await r.until(lambda: len(r.completed()) >= 3)
        host, board = r.port.link, r.emulator.link
        assert isinstance(host, LoopbackLink) and isinstance(board, LoopbackLink)
        estop_arrives_with_the_stop(host, board, r.robot.node_id, first=estop_first)
        stopping = asyncio.ensure_future(r.robot.stop("cancelled by the user"))
        result = await asyncio.wait_for(job, 5.0)
        await asyncio.gather(stopping, return_exceptions=True)
        await r.until(lambda: r.emulator.board.state is BoardState.ESTOP, 2.0)
        if estop_first:  # the board never took the STOP: the ESTOP ended the job
            assert result.outcome is Outcome.ESTOPPED, result.reason
        else:  # the STOP was confirmed first: the job was cancelled, and the ESTOP latched after it
            assert result.outcome in (Outcome.CANCELLED, Outcome.ESTOPPED), result.reason
        assert "refused" not in result.reason


async def test_an_estop_from_elsewhere_while_the_host_stops_is_estopped_not_own_stop() -> None:
    """The STATUS says ESTOP before the NACK: its reason mentions STOP, which must not be taken for our STOP."""
    async with rig(execution_speed=1.0) as r:
        job = asyncio.ensure_future(r.robot.stream(steady(400, 10_000)))
        await r.until(lambda: len(r.completed()) >= 3)
        loop = asyncio.get_running_loop()
        r.emulator.board.receive(Estop(201), loop.time())  # the board's own ESTOP input
        stopping = asyncio.ensure_future(r.robot.stop("cancelled by the user"))
        result = await asyncio.wait_for(job, 5.0)
        await asyncio.gather(stopping, return_exceptions=True)
        assert result.outcome is Outcome.ESTOPPED, result.reason
