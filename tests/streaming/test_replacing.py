"""Replacing a board's queued segments as a closed loop re-plans (TRUNCATE), over a link that loses frames: the
robot never stops for it, and nothing is executed twice or out of order."""

from __future__ import annotations

import asyncio
import itertools
import math
import time

import pytest

from piezod.control.closed_loop import ClosedLoop, ClosedLoopSettings, Replace
from piezod.control.replan import Replanner
from piezod.control.rule import correction_rule
from piezod.emulator.trial import motion_for
from piezod.links import FaultConfig
from piezod.planning.curves import FunctionCurve
from piezod.segments import Calibration
from piezod.streaming import Outcome

from .harness import Rig, rig

CURVE = FunctionCurve("100*sin(x/100)", -120.0, 120.0)
CALIBRATION = Calibration(alpha_deg=45.0, speed_um_s=(200.0,), max_duration_us=5000)
EPSILON_UM = 10.0


async def camera(r: Rig, loop_: ClosedLoop, latency_s: float = 0.010) -> None:
    """Measure the emulated robot 100 times a second and hand each measurement to the controller ``latency_s``
    later; carry out its re-plans on the robot."""
    loop = asyncio.get_running_loop()

    def deliver(exposed: float, x: float, y: float) -> None:
        decision = loop_.measured(exposed, x, y, time.time())
        if isinstance(decision, Replace):
            r.robot.replace(decision.from_seq)
        r.robot.nudge()

    while True:
        x, y = r.emulator.position_um
        loop.call_later(latency_s, deliver, time.time(), x, y)
        await asyncio.sleep(0.01)


@pytest.mark.parametrize("side", ["host", "board", "both"])
async def test_replacing_queued_segments_under_five_percent_loss_executes_nothing_twice(side: str) -> None:
    host = {"faults": FaultConfig(drop=0.05, seed=11)} if side in ("host", "both") else {}
    board = {"faults": FaultConfig(drop=0.05, seed=12)} if side in ("board", "both") else {}
    rule = correction_rule(epsilon_um=EPSILON_UM, noise_um=0.0, latency_s=0.01, rate_hz=100.0, lead_s=0.012,
                           speed_um_s=220.0, robot_error_deg=14.0)  # fmt: skip
    replanner = Replanner(CURVE, epsilon_plan_um=rule.epsilon_plan_um, directions_deg=CALIBRATION.directions_deg)
    x0, y0, *_ = CURVE.point_at(CURVE.q_start)
    start = (x0, y0)
    settings = ClosedLoopSettings(epsilon_um=EPSILON_UM, threshold_um=rule.threshold_um, hard_limit_um=20.0,
                                  segment_us=5000, lead_s=0.012, queue_ahead_s=0.1)  # fmt: skip
    controller = ClosedLoop(replanner, CALIBRATION, settings, start, truncate=True)
    motion = motion_for(CALIBRATION, true_speeds_um_s=(220.0, 180.0, 200.0), direction_offset_deg=(0.0, 4.0, -4.0))
    sent: list[tuple[int, float, object, object]] = []
    async with rig(host_options=host, board_options=board, execution_speed=1.0, calibration=CALIBRATION,
                   start_um=start, motion=motion) as r:  # fmt: skip
        original = r.robot.session.send_segment

        def send_segment(*args: object, **kwargs: object) -> int:
            seq = original(*args, **kwargs)  # type: ignore[arg-type]
            sent.append((seq, asyncio.get_running_loop().time(), args[0], args[3]))  # seq, when, sector, duration
            return seq

        r.robot.session.send_segment = send_segment  # type: ignore[method-assign]
        watching = asyncio.ensure_future(camera(r, controller))
        try:
            result = await asyncio.wait_for(r.robot.stream(iter(()), start_um=start, steering=controller), 60.0)
        finally:
            watching.cancel()
    assert result.outcome is Outcome.COMPLETED, result.reason
    assert controller.stats.truncations >= 5  # queued segments were replaced, again and again
    executed = [e for e in r.emulator.log if e.completed]
    seqs = [e.seq for e in executed]
    assert all((b - a) % 8192 == 1 for a, b in itertools.pairwise(seqs)), "each once, in order, no gap"
    for entry in executed:  # what ran under each number is the last thing sent under it before it began
        before = [
            (sector, duration) for seq, at, sector, duration in sent if seq == entry.seq and at <= entry.started_at
        ]
        assert before, f"segment {entry.seq} was executed but never sent before"
        assert (entry.sector, entry.duration_us) == before[-1]
    for previous, entry in itertools.pairwise(executed):
        assert entry.start_um == previous.end_um  # the robot never jumped: every segment began where the last ended
    goal = (120.0, 100 * math.sin(1.2))
    assert math.dist(executed[-1].end_um, goal) <= EPSILON_UM
