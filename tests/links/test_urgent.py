"""send_urgent: an ESTOP goes out in the caller's step of the loop, or says it could not."""

from __future__ import annotations

import asyncio

from firmware_protocol import Estop
from piezod.links import FaultConfig, WireModel
from piezod.links.loopback import LoopbackLink


def test_it_goes_out_at_once_on_a_plain_link() -> None:
    async def scenario() -> None:
        host, board = LoopbackLink.pair()
        async with host, board:
            assert host.send_urgent(Estop(0), 1)  # no await: sent already
            assert host.stats.frames_sent == 1
            received = await board.receive(timeout=1.0)
            assert received is not None and received.message == Estop(0) and received.node_id == 1

    asyncio.run(scenario())


def test_it_declines_where_the_ordinary_path_is_needed() -> None:
    async def scenario() -> None:
        closed, _ = LoopbackLink.pair()
        assert not closed.send_urgent(Estop(0), 1)
        faulty, faulty_board = LoopbackLink.pair(host={"faults": FaultConfig(drop=0.5, seed=1)})
        timed, timed_board = LoopbackLink.pair(host={"wire": WireModel(bitrate=1_000_000)})
        async with faulty, faulty_board, timed, timed_board:
            assert not faulty.send_urgent(Estop(0), 1)  # faults are applied by send()
            assert not timed.send_urgent(Estop(0), 1)  # the wire model orders frames by priority
            assert faulty.stats.frames_sent == timed.stats.frames_sent == 0

    asyncio.run(scenario())
