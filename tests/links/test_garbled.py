"""A garbled line from an slcan adapter (a bad USB cable): counted, logged at most once a second, skipped.

python-can 4.6 left such a line in its buffer, failed every read after it, and its Notifier sent
~85 tracebacks a second to the loop's exception handler while the link looked alive.
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import pytest

from piezod.streaming import Outcome

from ..streaming.harness import steady
from ..streaming.test_link_down import adapter_at, robot_on, until

pytestmark = pytest.mark.timeout(60)


async def test_one_byte_that_is_not_utf8_is_skipped_and_the_link_lives_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "ttyACM-stage"
    async with adapter_at(path) as (_, adapter), robot_on(path) as robot:
        await until(lambda: robot.connected, 5.0)
        link = robot.port.link
        adapter.send_raw(b"t12\xb2\r")  # the byte, then a line that is ASCII but no frame
        adapter.send_raw(b"tZZZ8\r")
        await until(lambda: link.stats.garbled == 2, 2.0)
        result = await robot.stream(steady(50, 1000))
        assert result.outcome is Outcome.COMPLETED, result.reason
        assert robot.connected and link.stats.reconnects == 0
        assert "garbled" in caplog.text and "Traceback" not in caplog.text


async def test_a_cable_that_garbles_often_loses_frames_not_the_link_and_logs_once_a_second(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "ttyACM-stage"
    caplog.set_level(logging.WARNING)
    async with adapter_at(path) as (emulator, adapter), robot_on(path) as robot:
        adapter.garble = 0.05  # one line in twenty from the board to the host: acknowledgements, statuses
        loop = asyncio.get_running_loop()
        started = loop.time()
        result = await robot.stream(steady(300, 5000))
        elapsed_s = loop.time() - started
        assert result.outcome is Outcome.COMPLETED, result.reason
        assert [e.seq for e in emulator.log if e.completed] == list(range(300))  # exactly once, in order
        assert robot.port.link.stats.garbled == adapter.garbled > 10
        told = [r for r in caplog.records if "garbled" in r.getMessage()]
        assert 1 <= len(told) <= elapsed_s + 1
