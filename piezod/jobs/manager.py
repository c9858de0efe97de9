"""Running jobs: one queue per robot, one job at a time per robot, robots in parallel.

A job is accepted (and stored) by ``submit``; its robot's worker takes the oldest queued
job, plans it (in a worker process: planning 10⁵ legs takes seconds of CPU that the event
loop must not lose), turns the plan into segments
lazily and streams them. Every transition and the progress go to the store as they
happen, so a restart finds each job as it was: the store's ``recover`` marks the one that
was running ``interrupted`` and the queue carries on.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from firmware_protocol import BoardState, FaultCode
from piezod.daemon.events import EventBus
from piezod.daemon.workers import ChildPool
from piezod.errors import (
    BoardError,
    InputError,
    JobNotFoundError,
    JobStateError,
    OffloadError,
    ParameterError,
    PiezodError,
    StoreError,
)
from piezod.jobs.model import Job, JobEvent, JobRequest, Progress
from piezod.jobs.prepare import check_curve, plan_job
from piezod.jobs.states import JobState
from piezod.jobs.store import JobStore
from piezod.jobs.views import JobView, RobotView
from piezod.planning.plan import Plan, PlanStatus
from piezod.segments import Calibration, plan_segments
from piezod.streaming import Outcome, Robot, StreamResult
from piezod.streaming import Progress as StreamProgress

log = logging.getLogger(__name__)

PLANNER_MODULES = ["piezod.jobs.prepare"]  # what the planners' forkserver imports once

Clock = Callable[[], float]


@dataclass
class RobotSlot:
    """A robot as the manager sees it: its streamer, its queue's wake-up, and what runs before each of its jobs.

    ``before_job(start_um)`` is the daemon's: for an emulated robot it puts the robot down at the
    plan's start, as a person would put a real one.
    """

    robot: Robot
    emulated: bool = False
    before_job: Callable[[tuple[float, float]], None] | None = None
    wakeup: asyncio.Event = field(default_factory=asyncio.Event)
    current: int | None = None  # the job it is working on
    worker: asyncio.Task[None] | None = None


@dataclass
class Live:
    """What a job is doing now, beyond the store: planning progress, the plan in memory."""

    planning_fraction: float = 0.0
    plan: Plan | None = None
    cancel_requested: bool = False
    progress: StreamProgress | None = None  # the latest report of a running stream
    planning: asyncio.Future[tuple[Plan, dict[str, Any]]] | None = None  # cancelled to kill the planner


class JobManager:
    def __init__(
        self,
        store: JobStore,
        slots: dict[str, RobotSlot],
        *,
        clock: Clock = time.time,
        bus: EventBus | None = None,
        max_plan_legs: int = 200_000,
        planners: ChildPool | None = None,
    ) -> None:
        self.store = store
        self.planners = planners or ChildPool(os.cpu_count() or 1, preload=PLANNER_MODULES)
        self.slots = slots
        self.clock = clock
        self.bus = bus or EventBus()
        self.max_plan_legs = max_plan_legs
        self.live: dict[int, Live] = {}
        self.estops = 0
        self._closing = False
        for slot in slots.values():
            slot.robot.on_change = self._robot_changed

    # --- lifecycle ------------------------------------------------------------------------------------

    async def start(self) -> list[Job]:
        """Recover what a previous run left (interrupted / requeued), then start every robot's worker."""
        recovered = self.store.recover(self.clock())
        for job in recovered:
            log.info("job %d (%s): %s after a restart: %s", job.id, job.robot, job.state, job.reason)
        loop = asyncio.get_running_loop()
        for name, slot in self.slots.items():
            slot.worker = loop.create_task(self._work(name, slot), name=f"jobs of {name}")
        return recovered

    async def close(self, timeout_s: float = 5.0) -> None:
        """Stop taking jobs; stop running ones on their boards (they end ``interrupted``); then the workers.

        Within about ``timeout_s``: a board that does not confirm its STOP in time (or cannot be
        reached) has its job recorded as interrupted all the same.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        self._closing = True
        for live in self.live.values():
            if live.planning is not None:
                live.planning.cancel()  # its job goes back to the queue
        for slot in self.slots.values():
            slot.wakeup.set()
        busy = [slot.robot for slot in self.slots.values() if slot.robot.busy]
        if busy:
            stopping = [slot_robot.stop("the daemon was stopped", outcome=Outcome.INTERRUPTED) for slot_robot in busy]
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(timeout_s / 2):
                    await asyncio.gather(*stopping, return_exceptions=True)  # BoardError: recorded below anyway
            for robot in busy:
                robot.abandon_job("the daemon was stopped")
        workers = [slot.worker for slot in self.slots.values() if slot.worker is not None]
        if workers:
            _, pending = await asyncio.wait(workers, timeout=max(deadline - loop.time(), 0.05))
            for worker in pending:
                worker.cancel()
            for worker in workers:
                with contextlib.suppress(asyncio.CancelledError):
                    await worker

    # --- what users ask for -------------------------------------------------------------------------------

    def calibration_for(self, request: JobRequest) -> Calibration:
        """The calibration a request runs with: its robot's, with the request's overrides; checked against it.

        Raises:
            JobNotFoundError: no robot of that name.
            ParameterError: α / sectors contradict the robot, step_um < epsilon_um, a bad excitation.
        """
        calibration = self._slot(request.robot).robot.calibration
        if request.sectors is not None and request.sectors != calibration.sectors:
            raise ParameterError(
                f"robot {request.robot} has {calibration.sectors} sectors, not {request.sectors}", field="sectors"
            )
        if request.alpha_deg is not None and not _same_angle(request.alpha_deg, calibration.alpha_deg):
            raise ParameterError(
                f"robot {request.robot}'s sector 1 points at α = {calibration.alpha_deg:g}°, "
                f"not {request.alpha_deg:g}°",
                field="alpha_deg",
            )
        if request.step_um is not None and request.step_um < request.epsilon_um:
            raise ParameterError("step_um must be at least epsilon_um", field="step_um")
        overrides: dict[str, Any] = {}
        if request.amplitude_v is not None:
            overrides["amplitude_v"] = request.amplitude_v
        if request.frequency_hz is not None:
            overrides["frequency_hz"] = request.frequency_hz
        if overrides:
            calibration = dataclasses.replace(calibration, **overrides)
        return calibration

    def submit(self, request: JobRequest) -> Job:
        """Accept a job (``accept``) and queue it (``announce``)."""
        job = self.accept(request)
        self.announce(job)
        return job

    def accept(self, request: JobRequest) -> Job:
        """Check a job and store it durably; thread-safe, so the API runs it off the event loop.

        Everything that can be known before planning is checked: the robot (an unknown one first),
        α, m and the excitation against it, and the curve sampled over its whole range.

        Raises:
            JobNotFoundError: no robot of that name.
            InputError: see ``calibration_for`` and ``check_curve``.
            StoreError: the database could not store it (then it was not accepted).
        """
        self.calibration_for(request)
        check_curve(request, self.max_plan_legs)
        return self.store.add(request, self.clock())

    def announce(self, job: Job) -> None:
        """Tell watchers about an accepted job and wake its robot's queue (in the event loop's thread)."""
        self.bus.publish("job", job=job.id, robot=job.robot, state=str(job.state), reason=job.reason)
        self._slot(job.robot).wakeup.set()

    async def dry_run(self, request: JobRequest) -> tuple[Plan, dict[str, Any]]:
        """Plan without moving anything (in a worker process); raises InputError for a plan over the limit."""
        calibration = self.calibration_for(request)
        plan, summary = await self.planners.run(plan_job, request, calibration, self.max_plan_legs, check=True)
        if plan.switching_points > self.max_plan_legs:
            raise ParameterError(
                f"the plan needs more than {self.max_plan_legs} legs (max_plan_legs): "
                "use a larger ε or a shorter curve",
                field="epsilon_um",
            )
        return plan, summary

    def get(self, job_id: int) -> Job:
        return self.store.get(job_id)

    def view(self, job_id: int) -> JobView:
        """A job as it stands now (JobNotFoundError if there is none)."""
        job = self.store.get(job_id)
        started, finished = self.store.timings([job_id]).get(job_id, (None, None))
        return self._view(job, started, finished)

    def views(
        self,
        *,
        robot: str | None = None,
        states: Iterable[JobState] | None = None,
        since: float | None = None,
        until: float | None = None,
        limit: int = 100,
        offset: int = 0,
    ) -> tuple[list[JobView], int]:
        """A page of jobs, newest first, and how many match in all."""
        jobs = self.history(robot=robot, states=states, since=since, until=until, limit=limit, offset=offset)
        total = self.store.count_jobs(robot=robot, states=states, since=since, until=until)
        timings = self.store.timings([job.id for job in jobs])
        return [self._view(job, *timings.get(job.id, (None, None))) for job in jobs], total

    def _view(self, job: Job, started_at: float | None, finished_at: float | None) -> JobView:
        live = self.live.get(job.id)
        if live is None or job.state.is_finished:
            return JobView(job, started_at, finished_at)
        fraction = live.planning_fraction if job.state is JobState.PLANNING else None
        return JobView(job, started_at, finished_at, live.progress, fraction)

    def robot_view(self, name: str) -> RobotView:
        """A robot and what the manager does with it (JobNotFoundError for an unknown name)."""
        slot = self._slot(name)
        return RobotView(slot.robot, slot.emulated, slot.current)

    def robot_views(self) -> list[RobotView]:
        return [self.robot_view(name) for name in self.slots]

    def events(self, job_id: int) -> list[JobEvent]:
        self.store.get(job_id)
        return self.store.events(job_id)

    def history(
        self,
        *,
        robot: str | None = None,
        states: Iterable[JobState] | None = None,
        since: float | None = None,
        until: float | None = None,
        limit: int = 100,
        offset: int = 0,
    ) -> list[Job]:
        if robot is not None:
            self._slot(robot)
        return self.store.list_jobs(robot=robot, states=states, since=since, until=until, limit=limit, offset=offset)

    async def cancel(self, job_id: int, reason: str = "cancelled by the user") -> Job:
        job = self.store.get(job_id)
        if job.state.is_finished:
            raise JobStateError(f"job {job_id} is already {job.state}")
        slot = self._slot(job.robot)
        if job.state is JobState.QUEUED:
            return self._transition(job_id, JobState.CANCELLED, reason)
        live = self.live.setdefault(job_id, Live())
        live.cancel_requested = True
        if live.planning is not None:
            live.planning.cancel()
        if job.state in (JobState.RUNNING, JobState.PAUSED) and slot.current == job_id:
            await slot.robot.stop(reason)
        return self.store.get(job_id)

    async def pause(self, job_id: int) -> Job:
        job, slot = self._running(job_id, JobState.RUNNING, "pause")
        await slot.robot.hold()
        return self._transition(job.id, JobState.PAUSED, "paused by the user")

    async def resume(self, job_id: int) -> Job:
        job, slot = self._running(job_id, JobState.PAUSED, "resume")
        await slot.robot.resume()
        return self._transition(job.id, JobState.RUNNING, "resumed by the user")

    def estop(self, robot: str | None = None, reason: str = "ESTOP by the user") -> list[str]:
        """Emergency stop of one robot or of all, at once; returns the robots stopped."""
        self.estops += 1
        if robot is not None:
            self._slot(robot).robot.estop(reason)
            return [robot]
        ports = {id(slot.robot.port): slot.robot.port for slot in self.slots.values()}
        for port in ports.values():  # a broadcast frame per link, and every board's own ESTOP
            port.estop_all(reason)
        return list(self.slots)

    async def clear_fault(self, robot: str) -> None:
        """Release a robot's latched ESTOP or fault; its queue then carries on."""
        slot = self._slot(robot)
        await slot.robot.clear_fault()
        slot.wakeup.set()

    def trace_of(self, job_id: int) -> NDArray[np.float64]:
        """The executed path stored so far: dead reckoning from the board's executed count (estimated)."""
        return self.store.load_trace(job_id)

    def plan_of(self, job_id: int) -> Plan | None:
        live = self.live.get(job_id)
        if live is not None and live.plan is not None:
            return live.plan
        self.store.get(job_id)
        return self.store.load_plan(job_id)

    # --- the worker of one robot ----------------------------------------------------------------------------

    async def _work(self, name: str, slot: RobotSlot) -> None:
        while not self._closing:
            queued = self.store.queued(name, limit=1)
            if not queued:
                slot.wakeup.clear()
                await slot.wakeup.wait()
                continue
            if not self._available(slot.robot):
                # offline, estopped or faulted: the queue waits (a person clears the fault, the board comes back)
                slot.wakeup.clear()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(0.2):
                        await slot.wakeup.wait()
                continue
            job = queued[0]
            slot.current = job.id
            try:
                await self._run(job, slot)
            except StoreError as err:  # the database failed under a job: say so, keep serving
                log.error("job %d: %s", job.id, err)
                await asyncio.sleep(1.0)
            finally:
                slot.current = None
                live = self.live.pop(job.id, None)
                if live is not None:
                    live.plan = None

    async def _run(self, job: Job, slot: RobotSlot) -> None:
        live = self.live.setdefault(job.id, Live())
        store, robot = self.store, slot.robot
        self._transition(job.id, JobState.PLANNING, f"planning for robot {robot.name}")

        def progress(fraction: float) -> None:
            live.planning_fraction = fraction

        try:
            calibration = self.calibration_for(job.request)  # the robot may have changed since it was accepted
            live.planning = asyncio.ensure_future(
                self.planners.run(plan_job, job.request, calibration, self.max_plan_legs, on_progress=progress)
            )
            plan, summary = await live.planning
        except asyncio.CancelledError:
            current = asyncio.current_task()
            if current is not None and current.cancelling():
                raise  # the worker itself is cancelled, not just its planning
            if self._closing:
                self._transition(job.id, JobState.QUEUED, "requeued: the daemon was stopped")
            else:
                self._transition(job.id, JobState.CANCELLED, "cancelled by the user while planning")
            return
        except OffloadError as err:
            if self._closing:  # the service manager may stop the planner's process first
                self._transition(job.id, JobState.QUEUED, "requeued: the daemon was stopped")
            else:
                self._transition(job.id, JobState.FAILED, f"planning failed: {err}")
            return
        except PiezodError as err:
            self._transition(job.id, JobState.FAILED, f"planning failed: {err}")
            return
        finally:
            live.planning = None
        live.planning_fraction = 1.0
        if live.cancel_requested:
            self._transition(job.id, JobState.CANCELLED, "cancelled by the user while planning")
            return
        if self._closing:
            self._transition(job.id, JobState.QUEUED, "requeued: the daemon was stopped")
            return
        if plan.switching_points > self.max_plan_legs:
            self._transition(
                job.id, JobState.FAILED, f"the plan needs more than {self.max_plan_legs} legs (max_plan_legs)"
            )
            return
        if plan.status is not PlanStatus.REACHED or plan.start_point is None:
            await asyncio.to_thread(store.save_plan, job.id, plan, summary)
            self._transition(job.id, JobState.FAILED, f"the plan did not reach the goal: {plan.reason}")
            return
        live.plan = plan
        await asyncio.to_thread(store.save_plan, job.id, plan, summary)  # megabytes for a long plan
        store.update_progress(job.id, Progress(segments_total=summary["segments"]), self.clock())
        self._transition(job.id, JobState.READY, f"{plan.switching_points} legs, {summary['segments']} segments")
        try:
            await robot.wait_connected()
            robot.check_calibration(calibration)
        except BoardError as err:
            self._transition(job.id, JobState.FAILED, str(err))
            return
        if live.cancel_requested:
            self._transition(job.id, JobState.CANCELLED, "cancelled by the user before it started")
            return
        if slot.before_job is not None:
            slot.before_job(plan.start_point)
        recorder = _ProgressRecorder(self, job.id, summary["segments"], live)
        store.append_trace(job.id, np.array([plan.start_point]))
        specs = plan_segments(plan, calibration)
        running = asyncio.ensure_future(
            robot.stream(specs, calibration=calibration, start_um=plan.start_point, on_progress=recorder)
        )
        self._transition(job.id, JobState.RUNNING, f"streaming {summary['segments']} segments")
        try:
            result = await running
        except BoardError as err:
            self._transition(job.id, JobState.FAILED, str(err))
            return
        recorder.final(result)
        state = JobState(result.outcome.value)
        if store.get(job.id).state is not state:
            self._transition(job.id, state, result.reason)
        log.info("job %d (%s): %s: %s", job.id, robot.name, state, result.reason)

    # --- events ------------------------------------------------------------------------------------------------

    def _transition(self, job_id: int, state: JobState, reason: str) -> Job:
        job = self.store.transition(job_id, state, self.clock(), reason)
        self.bus.publish("job", job=job_id, robot=job.robot, state=str(state), reason=reason)
        return job

    def _robot_changed(self, robot: Robot) -> None:
        state = robot.board_state
        self.bus.publish(
            "robot",
            robot=robot.name,
            connected=robot.connected,
            board_state=state.name.lower() if state is not None else None,
            estopped=robot.estopped,
            link=robot.port.link.name,
            link_error=robot.port.last_error,
        )
        slot = self.slots.get(robot.name)
        if slot is not None:
            slot.wakeup.set()  # a queue waiting for its robot looks again

    # --- helpers ----------------------------------------------------------------------------------------------

    @staticmethod
    def _available(robot: Robot) -> bool:
        """Can the robot take a job now? (A watchdog fault left by a lost host is cleared by the job itself.)"""
        if not robot.connected or robot.estopped:
            return False
        status = robot.session.status
        if status is None or status.state is BoardState.ESTOP:
            return False
        return status.state is not BoardState.FAULT or int(status.faults) == 1 << (FaultCode.WATCHDOG - 1)

    def _slot(self, robot: str) -> RobotSlot:
        slot = self.slots.get(robot)
        if slot is None:
            known = ", ".join(sorted(self.slots)) or "none"
            raise JobNotFoundError(f"no robot named {robot!r} (robots: {known})")
        return slot

    def _running(self, job_id: int, state: JobState, what: str) -> tuple[Job, RobotSlot]:
        job = self.store.get(job_id)
        if job.state is not state:
            raise JobStateError(f"job {job_id} is {job.state}: only a {state} job can {what}")
        slot = self._slot(job.robot)
        if slot.current != job_id or not slot.robot.busy:
            raise JobStateError(f"job {job_id} is not on its robot now")
        return job, slot


class _ProgressRecorder:
    """Writes a running job's progress and its trace to the store, as the streamer reports them, and tells watchers."""

    def __init__(self, manager: JobManager, job_id: int, total: int, live: Live) -> None:
        self.manager = manager
        self.job_id = job_id
        self.total = total
        self.live = live
        self.failed: StoreError | None = None

    def __call__(self, progress: StreamProgress) -> None:
        self.live.progress = progress
        store = self.manager.store
        try:
            if progress.trace_um:
                store.append_trace(self.job_id, np.asarray(progress.trace_um, dtype=np.float64))
            store.update_progress(self.job_id, self._progress(progress), self.manager.clock())
        except StoreError as err:  # keep the robot moving; the job's record says what was lost
            if self.failed is None:
                log.error("job %d: progress not stored: %s", self.job_id, err)
            self.failed = err
        self.manager.bus.publish(
            "progress",
            job=self.job_id,
            segments_total=self.total,
            segments_sent=progress.segments_sent,
            segments_acked=progress.segments_acked,
            segments_done=progress.segments_done,
            leg=progress.leg,
            position_um=list(progress.position_um),
        )

    def _progress(self, progress: StreamProgress) -> Progress:
        return Progress(self.total, progress.segments_sent, progress.segments_done, progress.leg, progress.position_um)

    def final(self, result: StreamResult) -> None:
        self.manager.store.update_progress(
            self.job_id,
            Progress(self.total, result.segments_sent, result.segments_done, result.leg, result.position_um),
            self.manager.clock(),
        )


def _same_angle(a_deg: float, b_deg: float) -> bool:
    difference = (a_deg - b_deg) % 360.0
    return math.isclose(difference, 0.0, abs_tol=1e-9) or math.isclose(difference, 360.0, abs_tol=1e-9)


__all__ = ["InputError", "JobManager", "Live", "Outcome", "RobotSlot"]
