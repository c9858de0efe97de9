"""Streaming: a robot's segments to its board, reliably, fast enough that its queue never runs dry.

``port.Port`` is one link and the boards on it; ``robot.Robot`` is one board's session and
commands; ``job.JobStream`` is the bookkeeping of the job being streamed; ``readiness`` is the
policy for when a robot may take a job and how its board is made ready.
"""

from piezod.streaming.job import Outcome, Progress, StreamResult
from piezod.streaming.port import Port
from piezod.streaming.robot import Robot, StreamConfig

__all__ = ["Outcome", "Port", "Progress", "Robot", "StreamConfig", "StreamResult"]
