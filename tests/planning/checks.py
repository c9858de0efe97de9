"""Shared checks for every plan a test makes: the independent tube check and the plan's own invariants."""

from __future__ import annotations

import math

import numpy as np

from piezod.planning.curves import Curve
from piezod.planning.plan import Plan, PlanStatus
from piezod.planning.switching_leg import plan_switching_legs
from piezod.planning.tube import check_path


def assert_valid_plan(curve: Curve, plan: Plan) -> None:
    """Every leg within ε of the true curve (1e-9 relative), connected, and ending where its status says."""
    eps = plan.settings.epsilon
    report = check_path(curve, plan.starts, plan.ends, eps)
    assert report.inside(1e-9), (
        f"leg {report.worst_leg} strays {report.max_distance:.17g} from the curve, ε = {eps} "
        f"(excess {report.max_excess:.3g})"
    )
    assert len(plan.legs) == plan.switching_points
    for i, leg in enumerate(plan.legs):
        assert leg.index == i + 1
        assert 1 <= leg.sector <= plan.settings.sectors
        assert leg.length > 0
        assert math.isclose(leg.length, math.dist(leg.start, leg.end), rel_tol=1e-12)
        # every leg runs along its sector's direction γ_j (eq. 5)
        gamma = math.radians(plan.settings.sector_angles_deg()[leg.sector - 1])
        direction = np.subtract(leg.end, leg.start) / leg.length
        assert np.allclose(direction, (math.cos(gamma), math.sin(gamma)), atol=1e-9)
    if plan.status is PlanStatus.REACHED:
        assert plan.switching_points > 0
        assert report.crosses_goal_normal, "a reached plan must end past the goal's normal"
    else:
        assert plan.reason, "a plan that did not reach the goal must say why"


def plan_checked(curve: Curve, **kwargs: object) -> Plan:
    plan = plan_switching_legs(curve, **kwargs)  # type: ignore[arg-type]
    assert_valid_plan(curve, plan)
    return plan
