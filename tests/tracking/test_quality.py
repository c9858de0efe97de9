"""The verdict on a job: distances as the tube check measures them, ε plus three sigma of the tracker's noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from piezod.planning.curves import FunctionCurve, ParametricCurve
from piezod.tracking.quality import NOISE_SIGMAS, Quality, assess, deviations


def samples_along(xy: np.ndarray) -> np.ndarray:
    t = 1000.0 + np.arange(len(xy)) * 0.01
    return np.column_stack((t, xy, np.arange(len(xy))))


def test_a_path_on_the_curve_is_in_the_tube() -> None:
    x = np.linspace(-1, 1, 201)
    quality, found = assess(FunctionCurve("x**2", -1, 1), 0.05, samples_along(np.column_stack((x, x**2))),
                            noise_um=0.0, source="tracker")  # fmt: skip
    assert quality.in_tube and quality.fraction_in_tube == 1.0
    assert quality.max_deviation_um < 1e-9 and quality.end_error_um < 1e-12
    assert found.arc_um[0] == pytest.approx(0.0) and found.arc_um[-1] == pytest.approx(2.9578857, rel=1e-6)


def test_one_sample_beyond_epsilon_plus_three_sigma_leaves_the_tube() -> None:
    circle = ParametricCurve("cos(t)", "sin(t)", 0, math.pi)
    angles = np.linspace(0, math.pi, 101)
    radii = np.full(101, 1.0)
    radii[40] = 1.0 + 0.1 + NOISE_SIGMAS * 0.01 + 1e-3  # just outside
    radii[60] = 1.0 - 0.1 - NOISE_SIGMAS * 0.01 + 1e-3  # just inside
    xy = np.column_stack((radii * np.cos(angles), radii * np.sin(angles)))
    quality, found = assess(circle, 0.1, samples_along(xy), noise_um=0.01, source="tracker")
    assert not quality.in_tube
    assert quality.max_deviation_um == pytest.approx(0.131, abs=1e-9)
    assert quality.fraction_in_tube == pytest.approx(100 / 101)
    assert quality.worst_t == pytest.approx(1000.4)
    assert found.arc_um[40] == pytest.approx(angles[40], abs=1e-6)
    assert quality.rms_deviation_um == pytest.approx(math.sqrt((0.131**2 + 0.129**2) / 101), rel=1e-6)


def test_end_error_is_to_the_curves_end() -> None:
    quality, _ = assess(FunctionCurve("0*x", 0, 10), 1.0, samples_along(np.array([[0.0, 0.0], [9.0, 0.5]])),
                        noise_um=0.05, source="board")  # fmt: skip
    assert quality.end_error_um == pytest.approx(math.hypot(1.0, 0.5))
    assert Quality.from_dict(quality.as_dict()) == quality and quality.source == "board"


def test_no_samples_no_verdict() -> None:
    with pytest.raises(ValueError):
        assess(FunctionCurve("x", 0, 1), 0.1, np.empty((0, 4)), noise_um=0.0, source="tracker")
    assert len(deviations(FunctionCurve("x", 0, 1), 0.1, np.empty((0, 2))).distance_um) == 0
