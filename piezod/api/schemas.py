"""The API's response documents (pydantic): what every endpoint answers, as /openapi.json describes it.

Request bodies are the job model's own (``piezod.jobs.model.JobRequest``). Lengths are µm, units
are in the field names.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from piezod.jobs.model import JobRequest
from piezod.jobs.states import JobState


class ErrorBody(BaseModel):
    detail: str = Field(description="what is wrong, for a person")
    field: str | None = Field(default=None, description="the request field it is about, if one")


class ProgressOut(BaseModel):
    segments_total: int | None
    segments_sent: int
    segments_acked: int = Field(description="in the board's queue or executed")
    segments_done: int = Field(description="executed to their end")
    leg: int = Field(description="the leg of the last segment executed")
    position_um: list[float] | None = Field(description="the robot's estimated position")
    planning_fraction: float | None = Field(description="while planning: the part of the curve covered")


class TimingsOut(BaseModel):
    created_at: float
    updated_at: float
    started_at: float | None = Field(description="when it started running")
    finished_at: float | None
    estimated_duration_s: float | None = Field(description="excitation and dead time of its segments")
    running_s: float | None = Field(description="time since it started (until it finished)")


class CurveBriefOut(BaseModel):
    kind: Literal["function", "parametric", "polyline"]
    description: str = Field(description="one line, with its units: 'y = sin(x), x from -3.14 to 3.14 µm'")


class JobSummaryOut(BaseModel):
    """A job as listings show it: small, whatever its curve (the request itself is in GET /v1/jobs/{id})."""

    id: int
    robot: str
    state: JobState
    reason: str
    name: str | None
    curve: CurveBriefOut
    epsilon_um: float
    progress: ProgressOut
    timings: TimingsOut
    plan: dict[str, Any] | None = Field(description="the plan's summary once planned")


class JobOut(JobSummaryOut):
    """A job in full: its summary and the request as it was submitted."""

    request: JobRequest


class JobListOut(BaseModel):
    jobs: list[JobSummaryOut]
    total: int
    limit: int
    offset: int


class LegOut(BaseModel):
    i: int
    sector: int
    start: list[float]
    end: list[float]
    length: float


class PlanOut(BaseModel):
    status: str
    reason: str
    method: str
    switching_points: int = Field(description="n, the number of legs")
    epsilon_um: float
    alpha_deg: float
    sectors: int
    length_um: float
    segments: int | None
    estimated_duration_s: float | None
    expected_end_um: list[float] | None
    short_leg_count: int = Field(description="legs shorter than the shortest segment (carried to the next)")
    short_legs: list[dict[str, float]] = Field(description="the first 100 of them")
    warnings: list[str]
    legs: list[LegOut] | None = Field(description="omitted with ?legs=false")


class TraceOut(BaseModel):
    """The path a job's robot followed, as far as it got."""

    job: int
    source: Literal["estimated", "measured"] = Field(
        description="estimated: dead reckoning from the segments the board executed; measured: from a tracker"
    )
    unit: str
    points_um: list[list[float]] = Field(description="[x, y] in order: the start, then the end of every segment")


class LinkStatsOut(BaseModel):
    frames_sent: int
    frames_received: int
    crc_errors: int
    decode_errors: int
    garbled: int
    reconnects: int
    segments_sent: int
    retransmissions: int
    timeouts: int
    nacks: int
    rtt_ms: float | None


class CalibrationOut(BaseModel):
    """How the robot moves, as the daemon plans its segments (``[robot.calibration]`` of the configuration)."""

    sectors: int = Field(description="electrode sectors m")
    alpha_deg: float = Field(description="direction of sector 1; sector j points at α + 360°/m·(j−1)")
    sector_angles_deg: list[float]
    speed_um_s: list[float] = Field(description="each sector's speed at the reference excitation")
    reference_amplitude_v: float
    reference_frequency_hz: float
    amplitude_v: float = Field(description="the excitation jobs use unless they say otherwise")
    frequency_hz: int
    speed_now_um_s: list[float] = Field(description="each sector's speed at that excitation")
    resonance_hz: float
    quality_factor: float
    min_duration_us: int
    max_duration_us: int
    dead_time_us: int


class RobotOut(BaseModel):
    name: str
    node_id: int
    link: str
    connected: bool
    problem: str = Field(description="why the robot cannot take a job, if that is known ('' otherwise)")
    board_state: str | None
    faults: int | None
    queue_depth: int | None = Field(description="segments in the board's own queue")
    boot_id: int | None
    protocol: str | None
    firmware: str | None
    acked_seq: int | None
    done_seq: int | None
    position_um: list[float] = Field(description="estimated: dead reckoning from the board's executed count")
    board_position_um: list[float] | None = Field(description="as the board reports it, if it can tell")
    busy: bool
    estopped: bool
    emulated: bool
    current_job: int | None
    queue: Literal["held", "running", "waiting", "idle"] = Field(
        description="the robot's job queue: held after an ESTOP or a fault until POST .../queue/resume, running a "
        "job, waiting for its robot (disconnected, faulted), or idle"
    )
    queue_reason: str = Field(description="why the queue is held or waiting ('' otherwise)")
    next_job: int | None = Field(description="the queued job that would start next")
    calibration: CalibrationOut
    link_stats: LinkStatsOut


class RobotListOut(BaseModel):
    robots: list[RobotOut]


class EstopOut(BaseModel):
    estopped: list[str] = Field(description="robots the ESTOP was sent to, at once")
    not_connected: list[str] = Field(description="of those, the ones whose board does not answer now")


class HealthOut(BaseModel):
    status: Literal["ok", "degraded"]
    version: str
    database: str
    robots: dict[str, dict[str, Any]]


ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorBody} for code in (400, 401, 404, 409, 413, 422, 429, 503)
}
