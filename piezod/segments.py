"""From legs to segments: each leg becomes timed drive commands from the robot's calibration.

A leg's drive is one sector at the calibration's amplitude, or (plans of pair and steered
drives) the leg's own two amplitudes of sector j and its neighbour. duration = length / speed,
the drive's speed by the calibration's law, quantised to the protocol's 1 µs with the rounding
error carried forward per drive (what one drive's segment lost or gained is made up in that
drive's next one), so it never accumulates along a job; legs longer than a segment may
last are split. Segments are produced lazily: a job of 10⁶ segments is never built in
memory at once. Pure: no I/O.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from firmware_protocol import MAX_AMPLITUDE_V, MAX_FREQUENCY_HZ, MAX_SEGMENT_DURATION_US
from piezod.errors import ParameterError
from piezod.physics import MotionLaw
from piezod.planning.drives import DEFAULT_RATIO_RANGE, DriveMode, DriveSet, drive_mode
from piezod.planning.plan import Plan
from piezod.planning.sectors import MAX_SECTORS, MIN_SECTORS, check_directions_deg, sector_angles_deg
from piezod.validation import finite_number


@dataclass(frozen=True)
class Calibration:
    """How a robot moves: what piezod needs to turn a leg into an excitation of known length.

    ``speed_um_s`` is each sector's speed at the reference excitation. The excitation used
    is ``amplitude_v`` at ``frequency_hz``; speed scales in proportion to the amplitude
    and with the plate's resonance (centre ``resonance_hz``, quality factor
    ``quality_factor``) relative to the reference frequency: ``piezod.physics``, the law the
    emulator moves by. ``direction_deg`` holds where each sector was measured to point; without
    it sector j points at α + (360°/m)(j − 1), and with it ``alpha_deg`` moves nothing.
    """

    sectors: int = 3
    alpha_deg: float = 0.0
    speed_um_s: tuple[float, ...] = (200.0,)
    reference_amplitude_v: float = 40.0
    reference_frequency_hz: float = 25_000.0
    amplitude_v: float = 40.0
    frequency_hz: int = 25_000
    resonance_hz: float = 25_000.0
    quality_factor: float = 8.0
    min_duration_us: int = 1
    max_duration_us: int = MAX_SEGMENT_DURATION_US
    dead_time_us: int = 0  # the board's switching time between segments (time only, no motion)
    direction_deg: tuple[float, ...] | None = None  # one per sector, calibrated; None: the even spread from α
    threshold_v: float = 0.0  # below this amplitude the robot does not move (speed ∝ amplitude above it)
    #: per pair (j, j + 1): κ_j, the measured speed of the two together over their superposition's;
    #: None: not calibrated, superposition assumed (κ = 1)
    pair_gain: tuple[float, ...] | None = None
    #: per pair: β_j, the measured direction minus the superposition's, degrees; None: 0
    pair_bias_deg: tuple[float, ...] | None = None
    #: the ratios of the two amplitudes (next / first) the pair model holds for: those measured
    pair_ratio_range: tuple[float, float] = DEFAULT_RATIO_RANGE
    speeds: tuple[float, ...] = field(init=False, repr=False)
    law: MotionLaw = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if (
            isinstance(self.sectors, bool)
            or not isinstance(self.sectors, int)
            or not MIN_SECTORS <= self.sectors <= MAX_SECTORS
        ):
            raise ParameterError(
                f"sectors must be from {MIN_SECTORS} to {MAX_SECTORS}, not {self.sectors!r}", field="sectors"
            )
        finite_number(self.alpha_deg, "alpha_deg", ParameterError)
        raw = (self.speed_um_s,) if isinstance(self.speed_um_s, int | float) else tuple(self.speed_um_s)
        speeds = tuple(finite_number(v, "speed_um_s", ParameterError) for v in raw)
        if len(speeds) == 1:
            speeds *= self.sectors
        if len(speeds) != self.sectors or min(speeds) <= 0:
            raise ParameterError(
                f"speed_um_s needs one speed > 0 or one per sector ({self.sectors}), not {self.speed_um_s!r}",
                field="speed_um_s",
            )
        amplitude = finite_number(self.amplitude_v, "amplitude_v", ParameterError)
        if not 0 < amplitude <= MAX_AMPLITUDE_V:
            raise ParameterError(
                f"amplitude_v must be > 0 and ≤ {MAX_AMPLITUDE_V} V, not {amplitude:g}", field="amplitude_v"
            )
        if abs(round(amplitude * 10) - amplitude * 10) > 1e-6:  # the protocol's 0.1 V steps
            raise ParameterError(f"amplitude_v must be a multiple of 0.1 V, not {amplitude:g}", field="amplitude_v")
        frequency = finite_number(self.frequency_hz, "frequency_hz", ParameterError)
        if frequency != int(frequency) or not 1 <= frequency <= MAX_FREQUENCY_HZ:
            raise ParameterError(
                f"frequency_hz must be a whole number of Hz from 1 to {MAX_FREQUENCY_HZ}, not {frequency:g}",
                field="frequency_hz",
            )
        for name in ("reference_amplitude_v", "reference_frequency_hz", "resonance_hz", "quality_factor"):
            if finite_number(getattr(self, name), name, ParameterError) <= 0:
                raise ParameterError(f"{name} must be > 0", field=name)
        if not 1 <= self.min_duration_us <= self.max_duration_us <= MAX_SEGMENT_DURATION_US:
            raise ParameterError(
                f"durations must satisfy 1 ≤ min_duration_us ≤ max_duration_us ≤ {MAX_SEGMENT_DURATION_US} µs",
                field="max_duration_us",
            )
        if self.dead_time_us < 0:
            raise ParameterError("dead_time_us must be ≥ 0", field="dead_time_us")
        threshold = finite_number(self.threshold_v, "threshold_v", ParameterError)
        if not 0 <= threshold < amplitude:
            raise ParameterError(
                f"amplitude_v {amplitude:g} V is below the threshold of {threshold:g} V: the robot would not move",
                field="amplitude_v",
            )
        directions = None if self.direction_deg is None else check_directions_deg(self.direction_deg, self.sectors)
        object.__setattr__(self, "direction_deg", directions)
        for name, low, high in (("pair_gain", 0.0, 10.0), ("pair_bias_deg", -90.0, 90.0)):
            given = getattr(self, name)
            if given is None:
                continue
            values = tuple(finite_number(v, name, ParameterError) for v in given)
            if len(values) != self.sectors or not all(low < v < high for v in values):
                raise ParameterError(
                    f"{name} needs one value per pair of sectors ({self.sectors}), each above {low:g} and below "
                    f"{high:g}, not {given!r}",
                    field=name,
                )
            object.__setattr__(self, name, values)
        ratio_low, ratio_high = (finite_number(r, "pair_ratio_range", ParameterError) for r in self.pair_ratio_range)
        if not 0 < ratio_low <= 1 <= ratio_high:
            raise ParameterError(
                f"pair_ratio_range must be (low, high) with 0 < low ≤ 1 ≤ high, not {self.pair_ratio_range!r}",
                field="pair_ratio_range",
            )
        object.__setattr__(self, "pair_ratio_range", (ratio_low, ratio_high))
        object.__setattr__(self, "speeds", speeds)
        object.__setattr__(self, "frequency_hz", int(frequency))
        object.__setattr__(self, "amplitude_v", round(amplitude, 1))
        law = MotionLaw(self.sectors, self.alpha_deg, speeds, self.reference_amplitude_v,
                        self.reference_frequency_hz, self.resonance_hz, self.quality_factor, threshold,
                        directions_deg=directions, pair_gain=self.pair_gain,
                        pair_bias_deg=self.pair_bias_deg)  # fmt: skip
        object.__setattr__(self, "law", law)

    def speed(self, sector: int, amplitude_v: float | None = None, next_amplitude_v: float = 0.0) -> float:
        """µm/s of ``sector`` at the excitation used (or ``amplitude_v``), its neighbour at ``next_amplitude_v``."""
        amplitude = self.amplitude_v if amplitude_v is None else amplitude_v
        return math.hypot(*self.law.drive_velocity_um_s(sector, amplitude, next_amplitude_v, self.frequency_hz))

    @property
    def pairs_calibrated(self) -> bool:
        """Whether the pair drives were measured (else superposition is assumed)."""
        return self.pair_gain is not None

    def drive_set(self, mode: DriveMode | str) -> DriveSet:
        """The drives a plan of ``mode`` may use on this robot at the excitation used."""
        return DriveSet(drive_mode(mode), self.law, self.amplitude_v, self.frequency_hz, self.pair_ratio_range)

    @property
    def directions_deg(self) -> tuple[float, ...]:
        """γ_1 … γ_m in [0, 360): as calibrated, or the even spread from α."""
        return sector_angles_deg(self.alpha_deg, self.sectors, self.direction_deg)


@dataclass(frozen=True)
class SegmentSpec:
    """One segment to send: sector (and its neighbour's amplitude, for a pair), excitation, duration; its leg."""

    sector: int
    amplitude_v: float
    frequency_hz: int
    duration_us: int
    leg: int  # 1-based index of the leg
    next_amplitude_v: float = 0.0  # > 0: sector j + 1 too, a PAIR_SEGMENT

    @property
    def paired(self) -> bool:
        return self.next_amplitude_v > 0


@dataclass(frozen=True)
class ShortLeg:
    """A leg whose duration is below the calibration's minimum segment: reported, not dropped."""

    leg: int
    length_um: float
    duration_us: float


@dataclass(frozen=True)
class SegmentSummary:
    count: int
    duration_s: float  # excitation plus dead time
    end_um: tuple[float, float]  # where the robot should end up, from the segments' quantised durations
    short_legs: tuple[ShortLeg, ...]


def check_plan_fits(plan: Plan, calibration: Calibration) -> None:
    """The plan must be made for this robot: the same sectors, each pointing the same way (to 1e-9°),
    and each pair leg along the direction its two amplitudes give by the calibration's law (to 1e-6 rad)."""
    _check_sectors_fit(plan, calibration)
    if plan.amplitudes_v is not None and plan.paired.any():
        _check_pair_legs_fit(plan, calibration)


def _check_pair_legs_fit(plan: Plan, calibration: Calibration) -> None:
    amplitudes = plan.amplitudes_v
    assert amplitudes is not None
    paired = np.flatnonzero(plan.paired)
    delta = plan.ends[paired] - plan.starts[paired]
    length = np.hypot(delta[:, 0], delta[:, 1])
    keys = np.column_stack((plan.sectors[paired], amplitudes[paired]))
    drives, which = np.unique(keys, axis=0, return_inverse=True)
    velocity = np.array(
        [calibration.law.drive_velocity_um_s(int(j), a, b, calibration.frequency_hz) for j, a, b in drives]
    )[which.ravel()]
    speed = np.hypot(velocity[:, 0], velocity[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        sine = (delta[:, 0] * velocity[:, 1] - delta[:, 1] * velocity[:, 0]) / (length * speed)
        cosine = (delta[:, 0] * velocity[:, 0] + delta[:, 1] * velocity[:, 1]) / (length * speed)
    wrong = (length > 1e-9 * plan.settings.epsilon) & ((np.abs(sine) > 1e-6) | (cosine <= 0) | (speed <= 0))
    if wrong.any():
        i = int(paired[np.argmax(wrong)])
        j, a, b = int(plan.sectors[i]), float(amplitudes[i, 0]), float(amplitudes[i, 1])
        raise ParameterError(
            f"leg {i + 1} drives sectors {j} and {calibration.law.next_sector(j)} at {a:.1f} and {b:.1f} V, but by "
            "the robot's calibration that does not move it along the leg: the plan was made for other pair "
            "drives; plan it again",
            field="drives",
        )


def _check_sectors_fit(plan: Plan, calibration: Calibration) -> None:
    s = plan.settings
    if s.sectors != calibration.sectors:
        raise ParameterError(
            f"the plan has {s.sectors} sectors but the robot has {calibration.sectors}", field="sectors"
        )
    if s.directions_deg is None and calibration.direction_deg is None:
        if not _same_angle(s.alpha_deg, calibration.alpha_deg):
            raise ParameterError(
                f"the plan was made for α = {s.alpha_deg:g}° but the robot's sector 1 is at {calibration.alpha_deg:g}°",
                field="alpha_deg",
            )
        return
    source = "its calibration" if calibration.direction_deg is not None else f"from α = {calibration.alpha_deg:g}°"
    for j, (planned, actual) in enumerate(zip(s.sector_angles_deg(), calibration.directions_deg, strict=True), 1):
        if not _same_angle(planned, actual):
            raise ParameterError(
                f"the plan was made for sector {j} at {planned:g}° but the robot's sector {j} points at "
                f"{actual:g}° ({source}): plan it again",
                field="directions_deg",
            )


def _same_angle(a_deg: float, b_deg: float) -> bool:
    difference = (a_deg - b_deg) % 360.0
    return min(difference, 360.0 - difference) <= 1e-9


def leg_segments(
    sectors: Sequence[int] | Iterable[int],
    lengths_um: Sequence[float] | Iterable[float],
    calibration: Calibration,
    short_legs: list[ShortLeg] | None = None,
    amplitudes_v: Iterable[Sequence[float]] | None = None,
) -> Iterator[SegmentSpec]:
    """Segments for legs ``(sector, length)``, lazily, with the rounding error carried per drive.

    ``amplitudes_v``: per leg, sector j's amplitude and its neighbour's (0: alone); by default
    every leg is its sector alone at the calibration's amplitude. A leg shorter than the minimum
    duration gives no segment: it is appended to ``short_legs`` (when given) and its time
    carried, so the next leg of that drive makes it up if it can.
    """
    carry: dict[tuple[int, float, float], float] = {}  # µs owed to (positive) or by each drive
    speeds: dict[tuple[int, float, float], float] = {}
    max_us = calibration.max_duration_us
    legs = zip(sectors, lengths_um, strict=True)
    drives: Iterable[tuple[tuple[int, float], Sequence[float]]]
    if amplitudes_v is None:  # every leg its sector alone at the calibration's amplitude
        drives = zip(legs, itertools.repeat((calibration.amplitude_v, 0.0)), strict=False)
    else:
        drives = zip(legs, amplitudes_v, strict=True)
    for index, ((sector, length), (amplitude, next_amplitude)) in enumerate(drives, start=1):
        drive = (int(sector), float(amplitude), float(next_amplitude))
        speed = speeds.get(drive)
        if speed is None:
            speed = speeds[drive] = calibration.speed(*drive)
        owed = carry.get(drive, 0.0)
        exact_us = length / speed * 1e6 + owed
        if exact_us < calibration.min_duration_us - 0.5:
            if short_legs is not None:
                short_legs.append(ShortLeg(index, float(length), exact_us - owed))
            carry[drive] = exact_us
            continue
        total = round(exact_us)
        carry[drive] = exact_us - total
        for duration in split_duration_us(total, max_us, pieces=max(1, math.ceil(exact_us / max_us))):
            if duration >= 1:
                yield SegmentSpec(drive[0], drive[1], calibration.frequency_hz, duration, index, drive[2])


def split_duration_us(total_us: int, max_us: int, *, pieces: int | None = None) -> list[int]:
    """``total_us`` in ``pieces`` (default: as few as fit ``max_us``) whole µs durations that differ by at most 1."""
    count = pieces if pieces is not None else max(1, math.ceil(total_us / max_us))
    base, extra = divmod(total_us, count)
    return [base + (1 if piece < extra else 0) for piece in range(count)]


def plan_segments(
    plan: Plan, calibration: Calibration, short_legs: list[ShortLeg] | None = None
) -> Iterator[SegmentSpec]:
    """The segments of a plan, lazily."""
    check_plan_fits(plan, calibration)
    return leg_segments(plan.sectors, plan.lengths, calibration, short_legs, plan.amplitudes_v)


def summarise(
    specs: Iterable[SegmentSpec],
    calibration: Calibration,
    start_um: tuple[float, float],
    short_legs: Sequence[ShortLeg] = (),
) -> SegmentSummary:
    """Count, duration and expected end point of segments (consumes the iterator)."""
    position = start_um
    count = 0
    total_us = 0
    for spec in specs:
        count += 1
        total_us += spec.duration_us + calibration.dead_time_us
        position = dead_reckon(position, spec, calibration)
    return SegmentSummary(count, total_us / 1e6, position, tuple(short_legs))


def dead_reckon(position_um: tuple[float, float], spec: SegmentSpec, calibration: Calibration) -> tuple[float, float]:
    """Where the robot should be after ``spec``, by the calibration: an estimate, not a measurement."""
    dx, dy = calibration.law.displacement_um(
        spec.sector, spec.amplitude_v, spec.frequency_hz, spec.duration_us, spec.next_amplitude_v
    )
    return position_um[0] + dx, position_um[1] + dy
