"""Calibrating pair drives: the fit finds the emulator's interaction factor and angular bias, and with them where
every pair drive really moves the robot, within 1°.

The robot here is the emulator's motion model (``piezod.emulator.motion``: the true sector directions and the
pairs' non-ideality, with per-segment noise), sampled as a 100 Hz tracker would see it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pytest
from numpy.typing import NDArray

from piezod.emulator.motion import MotionConfig, MotionModel
from piezod.segments import Calibration, SegmentSpec
from piezod.tracking.calibration import (
    PAIR_RATIOS,
    CalibrationFit,
    calibration_moves,
    calibration_segments,
    fit_calibration,
    nominal_pair_directions_deg,
    usable_pair_ratios,
)

NOISE_UM = 0.02
NOMINAL = Calibration(sectors=3, alpha_deg=0.0, speed_um_s=(200.0,), threshold_v=5.0)
TRUTH = MotionConfig(
    sectors=3, alpha_deg=0.0, speed_um_s=(210.0, 185.0, 200.0), threshold_v=5.0,
    direction_offset_deg=(0.0, 3.0, -2.0), pair_interaction=(0.85, 0.8, 0.9), pair_bias_deg=(3.0, -2.5, 1.5),
    speed_scatter=0.01, direction_scatter_deg=0.2, slip_um=0.01,
)  # fmt: skip


def simulate(
    segments: Sequence[SegmentSpec], model: MotionModel, rng: np.random.Generator, start_t: float
) -> NDArray[np.float64]:
    """Tracker samples (t, x_um, y_um) of the emulated robot executing ``segments`` back to back from ``start_t``."""
    t, position = start_t, np.zeros(2)
    starts, durations, begins, velocities, ends = [], [], [], [], []
    for spec in segments:
        velocity, slip = model.segment_motion(spec.sector, spec.amplitude_v, spec.frequency_hz, spec.next_amplitude_v)
        duration_s = spec.duration_us / 1e6
        starts.append(t)
        durations.append(duration_s)
        begins.append(position)
        velocities.append(np.array(velocity))
        moved = np.array(velocity) * duration_s
        position = position + moved + (np.array(slip) if np.any(moved) else 0.0)
        ends.append(position)
        t += duration_s
    start, duration, begin, velocity_um_s, end = map(np.array, (starts, durations, begins, velocities, ends))
    times = start_t - 1.0 + np.arange(int((t - start_t + 2.0) * 100.0)) / 100.0 + rng.uniform(0.0, 0.01)
    index = np.searchsorted(start, times, side="right") - 1
    xy = np.zeros((len(times), 2))
    after = index >= 0
    i = index[after]
    elapsed = times[after] - start[i]
    xy[after] = np.where((elapsed < duration[i])[:, None], begin[i] + velocity_um_s[i] * elapsed[:, None], end[i])
    return np.column_stack((times, xy + rng.normal(0.0, NOISE_UM, xy.shape)))


def calibrate(seed: int, truth: MotionConfig = TRUTH) -> tuple[CalibrationFit, list[SegmentSpec]]:
    rng = np.random.default_rng(seed)
    moves = calibration_moves(
        NOMINAL.directions_deg, move_um=10.0, repeats=4, rest_s=0.2,
        pair_directions_deg=lambda ratio: nominal_pair_directions_deg(NOMINAL, ratio), pair_ratios=PAIR_RATIOS,
    )  # fmt: skip
    segments = calibration_segments(moves, NOMINAL)
    start_t = 1_765_800_000.0 + rng.uniform(0.0, 1000.0)
    samples = simulate(segments, MotionModel(dataclasses.replace(truth, seed=seed)), rng, start_t)
    fit = fit_calibration(segments, samples, first_start_t=start_t + 0.02, law=NOMINAL.law, noise_um=NOISE_UM)
    return fit, segments


def measured(fit: CalibrationFit) -> Calibration:
    """The calibration the daemon puts in force after this fit."""
    range_ = fit.pair_ratio_range
    assert range_ is not None
    return dataclasses.replace(
        NOMINAL, direction_deg=fit.directions_deg, speed_um_s=fit.speeds_um_s, pair_gain=fit.pair_gain,
        pair_bias_deg=fit.pair_bias_deg, pair_ratio_range=range_,
    )  # fmt: skip


def true_direction_deg(model: MotionModel, sector: int, amplitude_v: float, next_amplitude_v: float) -> float:
    vx, vy = model.true_velocity_um_s(sector, amplitude_v, 25_000.0, next_amplitude_v)
    return math.degrees(math.atan2(vy, vx))


def test_the_pattern_measures_each_pair_at_each_ratio_and_closes() -> None:
    _, segments = calibrate(0)
    pairs = [s for s in segments if s.paired]
    assert len(pairs) == 3 * len(PAIR_RATIOS)
    ratios = sorted({round(s.next_amplitude_v / s.amplitude_v, 2) for s in pairs})
    assert ratios == [0.25, 0.5, 1.0, 2.0, 4.0]
    assert all(max(s.amplitude_v, s.next_amplitude_v) == 40.0 for s in pairs)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_fit_recovers_every_pair_drive_within_one_degree(seed: int) -> None:
    fit, _ = calibrate(seed)
    model = MotionModel(TRUTH)
    assert len(fit.pairs) == 3
    for pair, gain, bias in zip(fit.pairs, TRUTH.pair_interaction, TRUTH.pair_bias_deg, strict=True):
        assert pair.gain == pytest.approx(gain, rel=0.03)
        assert pair.bias_deg == pytest.approx(bias, abs=0.6)
        assert (pair.ratio_min, pair.ratio_max) == pytest.approx((0.25, 4.0))
        assert pair.direction_residual_rms_deg < 0.5  # the model holds: κ and β do not depend on the ratio here
    law = measured(fit).law
    # where each pair drive moves the robot, by the measured calibration, against the emulator's truth: at the
    # ratios measured and between them
    for sector in (1, 2, 3):
        for ratio in (0.25, 0.35, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 4.0):
            first, second = (40.0, round(40.0 * ratio, 1)) if ratio <= 1 else (round(40.0 / ratio, 1), 40.0)
            vx, vy = law.drive_velocity_um_s(sector, first, second, 25_000.0)
            error = (math.degrees(math.atan2(vy, vx)) - true_direction_deg(model, sector, first, second) + 180) % 360
            assert abs(error - 180) < 1.0, (sector, ratio, error - 180)
            true_speed = math.hypot(*model.true_velocity_um_s(sector, first, 25_000.0, second))
            assert math.hypot(vx, vy) == pytest.approx(true_speed, rel=0.03)


def test_a_pattern_of_single_sectors_only_has_no_pair_model() -> None:
    rng = np.random.default_rng(4)
    segments = calibration_segments(calibration_moves(NOMINAL.directions_deg, move_um=10.0, repeats=2, rest_s=0.2),
                                    NOMINAL)  # fmt: skip
    samples = simulate(segments, MotionModel(TRUTH), rng, 1_765_800_000.0)
    fit = fit_calibration(segments, samples, first_start_t=1_765_800_000.0, law=NOMINAL.law, noise_um=NOISE_UM)
    assert fit.pairs == () and fit.pair_gain is None and fit.pair_ratio_range is None


def test_a_pair_fit_is_json_ready_and_reads_back() -> None:
    fit, _ = calibrate(5)
    again = CalibrationFit.from_dict(fit.as_dict())
    assert again == fit
    assert again.moves[-1].next_amplitude_v > 0


def test_a_model_that_does_not_hold_shows_in_the_residuals() -> None:
    """A robot whose pairs interact differently at each ratio: one κ and β cannot fit them, and the fit says so."""

    class RatioDependent(MotionModel):
        def true_velocity_um_s(
            self, sector: int, amplitude_v: float, frequency_hz: float, next_amplitude_v: float = 0.0
        ) -> tuple[float, float]:
            vx, vy = super().true_velocity_um_s(sector, amplitude_v, frequency_hz, next_amplitude_v)
            if next_amplitude_v <= 0 or amplitude_v <= 0:
                return vx, vy
            turn = math.radians(6.0 * math.log2(next_amplitude_v / amplitude_v))  # ±12° at the ends of the range
            return vx * math.cos(turn) - vy * math.sin(turn), vx * math.sin(turn) + vy * math.cos(turn)

    rng = np.random.default_rng(6)
    moves = calibration_moves(
        NOMINAL.directions_deg, move_um=10.0, repeats=2, rest_s=0.2,
        pair_directions_deg=lambda ratio: nominal_pair_directions_deg(NOMINAL, ratio), pair_ratios=PAIR_RATIOS,
    )  # fmt: skip
    segments = calibration_segments(moves, NOMINAL)
    samples = simulate(segments, RatioDependent(TRUTH), rng, 1_765_800_000.0)
    fit = fit_calibration(segments, samples, first_start_t=1_765_800_000.0, law=NOMINAL.law, noise_um=NOISE_UM)
    assert all(p.direction_residual_max_deg > 8.0 for p in fit.pairs)


def test_ratios_that_leave_a_sector_below_its_threshold_are_not_measured() -> None:
    """At 40 V with a 5 V threshold, 0.01 would drive the weaker sector at 0.4 V: a single sector's move."""
    assert usable_pair_ratios([0.01, 0.25, 1.0, 4.0, 100.0], NOMINAL) == [0.25, 1.0, 4.0]
    low = dataclasses.replace(NOMINAL, amplitude_v=5.5)  # the weaker at 5.1 V at least: 0.93 to 1.08
    assert usable_pair_ratios(PAIR_RATIOS, low) == [1.0]
