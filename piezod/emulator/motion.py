"""How the emulated robot moves: ``piezod.physics``' law, plus the imperfections of a real robot.

The law is the one the calibration assumes; what is added here is seeded noise per segment
(speed scatter, direction scatter, slip), so that an emulated robot can stray as a real one does.
Pure: numbers in, velocities out.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Any

from piezod.errors import InputError
from piezod.physics import MotionLaw


@dataclass(frozen=True)
class MotionConfig:
    sectors: int = 3
    alpha_deg: float = 0.0
    #: speed at the reference excitation, µm/s: one value for all sectors or one per sector
    speed_um_s: tuple[float, ...] = (200.0,)
    reference_amplitude_v: float = 40.0
    reference_frequency_hz: float = 25_000.0
    resonance_hz: float = 25_000.0
    quality_factor: float = 8.0
    threshold_v: float = 5.0  # no motion below this amplitude
    speed_scatter: float = 0.0  # relative standard deviation of a segment's speed
    direction_scatter_deg: float = 0.0  # standard deviation of a segment's direction
    slip_um: float = 0.0  # standard deviation of a random displacement per segment
    #: each sector's true direction minus its nominal one (a real plate's sectors never point exactly
    #: where their angles say): none, or one per sector; what a calibration must find
    direction_offset_deg: tuple[float, ...] = ()
    #: the sectors' nominal directions, when not the even spread from α (a calibrated robot's)
    directions_deg: tuple[float, ...] | None = None
    seed: int = 0
    speeds: tuple[float, ...] = field(init=False)
    law: MotionLaw = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        speeds = tuple(float(v) for v in self.speed_um_s)
        if len(speeds) == 1:
            speeds = speeds * self.sectors
        if len(speeds) != self.sectors or any(not math.isfinite(v) or v < 0 for v in speeds):
            raise InputError(
                f"speed_um_s needs one value or one per sector ({self.sectors}), all ≥ 0, not {self.speed_um_s!r}",
                field="speed_um_s",
            )
        offsets = tuple(float(v) for v in self.direction_offset_deg)
        if offsets and (len(offsets) != self.sectors or not all(math.isfinite(v) for v in offsets)):
            raise InputError(
                f"direction_offset_deg needs one angle per sector ({self.sectors}), not {self.direction_offset_deg!r}",
                field="direction_offset_deg",
            )
        object.__setattr__(self, "direction_offset_deg", offsets)
        if self.threshold_v >= self.reference_amplitude_v:
            raise InputError("threshold_v must be below reference_amplitude_v", field="threshold_v")
        if self.quality_factor <= 0 or self.resonance_hz <= 0:
            raise InputError("resonance_hz and quality_factor must be > 0", field="quality_factor")
        object.__setattr__(self, "speeds", speeds)
        law = MotionLaw(self.sectors, self.alpha_deg, speeds, self.reference_amplitude_v, self.reference_frequency_hz,
                        self.resonance_hz, self.quality_factor, self.threshold_v,
                        tuple(self.directions_deg) if self.directions_deg is not None else None)  # fmt: skip
        object.__setattr__(self, "law", law)

    @classmethod
    def exactly(cls, law: MotionLaw, **noise: Any) -> MotionConfig:
        """A robot that moves by ``law`` (plus ``noise``: speed_scatter, direction_scatter_deg, slip_um,
        direction_offset_deg, seed)."""
        return cls(
            sectors=law.sectors, alpha_deg=law.alpha_deg, speed_um_s=law.speeds_um_s,
            reference_amplitude_v=law.reference_amplitude_v, reference_frequency_hz=law.reference_frequency_hz,
            resonance_hz=law.resonance_hz, quality_factor=law.quality_factor, threshold_v=law.threshold_v,
            directions_deg=law.directions_deg, **noise,
        )  # fmt: skip

    def direction_deg(self, sector: int) -> float:
        """Where ``sector`` truly drives the robot: its nominal direction plus its offset."""
        offset = self.direction_offset_deg[sector - 1] if self.direction_offset_deg else 0.0
        return self.law.direction_deg(sector) + offset


class MotionModel:
    def __init__(self, config: MotionConfig) -> None:
        self.config = config
        self._rng = random.Random(config.seed)

    def speed_um_s(self, sector: int, amplitude_v: float, frequency_hz: float) -> float:
        """The noise-free speed of ``sector`` at this excitation."""
        return self.config.law.speed_um_s(sector, amplitude_v, frequency_hz)

    def segment_motion(
        self, sector: int, amplitude_v: float, frequency_hz: float
    ) -> tuple[tuple[float, float], tuple[float, float]]:
        """Velocity (µm/s) for one segment and its slip (µm), with this segment's draw of the noise."""
        c = self.config
        speed = self.speed_um_s(sector, amplitude_v, frequency_hz)
        direction = math.radians(c.direction_deg(sector))
        if c.speed_scatter:
            speed *= max(0.0, 1.0 + self._rng.gauss(0.0, c.speed_scatter))
        if c.direction_scatter_deg:
            direction += math.radians(self._rng.gauss(0.0, c.direction_scatter_deg))
        slip = (0.0, 0.0)
        if c.slip_um and speed > 0:
            slip = (self._rng.gauss(0.0, c.slip_um), self._rng.gauss(0.0, c.slip_um))
        return (speed * math.cos(direction), speed * math.sin(direction)), slip
