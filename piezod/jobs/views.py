"""What the daemon says about a job or a robot: the stored record joined with what is happening now.

The job manager builds these (``JobManager.view``, ``views``, ``robot_view``); the API renders
them. Plain frozen records: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from piezod.jobs.model import Job
from piezod.jobs.store import StoredCalibration
from piezod.streaming import Progress as StreamProgress
from piezod.streaming import Robot
from piezod.tracking.tracker import Tracker


@dataclass(frozen=True)
class JobView:
    """A job as it stands: its record, when it ran, and the latest report of its stream if it is running."""

    job: Job
    started_at: float | None  # when it first started running (Unix time, s)
    finished_at: float | None
    live: StreamProgress | None = None  # newer than the stored progress while the job runs
    planning_fraction: float | None = None  # while planning: the part of the curve covered


#: a robot's queue: held (after an ESTOP or a fault, until resumed), running a job, waiting for its robot, idle
QueueState = Literal["held", "running", "waiting", "idle"]


@dataclass(frozen=True)
class RobotView:
    """A robot as the job manager knows it, beside its board's own state (``robot``)."""

    robot: Robot
    emulated: bool
    current_job: int | None
    queue: QueueState = "idle"
    queue_reason: str = ""
    next_job: int | None = None  # the queued job that would start next
    tracker: Tracker | None = None  # its position source
    measured_calibration: StoredCalibration | None = None  # the measured calibration in force, if any
