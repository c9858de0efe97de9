"""How a piezorobot moves while one electrode sector, or two neighbouring ones, are excited: its one motion model.

Sector j drives the robot along γ_j (``piezod.planning.sectors``: the even spread from α, or the
directions a calibration measured) at a speed proportional to the excitation's amplitude, shaped
by the plate's resonance (off-resonance frequencies move it slower) and normalised to the sector's
speed at a reference excitation (40 V, 25 kHz); below a threshold amplitude it does not move. The
calibration turns legs into durations with this law, dead reckoning integrates it, and the
emulator moves by it (adding its own noise).

Two neighbouring sectors j and j + 1 excited together (a *pair drive*, same frequency, two
amplitudes) move the robot by the superposition of the two sectors' velocities, corrected by
what calibration measured for that pair: the sum is scaled by an interaction factor κ_j and
turned by an angular bias β_j (ideal superposition: κ = 1, β = 0). The correction applies only
while both sectors move; one of them below the threshold leaves a single-sector drive. Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from piezod.planning.sectors import normalised_deg, sector_angle_deg


def resonance_gain(frequency_hz: float, resonance_hz: float, quality_factor: float) -> float:
    """The amplitude response of a second-order resonator: 1 at resonance, less on either side."""
    if frequency_hz <= 0:
        return 0.0
    ratio = frequency_hz / resonance_hz
    return 1.0 / math.sqrt(1.0 + quality_factor**2 * (ratio - 1.0 / ratio) ** 2)


@dataclass(frozen=True)
class MotionLaw:
    """The noise-free motion of one robot: per-sector speeds at a reference excitation, and how they scale."""

    sectors: int
    alpha_deg: float
    speeds_um_s: tuple[float, ...]  # one per sector, at the reference excitation
    reference_amplitude_v: float = 40.0
    reference_frequency_hz: float = 25_000.0
    resonance_hz: float = 25_000.0
    quality_factor: float = 8.0
    threshold_v: float = 0.0  # no motion below this amplitude
    directions_deg: tuple[float, ...] | None = None  # one per sector, measured; None: the even spread from α
    #: κ_j per pair (sector j with j + 1, sector m with 1): the pair's speed over its superposition's
    pair_gain: tuple[float, ...] | None = None
    #: β_j per pair: the pair's direction minus its superposition's, degrees (counter-clockwise)
    pair_bias_deg: tuple[float, ...] | None = None

    def next_sector(self, sector: int) -> int:
        """The neighbour a pair drive excites with ``sector``: j + 1, and 1 after sector m."""
        return sector % self.sectors + 1

    def pair_correction(self, sector: int) -> tuple[float, float]:
        """(κ, β in degrees) of the pair that starts at ``sector``."""
        gain = self.pair_gain[sector - 1] if self.pair_gain is not None else 1.0
        bias = self.pair_bias_deg[sector - 1] if self.pair_bias_deg is not None else 0.0
        return gain, bias

    def direction_deg(self, sector: int) -> float:
        """γ_j of ``sector`` (1-based), in [0, 360)."""
        if self.directions_deg is not None:
            return normalised_deg(self.directions_deg[sector - 1])
        return sector_angle_deg(self.alpha_deg, self.sectors, sector)

    def speed_um_s(self, sector: int, amplitude_v: float, frequency_hz: float) -> float:
        """µm/s of ``sector`` at this excitation (0 for a sector the robot does not have)."""
        if not 1 <= sector <= self.sectors or amplitude_v < self.threshold_v:
            return 0.0
        gain = resonance_gain(frequency_hz, self.resonance_hz, self.quality_factor)
        reference = resonance_gain(self.reference_frequency_hz, self.resonance_hz, self.quality_factor)
        return self.speeds_um_s[sector - 1] * (amplitude_v / self.reference_amplitude_v) * gain / reference

    def velocity_um_s(self, sector: int, amplitude_v: float, frequency_hz: float) -> tuple[float, float]:
        speed = self.speed_um_s(sector, amplitude_v, frequency_hz)
        angle = math.radians(self.direction_deg(sector))
        return speed * math.cos(angle), speed * math.sin(angle)

    def drive_velocity_um_s(
        self, sector: int, amplitude_v: float, next_amplitude_v: float, frequency_hz: float
    ) -> tuple[float, float]:
        """The velocity of ``sector`` at ``amplitude_v`` with its neighbour at ``next_amplitude_v`` (0: alone)."""
        vx, vy = self.velocity_um_s(sector, amplitude_v, frequency_hz)
        if next_amplitude_v <= 0:
            return vx, vy
        wx, wy = self.velocity_um_s(self.next_sector(sector), next_amplitude_v, frequency_hz)
        if (wx, wy) == (0.0, 0.0) or (vx, vy) == (0.0, 0.0):
            return vx + wx, vy + wy  # one of them does not move: no interaction
        gain, bias_deg = self.pair_correction(sector)
        return rotated(vx + wx, vy + wy, gain, bias_deg)

    def displacement_um(
        self, sector: int, amplitude_v: float, frequency_hz: float, duration_us: float, next_amplitude_v: float = 0.0
    ) -> tuple[float, float]:
        """How far one segment moves the robot, by this law."""
        vx, vy = self.drive_velocity_um_s(sector, amplitude_v, next_amplitude_v, frequency_hz)
        return vx * duration_us / 1e6, vy * duration_us / 1e6


def rotated(x: float, y: float, gain: float, angle_deg: float) -> tuple[float, float]:
    """(x, y) scaled by ``gain`` and turned counter-clockwise by ``angle_deg``."""
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    return gain * (c * x - s * y), gain * (s * x + c * y)
