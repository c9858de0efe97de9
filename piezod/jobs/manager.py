"""Running jobs: one queue per robot, one job at a time per robot, robots in parallel.

A job is accepted (and stored) by ``submit``; its robot's worker takes the oldest queued
job, plans it (in a thread: planning 10⁵ legs takes seconds), turns the plan into segments
lazily and streams them. Every transition and the progress go to the store as they
happen, so a restart finds each job as it was: the store's ``recover`` marks the one that
was running ``interrupted`` and the queue carries on.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_protocol import BoardState, FaultCode
from piezod.emulator.board import Emulator
from piezod.errors import (
    BoardError,
    InputError,
    JobNotFoundError,
    JobStateError,
    ParameterError,
    PiezodError,
    StoreError,
)
from piezod.jobs.model import Job, JobEvent, JobRequest, JobState, Progress
from piezod.jobs.store import JobStore
from piezod.planning.plan import Plan, PlanStatus
from piezod.planning.switching_leg import plan_switching_legs
from piezod.segments import ShortLeg, check_plan_fits, plan_segments, summarise
from piezod.streaming import Outcome, Robot, StreamResult
from piezod.streaming import Progress as StreamProgress

log = logging.getLogger(__name__)

Clock = Callable[[], float]


@dataclass
class RobotSlot:
    """A robot as the manager sees it: its streamer, its emulator if emulated, its queue's wake-up."""

    robot: Robot
    emulator: Emulator | None = None
    wakeup: asyncio.Event = field(default_factory=asyncio.Event)
    current: int | None = None  # the job it is working on
    worker: asyncio.Task[None] | None = None


@dataclass
class Live:
    """What a job is doing now, beyond the store: planning progress, the plan in memory."""

    planning_fraction: float = 0.0
    plan: Plan | None = None
    cancel_requested: bool = False


class JobManager:
    def __init__(self, store: JobStore, slots: dict[str, RobotSlot], *, clock: Clock = time.time) -> None:
        self.store = store
        self.slots = slots
        self.clock = clock
        self.live: dict[int, Live] = {}
        self._closing = False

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

    async def close(self, grace_s: float = 5.0) -> None:
        """Stop taking jobs; stop running ones on their boards (they end ``interrupted``); then the workers."""
        self._closing = True
        for slot in self.slots.values():
            slot.wakeup.set()
            if slot.robot.busy:
                with contextlib.suppress(BoardError):
                    await slot.robot.stop("the daemon was stopped", outcome=Outcome.INTERRUPTED)
        workers = [slot.worker for slot in self.slots.values() if slot.worker is not None]
        if workers:
            _, pending = await asyncio.wait(workers, timeout=grace_s)
            for worker in pending:
                worker.cancel()
            for worker in workers:
                with contextlib.suppress(asyncio.CancelledError):
                    await worker

    # --- what users ask for -------------------------------------------------------------------------------

    def submit(self, request: JobRequest) -> Job:
        """Accept a job: checked against its robot, stored durably, queued.

        Raises:
            JobNotFoundError: no robot of that name.
            InputError: the curve cannot be parsed, or α / sectors contradict the robot.
            StoreError: the database could not store it (then it was not accepted).
        """
        slot = self._slot(request.robot)
        calibration = slot.robot.calibration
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
        request.build_curve()  # parse errors and bad ranges are the submitter's, now, not the planner's later
        job = self.store.add(request, self.clock())
        slot.wakeup.set()
        return job

    def get(self, job_id: int) -> Job:
        return self.store.get(job_id)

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
            return self.store.transition(job_id, JobState.CANCELLED, self.clock(), reason)
        self.live.setdefault(job_id, Live()).cancel_requested = True
        if job.state in (JobState.RUNNING, JobState.PAUSED) and slot.current == job_id:
            await slot.robot.stop(reason)
        return self.store.get(job_id)

    async def pause(self, job_id: int) -> Job:
        job, slot = self._running(job_id, JobState.RUNNING, "pause")
        await slot.robot.hold()
        return self.store.transition(job.id, JobState.PAUSED, self.clock(), "paused by the user")

    async def resume(self, job_id: int) -> Job:
        job, slot = self._running(job_id, JobState.PAUSED, "resume")
        await slot.robot.resume()
        return self.store.transition(job.id, JobState.RUNNING, self.clock(), "resumed by the user")

    def estop(self, robot: str | None = None, reason: str = "ESTOP by the user") -> list[str]:
        """Emergency stop of one robot or of all, at once; returns the robots stopped."""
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

    def plan_of(self, job_id: int) -> Plan | None:
        live = self.live.get(job_id)
        if live is not None and live.plan is not None:
            return live.plan
        self.store.get(job_id)
        return self.store.load_plan(job_id)

    # --- the worker of one robot ----------------------------------------------------------------------------

    async def _work(self, name: str, slot: RobotSlot) -> None:
        while not self._closing:
            queued = self.store.queued(name)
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
        store.transition(job.id, JobState.PLANNING, self.clock(), f"planning for robot {robot.name}")
        try:
            plan = await asyncio.to_thread(self._plan, job.request, robot, live)
        except _PlanningCancelledError:
            if self._closing:
                store.transition(job.id, JobState.QUEUED, self.clock(), "requeued: the daemon was stopped")
            else:
                store.transition(job.id, JobState.CANCELLED, self.clock(), "cancelled by the user while planning")
            return
        except PiezodError as err:
            store.transition(job.id, JobState.FAILED, self.clock(), f"planning failed: {err}")
            return
        if live.cancel_requested:
            store.transition(job.id, JobState.CANCELLED, self.clock(), "cancelled by the user while planning")
            return
        if self._closing:
            store.transition(job.id, JobState.QUEUED, self.clock(), "requeued: the daemon was stopped")
            return
        if plan.status is not PlanStatus.REACHED or plan.start_point is None:
            store.save_plan(job.id, plan, self._summary(plan, robot, []))
            store.transition(job.id, JobState.FAILED, self.clock(), f"the plan did not reach the goal: {plan.reason}")
            return
        short: list[ShortLeg] = []
        summary = self._summary(plan, robot, short)
        live.plan = plan
        store.save_plan(job.id, plan, summary)
        store.update_progress(job.id, Progress(segments_total=summary["segments"]), self.clock())
        legs = f"{plan.switching_points} legs, {summary['segments']} segments"
        store.transition(job.id, JobState.READY, self.clock(), legs)
        try:
            await robot.wait_connected()
            robot.check_calibration()
        except BoardError as err:
            store.transition(job.id, JobState.FAILED, self.clock(), str(err))
            return
        if live.cancel_requested:
            store.transition(job.id, JobState.CANCELLED, self.clock(), "cancelled by the user before it started")
            return
        if slot.emulator is not None:
            slot.emulator.place(plan.start_point)  # an emulated robot is put at the start, as a person would
        recorder = _ProgressRecorder(store, job.id, summary["segments"], self.clock)
        store.append_trace(job.id, np.array([plan.start_point]))
        running = asyncio.ensure_future(
            robot.stream(plan_segments(plan, robot.calibration), start_um=plan.start_point, on_progress=recorder)
        )
        store.transition(job.id, JobState.RUNNING, self.clock(), f"streaming {summary['segments']} segments")
        try:
            result = await running
        except BoardError as err:
            store.transition(job.id, JobState.FAILED, self.clock(), str(err))
            return
        recorder.final(result)
        state = JobState(result.outcome.value)
        current = store.get(job.id).state
        if current is not state:
            store.transition(job.id, state, self.clock(), result.reason)
        log.info("job %d (%s): %s: %s", job.id, robot.name, state, result.reason)

    def _plan(self, request: JobRequest, robot: Robot, live: Live) -> Plan:
        calibration = robot.calibration

        def progress(fraction: float) -> None:
            live.planning_fraction = fraction
            if live.cancel_requested or self._closing:
                raise _PlanningCancelledError  # unwinds the planner's thread from its progress report

        plan = plan_switching_legs(
            request.build_curve(),
            epsilon=request.epsilon_um,
            alpha_deg=calibration.alpha_deg,
            sectors=calibration.sectors,
            start=request.start,
            step=request.step_um,
            on_progress=progress,
        )
        check_plan_fits(plan, calibration)
        live.planning_fraction = 1.0
        return plan

    @staticmethod
    def _summary(plan: Plan, robot: Robot, short: list[ShortLeg]) -> dict[str, Any]:
        summary: dict[str, Any] = {
            "status": str(plan.status),
            "reason": plan.reason,
            "switching_points": plan.switching_points,
            "length_um": plan.total_length,
            "start_um": list(plan.start_point) if plan.start_point else None,
            "end_um": list(plan.end_point) if plan.end_point else None,
        }
        if plan.status is PlanStatus.REACHED and plan.start_point is not None:
            segments = summarise(plan_segments(plan, robot.calibration, short), robot.calibration, plan.start_point)
            summary.update(
                segments=segments.count,
                duration_s=segments.duration_s,
                expected_end_um=list(segments.end_um),
                short_legs=[{"leg": s.leg, "length_um": s.length_um, "duration_us": s.duration_us} for s in short],
            )
        return summary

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


class _PlanningCancelledError(Exception):
    """Raised inside the planner's thread to stop it: the job was cancelled or the daemon is stopping."""


class _ProgressRecorder:
    """Writes a running job's progress and its trace to the store, as the streamer reports them."""

    def __init__(self, store: JobStore, job_id: int, total: int, clock: Clock) -> None:
        self.store = store
        self.job_id = job_id
        self.total = total
        self.clock = clock
        self.failed: StoreError | None = None

    def __call__(self, progress: StreamProgress) -> None:
        try:
            if progress.trace_um:
                self.store.append_trace(self.job_id, np.asarray(progress.trace_um, dtype=np.float64))
            self.store.update_progress(self.job_id, self._progress(progress), self.clock())
        except StoreError as err:  # keep the robot moving; the job's record says what was lost
            if self.failed is None:
                log.error("job %d: progress not stored: %s", self.job_id, err)
            self.failed = err

    def _progress(self, progress: StreamProgress) -> Progress:
        return Progress(self.total, progress.segments_sent, progress.segments_done, progress.leg, progress.position_um)

    def final(self, result: StreamResult) -> None:
        self.store.update_progress(
            self.job_id,
            Progress(self.total, result.segments_sent, result.segments_done, result.leg, result.position_um),
            self.clock(),
        )


def _same_angle(a_deg: float, b_deg: float) -> bool:
    difference = (a_deg - b_deg) % 360.0
    return math.isclose(difference, 0.0, abs_tol=1e-9) or math.isclose(difference, 360.0, abs_tol=1e-9)


__all__ = ["InputError", "JobManager", "Live", "Outcome", "RobotSlot"]
