"""The robot's electrode sectors as the paper numbers them: how many there may be, and where each points.

Sector j points at γ_j = α + (360°/m)(j − 1) (eqs. 4-5) unless a calibration has measured
where it really points. Standard library only, so that command lines and the client can name
the range without importing numpy; the planner, the calibration and the emulator all take the
directions from here.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence

from piezod.errors import ParameterError

MIN_SECTORS, MAX_SECTORS = 2, 12
#: a gap between neighbouring directions this close to 180° counts as a half-plane: the sectors
#: on either side of it are opposite to round-off, and none of them drives the robot into the gap
HALF_PLANE_TOLERANCE_DEG = 1e-9


def sector_angle_deg(alpha_deg: float, sectors: int, sector: int) -> float:
    """γ_j of sector ``sector`` (1-based), in degrees, in [0, 360)."""
    # eq. (4)-(5): γ_j = α + (360°/m)(j − 1)
    return (alpha_deg + 360.0 / sectors * (sector - 1)) % 360.0


def sector_angles_deg(
    alpha_deg: float, sectors: int, directions_deg: Sequence[float] | None = None
) -> tuple[float, ...]:
    """γ_1 … γ_m: the calibrated ``directions_deg`` (mod 360) when given, else the even spread from α."""
    if directions_deg is not None:
        return tuple(normalised_deg(d) for d in directions_deg)
    return tuple(sector_angle_deg(alpha_deg, sectors, j) for j in range(1, sectors + 1))


def normalised_deg(angle_deg: float) -> float:
    """``angle_deg`` in [0, 360): ``%`` alone gives 360.0 for a tiny negative angle."""
    angle = angle_deg % 360.0
    return 0.0 if angle >= 360.0 else angle


def check_directions_deg(directions_deg: Iterable[object], sectors: int | None = None) -> tuple[float, ...]:
    """The sectors' directions as floats, as given, once they describe a robot that can go anywhere.

    The switching leg method needs a sector that drives the robot into the tube from every
    boundary point, whichever way the boundary faces; that holds only if the directions
    positively span the plane, i.e. no closed half-plane holds them all.

    Args:
        directions_deg: γ_1 … γ_m in degrees, one per sector, any real angles.
        sectors: m, if the count must match it.

    Raises:
        ParameterError: (field ``directions_deg``) not numbers, not finite, the wrong count,
            or all in one half-plane.
    """
    if isinstance(directions_deg, str | bytes):
        raise ParameterError("the sectors' directions must be a list of angles in degrees", field="directions_deg")
    try:
        given = list(directions_deg)
    except TypeError:
        raise ParameterError(
            "the sectors' directions must be a list of angles in degrees, one per sector", field="directions_deg"
        ) from None
    angles: list[float] = []
    for j, value in enumerate(given, start=1):
        try:
            if isinstance(value, bool | str | bytes):  # float() takes them, but they are no angle
                raise TypeError
            angle = float(value)  # type: ignore[arg-type]  # numpy's numbers too
        except (TypeError, ValueError):
            raise ParameterError(
                f"sector {j}'s direction must be a number of degrees, not {value!r}", field="directions_deg"
            ) from None
        if not math.isfinite(angle):
            raise ParameterError(f"sector {j}'s direction must be finite, not {angle}", field="directions_deg")
        angles.append(angle)
    if sectors is not None and len(angles) != sectors:
        raise ParameterError(
            f"{len(angles)} directions given for {sectors} sectors: give one direction per sector",
            field="directions_deg",
        )
    if not MIN_SECTORS <= len(angles) <= MAX_SECTORS:
        raise ParameterError(
            f"give one direction per sector, {MIN_SECTORS} to {MAX_SECTORS} of them, not {len(angles)}",
            field="directions_deg",
        )
    gap_deg, after_deg = _widest_gap_deg(angles)
    if gap_deg >= 180.0 - HALF_PLANE_TOLERANCE_DEG:
        listed = ", ".join(f"{a:g}°" for a in angles)
        advice = "two directions always do: give at least 3" if len(angles) == 2 else "check the calibration"
        raise ParameterError(
            f"the sectors' directions {listed} all lie in one half-plane: the robot could not move against "
            f"them, as no sector points between {after_deg:g}° and {normalised_deg(after_deg + gap_deg):g}° "
            f"(a gap of {gap_deg:.6g}°; every gap between neighbouring directions must be below 180°); {advice}",
            field="directions_deg",
        )
    return tuple(angles)


def _widest_gap_deg(angles_deg: Sequence[float]) -> tuple[float, float]:
    """The widest angle between neighbouring directions (the wrap-around one included), and where it starts."""
    ordered = sorted(normalised_deg(a) for a in angles_deg)
    # from the last direction round to the first, through 0°
    widest, start = 360.0 - ordered[-1] + ordered[0], ordered[-1]
    for lower, upper in itertools.pairwise(ordered):
        if upper - lower > widest:
            widest, start = upper - lower, lower
    return widest, start
