"""A job's states and the transitions between them: the state machine every job record follows.

    queued → planning → ready → running ⇄ paused → completed | cancelled | estopped | failed | interrupted

(and from any unfinished state to cancelled, failed or interrupted; planning and ready go back
to queued when a restart catches them). Standard library only, so that the command-line client
knows the states without importing the daemon.
"""

from __future__ import annotations

import enum

from piezod.errors import JobStateError


class JobState(enum.StrEnum):
    QUEUED = "queued"
    PLANNING = "planning"
    READY = "ready"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETED = "completed"
    CANCELLED = "cancelled"
    ESTOPPED = "estopped"
    FAILED = "failed"
    INTERRUPTED = "interrupted"

    @property
    def is_finished(self) -> bool:
        return self in FINISHED


FINISHED = frozenset({JobState.COMPLETED, JobState.CANCELLED, JobState.ESTOPPED, JobState.FAILED, JobState.INTERRUPTED})
_ENDINGS = frozenset({JobState.CANCELLED, JobState.FAILED, JobState.INTERRUPTED})

#: which states each state may move to
TRANSITIONS: dict[JobState, frozenset[JobState]] = {
    JobState.QUEUED: frozenset({JobState.PLANNING}) | _ENDINGS,
    JobState.PLANNING: frozenset({JobState.READY, JobState.QUEUED}) | _ENDINGS,  # back to queued after a restart
    JobState.READY: frozenset({JobState.RUNNING, JobState.QUEUED, JobState.ESTOPPED}) | _ENDINGS,
    JobState.RUNNING: frozenset({JobState.PAUSED, JobState.COMPLETED, JobState.ESTOPPED}) | _ENDINGS,
    JobState.PAUSED: frozenset({JobState.RUNNING, JobState.COMPLETED, JobState.ESTOPPED}) | _ENDINGS,
    **{state: frozenset() for state in FINISHED},
}


def check_transition(job_id: int, old: JobState, new: JobState) -> None:
    """Raises JobStateError unless ``old → new`` is a transition of the state machine."""
    if new not in TRANSITIONS[old]:
        raise JobStateError(f"job {job_id} is {old}: it cannot become {new}")
