"""A link that is down, or goes away: the loop stays free, the robot says why, and it comes back by itself.

The board is the emulator behind a pretend USB-CAN adapter (slcan on a pty) reached through an
alias, as udev's /dev/serial/by-id names are: unplugging takes the pty and the alias away, plugging
in makes a new pty under the same name. The host opens the alias with python-can's slcan.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from firmware_protocol import BoardConfig
from piezod.emulator.board import Emulator, EmulatorConfig
from piezod.emulator.slcan_adapter import SlcanAdapterLink
from piezod.emulator.trial import motion_for
from piezod.links.can_link import CanLink
from piezod.streaming import Outcome, Port, Robot, StreamConfig

from .harness import CALIBRATION, steady

pytestmark = pytest.mark.timeout(60)


def host_link(path: Path) -> CanLink:
    return CanLink("slcan", str(path), bitrate=1_000_000, node_ids=[1], bus_options={"sleep_after_open": 0})


@contextlib.asynccontextmanager
async def robot_on(path: Path) -> AsyncIterator[Robot]:
    port = Port(host_link(path))
    robot = Robot("r1", port, 1, CALIBRATION, StreamConfig(connect_timeout_s=5.0))
    await port.start()
    robot.start()
    try:
        yield robot
    finally:
        await robot.close()
        await port.close()


@contextlib.asynccontextmanager
async def adapter_at(path: Path, execution_speed: float = 1.0) -> AsyncIterator[tuple[Emulator, SlcanAdapterLink]]:
    link = SlcanAdapterLink(node_ids=[1], alias=path)
    emulator = Emulator(
        link,
        EmulatorConfig(board=BoardConfig(has_position=True), motion=motion_for(CALIBRATION),
                       execution_speed=execution_speed),
    )  # fmt: skip
    serving = asyncio.ensure_future(emulator.run())
    await emulator.started.wait()
    try:
        yield emulator, link
    finally:
        emulator.stop()
        await serving


async def loop_lag_and_cpu(seconds: float) -> tuple[float, float]:
    """The longest the loop went without running a 10 ms ticker, and the process's CPU time, over ``seconds``."""
    loop = asyncio.get_running_loop()
    cpu, end = time.process_time(), loop.time() + seconds
    worst, last = 0.0, loop.time()
    while loop.time() < end:
        await asyncio.sleep(0.01)
        now = loop.time()
        worst, last = max(worst, now - last), now
    return worst, time.process_time() - cpu


async def until(condition, timeout_s: float) -> None:  # type: ignore[no-untyped-def]
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not condition():
        assert loop.time() < deadline, "condition not met in time"
        await asyncio.sleep(0.01)


async def test_an_adapter_absent_at_start_leaves_the_loop_free_says_why_and_is_found_when_it_appears(
    tmp_path: Path,
) -> None:
    path = tmp_path / "ttyACM-stage"
    async with robot_on(path) as robot:
        lag_s, cpu_s = await loop_lag_and_cpu(1.0)
        assert lag_s < 0.1, f"the loop was held for {lag_s * 1e3:.0f} ms"
        assert cpu_s < 0.3, f"{cpu_s:.2f} s of CPU in 1 s with nothing to do"
        assert not robot.connected
        assert robot.problem == f"cannot open {path}: No such file or directory"
        async with adapter_at(path):
            await until(lambda: robot.connected, 8.0)  # the next retry finds it: backoff is capped at 5 s
            assert robot.problem == ""
            result = await robot.stream(steady(20, 1000))
            assert result.outcome is Outcome.COMPLETED, result.reason


async def test_an_adapter_pulled_mid_job_interrupts_it_and_is_reopened_when_it_returns(tmp_path: Path) -> None:
    path = tmp_path / "ttyACM-stage"
    async with adapter_at(path) as (emulator, adapter), robot_on(path) as robot:
        job = asyncio.ensure_future(robot.stream(steady(400, 10_000)))
        await until(lambda: emulator.executed >= 3, 5.0)
        adapter.unplug()
        result = await asyncio.wait_for(job, 2.0)
        assert result.outcome is Outcome.INTERRUPTED and result.reason.startswith("link lost: "), result.reason
        lag_s, cpu_s = await loop_lag_and_cpu(1.0)
        assert lag_s < 0.1 and cpu_s < 0.3, (lag_s, cpu_s)
        assert not robot.connected and robot.problem
        adapter.plug()
        await until(lambda: robot.connected, 8.0)
        again = await robot.stream(steady(5, 1000))
        assert again.outcome is Outcome.COMPLETED, again.reason
