"""How the emulated robot moves: the motion model. Pure: numbers in, velocities out.

While sector j is excited the robot moves along γ_j = α + (360°/m)(j − 1), at a speed
proportional to the amplitude above a threshold, shaped by the resonance of the plate
(off-resonance frequencies move it slower), normalised to the sector's speed at the
reference excitation (40 V, 25 kHz). Optional seeded noise per segment: speed scatter,
direction scatter and slip.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from piezod.errors import InputError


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
    seed: int = 0
    speeds: tuple[float, ...] = field(init=False)

    def __post_init__(self) -> None:
        speeds = tuple(float(v) for v in self.speed_um_s)
        if len(speeds) == 1:
            speeds = speeds * self.sectors
        if len(speeds) != self.sectors or any(not math.isfinite(v) or v < 0 for v in speeds):
            raise InputError(
                f"speed_um_s needs one value or one per sector ({self.sectors}), all ≥ 0, not {self.speed_um_s!r}",
                field="speed_um_s",
            )
        if self.threshold_v >= self.reference_amplitude_v:
            raise InputError("threshold_v must be below reference_amplitude_v", field="threshold_v")
        if self.quality_factor <= 0 or self.resonance_hz <= 0:
            raise InputError("resonance_hz and quality_factor must be > 0", field="quality_factor")
        object.__setattr__(self, "speeds", speeds)

    def direction_deg(self, sector: int) -> float:
        return self.alpha_deg + 360.0 / self.sectors * (sector - 1)


class MotionModel:
    def __init__(self, config: MotionConfig) -> None:
        self.config = config
        self._rng = random.Random(config.seed)

    def _resonance(self, frequency_hz: float) -> float:
        # the amplitude response of a second-order resonator, 1 at resonance
        if frequency_hz <= 0:
            return 0.0
        c = self.config
        ratio = frequency_hz / c.resonance_hz
        return 1.0 / math.sqrt(1.0 + c.quality_factor**2 * (ratio - 1.0 / ratio) ** 2)

    def speed_um_s(self, sector: int, amplitude_v: float, frequency_hz: float) -> float:
        """The noise-free speed of ``sector`` at this excitation."""
        c = self.config
        if not 1 <= sector <= c.sectors or amplitude_v < c.threshold_v:
            return 0.0
        return (
            c.speeds[sector - 1]
            * (amplitude_v / c.reference_amplitude_v)
            * self._resonance(frequency_hz)
            / self._resonance(c.reference_frequency_hz)
        )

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
