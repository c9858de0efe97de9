"""A robot, its port and an emulated board on the far side of a link, for the streaming tests."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

from firmware_protocol import BoardConfig
from piezod.emulator.board import Emulator, EmulatorConfig, Execution
from piezod.emulator.motion import MotionConfig
from piezod.emulator.trial import motion_for
from piezod.links.base import Link
from piezod.links.loopback import LoopbackLink
from piezod.planning.curves import FunctionCurve
from piezod.planning.plan import Plan
from piezod.planning.switching_leg import plan_switching_legs
from piezod.segments import Calibration, SegmentSpec
from piezod.streaming import Port, Progress, Robot, StreamConfig

CALIBRATION = Calibration(alpha_deg=45.0, speed_um_s=(200.0,))
SIN = FunctionCurve("sin(x)", -3 * math.pi, 3 * math.pi)
EPSILON = 0.05


def sine_plan() -> Plan:
    return plan_switching_legs(SIN, epsilon=EPSILON, alpha_deg=45.0)


def steady(count: int, duration_us: int = 2000) -> list[SegmentSpec]:
    """Segments of one length, cycling through the sectors."""
    return [SegmentSpec(1 + i % 3, 40.0, 25_000, duration_us, i + 1) for i in range(count)]


@dataclass
class Rig:
    robot: Robot
    emulator: Emulator
    port: Port
    progress: list[Progress] = field(default_factory=list)

    def record(self, progress: Progress) -> None:
        self.progress.append(progress)

    def completed(self) -> list[Execution]:
        return [e for e in self.emulator.log if e.completed]

    async def until(self, condition: Any, timeout_s: float = 10.0) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not condition():
            assert loop.time() < deadline, "condition not met in time"
            await asyncio.sleep(0.005)


@contextlib.asynccontextmanager
async def rig(
    *,
    host_options: dict[str, Any] | None = None,
    board_options: dict[str, Any] | None = None,
    links: tuple[Link, Link] | None = None,
    node_id: int = 1,
    execution_speed: float = 20.0,
    board: BoardConfig | None = None,
    calibration: Calibration = CALIBRATION,
    start_um: tuple[float, float] = (0.0, 0.0),
    config: StreamConfig | None = None,
    motion: MotionConfig | None = None,
) -> AsyncIterator[Rig]:
    host_link, board_link = links or LoopbackLink.pair("rig", host=host_options, board=board_options)
    emulator = Emulator(
        board_link,
        EmulatorConfig(
            node_id=node_id,
            board=board or BoardConfig(sectors=calibration.sectors, has_position=True),
            motion=motion or motion_for(calibration),
            execution_speed=execution_speed,
            start_um=start_um,
        ),
    )
    serving = asyncio.ensure_future(emulator.run())
    await emulator.started.wait()
    port = Port(host_link, retry_first_s=0.1)
    robot = Robot("r1", port, node_id, calibration, config)
    await port.start()
    robot.start()
    try:
        yield Rig(robot, emulator, port)
    finally:
        await robot.close()
        await port.close()
        emulator.stop()
        await serving
