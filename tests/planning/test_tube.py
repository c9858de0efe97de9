"""The independent tube check must catch legs that leave the tube, however briefly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from piezod.planning.curves import FunctionCurve, ParametricCurve
from piezod.planning.tube import CurveDistance, check_path


def test_distance_to_a_circle_is_exact() -> None:
    circle = ParametricCurve("cos(t)", "sin(t)", 0, 2 * math.pi)
    distance = CurveDistance(circle, 0.01)
    points = np.array([[0.0, 0.5], [2.0, 0.0], [0.3, -0.4], [-1.1, 0.0]])
    d, _ = distance(points)
    assert np.allclose(d, [0.5, 1.0, 0.5, 0.1], atol=1e-12)


def test_distance_beyond_the_ends_is_to_the_end_points() -> None:
    line = FunctionCurve("0*x", 0, 1)
    d, q = CurveDistance(line, 0.01)(np.array([[-0.3, 0.4], [1.5, 0.0]]))
    assert np.allclose(d, [0.5, 0.5], atol=1e-12)
    assert np.allclose(q, [0.0, 1.0])


def test_a_chord_across_a_bend_is_caught_at_its_middle() -> None:
    # both ends on the curve y = x², the middle of the chord 0.25 above the vertex
    curve = FunctionCurve("x**2", -1, 1)
    report = check_path(curve, np.array([[-0.5, 0.25]]), np.array([[0.5, 0.25]]), 0.1)
    assert not report.inside()
    assert report.max_distance == pytest.approx(0.25, abs=1e-9)
    assert report.worst_leg == 1


def test_a_tiny_excursion_between_samples_is_found() -> None:
    # a leg that grazes outside the tube by 1e-7 for a stretch much shorter than the sampling
    curve = FunctionCurve("0*x", 0, 10)
    eps = 0.1
    bump = eps + 1e-7
    report = check_path(curve, np.array([[1.0, 0.0], [5.0, bump]]), np.array([[5.0, bump], [9.0, 0.0]]), eps)
    assert not report.inside(1e-9)
    assert report.max_distance == pytest.approx(bump, abs=1e-12)


def test_goal_normal() -> None:
    curve = FunctionCurve("0*x", 0, 1)
    before = check_path(curve, np.array([[0.0, 0.0]]), np.array([[0.9, 0.0]]), 0.1)
    after = check_path(curve, np.array([[0.0, 0.0]]), np.array([[1.05, 0.0]]), 0.1)
    assert not before.crosses_goal_normal
    assert after.crosses_goal_normal
