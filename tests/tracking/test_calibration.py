"""Calibration from a tracker: the pattern closes, and the fit finds the directions and speeds a simulated robot has.

The robot here is simulated in the test (``simulate``): segments back to back from a start time
with dead time, true directions = nominal + offsets, true speeds by ``piezod.physics.MotionLaw``,
per-segment speed and direction scatter and a slip at each segment's end, a 100 Hz tracker with
Gaussian noise and dropout, and a start time the fit is told only to ±50 ms.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pytest
from numpy.typing import NDArray

from firmware_protocol import MAX_SEGMENT_DURATION_US
from firmware_protocol.can_codec import decode_payload, encode_payload
from firmware_protocol.messages import Segment
from piezod.errors import InputError, ParameterError
from piezod.physics import MotionLaw
from piezod.segments import Calibration, SegmentSpec
from piezod.tracking.calibration import (
    CalibrationDataError,
    CalibrationFit,
    CalibrationMove,
    SectorDidNotMoveError,
    calibration_moves,
    calibration_segments,
    closing_lengths_um,
    fit_calibration,
)

NOISE_UM = 0.02
NOMINAL = Calibration(sectors=3, alpha_deg=0.0, speed_um_s=(200.0,))
OFFSETS_DEG = (0.0, 4.0, -3.0)
TRUE_SPEEDS_UM_S = (210.0, 180.0, 200.0)


@dataclass(frozen=True)
class Robot:
    """The truth: a law (speeds at the reference excitation), direction offsets, and per-segment noise."""

    law: MotionLaw
    offsets_deg: tuple[float, ...] = (0.0, 0.0, 0.0)
    speed_scatter: float = 0.01
    direction_scatter_deg: float = 0.2
    slip_um: float = 0.02

    def direction_deg(self, sector: int) -> float:
        return self.law.direction_deg(sector) + self.offsets_deg[sector - 1]


def simulate(
    segments: Sequence[SegmentSpec],
    robot: Robot,
    rng: np.random.Generator,
    *,
    start_t: float,
    dead_time_us: int = 0,
    noise_um: float = NOISE_UM,
    dropout: float = 0.1,
    rate_hz: float = 100.0,
    margin_s: float = 1.0,
    waits_s: dict[int, float] | None = None,
) -> NDArray[np.float64]:
    """Tracker samples (t, x_um, y_um) of ``robot`` executing ``segments`` back to back from ``start_t``.

    ``waits_s``: segment index (0-based) → how long the board waited before it (its queue ran dry).
    """
    starts, durations, begins, velocities, ends = [], [], [], [], []
    t, position = start_t, np.zeros(2)
    for k, spec in enumerate(segments):
        t += (waits_s or {}).get(k, 0.0)
        speed = robot.law.speed_um_s(spec.sector, spec.amplitude_v, spec.frequency_hz)
        velocity, slip = np.zeros(2), np.zeros(2)
        if speed > 0:
            speed *= max(0.0, 1.0 + rng.normal(0.0, robot.speed_scatter))
            angle = math.radians(robot.direction_deg(spec.sector) + rng.normal(0.0, robot.direction_scatter_deg))
            velocity = speed * np.array([math.cos(angle), math.sin(angle)])
            slip = rng.normal(0.0, robot.slip_um, 2)
        duration_s = spec.duration_us / 1e6
        starts.append(t)
        durations.append(duration_s)
        begins.append(position)
        velocities.append(velocity)
        position = position + velocity * duration_s + slip  # the slip lands as the segment ends
        ends.append(position)
        t += duration_s + dead_time_us / 1e6
    start, duration = np.array(starts), np.array(durations)
    begin, velocity_um_s, end = np.array(begins), np.array(velocities), np.array(ends)
    count = int((t - start_t + 2 * margin_s) * rate_hz)
    times = start_t - margin_s + rng.uniform(0.0, 1.0 / rate_hz) + np.arange(count) / rate_hz
    index = np.searchsorted(start, times, side="right") - 1
    xy = np.zeros((count, 2))
    after = index >= 0
    i = index[after]
    elapsed = times[after] - start[i]
    xy[after] = np.where((elapsed < duration[i])[:, None], begin[i] + velocity_um_s[i] * elapsed[:, None], end[i])
    xy += rng.normal(0.0, noise_um, xy.shape)
    kept = rng.random(count) >= dropout
    return np.column_stack((times, xy))[kept]


def nominal_directions(calibration: Calibration) -> list[float]:
    return [calibration.law.direction_deg(j) for j in range(1, calibration.sectors + 1)]


def angle_error_deg(a_deg: float, b_deg: float) -> float:
    return (a_deg - b_deg + 180.0) % 360.0 - 180.0


def run(
    seed: int,
    robot: Robot,
    *,
    calibration: Calibration = NOMINAL,
    directions_deg: Sequence[float] | None = None,
    move_um: float = 10.0,
    repeats: int = 4,
    rest_s: float = 0.2,
    dead_time_us: int = 0,
    known_start: bool = True,
) -> tuple[CalibrationFit, list[SegmentSpec]]:
    rng = np.random.default_rng(seed)
    directions = nominal_directions(calibration) if directions_deg is None else list(directions_deg)
    moves = calibration_moves(directions, move_um=move_um, repeats=repeats, rest_s=rest_s)
    segments = calibration_segments(moves, calibration)
    start_t = 1_765_800_000.0 + rng.uniform(0.0, 1000.0)
    samples = simulate(segments, robot, rng, start_t=start_t, dead_time_us=dead_time_us)
    told = start_t + rng.uniform(-0.05, 0.05) if known_start else None  # the host knows it only roughly
    fit = fit_calibration(segments, samples, first_start_t=told, law=calibration.law, dead_time_us=dead_time_us,
                          noise_um=NOISE_UM)  # fmt: skip
    assert fit.start_t == pytest.approx(start_t, abs=1e-3)
    return fit, segments


def errors(fit: CalibrationFit, robot: Robot) -> list[tuple[float, float, float, float]]:
    """Per sector: direction error (°), its z, speed error (relative), its z."""
    out = []
    for s in fit.sectors:
        direction = angle_error_deg(s.direction_deg, robot.direction_deg(s.sector))
        true_speed = robot.law.speeds_um_s[s.sector - 1]
        speed = s.speed_um_s - true_speed
        out.append((direction, direction / s.direction_sigma_deg, speed / true_speed, speed / s.speed_sigma_um_s))
    return out


OFFSET_ROBOT = Robot(MotionLaw(3, 0.0, TRUE_SPEEDS_UM_S), OFFSETS_DEG)


# --- the pattern ----------------------------------------------------------------------------------


def test_three_sectors_at_120_degrees_close_with_equal_moves() -> None:
    assert closing_lengths_um([0.0, 120.0, 240.0], move_um=10.0) == pytest.approx((10.0, 10.0, 10.0), abs=1e-6)
    moves = calibration_moves([0.0, 120.0, 240.0], move_um=10.0, repeats=2, rest_s=0.3)
    assert [m.sector for m in moves] == [1, 2, 3, 1, 2, 3]
    assert all(m.rest_s == 0.3 for m in moves)


@pytest.mark.parametrize("directions", [[0.0, 100.0, 230.0], [10.0, 80.0, 200.0, 300.0], [0.0, 180.0]])
def test_uneven_directions_close_with_lengths_above_half_a_move(directions: list[float]) -> None:
    lengths = np.array(closing_lengths_um(directions, move_um=10.0))
    units = np.array([[math.cos(math.radians(d)), math.sin(math.radians(d))] for d in directions])
    assert np.all(lengths >= 5.0 - 1e-9)
    assert np.hypot(*(lengths @ units)) < 1e-2
    assert np.mean(lengths) == pytest.approx(10.0, rel=0.5)


def test_directions_that_cannot_close_get_as_close_as_they_can() -> None:
    directions = [0.0, 20.0, 40.0]  # one half-plane: no non-negative lengths close
    lengths = np.array(closing_lengths_um(directions, move_um=10.0))
    units = np.array([[math.cos(math.radians(d)), math.sin(math.radians(d))] for d in directions])
    assert lengths == pytest.approx([5.0, 5.0, 5.0], abs=0.01)
    assert np.hypot(*(lengths @ units)) < np.hypot(*(np.full(3, 10.0) @ units))


def test_a_pattern_refuses_what_it_cannot_plan() -> None:
    with pytest.raises(ParameterError):
        calibration_moves([0.0], move_um=10.0, repeats=1, rest_s=0.2)
    with pytest.raises(ParameterError):
        calibration_moves([0.0, 120.0, 240.0], move_um=0.0, repeats=1, rest_s=0.2)
    with pytest.raises(ParameterError):
        calibration_moves([0.0, 120.0, 240.0], move_um=10.0, repeats=0, rest_s=0.2)
    with pytest.raises(ParameterError):
        calibration_moves([0.0, 120.0, 240.0], move_um=10.0, repeats=1, rest_s=0.0)
    with pytest.raises(ParameterError):
        calibration_moves([0.0, math.nan, 240.0], move_um=10.0, repeats=1, rest_s=0.2)
    with pytest.raises(ParameterError):
        CalibrationMove(0, 10.0, 0.2)


def test_segments_move_then_rest_at_zero_volts_with_long_rests_split() -> None:
    moves = [CalibrationMove(1, 10.0, 0.2), CalibrationMove(2, 5.0, 2.5)]
    specs = calibration_segments(moves, NOMINAL)
    assert specs[0] == SegmentSpec(1, 40.0, 25_000, 50_000, 1)  # 10 µm at 200 µm/s
    assert specs[1] == SegmentSpec(1, 0.0, 25_000, 200_000, 1)
    assert specs[2] == SegmentSpec(2, 40.0, 25_000, 25_000, 2)
    rests = specs[3:]
    assert len(rests) == 3 and all(r.amplitude_v == 0.0 and r.leg == 2 and r.sector == 2 for r in rests)
    assert sum(r.duration_us for r in rests) == 2_500_000
    assert max(r.duration_us for r in rests) <= MAX_SEGMENT_DURATION_US


def test_a_move_longer_than_a_segment_or_on_a_missing_sector_is_refused() -> None:
    with pytest.raises(ParameterError, match="move_um"):
        calibration_segments([CalibrationMove(1, 1000.0, 0.2)], NOMINAL)  # 5 s at 200 µm/s
    with pytest.raises(ParameterError, match="sector 4"):
        calibration_segments([CalibrationMove(4, 10.0, 0.2)], NOMINAL)


def test_a_zero_volt_rest_is_encodable_and_moves_nothing() -> None:
    segment = Segment(seq=7, sector=2, amplitude_v=0.0, frequency_hz=25_000, duration_us=MAX_SEGMENT_DURATION_US)
    assert decode_payload(Segment, encode_payload(segment)) == segment
    assert NOMINAL.law.speed_um_s(2, 0.0, 25_000) == 0.0
    assert replace(NOMINAL.law, threshold_v=5.0).speed_um_s(2, 0.0, 25_000) == 0.0


# --- the fit ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(20))
def test_offsets_and_speeds_are_recovered_within_half_a_degree_and_three_percent(seed: int) -> None:
    fit, _ = run(seed, OFFSET_ROBOT)
    assert [s.sector for s in fit.sectors] == [1, 2, 3]
    for s, (direction, _, speed, _) in zip(fit.sectors, errors(fit, OFFSET_ROBOT), strict=True):
        assert abs(direction) < 0.5, (s.sector, direction)
        assert abs(speed) < 0.03, (s.sector, speed)
        assert s.moves == 4 and s.samples > 4 * 30
        assert s.offset_deg == pytest.approx(OFFSETS_DEG[s.sector - 1], abs=0.5)
    assert fit.residual_rms_um == pytest.approx(NOISE_UM, rel=0.3)
    # the pattern closes by the nominal calibration; the true robot (offsets, 10 % speed errors) strays
    # a little per repeat, but far less than a move
    assert fit.closure_um < 0.5 * 10.0
    assert fit.speeds_um_s == pytest.approx(TRUE_SPEEDS_UM_S, rel=0.03)


def test_the_reported_sigmas_are_plausible_over_many_seeds() -> None:
    found = np.array([e for seed in range(20) for e in errors(run(seed, OFFSET_ROBOT)[0], OFFSET_ROBOT)])
    z = np.abs(found[:, [1, 3]]).ravel()
    # four repeats give a scatter with 3 degrees of freedom: |t₃| > 4 in ~3 % of the cases
    assert np.mean(z <= 4.0) >= 0.9
    assert 0.4 <= float(np.median(z)) <= 1.4  # neither far too large nor far too small


def test_an_exact_robot_closes_its_pattern() -> None:
    robot = Robot(NOMINAL.law)
    fit, _ = run(3, robot)
    assert fit.closure_um < 0.1 * 10.0
    assert max(abs(e[0]) for e in errors(fit, robot)) < 0.5


def test_the_start_is_found_from_the_data_when_not_given() -> None:
    fit, _ = run(5, OFFSET_ROBOT, known_start=False)
    for direction, _, speed, _ in errors(fit, OFFSET_ROBOT):
        assert abs(direction) < 0.5 and abs(speed) < 0.03


def test_dead_time_between_segments_is_allowed_for() -> None:
    fit, _ = run(6, OFFSET_ROBOT, dead_time_us=3_000)
    for direction, _, speed, _ in errors(fit, OFFSET_ROBOT):
        assert abs(direction) < 0.5 and abs(speed) < 0.03


def test_a_queue_that_ran_dry_delays_the_moves_after_it() -> None:
    moves = calibration_moves(nominal_directions(NOMINAL), move_um=10.0, repeats=4, rest_s=0.2)
    segments = calibration_segments(moves, NOMINAL)
    rng = np.random.default_rng(14)
    waits_s = {4: 0.06, 13: 0.03}  # before move 3 and in the rest after move 7
    samples = simulate(segments, OFFSET_ROBOT, rng, start_t=3000.0, waits_s=waits_s)
    fit = fit_calibration(segments, samples, first_start_t=3000.02, law=NOMINAL.law, noise_um=NOISE_UM)
    late_s = [m.start_t - 3000.0 - 0.25 * (m.index - 1) for m in fit.moves]
    assert late_s == pytest.approx([0.0] * 2 + [0.06] * 5 + [0.09] * 5, abs=1e-3)
    for direction, _, speed, _ in errors(fit, OFFSET_ROBOT):
        assert abs(direction) < 0.5 and abs(speed) < 0.03


def test_uneven_directions_are_found_and_their_pattern_closes() -> None:
    # a plate whose sectors point at 0°, 100° and 230° (at the nominal speed, so that the pattern
    # planned with those directions really closes): found against the even spread
    offsets = (0.0, -20.0, -10.0)
    robot = Robot(MotionLaw(3, 0.0, (200.0, 200.0, 200.0)), offsets)
    fit, segments = run(8, robot, directions_deg=[0.0, 100.0, 230.0])
    lengths = {s.leg: s.duration_us * 200e-6 for s in segments if s.amplitude_v > 0}
    assert len(set(round(v, 3) for v in lengths.values())) > 1  # not equal moves
    assert fit.closure_um < 0.1 * 10.0
    for s, (direction, _, speed, _) in zip(fit.sectors, errors(fit, robot), strict=True):
        assert abs(direction) < 0.5 and abs(speed) < 0.03
        assert s.offset_deg == pytest.approx(offsets[s.sector - 1], abs=0.5)


def test_the_speed_is_scaled_to_the_reference_excitation() -> None:
    # driven at 30 V, 26 kHz; the law's reference is 40 V at 25 kHz, where the truth's speeds are given
    calibration = Calibration(sectors=3, speed_um_s=(200.0,), amplitude_v=30.0, frequency_hz=26_000)
    truth = MotionLaw(3, 0.0, TRUE_SPEEDS_UM_S)
    assert truth.speed_um_s(1, 30.0, 26_000) < 0.7 * TRUE_SPEEDS_UM_S[0]  # far from the reference
    robot = Robot(truth, OFFSETS_DEG)
    fit, segments = run(9, robot, calibration=calibration)
    assert all(s.amplitude_v in (0.0, 30.0) and s.frequency_hz == 26_000 for s in segments)
    for s, (_, _, speed, _) in zip(fit.sectors, errors(fit, robot), strict=True):
        assert abs(speed) < 0.03, s
    measured = fit.moves[0]
    assert measured.speed_um_s == pytest.approx(truth.speed_um_s(1, 30.0, 26_000), rel=0.05)
    assert measured.reference_speed_um_s == pytest.approx(TRUE_SPEEDS_UM_S[0], rel=0.05)


def test_rests_at_zero_volts_do_not_count_as_moves() -> None:
    fit, segments = run(10, OFFSET_ROBOT)
    assert sum(1 for s in segments if s.amplitude_v == 0.0) == 12
    assert len(fit.moves) == 12 and all(s.moves == 4 for s in fit.sectors)
    # a 0 V segment on sector 3 is no move of sector 3
    specs = calibration_segments([CalibrationMove(1, 10.0, 0.2), CalibrationMove(2, 10.0, 0.2)], NOMINAL)
    specs.append(SegmentSpec(3, 0.0, 25_000, 200_000, 3))
    samples = simulate(specs, OFFSET_ROBOT, np.random.default_rng(0), start_t=1000.0)
    with pytest.raises(InputError, match="sector 3 never moved"):
        fit_calibration(specs, samples, first_start_t=1000.0, law=NOMINAL.law, noise_um=NOISE_UM)


@pytest.mark.parametrize("known_start", [True, False])
def test_a_dead_sector_is_refused_by_name(known_start: bool) -> None:
    robot = Robot(MotionLaw(3, 0.0, (210.0, 0.0, 200.0)), OFFSETS_DEG)
    message = r"sector 2 did not move the robot \(0\.0\d µm in 0\.05 s\)"
    with pytest.raises(SectorDidNotMoveError, match=message) as err:
        run(11, robot, known_start=known_start)
    assert err.value.sectors == (2,)
    assert "is its electrode connected?" in str(err.value)
    assert isinstance(err.value, InputError)


def test_too_few_samples_are_refused() -> None:
    moves = calibration_moves(nominal_directions(NOMINAL), move_um=10.0, repeats=1, rest_s=0.2)
    segments = calibration_segments(moves, NOMINAL)
    samples = simulate(segments, OFFSET_ROBOT, np.random.default_rng(1), start_t=1000.0)
    with pytest.raises(CalibrationDataError, match="tracker"):
        fit_calibration(segments, samples[:3], first_start_t=1000.0, law=NOMINAL.law, noise_um=NOISE_UM)
    gap = (samples[:, 0] < 1000.12) | (samples[:, 0] > 1000.48)  # nothing from the middle of the rest before move 2
    with pytest.raises(CalibrationDataError, match="move 2"):
        fit_calibration(segments, samples[gap], first_start_t=1000.0, law=NOMINAL.law, noise_um=NOISE_UM)
    with pytest.raises(InputError, match="samples"):
        fit_calibration(segments, samples[:, :2], first_start_t=1000.0, law=NOMINAL.law, noise_um=NOISE_UM)


def test_the_fit_is_json_ready_and_reads_back() -> None:
    fit, _ = run(12, OFFSET_ROBOT)
    document = json.loads(json.dumps(fit.as_dict(), allow_nan=False))
    assert document == fit.as_dict()
    assert CalibrationFit.from_dict(document) == fit
    assert document["sectors"][1]["sector"] == 2 and len(document["moves"]) == 12


def test_twelve_moves_at_100_hz_fit_in_well_under_a_second() -> None:
    rng = np.random.default_rng(13)
    moves = calibration_moves(nominal_directions(NOMINAL), move_um=10.0, repeats=4, rest_s=0.2)
    segments = calibration_segments(moves, NOMINAL)
    samples = simulate(segments, OFFSET_ROBOT, rng, start_t=2000.0)
    began = time.perf_counter()
    fit_calibration(segments, samples, first_start_t=2000.03, law=NOMINAL.law, noise_um=NOISE_UM)
    assert time.perf_counter() - began < 0.5
