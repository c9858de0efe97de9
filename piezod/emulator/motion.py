"""How the emulated robot moves: ``piezod.physics``' law, plus the imperfections of a real robot.

The law is the one the calibration assumes; what is added here is what a real robot has and a
calibration must find (each sector's true direction, how two sectors excited together interact)
and seeded noise per segment (speed scatter, direction scatter, slip), so that an emulated robot
can stray as a real one does.
Pure: numbers in, velocities out.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Any

from piezod.errors import InputError
from piezod.physics import MotionLaw, rotated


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
    #: two neighbouring sectors excited together move the robot by the sum of their true
    #: velocities times this interaction factor (one value, or one per pair j, j + 1) ...
    pair_interaction: tuple[float, ...] = (1.0,)
    #: ... turned by this angular bias, degrees counter-clockwise (one, or one per pair)
    pair_bias_deg: tuple[float, ...] = (0.0,)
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
        for name, low, high in (("pair_interaction", 0.0, 10.0), ("pair_bias_deg", -90.0, 90.0)):
            raw = getattr(self, name)
            values = (float(raw),) if isinstance(raw, int | float) else tuple(float(v) for v in raw)
            if len(values) == 1:
                values *= self.sectors
            if len(values) != self.sectors or not all(math.isfinite(v) and low < v < high for v in values):
                raise InputError(
                    f"{name} needs one value or one per pair of sectors ({self.sectors}), "
                    f"each above {low:g} and below {high:g}, not {raw!r}",
                    field=name,
                )
            object.__setattr__(self, name, values)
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
        """A robot that moves by ``law``, its pairs too (plus ``noise``: speed_scatter, direction_scatter_deg,
        slip_um, direction_offset_deg, seed; or pair_interaction, pair_bias_deg to differ from the law's)."""
        pairs = {"pair_interaction": law.pair_gain or (1.0,), "pair_bias_deg": law.pair_bias_deg or (0.0,)}
        return cls(
            sectors=law.sectors, alpha_deg=law.alpha_deg, speed_um_s=law.speeds_um_s,
            reference_amplitude_v=law.reference_amplitude_v, reference_frequency_hz=law.reference_frequency_hz,
            resonance_hz=law.resonance_hz, quality_factor=law.quality_factor, threshold_v=law.threshold_v,
            directions_deg=law.directions_deg, **{**pairs, **noise},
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

    def true_velocity_um_s(
        self, sector: int, amplitude_v: float, frequency_hz: float, next_amplitude_v: float = 0.0
    ) -> tuple[float, float]:
        """The noise-free velocity: one sector along its true direction, or a pair by its true interaction."""
        c = self.config

        def alone(j: int, amplitude: float) -> tuple[float, float]:
            speed, angle = self.speed_um_s(j, amplitude, frequency_hz), math.radians(c.direction_deg(j))
            return speed * math.cos(angle), speed * math.sin(angle)

        vx, vy = alone(sector, amplitude_v)
        if next_amplitude_v <= 0 or not 1 <= sector <= c.sectors:
            return vx, vy
        wx, wy = alone(c.law.next_sector(sector), next_amplitude_v)
        if (vx, vy) == (0.0, 0.0) or (wx, wy) == (0.0, 0.0):
            return vx + wx, vy + wy
        return rotated(vx + wx, vy + wy, c.pair_interaction[sector - 1], c.pair_bias_deg[sector - 1])

    def segment_motion(
        self, sector: int, amplitude_v: float, frequency_hz: float, next_amplitude_v: float = 0.0
    ) -> tuple[tuple[float, float], tuple[float, float]]:
        """Velocity (µm/s) for one segment and its slip (µm), with this segment's draw of the noise."""
        c = self.config
        vx, vy = self.true_velocity_um_s(sector, amplitude_v, frequency_hz, next_amplitude_v)
        speed = math.hypot(vx, vy)
        direction = math.atan2(vy, vx)
        if c.speed_scatter:
            speed *= max(0.0, 1.0 + self._rng.gauss(0.0, c.speed_scatter))
        if c.direction_scatter_deg:
            direction += math.radians(self._rng.gauss(0.0, c.direction_scatter_deg))
        slip = (0.0, 0.0)
        if c.slip_um and speed > 0:
            slip = (self._rng.gauss(0.0, c.slip_um), self._rng.gauss(0.0, c.slip_um))
        return (speed * math.cos(direction), speed * math.sin(direction)), slip
