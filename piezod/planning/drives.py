"""A robot's drives: the straight motions it can make, each one excitation with a known velocity.

A *drive* excites one sector (the paper's actuators) or two neighbouring sectors j and j + 1
together at two amplitudes (a pair drive: ``piezod.physics``). Which drives a plan may use is
the job's choice (``DriveMode``):

- ``single``: the m sectors alone, as in the paper (the default);
- ``pairs``: those and the m pairs at equal amplitudes, 2m directions;
- ``steered``: the m sectors and, between each two neighbours, every direction the ratio of the
  two amplitudes reaches within the calibrated range of ratios (``ratio_range``, next / first).

Directions come from the robot's motion law at the excitation used, with amplitudes in the
protocol's 0.1 V steps: a steered leg's direction is the one its quantised amplitudes really
give, so the planner's rays are exactly the model's motion. Pure: numbers in, drives out.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from piezod.errors import ParameterError
from piezod.physics import MotionLaw
from piezod.planning.sectors import normalised_deg

#: the amplitude step of the protocol's SEGMENT and PAIR_SEGMENT
AMPLITUDE_STEP_V = 0.1
#: the ratios of the two amplitudes a pair drive may use when calibration measured none
DEFAULT_RATIO_RANGE = (0.25, 4.0)


class DriveMode(enum.StrEnum):
    SINGLE = "single"  # one sector at a time: the paper's method
    PAIRS = "pairs"  # and neighbouring pairs at equal amplitudes
    STEERED = "steered"  # and neighbouring pairs at any ratio of amplitudes in the calibrated range


def drive_mode(value: object) -> DriveMode:
    """``value`` as a DriveMode, or a ParameterError (field ``drives``) naming the choices."""
    if isinstance(value, str) and value in DriveMode.__members__.values():
        return DriveMode(value)
    choices = ", ".join(repr(m.value) for m in DriveMode)
    raise ParameterError(f"drives must be one of {choices}, not {value!r}", field="drives")


@dataclass(frozen=True)
class Drive:
    """One excitation and the velocity it gives: sector j alone, or with j + 1 (``next_amplitude_v`` > 0)."""

    sector: int
    amplitude_v: float
    next_amplitude_v: float
    direction_deg: float  # in [0, 360)
    speed_um_s: float

    @property
    def paired(self) -> bool:
        return self.next_amplitude_v > 0


@dataclass(frozen=True)
class SteeringArc:
    """The directions a pair drive reaches, counter-clockwise from ``start_deg`` over ``width_deg``."""

    sector: int
    start_deg: float  # at the lowest ratio (next / first): nearest sector j
    width_deg: float  # < 180


def quantised_v(amplitude_v: float) -> float:
    return round(round(amplitude_v / AMPLITUDE_STEP_V) * AMPLITUDE_STEP_V, 1)


def weakest_amplitude_v(threshold_v: float) -> float:
    """The least amplitude a pair drive gives its weaker sector: a whole step above the threshold, where a
    real robot's motion is not yet reliable."""
    return round((math.floor(threshold_v / AMPLITUDE_STEP_V + 1e-9) + 1) * AMPLITUDE_STEP_V, 1)


@dataclass(frozen=True)
class DriveSet:
    """The drives a plan may use, for one robot's law at one excitation: ``fixed`` directions (the sectors, and for
    pairs and steered drives each pair at equal amplitudes), and for steered drives each pair's ``arcs``.

    Pair drives need both amplitudes a step above the law's threshold, so a low ``amplitude_v``
    narrows the usable ratios; a pair whose two sectors are 180° or more apart (a robot of two
    sectors, a calibration that found a gap) has no directions between them and is left out.
    """

    mode: DriveMode
    law: MotionLaw
    amplitude_v: float
    frequency_hz: float
    ratio_range: tuple[float, float] = DEFAULT_RATIO_RANGE
    fixed: tuple[Drive, ...] = field(init=False)
    arcs: tuple[SteeringArc, ...] = field(init=False)
    _pairs: dict[int, tuple[float, float, float, float, float, float]] = field(
        init=False, default_factory=dict, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        low, high = (float(r) for r in self.ratio_range)
        if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= 1 <= high):
            raise ParameterError(
                f"the pair ratio range must hold 1 and be > 0, not {self.ratio_range!r}", field="pair_ratio_range"
            )
        reach = weakest_amplitude_v(self.law.threshold_v) / self.amplitude_v
        object.__setattr__(self, "ratio_range", (max(low, reach), min(high, 1.0 / reach)))
        singles = tuple(self.drive(j, self.amplitude_v, 0.0) for j in range(1, self.law.sectors + 1))
        pairs = [j for j in range(1, self.law.sectors + 1) if self._pair_gap_deg(j) < 180.0 - 1e-9]
        fixed = singles
        arcs: tuple[SteeringArc, ...] = ()
        if self.mode is not DriveMode.SINGLE:
            fixed = singles + tuple(self.drive(j, self.amplitude_v, self.amplitude_v) for j in pairs)
        if self.mode is DriveMode.STEERED:
            arcs = tuple(arc for arc in (self._arc(j) for j in pairs) if arc is not None)
        object.__setattr__(self, "fixed", fixed)
        object.__setattr__(self, "arcs", arcs)

    def drive(self, sector: int, amplitude_v: float, next_amplitude_v: float) -> Drive:
        """The drive of these amplitudes, its velocity by the law."""
        vx, vy = self.law.drive_velocity_um_s(sector, amplitude_v, next_amplitude_v, self.frequency_hz)
        return Drive(
            sector, amplitude_v, next_amplitude_v, normalised_deg(math.degrees(math.atan2(vy, vx))), math.hypot(vx, vy)
        )

    def steer(self, arc: SteeringArc, direction_deg: float) -> Drive:
        """The pair drive of ``arc`` nearest to ``direction_deg``, its amplitudes in 0.1 V steps within the range.

        Inverts the law: the superposition's direction is the wanted one less the pair's bias, and
        the two amplitudes that give it follow from the sectors' velocities per volt (Cramer's rule).
        """
        j = arc.sector
        ux, uy, vx, vy, gain, bias = self._pair(j)
        # Cramer's rule on [u v]·(a, b) = the wanted direction, less the bias
        wanted = math.radians(direction_deg) - bias
        dx, dy = math.cos(wanted), math.sin(wanted)
        determinant = ux * vy - uy * vx
        a = (dx * vy - dy * vx) / determinant  # volts of sector j per unit of the wanted velocity
        b = (ux * dy - uy * dx) / determinant  # and of sector j + 1
        low, high = self.ratio_range
        ratio = b / a if a > 0 and b > 0 else (low if b <= 0 else high)
        ratio = min(max(ratio, low), high)
        first = self.amplitude_v if ratio <= 1 else quantised_v(self.amplitude_v / ratio)
        second = quantised_v(self.amplitude_v * ratio) if ratio <= 1 else self.amplitude_v
        # the law's velocity of these amplitudes (both above the threshold: linear in each), from the same
        sx, sy = first * ux + second * vx, first * uy + second * vy
        c, s = math.cos(bias), math.sin(bias)
        wx, wy = gain * (c * sx - s * sy), gain * (s * sx + c * sy)
        return Drive(j, first, second, normalised_deg(math.degrees(math.atan2(wy, wx))), math.hypot(wx, wy))

    def _pair(self, sector: int) -> tuple[float, float, float, float, float, float]:
        """The pair from ``sector``, once: its two sectors' velocities per volt, its gain and its bias (radians).
        A steered leg needs it twice (the law's own calls cost a quarter of choosing the leg)."""
        cached = self._pairs.get(sector)
        if cached is None:
            gain, bias_deg = self.law.pair_correction(sector)
            cached = (*self._per_volt(sector), *self._per_volt(self.law.next_sector(sector)), gain,
                      math.radians(bias_deg))  # fmt: skip
            self._pairs[sector] = cached
        return cached

    def _per_volt(self, sector: int) -> tuple[float, float]:
        vx, vy = self.law.velocity_um_s(sector, self.amplitude_v, self.frequency_hz)
        return vx / self.amplitude_v, vy / self.amplitude_v

    def _pair_gap_deg(self, sector: int) -> float:
        start = self.law.direction_deg(sector)
        return (self.law.direction_deg(self.law.next_sector(sector)) - start) % 360.0

    def _arc(self, sector: int) -> SteeringArc | None:
        low, high = self.ratio_range
        if low >= high:
            return None
        nearest_first = self.drive(sector, self.amplitude_v, quantised_v(self.amplitude_v * low))
        nearest_next = self.drive(sector, quantised_v(self.amplitude_v / high), self.amplitude_v)
        width = (nearest_next.direction_deg - nearest_first.direction_deg) % 360.0
        if not 0 < width < 180.0:
            return None
        return SteeringArc(sector, nearest_first.direction_deg, width)
