"""Calibrating a robot from its tracker: short moves of each sector, and the directions and speeds they show.

``calibration_moves`` plans a pattern that returns near its start (each sector in turn, repeated,
each move followed by a rest), ``calibration_segments`` turns it into segments (a rest is a 0 V
segment: encodable, and no motion by ``piezod.physics``), and ``fit_calibration`` fits every move's
velocity to the tracker samples around it by least squares, p(t) = p0 + v·clip(t − t0, 0, T), with
T exact (the board's µs timing) and t0 found by a 1-D search. The repeats of a sector are then
combined, scaled to the reference excitation.

Pair drives (two neighbouring sectors at once, ``piezod.physics``) are measured by moves of each
pair at a few ratios of the two amplitudes (``PAIR_RATIOS``). The model assumed between them: the
pair moves by the superposition of its two sectors' velocities (as just measured) times one
complex factor per pair, c_j = κ_j·e^(iβ_j), the same at every ratio: an interaction factor and an
angular bias. c_j is the least squares fit over the pair's moves (closed form in complex numbers),
and ``PairFit`` says how well it matches each measured move (direction and speed residuals), so a
model that does not hold shows. Pure: numpy and scipy, no I/O, no clocks; it must not
import the daemon, the links or asyncio. Fitting 12 moves at 100 Hz takes ~25 ms (~0.1 s when the
start time must be searched for).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar, nnls

from piezod.errors import InputError, ParameterError
from piezod.physics import MotionLaw
from piezod.planning.drives import quantised_v, weakest_amplitude_v
from piezod.segments import Calibration, SegmentSpec, split_duration_us
from piezod.validation import finite_number

FloatArray = NDArray[np.float64]

#: a move's window needs this many tracker samples, and this many on each side of the motion
MIN_MOVE_SAMPLES = 5
MIN_STILL_SAMPLES = 2
#: each sector's share of a closing pattern is at least this fraction of ``move_um``
MIN_LENGTH_FRACTION = 0.5
#: a move whose displacement is below this many of its standard uncertainties did not move the robot
MOVED_SIGMAS = 5.0
#: ... or below this fraction of what the law expects of it
MOVED_FRACTION = 0.02
#: the longest stretch of rest on either side of a move that its fit uses: enough samples to fix the
#: levels, short enough that a tracker's slow drift does not matter
MAX_REST_USED_S = 0.5
#: how far a move may start from where the previous one's timing puts it (a queue that ran dry, a dead
#: time unlike the nominal one); within this, and within 40 % of the rests on either side
LOCAL_SEARCH_S = 0.1
#: kept between a move's window and its neighbours' motion
GUARD_S = 0.005
#: the closure term's weight against the lengths' pull towards ``move_um`` (see ``closing_lengths_um``)
_CLOSURE_WEIGHT = 100.0
#: the ratios (the next sector's amplitude over the first's) at which each pair drive is measured:
#: from near sector j to near j + 1, equal amplitudes in the middle; a plan's steered drives stay
#: within the range measured
PAIR_RATIOS = (0.25, 0.5, 1.0, 2.0, 4.0)


class CalibrationDataError(InputError):
    """The tracker samples cannot support a calibration: too few, or a move that did not happen."""


class SectorDidNotMoveError(CalibrationDataError):
    """One or more sectors did not move the robot; ``sectors`` names them (1-based)."""

    def __init__(self, message: str, *, sectors: tuple[int, ...]) -> None:
        super().__init__(message, field="sectors")
        self.sectors = sectors


# --- planning the moves -------------------------------------------------------------------------------


@dataclass(frozen=True)
class CalibrationMove:
    """One move of a calibration pattern: ``sector`` (1-based) for ``length_um`` by the nominal calibration,
    then ``rest_s`` standing still; with ``ratio`` > 0, sector j and its neighbour together, the neighbour's
    amplitude ``ratio`` times the first's (the larger of the two at the calibration's amplitude)."""

    sector: int
    length_um: float
    rest_s: float
    ratio: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.sector, bool) or not isinstance(self.sector, int) or self.sector < 1:
            raise ParameterError(f"a move's sector must be a whole number ≥ 1, not {self.sector!r}", field="sector")
        if finite_number(self.ratio, "ratio", ParameterError) < 0:
            raise ParameterError(f"a pair move's ratio must be > 0, not {self.ratio:g}", field="pair_ratios")

    def amplitudes_v(self, amplitude_v: float) -> tuple[float, float]:
        """Sector j's amplitude and its neighbour's (0: alone), in 0.1 V steps, the larger at ``amplitude_v``."""
        if self.ratio <= 0:
            return amplitude_v, 0.0
        if self.ratio <= 1:
            return amplitude_v, quantised_v(amplitude_v * self.ratio)
        return quantised_v(amplitude_v / self.ratio), amplitude_v
        if finite_number(self.length_um, "length_um", ParameterError) <= 0:
            raise ParameterError(f"a move's length must be > 0 µm, not {self.length_um:g}", field="length_um")
        if finite_number(self.rest_s, "rest_s", ParameterError) < 0:
            raise ParameterError(f"a move's rest must be ≥ 0 s, not {self.rest_s:g}", field="rest_s")


def closing_lengths_um(directions_deg: Sequence[float], *, move_um: float) -> tuple[float, ...]:
    """Lengths ℓ_j ≥ ``MIN_LENGTH_FRACTION``·move_um, as near move_um as closing allows, with Σ ℓ_j·u_j ≈ 0.

    Closing matters more than equal lengths (the fit wants the robot back where the tracker saw it
    start), so the closure is weighted ``_CLOSURE_WEIGHT``² above the pull towards ``move_um``; a set
    of directions that cannot close within the bounds (all in one half-plane) gets the closest it can.
    """
    angles = np.radians([finite_number(d, "directions_deg", ParameterError) for d in directions_deg])
    if len(angles) < 2:
        raise ParameterError("a calibration pattern needs at least 2 sector directions", field="directions_deg")
    move = finite_number(move_um, "move_um", ParameterError)
    if move <= 0:
        raise ParameterError(f"move_um must be > 0, not {move:g}", field="move_um")
    units = np.vstack((np.cos(angles), np.sin(angles)))  # (2, m)
    low = MIN_LENGTH_FRACTION * move
    m = len(angles)
    # ℓ = low + w, w ≥ 0: min W²‖U(low + w)‖² + ‖low + w − move‖², a non-negative least squares in w
    a = np.vstack((_CLOSURE_WEIGHT * units, np.eye(m)))
    b = np.concatenate((-_CLOSURE_WEIGHT * units @ np.full(m, low), np.full(m, move - low)))
    w, _ = nnls(a, b)
    return tuple(float(low + v) for v in w)


def calibration_moves(
    directions_deg: Sequence[float],
    *,
    move_um: float,
    repeats: int,
    rest_s: float,
    pair_directions_deg: Callable[[float], Sequence[float]] | None = None,
    pair_ratios: Sequence[float] = (),
) -> list[CalibrationMove]:
    """Sectors 1..m in turn, ``repeats`` times, with lengths that close the pattern (``closing_lengths_um``);
    then, for each of ``pair_ratios``, the m pairs (j, j + 1) in turn, closing as well.

    ``directions_deg`` are the nominal γ_j, one per sector; ``pair_directions_deg(ratio)`` the pairs'
    nominal directions at a ratio (needed with ``pair_ratios``). Every move is followed by ``rest_s``
    of standing still, so that the fit sees the robot still before and after each one.
    """
    lengths = closing_lengths_um(directions_deg, move_um=move_um)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ParameterError(f"repeats must be a whole number ≥ 1, not {repeats!r}", field="repeats")
    if finite_number(rest_s, "rest_s", ParameterError) <= 0:
        raise ParameterError("rest_s must be > 0: the fit needs the robot still between moves", field="rest_s")
    moves = [
        CalibrationMove(sector, length, float(rest_s))
        for _ in range(repeats)
        for sector, length in enumerate(lengths, start=1)
    ]
    for ratio in pair_ratios:
        if pair_directions_deg is None:
            raise ParameterError("pair moves need the pairs' nominal directions", field="pair_ratios")
        if not finite_number(ratio, "pair_ratios", ParameterError) > 0:
            raise ParameterError(f"a pair ratio must be > 0, not {ratio:g}", field="pair_ratios")
        pair_lengths = closing_lengths_um(pair_directions_deg(float(ratio)), move_um=move_um)
        moves += [
            CalibrationMove(sector, length, float(rest_s), float(ratio))
            for sector, length in enumerate(pair_lengths, start=1)
        ]
    return moves


def usable_pair_ratios(ratios: Sequence[float], calibration: Calibration) -> list[float]:
    """Those of ``ratios`` whose weaker amplitude, at the calibration's amplitude, moves its sector: a pair move
    with one sector below its threshold is a single sector's, and would fit a pair model that is not there."""
    weakest = weakest_amplitude_v(calibration.threshold_v)
    return [r for r in ratios if min(CalibrationMove(1, 1.0, 0.0, r).amplitudes_v(calibration.amplitude_v)) >= weakest]


def nominal_pair_directions_deg(calibration: Calibration, ratio: float) -> list[float]:
    """Where each pair (j, j + 1) moves the robot at ``ratio``, by the calibration (for a closing pattern)."""
    move = CalibrationMove(1, 1.0, 0.0, ratio)
    amplitude, next_amplitude = move.amplitudes_v(calibration.amplitude_v)
    law, f = calibration.law, calibration.frequency_hz
    return [
        math.degrees(math.atan2(*reversed(law.drive_velocity_um_s(j, amplitude, next_amplitude, f))))
        for j in range(1, calibration.sectors + 1)
    ]


def calibration_segments(moves: Sequence[CalibrationMove], calibration: Calibration) -> list[SegmentSpec]:
    """The segments of ``moves``: each move one segment of length / speed, each rest 0 V segments.

    A rest keeps the move's sector and the calibration's frequency at 0 V (the protocol's amplitude
    field starts at 0; no motion by ``piezod.physics``), split where it is longer than a segment may
    last. ``leg`` is the move's 1-based index, for its rest too.

    Raises:
        ParameterError: a sector the robot does not have, or a move shorter or longer than a segment may last.
    """
    specs: list[SegmentSpec] = []
    max_us = calibration.max_duration_us
    for index, move in enumerate(moves, start=1):
        if move.sector > calibration.sectors:
            raise ParameterError(
                f"move {index} uses sector {move.sector}, but the robot has {calibration.sectors}", field="sector"
            )
        amplitude, next_amplitude = move.amplitudes_v(calibration.amplitude_v)
        speed = calibration.speed(move.sector, amplitude, next_amplitude)
        duration_us = round(move.length_um / speed * 1e6) if speed > 0 else 0
        if not calibration.min_duration_us <= duration_us <= max_us:
            what = f"sector {move.sector}" if move.ratio <= 0 else f"the pair from sector {move.sector}"
            raise ParameterError(
                f"move {index} ({move.length_um:g} µm of {what}) lasts {duration_us} µs: a calibration "
                f"move must fit one segment ({calibration.min_duration_us} to {max_us} µs); change move_um",
                field="move_um",
            )
        specs.append(SegmentSpec(move.sector, amplitude, calibration.frequency_hz, duration_us, index, next_amplitude))
        rest_us = round(move.rest_s * 1e6)
        if rest_us <= 0:
            continue
        for duration in split_duration_us(rest_us, max_us):
            specs.append(SegmentSpec(move.sector, 0.0, calibration.frequency_hz, duration, index))
    return specs


# --- the fit's results ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class MoveFit:
    """One move as the tracker saw it: when it began, how far it went, how well the model fits."""

    index: int  # 1-based, among the moves
    leg: int
    sector: int
    start_t: float  # Unix s, fitted
    duration_s: float  # excitation time, from the segments
    displacement_um: tuple[float, float]
    displacement_sigma_um: float  # per axis
    speed_um_s: float  # measured, at the excitation used
    reference_speed_um_s: float  # scaled to the law's reference excitation
    direction_deg: float
    samples: int
    residual_rms_um: float  # per axis
    amplitude_v: float = 0.0  # sector j's (0 in fits stored before pair drives)
    next_amplitude_v: float = 0.0  # its neighbour's: > 0 for a pair move

    def __post_init__(self) -> None:
        _check_finite(self)


@dataclass(frozen=True)
class PairFit:
    """A pair drive (sector j with j + 1): its measured correction to superposition, and how well it fits.

    The model: v = κ·R(β)·(v_j + v_{j+1}), one κ and β for all ratios; the residuals are the measured
    moves' direction (degrees) and relative speed against it, as root mean square and worst.
    """

    sector: int
    gain: float  # κ
    gain_sigma: float
    bias_deg: float  # β
    bias_sigma_deg: float
    ratio_min: float
    ratio_max: float
    moves: int
    direction_residual_rms_deg: float
    direction_residual_max_deg: float
    speed_residual_rms: float  # relative
    speed_residual_max: float

    def __post_init__(self) -> None:
        _check_finite(self)


@dataclass(frozen=True)
class SectorFit:
    """A sector's direction and speed at the reference excitation, from all its moves, with standard uncertainties.

    ``offset_deg`` is the direction minus the law's nominal γ_j, in (−180°, 180°].
    """

    sector: int
    direction_deg: float  # [0, 360)
    direction_sigma_deg: float
    speed_um_s: float
    speed_sigma_um_s: float
    moves: int
    samples: int
    offset_deg: float

    def __post_init__(self) -> None:
        _check_finite(self)


@dataclass(frozen=True)
class CalibrationFit:
    """What a calibration run measured: per sector, and how well it fits (``residual_rms_um`` per axis)."""

    sectors: tuple[SectorFit, ...]
    residual_rms_um: float
    closure_um: float  # from where the first move began to where the last one ended
    start_t: float  # when the first segment began (Unix s), as fitted
    moves: tuple[MoveFit, ...] = ()
    pairs: tuple[PairFit, ...] = ()  # none when no pair moves were made

    def __post_init__(self) -> None:
        _check_finite(self)

    @property
    def pair_gain(self) -> tuple[float, ...] | None:
        """κ per pair, in sector order, for ``Calibration(pair_gain=...)``; None unless every pair was measured."""
        return tuple(p.gain for p in self.pairs) if len(self.pairs) == len(self.sectors) else None

    @property
    def pair_bias_deg(self) -> tuple[float, ...] | None:
        return tuple(p.bias_deg for p in self.pairs) if len(self.pairs) == len(self.sectors) else None

    @property
    def pair_ratio_range(self) -> tuple[float, float] | None:
        """The ratios every pair was measured over (the narrowest), for the steered drives."""
        if not self.pairs:
            return None
        return max(p.ratio_min for p in self.pairs), min(p.ratio_max for p in self.pairs)

    @property
    def speeds_um_s(self) -> tuple[float, ...]:
        """Per sector, at the reference excitation: what ``Calibration(speed_um_s=...)`` takes."""
        return tuple(s.speed_um_s for s in self.sectors)

    @property
    def directions_deg(self) -> tuple[float, ...]:
        return tuple(s.direction_deg for s in self.sectors)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (finite numbers, lists): what the daemon stores and its API shows."""
        return {
            "sectors": [asdict(s) for s in self.sectors],
            "residual_rms_um": self.residual_rms_um,
            "closure_um": self.closure_um,
            "start_t": self.start_t,
            "moves": [{**asdict(m), "displacement_um": list(m.displacement_um)} for m in self.moves],
            "pairs": [asdict(p) for p in self.pairs],
        }

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> CalibrationFit:
        """The inverse of ``as_dict``."""
        try:
            sectors = tuple(SectorFit(**s) for s in document["sectors"])
            moves = tuple(
                MoveFit(**{**m, "displacement_um": tuple(m["displacement_um"])}) for m in document.get("moves", ())
            )
            pairs = tuple(PairFit(**p) for p in document.get("pairs", ()))
            return cls(sectors, document["residual_rms_um"], document["closure_um"], document["start_t"], moves, pairs)
        except (KeyError, TypeError) as err:
            raise InputError(f"not a calibration fit: {err}") from err


def _check_finite(result: Any) -> None:
    """Results are stored as JSON and shown over the API: no NaN or infinity may get in."""

    def walk(value: object) -> bool:
        if isinstance(value, float):
            return math.isfinite(value)
        if isinstance(value, tuple):
            return all(walk(v) for v in value)
        return True

    for item in fields(result):
        value = getattr(result, item.name)
        if not walk(value):
            raise InputError(f"{type(result).__name__}.{item.name} must be finite, not {value!r}", field=item.name)


# --- fitting ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Move:
    """A run of moving segments of one leg (one, unless a move was split), on the board's schedule."""

    index: int
    leg: int
    sector: int
    amplitude_v: float
    next_amplitude_v: float  # > 0: a pair move
    frequency_hz: float
    offset_s: float  # its first segment's start, after the first segment's start, by the schedule
    pieces: tuple[tuple[float, float], ...]  # (start after the move's start, duration) per segment, s
    motion_s: float  # Σ durations: the time it moves
    span_s: float  # first start to last end

    def moving_s(self, t: FloatArray, start_t: FloatArray | float) -> FloatArray:
        """How long the robot has moved by ``t`` if the move begins at ``start_t`` (broadcasts)."""
        total = np.zeros(np.broadcast_shapes(np.shape(t), np.shape(start_t)))
        for begin_s, duration_s in self.pieces:
            total += np.clip(t - start_t - begin_s, 0.0, duration_s)
        return total


def _schedule(segments: Sequence[SegmentSpec], dead_time_us: int) -> tuple[list[_Move], float]:
    """The moves and the end of the last segment, in s after the first segment began."""
    moves: list[_Move] = []
    at_s = 0.0
    group: list[tuple[SegmentSpec, float]] = []

    def close() -> None:
        if not group:
            return
        first, first_s = group[0]
        pieces = tuple((start_s - first_s, spec.duration_us / 1e6) for spec, start_s in group)
        last_end = pieces[-1][0] + pieces[-1][1]
        move = _Move(
            len(moves) + 1, first.leg, first.sector, first.amplitude_v, first.next_amplitude_v, first.frequency_hz,
            first_s, pieces, sum(d for _, d in pieces), last_end,
        )  # fmt: skip
        moves.append(move)
        group.clear()

    for spec in segments:
        if spec.duration_us <= 0:
            raise InputError(f"segment of leg {spec.leg} has a duration of {spec.duration_us} µs", field="segments")
        if spec.amplitude_v > 0 or spec.next_amplitude_v > 0:
            head = group[0][0] if group else None
            if head is not None and (
                head.leg, head.sector, head.amplitude_v, head.next_amplitude_v, head.frequency_hz
            ) != (spec.leg, spec.sector, spec.amplitude_v, spec.next_amplitude_v, spec.frequency_hz):  # fmt: skip
                close()
            group.append((spec, at_s))
        else:
            close()
        at_s += (spec.duration_us + dead_time_us) / 1e6
    close()
    return moves, at_s - dead_time_us / 1e6


def _line_fit(s: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Least squares of y ≈ p0 + v·s for each row of ``s`` (k, n) against ``y`` (n, 2).

    Returns p0 (k, 2), v (k, 2), the residual sum of squares over both axes (k,), and n/det (k,):
    the variance factor of v (the closed form of the 2×2 normal equations, vectorised over k).
    """
    n = s.shape[-1]
    y_mean = y.mean(axis=0)
    yc = y - y_mean  # centred: positions far from 0 do not cancel digits
    s_sum = s.sum(axis=-1)
    ss_sum = (s * s).sum(axis=-1)
    det = n * ss_sum - s_sum**2
    sy = s @ yc  # (k, 2)
    ok = det > 1e-12 * max(float(np.max(ss_sum, initial=0.0)), 1e-30) * n
    safe = np.where(ok, det, 1.0)
    v = (n * sy) / safe[:, None]  # Σyc = 0
    p0 = -v * s_sum[:, None] / n
    rss = float((yc * yc).sum()) - (v * sy).sum(axis=-1)
    rss = np.where(ok, np.maximum(rss, 0.0), np.inf)
    return p0 + y_mean, v, rss, np.where(ok, n / safe, np.inf)


def _minimise(cost: Callable[[FloatArray], FloatArray], low: float, high: float, step: float) -> float:
    """The argmin of a piecewise smooth cost on [low, high]: a scan at ``step``, then a bounded refinement."""
    grid = np.linspace(low, high, max(3, math.ceil((high - low) / step) + 1))
    values = cost(grid)
    best = int(np.argmin(values))
    spacing = float(grid[1] - grid[0])
    origin = float(grid[best])
    # searched as an offset from the best grid point: the bounded search's tolerance is relative
    # to |x|, and Unix seconds (~1.8e9) would make that ~30 s
    lo, hi = max(low - origin, -spacing), min(high - origin, spacing)
    if hi - lo <= 1e-9:
        return origin
    found = minimize_scalar(
        lambda x: float(cost(np.array([origin + x]))[0]), bounds=(lo, hi), method="bounded", options={"xatol": 1e-6}
    )
    return origin + float(found.x) if float(found.fun) <= float(values[best]) else origin


def _check_samples(samples: FloatArray) -> FloatArray:
    data = np.asarray(samples, dtype=np.float64)
    if data.ndim != 2 or data.shape[1] < 3:
        raise InputError(f"samples must be an (n, 3) array of t, x_um, y_um, not shape {data.shape}", field="samples")
    data = data[:, :3]
    if not np.all(np.isfinite(data)):
        raise InputError("samples must be finite numbers", field="samples")
    return data[np.argsort(data[:, 0], kind="stable")]


def _find_start(
    moves: Sequence[_Move], end_s: float, data: FloatArray, first_start_t: float | None, uncertainty_s: float
) -> float:
    """When the first segment began: the whole schedule against all the samples, one offset for all.

    Every move gets its own displacement (the model is linear in them), so for a fixed data set the
    residual is smallest where the ramps sit on the steps, and it grows about linearly on either side
    as far as the rests reach: a scan at a fraction of a sample period cannot miss the basin.
    """
    t = data[:, 0]
    dt_s = max(float(np.median(np.diff(t))), 1e-4) if len(t) > 1 else 0.01
    first_s, last_s = moves[0].offset_s, moves[-1].offset_s + moves[-1].span_s
    if first_start_t is None:
        low, high = float(t[0]) - first_s, float(t[-1]) - last_s
        if high < low:
            raise CalibrationDataError(
                f"the samples span {t[-1] - t[0]:.3f} s but the moves take {last_s - first_s:.3f} s: "
                "pass every sample from before the first move to after the last",
                field="samples",
            )
        step = max(dt_s / 2, (high - low) / 2000)
    else:
        guess = finite_number(first_start_t, "first_start_t")
        low, high = guess - uncertainty_s, guess + uncertainty_s
        step = dt_s / 2
    keep = (t >= low + first_s - MAX_REST_USED_S) & (t <= high + end_s + MAX_REST_USED_S)
    t, y = t[keep], data[keep, 1:3]
    if len(t) < MIN_MOVE_SAMPLES:
        raise CalibrationDataError(
            f"only {len(t)} tracker samples around the calibration's time: is the tracker running?", field="samples"
        )

    yc = y - y.mean(axis=0)

    def cost(starts: FloatArray) -> FloatArray:
        out = np.empty(len(starts))
        for i, start in enumerate(starts):
            columns = [np.ones_like(t)] + [m.moving_s(t, start + m.offset_s) / m.motion_s for m in moves]
            design = np.column_stack(columns)
            # the normal equations (columns in [0, 1], well conditioned; a small ridge for a move outside
            # the samples, whose column is constant): an SVD per candidate would cost ten times more
            gram = design.T @ design
            gram[np.diag_indices_from(gram)] += 1e-9 * (1.0 + np.trace(gram))
            coef = np.linalg.solve(gram, design.T @ yc)
            out[i] = float(((yc - design @ coef) ** 2).sum())
        return out

    return _minimise(cost, low, high, step)


@dataclass(frozen=True)
class _Fitted:
    start_t: float
    p0: FloatArray
    v: FloatArray
    v_sigma: float
    samples: int
    residuals: FloatArray  # (n, 2)


def _window(move: _Move, data: FloatArray, window: tuple[float, float]) -> tuple[FloatArray, FloatArray]:
    """The samples' times and positions inside ``window``: enough of them, or an error naming the move."""
    inside = (data[:, 0] >= window[0]) & (data[:, 0] <= window[1])
    if int(np.sum(inside)) < MIN_MOVE_SAMPLES:
        raise CalibrationDataError(
            f"{_move_name(move)}: only {int(np.sum(inside))} tracker samples from t = {window[0]:.3f} to "
            f"{window[1]:.3f} s (at least {MIN_MOVE_SAMPLES} are needed): is the tracker running, and were its "
            "samples passed?",
            field="samples",
        )
    return data[inside, 0], data[inside, 1:3]


def _move_name(move: _Move) -> str:
    what = f"sector {move.sector}" if move.next_amplitude_v <= 0 else f"the pair from sector {move.sector}"
    return f"move {move.index} ({what}, leg {move.leg})"


def _expected_speed_um_s(move: _Move, law: MotionLaw) -> float:
    """What the law expects of the move's excitation, a pair's too."""
    return math.hypot(*law.drive_velocity_um_s(move.sector, move.amplitude_v, move.next_amplitude_v, move.frequency_hz))


def _search_start(move: _Move, t: FloatArray, y: FloatArray, guess_t: float, search_s: float) -> float:
    """The start that fits the window's samples best: for a fixed start the model is linear in (p0, v)."""
    dt_s = max(float(np.median(np.diff(t))), 1e-4)  # repeated time stamps must not make the scan endless

    def cost(starts: FloatArray) -> FloatArray:
        return _line_fit(move.moving_s(t[None, :], starts[:, None]), y)[2]

    return _minimise(cost, guess_t - search_s, guess_t + search_s, min(dt_s / 2, search_s / 2))


def _check_still(move: _Move, t: FloatArray, start_t: float) -> None:
    """The window must show the robot standing before and after the move, or its levels are guesses."""
    s = move.moving_s(t, start_t)
    before, after = int(np.sum(s <= 0.0)), int(np.sum(s >= move.motion_s))
    if before < MIN_STILL_SAMPLES or after < MIN_STILL_SAMPLES:
        side = "before it began" if before < MIN_STILL_SAMPLES else "after it ended"
        raise CalibrationDataError(
            f"{_move_name(move)}: {min(before, after)} tracker samples {side} (at least {MIN_STILL_SAMPLES}): the "
            "tracker must see the robot stand still before and after every move (a longer rest_s helps)",
            field="samples",
        )


def _solve(move: _Move, t: FloatArray, y: FloatArray, start_t: float, noise_um: float) -> _Fitted:
    """(p0, v) by least squares for a move that began at ``start_t``, with v's standard uncertainty."""
    s = move.moving_s(t, start_t)
    p0, v, rss, factor = _line_fit(s[None, :], y)
    if not math.isfinite(float(factor[0])):  # no sample during or after the move: v is not determined
        return _Fitted(start_t, p0[0], np.zeros(2), math.inf, len(t), y - y.mean(axis=0))
    dof = max(2 * len(t) - 5, 1)  # two axes × (p0, v), and t0
    sigma_um = max(noise_um, math.sqrt(float(rss[0]) / dof))
    residuals = y - p0[0] - s[:, None] * v[0]
    return _Fitted(start_t, p0[0], v[0], sigma_um * math.sqrt(float(factor[0])), len(t), residuals)


def _direction_deg(vector: FloatArray) -> float:
    """The angle of ``vector`` in [0, 360): ``%`` alone turns a tiny negative angle into 360.0."""
    angle = math.degrees(math.atan2(float(vector[1]), float(vector[0]))) % 360.0
    return 0.0 if angle >= 360.0 else angle


def _wrap_deg(angle_deg: float) -> float:
    """An angle in (−180°, 180°]."""
    wrapped = math.fmod(angle_deg + 180.0, 360.0)
    wrapped = wrapped + 360.0 if wrapped <= 0.0 else wrapped
    return wrapped - 180.0


def fit_calibration(
    segments: Sequence[SegmentSpec],
    samples: FloatArray,
    *,
    first_start_t: float | None,
    law: MotionLaw,
    dead_time_us: int = 0,
    noise_um: float,
    start_uncertainty_s: float = 0.1,
) -> CalibrationFit:
    """Each sector's direction and reference speed, from the tracker ``samples`` of a run of ``segments``.

    Args:
        segments: as sent, in order; a segment of amplitude > 0 moves, one of 0 V rests. Consecutive
            moving segments of one leg are one move (a split leg).
        samples: (n, 3) t (Unix s, exposure time), x_um, y_um, in the frame the directions are wanted in,
            from before the first move to after the last (dropouts are fine).
        first_start_t: when the board began the first segment, to within ``start_uncertainty_s``;
            None: found by searching all of ``samples`` (slower: pass only the calibration's samples).
        law: the robot's motion law: its sectors, nominal directions, and how speed scales with excitation.
        dead_time_us: the board's time between segments.
        noise_um: the tracker's 1-σ noise per axis: a floor for the uncertainties.

    Raises:
        CalibrationDataError: too few samples around a move, or around the calibration at all.
        SectorDidNotMoveError: a sector whose moves did not move the robot.
        InputError: a sector of ``law`` with no move, or an excitation the law gives no speed for.
    """
    noise = finite_number(noise_um, "noise_um")
    if noise < 0:
        raise InputError("noise_um must be ≥ 0", field="noise_um")
    data = _check_samples(samples)
    moves, end_s = _schedule(segments, dead_time_us)
    moved_sectors = {m.sector for m in moves if m.next_amplitude_v <= 0}
    missing = [j for j in range(1, law.sectors + 1) if j not in moved_sectors]
    if missing:
        raise InputError(
            f"sector{'s' if len(missing) > 1 else ''} {', '.join(map(str, missing))} never moved in these segments: "
            "a calibration needs moves of every sector",
            field="segments",
        )
    for m in moves:
        if _expected_speed_um_s(m, law) <= 0:
            raise InputError(
                f"{_move_name(m)}: the law gives it no speed at {m.amplitude_v:g} V, "
                f"{m.frequency_hz:g} Hz (below its threshold, or not a sector of the robot)",
                field="segments",
            )
    start_t = _find_start(moves, end_s, data, first_start_t, finite_number(start_uncertainty_s, "start_uncertainty_s"))

    fitted: list[_Fitted] = []
    shift_s = 0.0  # how late the board runs against the schedule, from the last move that clearly moved
    previous_end_t = -math.inf
    for k, move in enumerate(moves):
        guess_t = start_t + move.offset_s + shift_s
        gap_after_s = (moves[k + 1].offset_s - move.offset_s - move.span_s) if k + 1 < len(moves) else math.inf
        gap_before_s = (move.offset_s - moves[k - 1].offset_s - moves[k - 1].span_s) if k else math.inf
        search_s = min(LOCAL_SEARCH_S, (gap_after_s - GUARD_S) / 2.5, (gap_before_s - GUARD_S) / 2.5)
        search_s = max(search_s, 1e-6)
        # first on a window that holds the whole move and none of its neighbours' motion for any start
        # within the search, then on the rests around the start found, as far as the neighbours allow
        earliest_t = previous_end_t + GUARD_S
        t, y = _window(move, data, (
            max(earliest_t, guess_t - search_s - MAX_REST_USED_S),
            min(guess_t + move.span_s + search_s + MAX_REST_USED_S,
                guess_t - search_s + move.span_s + gap_after_s - GUARD_S),
        ))  # fmt: skip
        found_t = _search_start(move, t, y, guess_t, search_s)
        if _moved(move, _solve(move, t, y, found_t, noise), law):
            t, y = _window(move, data, (
                max(earliest_t, found_t - MAX_REST_USED_S),
                min(found_t + move.span_s + MAX_REST_USED_S, found_t + move.span_s + gap_after_s - GUARD_S),
            ))  # fmt: skip
            found_t = _search_start(move, t, y, found_t, min(search_s, GUARD_S))
        else:  # a move that did not happen has no start to find, and a wider window could take in the next one
            found_t = guess_t
        _check_still(move, t, found_t)
        fit = _solve(move, t, y, found_t, noise)
        fitted.append(fit)
        if _moved(move, fit, law):
            shift_s = fit.start_t - start_t - move.offset_s
        previous_end_t = fit.start_t + move.span_s

    dead = [(m, f) for m, f in zip(moves, fitted, strict=True) if not _moved(m, f, law)]
    if dead:
        raise _did_not_move(dead, moves)

    move_fits: list[MoveFit] = []
    for m, f in zip(moves, fitted, strict=True):
        speed = float(np.hypot(*f.v))
        # to the reference excitation: a pair's by its first sector's scale (both share the frequency)
        ratio = law.speeds_um_s[m.sector - 1] / law.speed_um_s(m.sector, max(m.amplitude_v, m.next_amplitude_v),
                                                              m.frequency_hz)  # fmt: skip
        move_fits.append(
            MoveFit(
                index=m.index, leg=m.leg, sector=m.sector, start_t=f.start_t, duration_s=m.motion_s,
                displacement_um=(float(f.v[0] * m.motion_s), float(f.v[1] * m.motion_s)),
                displacement_sigma_um=f.v_sigma * m.motion_s, speed_um_s=speed, reference_speed_um_s=speed * ratio,
                direction_deg=_direction_deg(f.v), samples=f.samples,
                residual_rms_um=float(np.sqrt(np.mean(f.residuals**2))),
                amplitude_v=m.amplitude_v, next_amplitude_v=m.next_amplitude_v,
            )
        )  # fmt: skip
    fits = list(zip(move_fits, fitted, strict=True))
    sectors = tuple(
        _combine(j, [(mf, f) for mf, f in fits if mf.sector == j and mf.next_amplitude_v <= 0], law)
        for j in range(1, law.sectors + 1)
    )
    measured = MotionLaw(
        law.sectors, law.alpha_deg, tuple(sf.speed_um_s for sf in sectors), law.reference_amplitude_v,
        law.reference_frequency_hz, law.resonance_hz, law.quality_factor, law.threshold_v,
        directions_deg=tuple(sf.direction_deg for sf in sectors),
    )  # fmt: skip
    pairs = tuple(
        _fit_pair(j, [(mf, f) for mf, f in fits if mf.sector == j and mf.next_amplitude_v > 0], measured, moves)
        for j in range(1, law.sectors + 1)
        if any(mf.sector == j and mf.next_amplitude_v > 0 for mf in move_fits)
    )
    residuals = np.concatenate([f.residuals for f in fitted])
    first, last = fitted[0], fitted[-1]
    end_um = last.p0 + last.v * moves[-1].motion_s
    return CalibrationFit(
        sectors=sectors,
        residual_rms_um=float(np.sqrt(np.mean(residuals**2))),
        closure_um=float(np.hypot(*(end_um - first.p0))),
        start_t=first.start_t - moves[0].offset_s,
        moves=tuple(move_fits),
        pairs=pairs,
    )


def _moved(move: _Move, fit: _Fitted, law: MotionLaw) -> bool:
    """Whether the move's displacement stands out of its uncertainty and is not negligible by the law."""
    distance_um = float(np.hypot(*fit.v)) * move.motion_s
    expected_um = _expected_speed_um_s(move, law) * move.motion_s
    return distance_um >= max(MOVED_SIGMAS * fit.v_sigma * move.motion_s, MOVED_FRACTION * expected_um)


def _did_not_move(dead: Sequence[tuple[_Move, _Fitted]], moves: Sequence[_Move]) -> SectorDidNotMoveError:
    sentences = []
    sectors = sorted({m.sector for m, _ in dead})
    for sector in sectors:
        of_sector = [(m, f) for m, f in dead if m.sector == sector]
        total = sum(1 for m in moves if m.sector == sector)
        worst_m, worst_f = max(of_sector, key=lambda mf: float(np.hypot(*mf[1].v)) * mf[0].motion_s)
        distance_um = float(np.hypot(*worst_f.v)) * worst_m.motion_s
        which = "" if len(of_sector) == total else f" in {len(of_sector)} of its {total} moves"
        sentences.append(
            f"sector {sector} did not move the robot{which} ({distance_um:.2f} µm in {worst_m.motion_s:.2f} s): "
            "is its electrode connected?"
        )
    return SectorDidNotMoveError(" ".join(sentences), sectors=tuple(sectors))


def _fit_pair(
    sector: int, fits: Sequence[tuple[MoveFit, _Fitted]], measured: MotionLaw, moves: Sequence[_Move]
) -> PairFit:
    """κ and β of one pair: v_i ≈ c·s_i in complex numbers (s_i: the superposition of the two sectors'
    measured velocities at move i's amplitudes), c = Σ conj(s_i)·v_i / Σ |s_i|², by least squares."""
    by_index = {m.index: m for m in moves}
    measured_v = np.array([complex(*f.v) for _, f in fits])
    superposed = []
    for mf, _ in fits:
        move = by_index[mf.index]
        first = measured.velocity_um_s(sector, move.amplitude_v, move.frequency_hz)
        second = measured.velocity_um_s(measured.next_sector(sector), move.next_amplitude_v, move.frequency_hz)
        superposed.append(complex(first[0] + second[0], first[1] + second[1]))
    s = np.array(superposed)
    c = complex(np.sum(np.conj(s) * measured_v) / np.sum(np.abs(s) ** 2))
    predicted = c * s
    direction_residual = np.degrees(np.angle(measured_v / predicted))
    speed_residual = np.abs(measured_v) / np.abs(predicted) - 1.0
    n = len(fits)
    # c's uncertainty from the residuals' scatter (2n real equations, 2 unknowns), and never below the
    # moves' own least squares
    misfit = float(np.sum(np.abs(measured_v - predicted) ** 2))
    sigma_v = max(math.sqrt(misfit / max(2 * n - 2, 1)), max(f.v_sigma for _, f in fits))
    sigma_c = sigma_v / math.sqrt(float(np.sum(np.abs(s) ** 2)))
    ratios = [mf.next_amplitude_v / mf.amplitude_v for mf, _ in fits if mf.amplitude_v > 0]
    return PairFit(
        sector=sector,
        gain=abs(c),
        gain_sigma=sigma_c,
        bias_deg=math.degrees(math.atan2(c.imag, c.real)),
        bias_sigma_deg=math.degrees(sigma_c / abs(c)),
        ratio_min=min(ratios),
        ratio_max=max(ratios),
        moves=n,
        direction_residual_rms_deg=float(np.sqrt(np.mean(direction_residual**2))),
        direction_residual_max_deg=float(np.max(np.abs(direction_residual))),
        speed_residual_rms=float(np.sqrt(np.mean(speed_residual**2))),
        speed_residual_max=float(np.max(np.abs(speed_residual))),
    )


def _combine(sector: int, moves: Sequence[tuple[MoveFit, _Fitted]], law: MotionLaw) -> SectorFit:
    """The repeats of one sector: the mean velocity's angle and the mean reference speed, with uncertainties
    from their scatter (std/√n), never below what the moves' least squares allow."""
    n = len(moves)
    ratios = np.array([mf.reference_speed_um_s / mf.speed_um_s for mf, _ in moves])
    v_ref = np.array([f.v for _, f in moves]) * ratios[:, None]
    v_sigma_ref = np.array([f.v_sigma for _, f in moves]) * ratios
    speeds = np.hypot(v_ref[:, 0], v_ref[:, 1])
    mean_v = v_ref.mean(axis=0)
    direction_deg = _direction_deg(mean_v)
    angles_deg = np.array([_wrap_deg(_direction_deg(v) - direction_deg) for v in v_ref])
    scatter_direction = float(np.std(angles_deg, ddof=1)) / math.sqrt(n) if n > 1 else 0.0
    scatter_speed = float(np.std(speeds, ddof=1)) / math.sqrt(n) if n > 1 else 0.0
    ls_direction = math.degrees(float(np.sqrt(np.sum((v_sigma_ref / speeds) ** 2)))) / n
    ls_speed = float(np.sqrt(np.sum(v_sigma_ref**2))) / n
    return SectorFit(
        sector=sector,
        direction_deg=direction_deg,
        direction_sigma_deg=max(scatter_direction, ls_direction),
        speed_um_s=float(speeds.mean()),
        speed_sigma_um_s=max(scatter_speed, ls_speed),
        moves=n,
        samples=sum(mf.samples for mf, _ in moves),
        offset_deg=_wrap_deg(direction_deg - law.direction_deg(sector)),
    )
