"""From a tracker's frame to the robot's job frame, and back. Pure.

A camera's image axes are rotated, scaled and shifted against the robot's table: the
configuration says how (``rotation_deg``, ``scale``, ``offset_um``), and ``piezod zero`` moves
the job frame's origin to where the robot stands (``origin_um``, stored). A point p of the
tracker becomes  scale · R(rotation) · p + offset − origin  in the job frame, the frame the
curves of jobs are written in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class TrackerFrame:
    rotation_deg: float = 0.0
    scale: float = 1.0
    offset_um: tuple[float, float] = (0.0, 0.0)
    origin_um: tuple[float, float] = (0.0, 0.0)  # the job frame's origin, set by zeroing the robot

    def __post_init__(self) -> None:
        numbers = (self.rotation_deg, self.scale, *self.offset_um, *self.origin_um)
        if not all(math.isfinite(v) for v in numbers) or self.scale <= 0:
            raise ValueError(f"a tracker frame needs finite numbers and scale > 0, not {self!r}")

    def to_job(self, x_um: float, y_um: float) -> tuple[float, float]:
        """A tracker's point in the job frame."""
        c, s = math.cos(math.radians(self.rotation_deg)), math.sin(math.radians(self.rotation_deg))
        return (
            self.scale * (c * x_um - s * y_um) + self.offset_um[0] - self.origin_um[0],
            self.scale * (s * x_um + c * y_um) + self.offset_um[1] - self.origin_um[1],
        )

    def to_tracker(self, x_um: float, y_um: float) -> tuple[float, float]:
        """A job-frame point as the tracker sees it (the inverse of ``to_job``)."""
        c, s = math.cos(math.radians(self.rotation_deg)), math.sin(math.radians(self.rotation_deg))
        u = (x_um + self.origin_um[0] - self.offset_um[0]) / self.scale
        v = (y_um + self.origin_um[1] - self.offset_um[1]) / self.scale
        return c * u + s * v, -s * u + c * v

    def zeroed_at(self, x_um: float, y_um: float) -> TrackerFrame:
        """This frame with its origin moved to the job-frame point (x, y): that point becomes (0, 0)."""
        return replace(self, origin_um=(self.origin_um[0] + x_um, self.origin_um[1] + y_um))
