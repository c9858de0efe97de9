"""A USB-serial CAN adapter (slcan) that stops taking frames never blocks the event loop, and an
ESTOP overtakes the frames that wait for it."""

from __future__ import annotations

import asyncio
import itertools
import os
import pty
import select
import time

import pytest

from firmware_protocol import Estop, Heartbeat, decode_can
from piezod.errors import LinkLostError
from piezod.links.can_link import WRITE_BATCH_FRAMES, CanLink


def adapter_pty() -> tuple[int, str]:
    """A pty whose master side plays an adapter that reads nothing until told to."""
    master, slave = pty.openpty()
    path = os.ttyname(slave)
    os.close(slave)
    return master, path


def drain(master: int, quiet_s: float = 0.5) -> list[bytes]:
    data = b""
    while select.select([master], [], [], quiet_s)[0]:
        data += os.read(master, 65536)
    return [line for line in data.split(b"\r") if line.startswith(b"t")]


@pytest.mark.timeout(30)  # a send that blocked the loop would hang here, not fail
async def test_a_full_port_is_backpressure_then_a_lost_link_never_a_blocked_loop() -> None:
    master, path = adapter_pty()
    link = CanLink("slcan", path, bus_options={"sleep_after_open": 0})
    link.busy_timeout_s = 0.5
    await link.open()
    ticks: list[float] = []

    async def ticker() -> None:
        while True:
            ticks.append(time.monotonic())
            await asyncio.sleep(0.005)

    watching = asyncio.ensure_future(ticker())
    try:
        with pytest.raises(LinkLostError, match="stayed full for 0.5 s"):
            while True:
                await link.send(Heartbeat(0), 1)
        gaps = [b - a for a, b in itertools.pairwise(ticks)]
        assert max(gaps) < 0.25  # the loop kept turning while the port was full (in the loop: blocked for good)
        assert link.stats.transmit_busy > 0
    finally:
        watching.cancel()
        drain(master, 0.1)  # the writer's blocked write completes
        await link.close()
        os.close(master)


@pytest.mark.timeout(30)
async def test_an_estop_overtakes_the_frames_waiting_for_the_port() -> None:
    master, path = adapter_pty()
    link = CanLink("slcan", path, bus_options={"sleep_after_open": 0})
    link.busy_timeout_s = 30.0
    await link.open()

    async def flood() -> None:
        for counter in range(5000):
            await link.send(Heartbeat(counter % 256), 1)

    flooding = asyncio.ensure_future(flood())
    try:
        await asyncio.sleep(0.5)  # the pty's buffer is full, the writer blocked, its queue full
        assert link.stats.transmit_busy > 0 and not flooding.done()
        assert link.send_urgent(Estop(0), 1)  # past the full queue
        flooding.cancel()
        lines = drain(master)
        kinds = [type(decode_can(int(line[1:4], 16), bytes.fromhex(line[5:].decode()))[1]) for line in lines]
        assert kinds.count(Estop) == 1
        # behind at most the batch the writer was in the middle of; the queue's heartbeats went after it
        assert len(kinds) - kinds.index(Estop) - 1 >= link._writer.capacity - WRITE_BATCH_FRAMES
    finally:
        flooding.cancel()
        drain(master, 0.1)
        await link.close()
        os.close(master)
