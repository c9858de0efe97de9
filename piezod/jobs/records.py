"""Every job as it is now: the store's record, overlaid with the changes the journal has not stored yet.

The job manager changes jobs only through here. A change is applied in memory at once, so the
API and the robots' queues see it, and handed to the journal, which stores it in order and
retries until it can; once every change of a job is stored its record is read from the store
again. Accepting a job is the exception: it is stored (and synced) before it is accepted, or not
accepted at all. Reads that list jobs come from the store (with the overlay applied to what they
find), so while the disk fails a filtered listing can miss a job whose state changed since.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from piezod.jobs.journal import Journal
from piezod.jobs.model import Job, JobRequest, Progress
from piezod.jobs.states import JobState, check_transition
from piezod.jobs.store import JobStore
from piezod.planning.plan import Plan


class JobRecords:
    def __init__(self, store: JobStore, journal: Journal) -> None:
        self.store = store
        self.journal = journal
        self._changed: dict[int, Job] = {}  # jobs with changes the journal has not stored yet
        self._plans: dict[int, Plan] = {}  # plans not stored yet
        journal.on_stored(self._stored)

    @property
    def problem(self) -> str:
        """Why changes cannot be stored now ('' while they can)."""
        return self.journal.problem

    # --- reading -------------------------------------------------------------------------------------

    def get(self, job_id: int) -> Job:
        """Raises JobNotFoundError, or StoreError if the store cannot be read."""
        changed = self._changed.get(job_id)
        return changed if changed is not None else self.store.get(job_id)

    def overlay(self, jobs: list[Job]) -> list[Job]:
        return [self._changed.get(job.id, job) for job in jobs]

    def listing(self, stored: list[Job], matches: Callable[[Job], bool], limit: int) -> tuple[list[Job], int]:
        """A page the store listed, made true to memory: jobs whose new state no longer matches the filter
        leave it, jobs whose new state now matches join it (newest first). Returns the page and by how much
        the store's count of matching jobs is off."""
        listed = {job.id for job in stored}
        page = [job for job in self.overlay(stored) if matches(job)]
        joining = [job for job in self._changed.values() if job.id not in listed and matches(job)]
        page = sorted([*page, *joining], key=lambda job: (job.created_at, job.id), reverse=True)
        return page[:limit], len(joining) - (len(stored) - (len(page) - len(joining)))

    def queued(self, robot: str, limit: int = 20) -> list[Job]:
        """The robot's queued jobs, oldest first, as they are now: with those queued again in memory (requeued
        after a restart, say) that the store does not have as queued yet."""
        stored = self.overlay(self.store.queued(robot, limit=limit + len(self._changed)))
        listed = {job.id for job in stored}
        joining = [job for job in self._changed.values() if job.id not in listed and job.robot == robot]
        jobs = sorted((*stored, *joining), key=lambda job: (job.created_at, job.id))
        return [job for job in jobs if job.state is JobState.QUEUED][:limit]

    def plan(self, job_id: int) -> Plan | None:
        plan = self._plans.get(job_id)
        return plan if plan is not None else self.store.load_plan(job_id)

    # --- changing ------------------------------------------------------------------------------------

    def add(self, request: JobRequest, at: float) -> Job:
        """Accept a job: stored and synced before this returns (StoreError: not accepted)."""
        return self.store.add(request, at)

    def transition(self, job_id: int, state: JobState, at: float, reason: str) -> Job:
        """Raises JobStateError if the job's state does not allow it (checked against the job as it is now)."""
        job = self.get(job_id)
        check_transition(job_id, job.state, state)
        changed = dataclasses.replace(job, state=state, reason=reason, updated_at=at)
        what = f"moving job {job_id} to {state}"
        self._change(changed, what, lambda store: store.transition(job_id, state, at, reason))
        return changed

    def progress(self, job_id: int, progress: Progress, at: float) -> None:
        job = self.get(job_id)
        changed = dataclasses.replace(job, progress=progress, updated_at=at)
        self._change(
            changed,
            f"updating the progress of job {job_id}",
            lambda store: store.update_progress(job_id, progress, at),
            key=("progress", job_id),
        )

    def amend(self, job_id: int, reason: str, progress: Progress, at: float) -> Job:
        """A better account of the job's present state (no new transition): see ``JobStore.amend``."""
        job = self.get(job_id)
        changed = dataclasses.replace(job, reason=reason, progress=progress, updated_at=at)
        self._change(changed, f"amending job {job_id}", lambda store: store.amend(job_id, reason, progress, at))
        return changed

    def append_trace(self, job_id: int, points_um: NDArray[np.float64]) -> None:
        points = np.array(points_um, dtype=np.float64)  # a copy: the caller's array may change meanwhile
        self.journal.write(
            f"appending to the trace of job {job_id}", lambda store: store.append_trace(job_id, points), job_id=job_id
        )

    def append_samples(self, job_id: int, source: str, samples: NDArray[np.float64]) -> None:
        rows = np.array(samples, dtype=np.float64)
        self.journal.write(
            f"appending to the samples of job {job_id}",
            lambda store: store.append_samples(job_id, source, rows),
            job_id=job_id,
        )

    def set_quality(self, job_id: int, quality: dict[str, Any]) -> Job:
        changed = dataclasses.replace(self.get(job_id), quality=quality)
        self._change(changed, f"storing the verdict on job {job_id}", lambda store: store.set_quality(job_id, quality))
        return changed

    def set_tracking(self, job_id: int, tracking: dict[str, Any], replans: list[dict[str, Any]] | None = None) -> Job:
        """How the job used its tracker; a closed loop's re-plans are written with it but not kept in memory."""
        changed = dataclasses.replace(self.get(job_id), tracking=tracking)
        what = f"storing the closed-loop record of job {job_id}"
        self._change(changed, what, lambda store: store.set_tracking(job_id, tracking, replans))
        return changed

    def save_plan(self, job_id: int, plan: Plan, summary: dict[str, Any]) -> None:
        job = self.get(job_id)
        self._plans[job_id] = plan
        changed = dataclasses.replace(job, plan_summary=summary)
        self._change(changed, f"saving the plan of job {job_id}", lambda store: store.save_plan(job_id, plan, summary))

    def _change(self, job: Job, what: str, write: Any, key: object | None = None) -> None:
        self._changed[job.id] = job
        self.journal.write(what, write, job_id=job.id, key=key)

    def _stored(self, job_id: int) -> None:
        """Every change of the job is in the store now: read it from there again (unless a newer one waits)."""
        if not self.journal.has_pending(job_id):
            self._changed.pop(job_id, None)
            self._plans.pop(job_id, None)
