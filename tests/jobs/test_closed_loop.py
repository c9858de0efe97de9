"""Closed-loop jobs in one process: a lab-typical emulated robot kept in its tube, re-plans recorded and announced,
the job held when its tracker falls silent or the robot is beyond the hard limit, an older board driven with a
short queue, and the choices a submission can make (or is refused, with the numbers)."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from firmware_protocol import BoardState
from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon
from piezod.emulator.tracker import TrackerFeed, TrackerFeedConfig
from piezod.errors import ParameterError
from piezod.jobs.model import Job, JobRequest
from piezod.jobs.states import JobState
from piezod.planning.tube import CurveDistance

EPSILON_UM = 10.0
#: half a period of Table 1's sine ×100: about three seconds on the robot
SINE = {"kind": "function", "expr": "100*sin(x/100)", "x_start": -157.08, "x_end": 157.08}
#: the issue's lab-typical robot under its tracker (100 Hz, σ = 0.2 µm, 10 ms)
LAB_TYPICAL = {
    "direction_offset_deg": [0.0, 4.0, -4.0], "speed_um_s": [220.0, 180.0, 200.0], "speed_scatter": 0.05,
    "direction_scatter_deg": 2.0, "slip_um": 0.2, "tracker_noise_um": 0.2, "tracker_latency_ms": 10.0, "seed": 4,
}  # fmt: skip


def robot(name: str = "a", **emulator: Any) -> dict[str, Any]:
    return {"name": name, "emulated": True, "calibration": {"alpha_deg": 45.0},
            "emulator": {**LAB_TYPICAL, **emulator}}  # fmt: skip


@contextlib.asynccontextmanager
async def daemon(tmp_path: Path, *robots: dict[str, Any]) -> AsyncIterator[Daemon]:
    d = Daemon(parse_config({"daemon": {"state_dir": str(tmp_path)}, "robot": list(robots) or [robot()]}))
    await d.start()
    try:
        deadline = time.monotonic() + 5.0
        while any(t.current() is None for t in d.trackers.values()):
            assert time.monotonic() < deadline, "no measurement from the emulated camera"
            await asyncio.sleep(0.01)
        yield d
    finally:
        await d.close()


def request(**options: Any) -> JobRequest:
    body = {"robot": "a", "curve": SINE, "epsilon_um": EPSILON_UM, **options}
    return JobRequest.model_validate(body)


async def until(what: Any, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not what():
        assert time.monotonic() < deadline, "not in time"
        await asyncio.sleep(0.01)


async def finished(d: Daemon, job_id: int, timeout_s: float = 30.0) -> Job:
    await until(lambda: d.manager.get(job_id).state.is_finished, timeout_s)
    return d.manager.get(job_id)


def true_deviation(d: Daemon, first: int, name: str = "a") -> float:
    """The largest distance from the curve of the robot's true path (the emulator's log) from entry ``first`` on."""
    log = d.emulators[name].log[first:]
    starts, ends = np.array([e.start_um for e in log]), np.array([e.end_um for e in log])
    t = np.linspace(0.0, 1.0, 5)[None, :, None]
    points = (starts[:, None, :] + (ends - starts)[:, None, :] * t).reshape(-1, 2)
    return float(CurveDistance(request().build_curve(), 0.1)(points)[0].max())


async def test_closed_loop_keeps_the_robot_in_the_tube_where_open_loop_leaves_it(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d:
        first = len(d.emulators["a"].log)
        opened = await finished(d, (await d.manager.submit(request(tracking="open"))).id)
        assert opened.state is JobState.COMPLETED and opened.tracking == {"mode": "open", "why": "as asked"}
        open_deviation = true_deviation(d, first)
        first = len(d.emulators["a"].log)
        with d.manager.bus.subscribe() as events:
            job = await d.manager.submit(request())  # closed by default: the robot has a tracker
            closed = await finished(d, job.id)
        assert closed.state is JobState.COMPLETED, closed.reason
        closed_deviation = true_deviation(d, first)
        assert open_deviation > 1.5 * EPSILON_UM
        assert closed_deviation <= EPSILON_UM, f"open {open_deviation:.2f}, closed {closed_deviation:.2f} µm"
        goal = (157.08, 100 * math.sin(1.5708))
        assert math.dist(d.emulators["a"].log[-1].end_um, goal) <= EPSILON_UM / 2
        # the record: the rule's numbers, the re-plans, each stored and announced
        record = closed.tracking
        assert record is not None and record["mode"] == "closed" and record["board_queue"] == "truncate"
        assert record["rule"]["epsilon_plan_um"] < EPSILON_UM and record["replans"] > 5
        replans = d.manager.replans_of(job.id)
        assert len(replans) == record["replans"] == len(d.store.load_replans(job.id))
        assert {r["reason"] for r in replans} >= {"deviation", "switching point"}
        announced = []
        while not events.empty():
            event = events.get_nowait()
            if event["type"] == "replan":
                announced.append(event)
        assert len(announced) == len(replans) and all(e["job"] == job.id for e in announced)
        assert "closed loop:" in closed.reason and "measured: in the tube" in closed.reason


async def test_a_tracker_that_falls_silent_holds_the_job_until_the_user_resumes_it(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d:
        job = await d.manager.submit(request())
        await until(lambda: d.manager.get(job.id).state is JobState.RUNNING and len(d.emulators["a"].log) > 50)
        for task in d._tracker_tasks:  # the camera is unplugged
            task.cancel()
        await until(lambda: d.manager.get(job.id).state is JobState.PAUSED, 3.0)
        held = d.manager.get(job.id)
        assert "tracker went silent" in held.reason and "resume or cancel" in held.reason
        assert d.robots["a"].board_state is BoardState.HOLD
        executed = len(d.emulators["a"].log)
        await asyncio.sleep(0.3)
        assert len(d.emulators["a"].log) <= executed + 1  # held: at most the segment in progress ends
        # plugged in again, resumed by the user: the job goes on to the goal, in the tube
        tracker = d.trackers["a"]
        feed = TrackerFeed(d.emulators["a"], TrackerFeedConfig(noise_um=0.2, latency_ms=10.0, seed=9), tracker.receive)
        camera = asyncio.ensure_future(feed.run())
        try:
            await until(lambda: tracker.current() is not None, 2.0)
            await d.manager.resume(job.id)
            done = await finished(d, job.id)
        finally:
            camera.cancel()
        assert done.state is JobState.COMPLETED, done.reason


async def test_a_robot_beyond_the_hard_limit_holds_the_job(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d:
        job = await d.manager.submit(request())
        await until(lambda: d.manager.get(job.id).state is JobState.RUNNING and len(d.emulators["a"].log) > 50)
        tracker = d.trackers["a"]
        # the camera is knocked: what it measures jumps 3ε aside, beyond the hard limit of 2ε
        tracker.set_frame(dataclasses.replace(tracker.frame, offset_um=(0.0, 3 * EPSILON_UM)))
        await until(lambda: d.manager.get(job.id).state is JobState.PAUSED, 3.0)
        held = d.manager.get(job.id)
        assert "beyond the hard limit of 20 µm" in held.reason, held.reason
        assert d.robots["a"].board_state is BoardState.HOLD
        await d.manager.cancel(job.id)
        cancelled = await finished(d, job.id, 5.0)
        assert cancelled.state is JobState.CANCELLED


async def test_a_board_without_truncate_is_driven_with_a_short_queue_and_says_so(tmp_path: Path) -> None:
    async with daemon(tmp_path, robot(protocol_minor=0)) as d:
        assert not d.robots["a"].supports_truncate
        first = len(d.emulators["a"].log)
        job = await finished(d, (await d.manager.submit(request())).id)
        assert job.state is JobState.COMPLETED, job.reason
        assert job.tracking is not None and job.tracking["board_queue"].startswith("short")
        assert all(r["from_seq"] is None for r in d.manager.replans_of(job.id))
        running = [e.reason for e in d.manager.events(job.id) if e.state is JobState.RUNNING]
        assert any("no TRUNCATE (protocol 1.0): driven with a short queue" in reason for reason in running)
        assert true_deviation(d, first) <= EPSILON_UM


async def test_what_a_submission_may_ask_of_the_closed_loop(tmp_path: Path) -> None:
    blind = {"name": "blind", "emulated": True, "emulator": {"tracker": False}}
    async with daemon(tmp_path, robot(), blind) as d:
        with pytest.raises(ParameterError, match="has no tracker") as no_tracker:
            await d.manager.submit(request(robot="blind", tracking="closed"))
        assert no_tracker.value.field == "tracking"
        with pytest.raises(ParameterError, match="cannot hold ε = 0.5 µm") as too_tight:
            await d.manager.submit(request(tracking="closed", epsilon_um=0.5))
        assert too_tight.value.field == "epsilon_um" and "σ = 0.2 µm" in str(too_tight.value)
        # not asked for: the same job runs open loop, and says why
        job = await finished(d, (await d.manager.submit(request(epsilon_um=0.5))).id)
        assert job.tracking is not None and job.tracking["mode"] == "open"
        assert "cannot hold ε = 0.5 µm" in job.tracking["why"]


async def test_estop_overtakes_a_closed_loop_even_while_it_replaces_the_boards_queue(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d:
        job = await d.manager.submit(request())
        await until(lambda: d.manager.get(job.id).state is JobState.RUNNING and len(d.emulators["a"].log) > 50)
        await until(lambda: d.robots["a"].session.truncating, 5.0)  # a replacement on its way
        estopped = []
        d.emulators["a"].on_state_change = lambda old, new, why: estopped.append((new, time.monotonic()))
        asked = time.monotonic()
        d.manager.estop("a")
        await until(lambda: any(state is BoardState.ESTOP for state, _ in estopped), 1.0)
        at = next(t for state, t in estopped if state is BoardState.ESTOP)
        assert at - asked < 0.1
        done = await finished(d, job.id, 5.0)
        assert done.state is JobState.ESTOPPED
        assert done.tracking is not None and done.tracking["mode"] == "closed"  # what it did up to the ESTOP
        assert done.tracking["replans"] >= 1 and done.tracking["legs_executed"] >= 1
        assert len(await asyncio.to_thread(d.manager.replans_of, job.id)) == done.tracking["replans"]
        executed = len(d.emulators["a"].log)
        await asyncio.sleep(0.3)
        assert len(d.emulators["a"].log) <= executed  # nothing runs after it, re-plans or not
