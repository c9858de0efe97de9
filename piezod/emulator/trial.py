"""Run a plan on the emulator, in process: what the robot would really do with its segments.

A minimal host (firmware_protocol's HostSession on an in-memory link) streams the
plan's segments to an emulated board and returns the true path it drove. It serves
``piezod plan --emulate`` and the accuracy tests.
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from firmware_protocol import BoardConfig, HostSession, Start, Stop
from firmware_protocol.session import CommandConfirmed, StreamAborted
from piezod.emulator.board import Emulator, EmulatorConfig, Execution
from piezod.emulator.motion import MotionConfig
from piezod.errors import PlanningError
from piezod.links.loopback import LoopbackLink
from piezod.planning.plan import Plan
from piezod.segments import Calibration, SegmentSpec, ShortLeg, plan_segments

NODE = 1


@dataclass(frozen=True)
class Trial:
    """What the emulated robot did with a plan."""

    path_um: NDArray[np.float64]  # (n + 1, 2): the start, then the end of every segment executed
    executions: tuple[Execution, ...]
    segments: int
    short_legs: tuple[ShortLeg, ...]


def motion_for(
    calibration: Calibration, *, true_speeds_um_s: Sequence[float] | None = None, **noise: Any
) -> MotionConfig:
    """A robot that moves as the calibration says (and, with ``noise``, strays as a real one does).

    ``true_speeds_um_s`` and ``noise``'s ``direction_offset_deg`` make it differ from the calibration
    systematically, as a robot whose calibration is out of date does."""
    threshold_v = min(5.0, calibration.amplitude_v / 2)  # well below the excitation the calibration uses
    law = dataclasses.replace(calibration.law, threshold_v=threshold_v)
    if true_speeds_um_s:
        speeds = tuple(float(v) for v in true_speeds_um_s)
        law = dataclasses.replace(law, speeds_um_s=speeds * calibration.sectors if len(speeds) == 1 else speeds)
    return MotionConfig.exactly(law, **noise)


async def run_trial(
    plan: Plan,
    calibration: Calibration,
    *,
    motion: MotionConfig | None = None,
    execution_speed: float = 200.0,
    timeout_s: float = 600.0,
) -> Trial:
    if plan.start_point is None:
        raise PlanningError("the plan has no legs to run")
    host_link, board_link = LoopbackLink.pair("trial")
    emulator = Emulator(
        board_link,
        EmulatorConfig(
            node_id=NODE,
            board=BoardConfig(sectors=calibration.sectors, queue_capacity=128, has_position=True),
            motion=motion or motion_for(calibration),
            execution_speed=execution_speed,
            start_um=plan.start_point,
        ),
    )
    serving = asyncio.ensure_future(emulator.run())
    await emulator.started.wait()
    await host_link.open()
    short: list[ShortLeg] = []
    specs = plan_segments(plan, calibration, short)
    session = HostSession(NODE)
    loop = asyncio.get_running_loop()
    session.connect(loop.time())
    sent, last, started, exhausted, stopped = 0, None, False, False, False
    waiting: SegmentSpec | None = None
    deadline = loop.time() + timeout_s
    try:
        while loop.time() < deadline:
            for message in session.outgoing():
                await host_link.send(message, NODE)
            received = await host_link.receive(0.002)
            while received is not None:
                for event in session.receive(received.message, loop.time()):
                    if isinstance(event, StreamAborted):
                        raise PlanningError(f"the emulated board stopped the job: {event.reason}")
                    if isinstance(event, CommandConfirmed) and event.command is Stop:
                        stopped = True
                received = host_link.receive_nowait()
            session.tick(loop.time())
            while not exhausted and session.window() > 0:
                spec = waiting or next(specs, None)
                if spec is None:
                    exhausted = True
                    break
                waiting = None
                if spec.paired and session.pair_frequency_hz != spec.frequency_hz:
                    waiting = spec  # sent once the board has the pair frequency (set once, before the first)
                    if not session.pair_frequency_pending:
                        session.set_pair_frequency(spec.frequency_hz, loop.time())
                    break
                if spec.paired:
                    last = session.send_pair_segment(
                        spec.sector, spec.amplitude_v, spec.next_amplitude_v, spec.duration_us, loop.time()
                    )
                else:
                    last = session.send_segment(
                        spec.sector, spec.amplitude_v, spec.frequency_hz, spec.duration_us, loop.time()
                    )
                sent += 1
            if session.ready and not started and (sent or exhausted):
                session.command(Start, loop.time())
                started = True
            if exhausted and (last is None or session.done_seq == last):
                if not stopped and session.ready:
                    session.command(Stop, loop.time())
                    stopped = True
                break
        else:
            raise PlanningError(f"the emulated run did not finish within {timeout_s:g} s")
    finally:
        emulator.stop()
        await serving
        await host_link.close()
    executions = tuple(e for e in emulator.log if e.completed)
    path = np.array([plan.start_point] + [e.end_um for e in executions], dtype=np.float64)
    return Trial(path, executions, sent, tuple(short))


def emulate_plan(plan: Plan, calibration: Calibration, **options: object) -> Trial:
    """``run_trial`` for callers without a loop of their own."""
    return asyncio.run(run_trial(plan, calibration, **options))  # type: ignore[arg-type]
