"""Jobs end to end in one process: the daemon with emulated robots, a real store, every state."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import multiprocessing
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest

from firmware_protocol import BoardState
from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon
from piezod.errors import (
    BoardUnavailableError,
    CurveError,
    ExpressionError,
    JobNotFoundError,
    JobStateError,
    ParameterError,
)
from piezod.jobs.model import Job, JobRequest, Progress
from piezod.jobs.states import JobState
from piezod.jobs.store import JobStore

SINE = {"kind": "function", "expr": "sin(x)", "x_start": -3 * math.pi, "x_end": 3 * math.pi}


#: a robot that takes seconds over a job: 5 µm/s, in real time
SLOW = {"emulator": {"execution_speed": 1.0}, "calibration": {"alpha_deg": 45.0, "speed_um_s": 5.0}}


def robot(name: str, **overrides: Any) -> dict[str, Any]:
    settings: dict[str, Any] = {
        "name": name,
        "emulated": True,
        "emulator": {"execution_speed": 50.0},
        "calibration": {"alpha_deg": 45.0},
    }
    settings.update(overrides)
    return settings


@contextlib.asynccontextmanager
async def daemon(tmp_path: Path, *robots: dict[str, Any]) -> AsyncIterator[Daemon]:
    config = parse_config({"daemon": {"state_dir": str(tmp_path)}, "robot": list(robots) or [robot("a")]})
    d = Daemon(config)
    await d.start()
    try:
        yield d
    finally:
        await d.close()


def request(robot_name: str = "a", curve: dict[str, Any] | None = None, **options: Any) -> JobRequest:
    return JobRequest(robot=robot_name, curve=curve or SINE, epsilon_um=0.05, **options)


async def until(d: Daemon, job_id: int, condition: Callable[[Job], bool], timeout_s: float = 20.0) -> Job:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while True:
        job = d.manager.get(job_id)
        if condition(job):
            return job
        assert loop.time() < deadline, f"job {job_id} is {job.state}: {job.reason}"
        await asyncio.sleep(0.01)


def finished(job: Job) -> bool:
    return job.state.is_finished


async def test_a_job_goes_through_every_state_and_leaves_its_record(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d:
        job = await d.manager.submit(request(name="first"))
        assert job.state is JobState.QUEUED
        done = await until(d, job.id, finished)
        assert done.state is JobState.COMPLETED, done.reason
        states = [e.state for e in d.manager.events(job.id)]
        assert states == [JobState.QUEUED, JobState.PLANNING, JobState.READY, JobState.RUNNING, JobState.COMPLETED]
        total = done.progress.segments_total
        assert total and done.progress.segments_done == done.progress.segments_sent == total
        assert done.plan_summary is not None and done.plan_summary["segments"] == total
        plan = d.manager.plan_of(job.id)
        assert plan is not None and plan.switching_points == done.plan_summary["switching_points"]
        trace = d.store.load_trace(job.id)
        assert len(trace) == total + 1  # the start, then every executed segment's end
        emulator = d.emulators["a"]
        assert [e.seq for e in emulator.log if e.completed] == list(range(total))
        assert math.dist(tuple(trace[-1]), emulator.position_um) < 1e-3
        assert math.dist(emulator.position_um, (SINE["x_end"], math.sin(SINE["x_end"]))) <= 0.05 + 1e-3


async def test_one_robot_runs_its_jobs_in_order_robots_run_in_parallel(tmp_path: Path) -> None:
    slow = {"execution_speed": 0.5}  # jobs of about half a second: they overlap even on a loaded machine
    robots = [robot(n, link="virtual:shared", node_id=i, emulator=slow) for i, n in enumerate(("a", "b"), start=1)]
    async with daemon(tmp_path, *robots) as d:
        submitted = await asyncio.gather(*(d.manager.submit(request(name)) for name in ("a", "b", "a", "b")))
        jobs = {name: sorted((j for j in submitted if j.robot == name), key=lambda j: j.id) for name in ("a", "b")}
        for job in itertools.chain(*jobs.values()):
            assert (await until(d, job.id, finished, 60.0)).state is JobState.COMPLETED

        def interval(job: Job) -> tuple[float, float]:
            events = d.manager.events(job.id)
            start = next(e.at for e in events if e.state is JobState.RUNNING)
            return start, events[-1].at

        for name in ("a", "b"):
            first, second = (interval(j) for j in jobs[name])
            assert second[0] >= first[1]  # one at a time per robot, in the order submitted
        a, b = interval(jobs["a"][0]), interval(jobs["b"][0])
        assert a[0] < b[1] and b[0] < a[1]  # the two robots ran at the same time
        for name in ("a", "b"):  # each board executed its own two jobs and nothing of the other's
            total = sum(d.manager.get(j.id).progress.segments_total or 0 for j in jobs[name])
            assert len([e for e in d.emulators[name].log if e.completed]) == total


async def test_bad_requests_are_refused_and_nothing_is_stored(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d:
        with pytest.raises(JobNotFoundError, match="no robot named 'z'"):
            await d.manager.submit(request("z"))
        with pytest.raises(ParameterError, match="3 sectors, not 4"):
            await d.manager.submit(request(sectors=4))
        with pytest.raises(ParameterError, match="α = 45°, not 30°"):
            await d.manager.submit(request(alpha_deg=30.0))
        with pytest.raises(ParameterError, match="step_um"):
            await d.manager.submit(request(step_um=0.01))
        with pytest.raises(ExpressionError, match="unknown name"):
            await d.manager.submit(request(curve={**SINE, "expr": "sin(y)"}))
        assert d.store.count_jobs() == 0
        assert (await d.manager.submit(request(alpha_deg=405.0))).state is JobState.QUEUED  # the same angle


async def test_cancel_pause_resume(tmp_path: Path) -> None:
    async with daemon(tmp_path, robot("a", **SLOW)) as d:
        running = await d.manager.submit(request())
        queued = await d.manager.submit(request())
        await until(d, running.id, lambda j: j.state is JobState.RUNNING and j.progress.segments_done > 5)
        assert (await d.manager.cancel(queued.id)).state is JobState.CANCELLED
        paused = await d.manager.pause(running.id)
        assert paused.state is JobState.PAUSED
        assert d.robots["a"].board_state is BoardState.HOLD
        with pytest.raises(JobStateError, match="only a running job can pause"):
            await d.manager.pause(running.id)
        assert (await d.manager.resume(running.id)).state is JobState.RUNNING
        await d.manager.cancel(running.id)
        done = await until(d, running.id, finished)
        assert done.state is JobState.CANCELLED and done.reason == "cancelled by the user"
        with pytest.raises(JobStateError, match="already cancelled"):
            await d.manager.cancel(running.id)
        assert [e.state for e in d.manager.events(queued.id)] == [JobState.QUEUED, JobState.CANCELLED]


async def test_estop_ends_the_job_and_holds_the_queue_until_a_person_resumes_it(tmp_path: Path) -> None:
    async with daemon(tmp_path, robot("a", **SLOW)) as d:
        first = await d.manager.submit(request())
        second = await d.manager.submit(request(curve={**SINE, "x_end": -2 * math.pi}))
        await until(d, first.id, lambda j: j.progress.segments_done > 3)
        assert d.manager.estop() == ["a"]
        assert (await until(d, first.id, finished)).state is JobState.ESTOPPED
        view = d.manager.robot_view("a")
        assert (view.queue, view.queue_reason, view.next_job) == ("held", "ESTOP by the user", second.id)
        assert d.emulators["a"].board.state is BoardState.ESTOP
        with pytest.raises(BoardUnavailableError, match="estopped"):
            d.manager.resume_queue("a")  # the board first
        await d.manager.clear_fault("a")
        # the board is clear, the queue still held: nothing starts from wherever the robot now stands
        assert d.manager.robot_view("a").queue == "held" and d.manager.get(second.id).state is JobState.QUEUED
        assert d.manager.resume_queue("a") == second.id
        assert (await until(d, second.id, finished)).state is JobState.COMPLETED
        assert d.manager.robot_view("a").queue == "idle"


async def test_a_held_queue_stays_held_across_a_restart(tmp_path: Path) -> None:
    async with daemon(tmp_path, robot("a", **SLOW)) as d:
        d.manager.estop("a")
        waiting = await d.manager.submit(request())
        assert d.manager.robot_view("a").queue == "held"
    async with daemon(tmp_path, robot("a", **SLOW)) as d:
        view = d.manager.robot_view("a")
        assert (view.queue, view.queue_reason, view.next_job) == ("held", "ESTOP by the user", waiting.id)
        await d.robots["a"].wait_connected()
        d.manager.resume_queue("a")  # a new emulator: not estopped
        assert (await until(d, waiting.id, finished, 60.0)).state is JobState.COMPLETED


async def test_a_plan_that_cannot_reach_the_goal_fails_with_the_reason(tmp_path: Path) -> None:
    arc = {"kind": "parametric", "x": "cos(t)", "y": "sin(t)", "t_start": -math.pi / 4, "t_end": math.pi / 4}
    quad = robot("a", calibration={"sectors": 4, "alpha_deg": 40.0})
    async with daemon(tmp_path, quad) as d:
        job = await d.manager.submit(request(curve=arc))
        done = await until(d, job.id, finished)
        assert done.state is JobState.FAILED and "did not reach the goal" in done.reason
        assert done.plan_summary is not None and done.plan_summary["status"] == "loop"
        # a curve undefined inside its range is refused when submitted, not found out while planning
        with pytest.raises(CurveError, match="sqrt"):
            await d.manager.submit(request(curve={**SINE, "expr": "sqrt(x)", "x_start": -1.0, "x_end": 1.0}))


async def test_a_restart_interrupts_the_running_job_and_holds_its_queue(tmp_path: Path) -> None:
    store = JobStore(tmp_path / "jobs.sqlite3")
    store.open()
    was_running = store.add(request(), 1.0)
    for state in (JobState.PLANNING, JobState.READY, JobState.RUNNING):
        store.transition(was_running.id, state, 2.0)
    store.update_progress(was_running.id, Progress(segments_total=218, segments_sent=100, segments_done=80), 3.0)
    was_planning = store.add(request(), 4.0)
    store.transition(was_planning.id, JobState.PLANNING, 5.0)
    waiting = store.add(request(), 6.0)
    store.close()
    async with daemon(tmp_path) as d:
        interrupted = d.manager.get(was_running.id)
        assert interrupted.state is JobState.INTERRUPTED
        assert "80 of 218 segments executed" in interrupted.reason
        assert interrupted.progress.segments_done == 80
        # the robot stands where the cut-off job left it: nothing starts from there until a person says so
        view = d.manager.robot_view("a")
        assert (view.queue, view.next_job) == ("held", was_planning.id)
        assert view.queue_reason == f"job {was_running.id} was cut off when the daemon stopped"
        assert d.manager.get(waiting.id).state is JobState.QUEUED
        await d.robots["a"].wait_connected()
        d.manager.resume_queue("a")
        for job_id in (was_planning.id, waiting.id):
            assert (await until(d, job_id, finished)).state is JobState.COMPLETED
        events = d.manager.events(was_planning.id)
        assert [e.state for e in events][:3] == [JobState.QUEUED, JobState.PLANNING, JobState.QUEUED]


async def test_history_filters(tmp_path: Path) -> None:
    async with daemon(tmp_path, robot("a"), robot("b", link="loopback")) as d:
        jobs = [await d.manager.submit(request(name)) for name in ("a", "b", "a")]
        for job in jobs:
            await until(d, job.id, finished)
        await d.manager.cancel((await d.manager.submit(request("b"))).id)
        assert [j.id for j in d.manager.history(robot="a")] == [jobs[2].id, jobs[0].id]
        assert len(d.manager.history(states=[JobState.COMPLETED])) == 3
        assert len(d.manager.history(states=[JobState.CANCELLED], robot="b")) == 1
        assert len(d.manager.history(since=jobs[1].created_at)) == 3
        with pytest.raises(JobNotFoundError):
            d.manager.history(robot="nobody")


async def test_stopping_the_daemon_stops_the_board_and_interrupts_the_job(tmp_path: Path) -> None:
    async with daemon(tmp_path, robot("a", **SLOW)) as d:
        job = await d.manager.submit(request())
        await until(d, job.id, lambda j: j.progress.segments_done > 3)
        emulator = d.emulators["a"]
    # the daemon has closed: its board was stopped, not left running into its watchdog
    assert emulator.board.state is BoardState.IDLE and not emulator.board.queue
    with JobStore(tmp_path / "jobs.sqlite3") as store:
        ended = store.get(job.id)
        held = store.held_queues()
    assert ended.state is JobState.INTERRUPTED and ended.reason == "the daemon was stopped"
    assert ended.progress.segments_done > 3
    assert held["a"][0] == f"job {job.id} ended interrupted on the robot: the daemon was stopped"


async def test_cancel_while_planning_stops_the_planner(tmp_path: Path) -> None:
    long_curve = {**SINE, "x_start": -3000.0, "x_end": 3000.0}  # about 10⁵ legs: seconds of planning
    async with daemon(tmp_path) as d:
        job = await d.manager.submit(request(curve=long_curve))
        await until(d, job.id, lambda j: j.state is JobState.PLANNING)
        while d.manager.live[job.id].planning_fraction == 0.0:  # the planner's process reports its progress
            await asyncio.sleep(0.05)
        planners = await working_children(d)
        assert len(planners) >= 1
        loop = asyncio.get_running_loop()
        asked = loop.time()
        await d.manager.cancel(job.id)
        done = await until(d, job.id, finished, 5.0)
        assert done.state is JobState.CANCELLED and "while planning" in done.reason
        assert loop.time() - asked < 2.0
        for planner in planners:  # killed, not left to finish
            planner.join(2.0)
            assert not planner.is_alive()


async def working_children(d: Daemon) -> list[multiprocessing.process.BaseProcess]:
    """The daemon's child processes at work: not the spares that wait for a task (nor those starting)."""
    pools = (d.manager.planners, d.manager.checkers, d.plotters)
    for pool in pools:
        await pool.spares_started()
    waiting = {pid for pool in pools for pid in pool.spare_pids}
    return [child for child in multiprocessing.active_children() if child.pid not in waiting]


async def test_stopping_the_daemon_while_planning_requeues_the_job(tmp_path: Path) -> None:
    long_curve = {**SINE, "x_start": -3000.0, "x_end": 3000.0}
    async with daemon(tmp_path) as d:
        job = await d.manager.submit(request(curve=long_curve))
        await until(d, job.id, lambda j: j.state is JobState.PLANNING)
    assert multiprocessing.active_children() == []
    with JobStore(tmp_path / "jobs.sqlite3") as store:
        again = store.get(job.id)
    assert again.state is JobState.QUEUED and again.reason == "requeued: the daemon was stopped"


async def test_estop_of_every_robot(tmp_path: Path) -> None:
    robots = [robot(n, link="virtual:estop", node_id=i, **SLOW) for i, n in enumerate(("a", "b"), start=1)]
    async with daemon(tmp_path, *robots) as d:
        jobs = [await d.manager.submit(request(n)) for n in ("a", "b")]
        for job in jobs:
            await until(d, job.id, lambda j: j.progress.segments_done > 2)
        assert d.manager.estop() == ["a", "b"]
        for job in jobs:
            assert (await until(d, job.id, finished)).state is JobState.ESTOPPED
        for name in ("a", "b"):
            await asyncio.sleep(0.1)
            assert d.emulators[name].board.state is BoardState.ESTOP


async def test_a_job_cancelled_while_its_board_is_being_prepared_ends_before_its_first_segment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from piezod.streaming import robot as robot_module

    real = robot_module.prepare_board

    async def slow_preparation(robot: Any) -> None:  # a STOP round trip after a reconnect, say
        await asyncio.sleep(0.5)
        await real(robot)

    monkeypatch.setattr(robot_module, "prepare_board", slow_preparation)
    async with daemon(tmp_path) as d:
        job = await d.manager.submit(request())
        await until(d, job.id, lambda j: j.state is JobState.RUNNING)
        assert not d.robots["a"].busy  # the stream has not begun
        await d.manager.cancel(job.id)  # refused with "no job to stop" before
        done = await until(d, job.id, finished)
        assert done.state is JobState.CANCELLED and done.reason == "cancelled by the user before its first segment"
        assert d.emulators["a"].executed == 0 and d.robots["a"].session.stats.segments_sent == 0
