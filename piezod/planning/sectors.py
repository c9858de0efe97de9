"""The robot's electrode sectors as the paper numbers them: how many there may be, and where each points.

Standard library only, so that command lines and the client can name the range without
importing numpy; the planner, the calibration and the emulator all take the directions from here.
"""

from __future__ import annotations

MIN_SECTORS, MAX_SECTORS = 2, 12


def sector_angle_deg(alpha_deg: float, sectors: int, sector: int) -> float:
    """γ_j of sector ``sector`` (1-based), in degrees, in [0, 360)."""
    # eq. (4)-(5): γ_j = α + (360°/m)(j − 1)
    return (alpha_deg + 360.0 / sectors * (sector - 1)) % 360.0


def sector_angles_deg(alpha_deg: float, sectors: int) -> tuple[float, ...]:
    """γ_1 … γ_m."""
    return tuple(sector_angle_deg(alpha_deg, sectors, j) for j in range(1, sectors + 1))
