"""A Python client of piezod's REST API: ``PiezodClient`` (httpx), with the API's documents as TypedDicts.

It imports httpx and the standard library only, never the planner or the daemon, so scripts and
the command line's client commands start at once.
"""

from piezod.client.client import (
    CalibrationOut,
    CurveBriefOut,
    EstimatedPositionOut,
    EstopOut,
    FrameOut,
    HealthOut,
    JobListOut,
    JobOut,
    JobSummaryOut,
    LinkStatsOut,
    MeasuredPositionOut,
    PiezodClient,
    PlanOut,
    PositionOut,
    ProgressOut,
    QualityOut,
    RobotListOut,
    RobotOut,
    TimingsOut,
    TraceOut,
    TrackerOut,
)
from piezod.client.sse import SseDecoder, SseEvent

__all__ = [
    "CalibrationOut", "CurveBriefOut", "EstimatedPositionOut", "EstopOut", "FrameOut", "HealthOut", "JobListOut",
    "JobOut", "JobSummaryOut", "LinkStatsOut", "MeasuredPositionOut", "PiezodClient", "PlanOut", "PositionOut",
    "ProgressOut", "QualityOut", "RobotListOut", "RobotOut", "SseDecoder", "SseEvent", "TimingsOut", "TraceOut",
    "TrackerOut",
]  # fmt: skip
