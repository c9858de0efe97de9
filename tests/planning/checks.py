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
        # every leg runs along its sector's direction γ_j (eq. 5): its end lies on the sector's
        # ray from its start, to round-off
        gamma = math.radians(plan.settings.sector_angles_deg()[leg.sector - 1])
        dx, dy = np.subtract(leg.end, leg.start)
        scale = 1.0 + max(abs(v) for v in (*leg.start, *leg.end))
        assert abs(math.cos(gamma) * dy - math.sin(gamma) * dx) <= 1e-12 * scale, f"leg {leg.index} off its ray"
        assert math.cos(gamma) * dx + math.sin(gamma) * dy > 0, f"leg {leg.index} runs backwards"
    if plan.status is PlanStatus.REACHED:
        assert plan.switching_points > 0
        assert report.crosses_goal_normal, "a reached plan must end past the goal's normal"
    else:
        assert plan.reason, "a plan that did not reach the goal must say why"


def plan_checked(curve: Curve, **kwargs: object) -> Plan:
    plan = plan_switching_legs(curve, **kwargs)  # type: ignore[arg-type]
    assert_valid_plan(curve, plan)
    return plan
