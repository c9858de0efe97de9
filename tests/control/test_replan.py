"""Re-planning from wherever the robot is: legs in the planning tube, never further out than the robot, to the goal."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from piezod.control.replan import PlannedLeg, Replanner
from piezod.errors import PlanningError
from piezod.planning.curves import FunctionCurve, ParametricCurve
from piezod.planning.tube import CurveDistance

SINE = FunctionCurve("100*sin(x/100)", -314.159, 314.159)
DIRECTIONS = (45.0, 165.0, 285.0)
EPS_PLAN = 7.5


def distances(curve: FunctionCurve | ParametricCurve, points: np.ndarray) -> np.ndarray:
    return CurveDistance(curve, EPS_PLAN / 50)(points)[0]


def leg_points(legs: list[PlannedLeg], per_leg: int = 40) -> np.ndarray:
    t = np.linspace(0.0, 1.0, per_leg)[:, None]
    starts = [np.array(leg.start_um) for leg in legs]
    return np.concatenate([a + t * (np.array(leg.end_um) - a) for a, leg in zip(starts, legs, strict=True)])


@pytest.fixture(scope="module")
def replanner() -> Replanner:
    return Replanner(SINE, epsilon_plan_um=EPS_PLAN, directions_deg=DIRECTIONS)


def test_from_a_point_inside_the_legs_start_there_and_stay_in_the_planning_tube(replanner: Replanner) -> None:
    here = (-200.0, 100 * math.sin(-2.0) + 3.0)
    replan = replanner.plan_from(here, legs=3)
    assert len(replan.legs) == 3 and replan.legs[0].start_um == here
    for a, b in itertools.pairwise(replan.legs):
        assert a.end_um == b.start_um
    assert distances(SINE, leg_points(list(replan.legs))).max() <= EPS_PLAN * (1 + 1e-6)


def test_from_outside_the_planning_tube_no_leg_goes_further_out_than_the_robot(replanner: Replanner) -> None:
    x = -150.0
    y = 100 * math.sin(x / 100)
    normal = np.array([-math.cos(x / 100), 1.0]) / math.hypot(math.cos(x / 100), 1.0)
    for side in (1.0, -1.0):
        here = (x + side * 9.0 * normal[0], y + side * 9.0 * normal[1])  # 9 µm off: past ε_plan = 7.5
        replan = replanner.plan_from(here, legs=3)
        assert replan.foot.distance_um == pytest.approx(9.0, abs=1e-6)
        assert replan.legs[0].start_um == here
        assert distances(SINE, leg_points(list(replan.legs))).max() <= 9.0 + 1e-6
        # and the robot is brought back: the last leg ends inside the planning tube
        assert distances(SINE, np.array([replan.legs[-1].end_um]))[0] <= EPS_PLAN * (1 + 1e-6)


def test_replanning_from_each_leg_end_reaches_the_goal_inside_the_tube(replanner: Replanner) -> None:
    here, near = (-314.159, -EPS_PLAN), None
    driven = []
    for _ in range(500):
        replan = replanner.plan_from(here, near, legs=2)
        if not replan.legs:
            break
        driven.append(replan.legs[0])
        here, near = replan.legs[0].end_um, replan.foot.q
        if replan.reached and len(replan.legs) == 1:
            break
    assert replan.reached
    assert distances(SINE, leg_points(driven)).max() <= EPS_PLAN * (1 + 1e-6)
    assert math.dist(driven[-1].end_um, replanner.goal_um) <= EPS_PLAN * (1 + 1e-6)


def test_the_approach_ends_at_the_goal_and_stays_in_the_tube(replanner: Replanner) -> None:
    goal = replanner.goal_um
    for offset in ((-6.0, -3.0), (-2.0, 4.0), (1.0, -5.0)):
        here = (goal[0] + offset[0], goal[1] + offset[1])
        legs = replanner.approach(here, 10.0)
        assert 1 <= len(legs) <= 2 and legs[0].start_um == here
        assert legs[-1].end_um == pytest.approx(goal)
        assert all(leg.approach for leg in legs)
        assert distances(SINE, leg_points(legs)).max() <= 10.0


def test_a_foot_point_is_found_near_the_last_one_on_a_curve_that_passes_near_itself() -> None:
    # a hairpin: the way out and the way back 4 µm apart, nearer than the robot is to either at the bend
    hairpin = ParametricCurve("100*cos(t)", "2*sin(t)", 0.0, 6.0)
    replanner = Replanner(hairpin, epsilon_plan_um=1.0, directions_deg=DIRECTIONS)
    out_q = 0.5
    x, y, *_ = hairpin.point_at(out_q)
    point = (x, y + 2.5)  # nearer the branch on the way back than this one's foot... and on the way out
    near = replanner.foot(point, near_q=out_q)
    anywhere = replanner.foot(point)
    assert abs(near.q - out_q) < 0.2  # the branch the robot is on
    assert anywhere.distance_um <= near.distance_um  # the global nearest may be the other branch


def test_the_sign_rules_may_stay_the_calibrations_while_the_legs_go_where_the_robot_moves() -> None:
    # a sector 1 measured 5° past the vertical: by its own signs it moves left, and the right branch of
    # y = x² has no sector left to climb it (the method loops); ruled as calibrated (90°), the legs climb it
    # along 95°, and stay in the tube
    parabola = FunctionCurve("100*((x/100)**2)", -165.0, 150.0)
    measured = (95.0, 210.0, 330.0)
    replanner = Replanner(parabola, epsilon_plan_um=EPS_PLAN, directions_deg=measured)

    def reaches_the_goal() -> bool:
        here = (60.0, 36.0)
        try:
            for _ in range(200):
                replan = replanner.plan_from(here, legs=1)
                if replan.reached:
                    return True
                here = replan.legs[0].end_um
        except PlanningError:
            return False
        return False

    assert not reaches_the_goal()
    replanner.set_directions(measured, rules_deg=(90.0, 210.0, 330.0))
    here, legs = (60.0, 36.0), []
    for _ in range(200):
        replan = replanner.plan_from(here, legs=1)
        if not replan.legs:
            break
        legs.append(replan.legs[0])
        here = replan.legs[0].end_um
        if replan.reached:
            break
    assert replan.reached and {leg.sector for leg in legs} >= {1}
    for leg in legs:  # along the measured directions (a leg's end is refined on the boundary to about 1e-8 µm)
        angle = math.degrees(math.atan2(leg.end_um[1] - leg.start_um[1], leg.end_um[0] - leg.start_um[0])) % 360
        assert leg.length_um < 0.01 or math.isclose(angle, measured[leg.sector - 1], abs_tol=1e-3), (leg, angle)
    assert distances(parabola, leg_points(legs)).max() <= EPS_PLAN * (1 + 1e-6)
