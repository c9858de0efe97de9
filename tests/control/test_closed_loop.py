"""The closed-loop controller against a simulated board and an imperfect robot, in virtual time.

The board here is a model of the protocol's rules, not piezod's emulator: it executes its queue back to back,
discards on TRUNCATE what has not begun, and reports its count now and then; the robot's sectors point 4° off and
run 10 % fast or slow, with scatter and slip; the tracker measures with noise, 10 ms late. The controller must keep
the true path within ε where the same robot driving the plan as planned leaves the tube.
"""

from __future__ import annotations

import itertools
import math
import random
from dataclasses import dataclass, field

import numpy as np
import pytest

from piezod.control.closed_loop import WAIT, ClosedLoop, ClosedLoopSettings, HoldJob, Replace
from piezod.control.replan import Replanner
from piezod.control.rule import correction_rule
from piezod.planning.curves import FunctionCurve
from piezod.planning.switching_leg import plan_switching_legs
from piezod.planning.tube import CurveDistance
from piezod.segments import Calibration, SegmentSpec, plan_segments

SINE = FunctionCurve("100*sin(x/100)", -314.159, 314.159)
EPSILON = 10.0
CALIBRATION = Calibration(alpha_deg=45.0, speed_um_s=(200.0,), max_duration_us=5000)
SEQ = 1 << 13


@dataclass
class Robot:
    """How the robot really moves: per sector an angle off and a speed factor, and per segment scatter and slip."""

    offsets_deg: tuple[float, ...] = (0.0, 4.0, -4.0)
    speed_factors: tuple[float, ...] = (1.1, 0.9, 1.0)
    scatter_deg: float = 2.0
    speed_scatter: float = 0.05
    slip_um: float = 0.2
    rng: random.Random = field(default_factory=lambda: random.Random(7))

    def velocity(self, spec: SegmentSpec) -> tuple[float, float, float, float]:
        angle = CALIBRATION.directions_deg[spec.sector - 1] + self.offsets_deg[spec.sector - 1]
        angle += self.rng.gauss(0.0, self.scatter_deg)
        speed = CALIBRATION.speed(spec.sector) * self.speed_factors[spec.sector - 1]
        speed *= 1.0 + self.rng.gauss(0.0, self.speed_scatter)
        slip = (self.rng.gauss(0.0, self.slip_um), self.rng.gauss(0.0, self.slip_um))
        return speed * math.cos(math.radians(angle)), speed * math.sin(math.radians(angle)), *slip


@dataclass
class Board:
    """A board by the protocol: a queue executed back to back from START, TRUNCATE discarding what has not begun."""

    robot: Robot
    position: tuple[float, float]
    queue: list[tuple[int, SegmentSpec, float]] = field(default_factory=list)  # seq, segment, arrived at
    started: bool = False
    head_started_at: float | None = None  # when the segment at the head of the queue began
    head_motion: tuple[float, float, float, float] | None = None
    last_end: float = -math.inf
    done_seq: int = SEQ - 1
    path: list[tuple[float, float]] = field(default_factory=list)
    executed: list[int] = field(default_factory=list)

    def advance(self, now: float) -> None:
        while self.started and self.queue:
            seq, spec, arrived = self.queue[0]
            if self.head_started_at is None:
                self.head_started_at = max(self.last_end, arrived)
            if self.head_motion is None:
                self.head_motion = self.robot.velocity(spec)
            end = self.head_started_at + spec.duration_us / 1e6
            if end > now:
                return
            vx, vy, sx, sy = self.head_motion
            d = spec.duration_us / 1e6
            self.position = (self.position[0] + vx * d + sx, self.position[1] + vy * d + sy)
            self.path.append(self.position)
            self.executed.append(seq)
            self.done_seq = seq
            self.queue.pop(0)
            self.last_end = end
            self.head_started_at, self.head_motion = None, None

    def position_at(self, now: float) -> tuple[float, float]:
        self.advance(now)
        if self.head_started_at is None or self.head_motion is None or now < self.head_started_at:
            return self.position
        vx, vy, _, _ = self.head_motion
        t = now - self.head_started_at
        return self.position[0] + vx * t, self.position[1] + vy * t

    def truncate(self, from_seq: int, now: float) -> int:
        """The protocol's rule: discard from ``from_seq`` on what has not begun; the last segment kept."""
        self.advance(now)
        begun = 1 if self.queue and self.head_started_at is not None and now >= self.head_started_at else 0
        after = [entry for entry in self.queue[begun:] if (entry[0] - from_seq) % SEQ > SEQ // 2]
        self.queue = self.queue[:begun] + after
        last = self.queue[-1][0] if self.queue else self.done_seq
        return max(last, (from_seq - 1) % SEQ, key=lambda s: (s - self.done_seq) % SEQ)


def run_closed_loop(robot: Robot, *, latency_s: float = 0.010, noise_um: float = 0.2, truncate: bool = True) -> dict:  # type: ignore[type-arg]
    rule = correction_rule(epsilon_um=EPSILON, noise_um=noise_um, latency_s=latency_s, rate_hz=100.0, lead_s=0.012,
                           speed_um_s=200.0, robot_error_deg=14.0)  # fmt: skip
    replanner = Replanner(SINE, epsilon_plan_um=rule.epsilon_plan_um, directions_deg=CALIBRATION.directions_deg)
    settings = ClosedLoopSettings(
        epsilon_um=EPSILON, threshold_um=rule.threshold_um, hard_limit_um=2 * EPSILON, segment_us=5000,
        lead_s=0.012, queue_ahead_s=0.1 if truncate else 0.017, goal_tolerance_um=1.0,
    )  # fmt: skip
    x0, y0, dx, dy = SINE.point_at(SINE.q_start)
    w = math.hypot(dx, dy)
    start = (x0 + rule.epsilon_plan_um * dy / w, y0 - rule.epsilon_plan_um * dx / w)  # on the planning tube's g**
    loop = ClosedLoop(replanner, CALIBRATION, settings, start, truncate=truncate)
    board = Board(robot, start)
    noise = random.Random(3)
    seq, now, dt = 0, 100.0, 0.001
    deliveries: list[tuple[float, float, float, float]] = []  # (arrival, exposure, x, y)
    truncations: list[tuple[float, int]] = []  # (when the board acts on it, from_seq)
    confirmations: list[tuple[float, int]] = []
    holds: list[str] = []
    for step in range(60_000):
        now = 100.0 + step * dt
        board.advance(now)
        for when, from_seq in [t for t in truncations if t[0] <= now]:
            truncations.remove((when, from_seq))
            confirmations.append((now + 0.001, board.truncate(from_seq, now)))
        for when, kept in [c for c in confirmations if c[0] <= now]:
            confirmations.remove((when, kept))
            loop.truncated(kept, now)
            seq = (kept + 1) % SEQ
        if not truncations and not confirmations:
            while len(board.queue) < 64:
                spec = loop.next_spec(now)
                if spec is None or spec is WAIT:
                    break
                board.queue.append((seq, spec, now))
                loop.sent(seq, spec, now)
                seq = (seq + 1) % SEQ
            if not board.started and board.queue:
                board.started = True
                loop.started(now)
            if spec is None and not board.queue:
                break
        if step % 10 == 0:  # the camera: exposed now, delivered latency_s later
            x, y = board.position_at(now)
            deliveries.append((now + latency_s, now, x + noise.gauss(0, noise_um), y + noise.gauss(0, noise_um)))
        for arrival, exposed, x, y in [d for d in deliveries if d[0] <= now]:
            deliveries.remove((arrival, exposed, x, y))
            decision = loop.measured(exposed, x, y, now)
            if isinstance(decision, Replace) and decision.from_seq is not None:
                truncations.append((now + 0.001, decision.from_seq))
            elif isinstance(decision, HoldJob):
                holds.append(decision.reason)
        if step % 100 == 0:
            loop.executed(board.done_seq, now, busy=bool(board.queue))
    return {"path": np.array([start, *board.path]), "loop": loop, "holds": holds, "executed": board.executed}


def run_open_loop(robot: Robot) -> np.ndarray:
    plan = plan_switching_legs(SINE, epsilon=EPSILON, alpha_deg=45.0)
    assert plan.start_point is not None
    board = Board(robot, plan.start_point, started=True)
    board.queue = [(i, spec, 0.0) for i, spec in enumerate(plan_segments(plan, CALIBRATION))]
    board.advance(1e9)
    return np.array([plan.start_point, *board.path])


def worst_deviation(path: np.ndarray) -> float:
    t = np.linspace(0.0, 1.0, 5)[None, :, None]
    points = (path[:-1, None, :] + (path[1:] - path[:-1])[:, None, :] * t).reshape(-1, 2)
    return float(CurveDistance(SINE, 0.1)(points)[0].max())


@pytest.fixture(scope="module")
def closed() -> dict:  # type: ignore[type-arg]
    return run_closed_loop(Robot())


def test_the_closed_loop_keeps_the_imperfect_robot_in_the_tube_where_open_loop_leaves_it(closed: dict) -> None:  # type: ignore[type-arg]
    assert worst_deviation(run_open_loop(Robot())) > 2 * EPSILON
    assert worst_deviation(closed["path"]) <= EPSILON
    assert closed["holds"] == [] and closed["loop"].finished


def test_the_closed_loop_ends_at_the_goal(closed: dict) -> None:  # type: ignore[type-arg]
    goal = (SINE.x_end, 100 * math.sin(SINE.x_end / 100))
    assert math.dist(closed["path"][-1], goal) <= EPSILON / 2


def test_re_plans_are_recorded_and_the_board_executed_each_segment_once_in_order(closed: dict) -> None:  # type: ignore[type-arg]
    loop = closed["loop"]
    assert loop.stats.replans == len(loop.events) > 10
    assert {e["reason"] for e in loop.events} <= {"deviation", "switching point", "goal", "kept more"}
    assert all(e["legs_new"] >= 1 for e in loop.events)
    executed = closed["executed"]
    assert all((b - a) % SEQ == 1 for a, b in itertools.pairwise(executed))


def test_a_board_without_truncate_is_driven_with_a_short_queue_and_still_kept_in_the_tube() -> None:
    result = run_closed_loop(Robot(rng=random.Random(11)), truncate=False)
    assert worst_deviation(result["path"]) <= EPSILON
    assert all(e["from_seq"] is None for e in result["loop"].events)


def test_a_robot_that_gets_nowhere_is_held_and_says_where() -> None:
    # sector 1 has lost its electrode: it does not move the robot, and nothing the loop plans gets it on
    result = run_closed_loop(Robot(speed_factors=(0.0, 0.9, 1.0)))
    assert not result["loop"].finished
    stalls = [reason for reason in result["holds"] if reason.startswith("no progress along the curve for 3 s")]
    assert stalls and "near x = " in stalls[0] and "check its calibration" in stalls[0]
