"""Re-planning the rest of a curve from where the robot is: the paper's method as a feedback law.

The switching leg method chooses each leg from the current point alone, so a plan can be
restarted from any point: from where the robot is measured to be instead of where the plan
assumed it would be. ``Replanner`` does that quickly and in constant time, whatever the job's
length: it samples the curve once (coarsely, for foot points and distances), and each re-plan
plans only a few legs ahead on a window of the curve around the robot's foot point, which is
all a closed loop needs before it re-plans again.

A robot can be outside the planning tube (the tube of ``epsilon_plan``, narrower than the
job's ε by the closed loop's margin) when a re-plan starts: its errors are what the margin is
for. Then the leg is planned from the point of the planning tube's boundary nearest to the
robot and driven, parallel, from the robot itself (the same sector for the same time): that
leg lies within the robot's present distance of the curve, so a re-plan never plans the robot
further out than it already is, and the next one starts back inside.

At the goal the paper's method stops once the foot point crosses the goal's normal, anywhere
within ε of the goal. A closed loop can do better, so ``approach`` adds at most two legs to
the goal itself (the two sectors whose directions enclose the way there) when they stay
inside the tube; the closed loop repeats them until the robot is at the goal.

Pure: numpy in, legs out; no I/O.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from piezod.errors import PiezodError, PlanningError
from piezod.planning.curves import Curve, Derivatives, sample_curve
from piezod.planning.plan import PlanStatus
from piezod.planning.switching_leg import SAMPLES_PER_EPSILON, plan_switching_legs

FloatArray = NDArray[np.float64]

#: samples per ε of the coarse sampling used for foot points and distances
FOOT_SAMPLES_PER_EPSILON = 2
#: how far around the last foot point a foot point is searched, in ε of arc length (plus twice the way from it)
FOOT_WINDOW_EPSILONS = 20.0
#: a re-plan's window: this much arc length behind the foot point and (at first) ahead of it, in ε
WINDOW_BEHIND_EPSILONS = 3.0
WINDOW_AHEAD_EPSILONS = 40.0
#: a leg ending this close (in ε of arc) to a window's end that is not the goal is left for the next re-plan
WINDOW_END_EPSILONS = 2.0
#: a point nearer the curve than this fraction of the planning tube's ε is planned from as it is; one further
#: out gets the parallel leg, planned from the boundary (the planner refuses a start outside by more than 1e-9)
INSIDE = 1.0 - 1e-6
#: Gauss-Newton steps refining a foot point from the sampled polyline's (each one scalar evaluation)
FOOT_NEWTON_STEPS = 4
#: the steps and bisections that find where a kept sector's ray leaves the planning tube
RAY_STEPS = 80
RAY_BISECTIONS = 12
#: a kept sector's ray shorter than this (in ε) to the boundary is no leg: the method chooses anew
MIN_KEPT_FRACTION = 0.05


@dataclass(frozen=True)
class PlannedLeg:
    sector: int  # 1-based
    start_um: tuple[float, float]
    end_um: tuple[float, float]
    approach: bool = False  # one of the legs to the goal itself, after the method's stop rule

    @property
    def length_um(self) -> float:
        return math.dist(self.start_um, self.end_um)


@dataclass(frozen=True)
class Foot:
    q: float  # curve parameter of the foot point
    point_um: tuple[float, float]
    distance_um: float
    at_goal: bool  # the foot point is the goal: the method's stop rule holds


@dataclass(frozen=True)
class Replan:
    legs: tuple[PlannedLeg, ...]
    reached: bool  # the last leg crosses the goal's normal (approach legs may follow)
    foot: Foot  # the foot point of the point planned from


def _window(curve: Curve, q_start: float, q_end: float) -> Curve:
    """``curve`` over ``[q_start, q_end]``, a part of its range: what a re-plan samples.

    A shallow copy keeps every attribute the planner reads of the curve's own kind; validation is
    skipped (the whole curve was validated when the job was planned, and it costs more than the plan).
    """
    window = copy.copy(curve)
    window.q_start, window.q_end = q_start, q_end
    window.validate = _no_warnings  # type: ignore[method-assign]
    return window


def _no_warnings(q: FloatArray, values: Derivatives) -> list[str]:
    return []


class Replanner:
    """Plans a few legs ahead from any point near ``curve``, in the tube of ``epsilon_plan_um``."""

    def __init__(
        self,
        curve: Curve,
        *,
        epsilon_plan_um: float,
        directions_deg: Sequence[float],
        step_um: float | None = None,
    ) -> None:
        if epsilon_plan_um <= 0:
            raise PlanningError(f"the planning tube must be wider than 0, not {epsilon_plan_um:g} µm")
        self.curve = curve
        self.eps = epsilon_plan_um
        self.set_directions(directions_deg)
        self.step_um = step_um
        coarse = sample_curve(curve, epsilon_plan_um / FOOT_SAMPLES_PER_EPSILON)
        self.q, self.x, self.y, self.arc = coarse.q, coarse.x, coarse.y, coarse.arc
        self.goal_um = (float(self.x[-1]), float(self.y[-1]))

    def set_directions(self, directions_deg: Sequence[float], rules_deg: Sequence[float] | None = None) -> None:
        """Where the sectors point, for the legs planned from now on (a closed loop learns it as it goes), and
        where the method's sign rules take them to point (by default the same: see ``plan_switching_legs``)."""
        self.rule_directions_deg = tuple(float(d) for d in rules_deg) if rules_deg is not None else None
        self.directions_deg = tuple(float(d) for d in directions_deg)
        self.units = [(math.cos(math.radians(g)), math.sin(math.radians(g))) for g in self.directions_deg]

    # --- foot points -----------------------------------------------------------------------------------

    def foot(self, point_um: tuple[float, float], near_q: float | None = None) -> Foot:
        """The nearest point of the curve to ``point_um``, searched around ``near_q`` (the last one known)
        so that a curve passing near itself does not make the robot jump ahead or back along it."""
        px, py = point_um
        if near_q is None:
            lo, hi = 0, len(self.q) - 1
        else:
            centre = int(np.clip(np.searchsorted(self.q, near_q), 0, len(self.q) - 1))
            # the foot can be no further along the curve than the point is from the last foot (and a little)
            away = math.hypot(px - self.x[centre], py - self.y[centre])
            reach = FOOT_WINDOW_EPSILONS * self.eps + 2.0 * away
            lo = int(np.searchsorted(self.arc, self.arc[centre] - reach, side="left"))
            hi = int(np.searchsorted(self.arc, self.arc[centre] + reach, side="right"))
            lo, hi = max(lo, 0), min(max(hi, lo + 1), len(self.q) - 1)
        d2 = (self.x[lo : hi + 1] - px) ** 2 + (self.y[lo : hi + 1] - py) ** 2
        k = lo + int(np.argmin(d2))
        q = self._refine_foot(px, py, k)
        x, y, *_ = self.curve.point_at(q)
        q_end = self.curve.q_end
        return Foot(q, (x, y), math.hypot(px - x, py - y), q >= q_end - 1e-12 * max(1.0, abs(q_end)))

    def _refine_foot(self, px: float, py: float, k: int) -> float:
        """The foot point between the neighbours of sample ``k``: projected on the sampled polyline, then
        Gauss-Newton steps on the exact curve (scalar evaluations: a re-plan asks for hundreds of these)."""
        last = len(self.q) - 1
        best_q, best_d2 = float(self.q[k]), math.inf
        for i in (k - 1, k):
            if not 0 <= i < last:
                continue
            ax, ay, bx, by = self.x[i], self.y[i], self.x[i + 1], self.y[i + 1]
            ex, ey = bx - ax, by - ay
            length2 = ex * ex + ey * ey
            t = min(max(((px - ax) * ex + (py - ay) * ey) / length2, 0.0), 1.0) if length2 > 0 else 0.0
            d2 = (ax + t * ex - px) ** 2 + (ay + t * ey - py) ** 2
            if d2 < best_d2:
                best_q, best_d2 = float(self.q[i] + t * (self.q[i + 1] - self.q[i])), d2
        lo, hi = float(self.q[max(k - 1, 0)]), float(self.q[min(k + 1, last)])
        q = best_q
        for _ in range(FOOT_NEWTON_STEPS):
            x, y, dx, dy = self.curve.point_at(q)
            speed2 = dx * dx + dy * dy
            if speed2 <= 0:
                break
            q_next = min(max(q - ((x - px) * dx + (y - py) * dy) / speed2, lo), hi)
            if abs(q_next - q) <= 1e-13 * max(1.0, abs(q)):
                return q_next
            q = q_next
        return q

    def arc_um(self, q: float) -> float:
        """How far along the curve (arc length from its start) parameter ``q`` lies."""
        return float(np.interp(q, self.q, self.arc))

    def distance(self, point_um: tuple[float, float], near_q: float | None = None) -> float:
        return self.foot(point_um, near_q).distance_um

    # --- re-planning ---------------------------------------------------------------------------------

    def plan_from(
        self, point_um: tuple[float, float], near_q: float | None = None, legs: int = 3, *, keep_sector: int = 0
    ) -> Replan:
        """Up to ``legs`` legs from ``point_um`` along the rest of the curve (fewer at the goal).

        ``keep_sector``: the sector the robot is driving now, kept to the planning tube's boundary if its
        ray from here makes progress along the curve inside the tube. The method switches only at the
        boundary: a correction in the middle of a leg shifts the leg, it does not add a switch.

        Raises:
            PlanningError: no leg can be planned from here (the method is stuck, or the point is
                further than the window reaches).
        """
        foot = self.foot(point_um, near_q)
        planned: list[PlannedLeg] = []
        here, here_foot = point_um, foot
        reached = foot.at_goal
        if keep_sector and not reached and foot.distance_um < self.eps * INSIDE:
            kept = self._ray_exit(point_um, keep_sector, foot)
            if kept is not None:
                end, end_foot = kept
                planned.append(PlannedLeg(keep_sector, point_um, end))
                here, here_foot, reached = end, end_foot, end_foot.at_goal
        while len(planned) < legs and not reached:
            if here_foot.distance_um >= self.eps * INSIDE:
                leg, reached = self._parallel_leg(here, here_foot)
                planned.append(leg)
            else:
                more, reached = self._inside(here, here_foot.q, legs - len(planned))
                planned += more
            here = planned[-1].end_um
            here_foot = self.foot(here, here_foot.q)
        return Replan(tuple(planned), reached, foot)

    def _ray_exit(
        self, point_um: tuple[float, float], sector: int, foot: Foot
    ) -> tuple[tuple[float, float], Foot] | None:
        """Where the ray of ``sector`` from ``point_um`` (inside) leaves the planning tube, if it gets there
        making progress along the curve; None if it leaves at once, goes back, or runs past the window.

        The distance to the curve changes no faster than the ray moves, so each step may be as long as
        the way left to the boundary (and never shorter than ε/8): few steps, then a bisection.
        """
        ux, uy = self.units[sector - 1]
        t, here = 0.0, foot
        limit = WINDOW_AHEAD_EPSILONS * self.eps
        for _ in range(RAY_STEPS):
            step = max(self.eps - here.distance_um, self.eps / 8)
            ahead = self.foot((point_um[0] + (t + step) * ux, point_um[1] + (t + step) * uy), here.q)
            if ahead.distance_um >= self.eps or ahead.at_goal:
                lo, hi = t, t + step
                for _ in range(RAY_BISECTIONS):
                    mid = 0.5 * (lo + hi)
                    probe = self.foot((point_um[0] + mid * ux, point_um[1] + mid * uy), here.q)
                    lo, hi = (lo, mid) if probe.distance_um >= self.eps or probe.at_goal else (mid, hi)
                end = (point_um[0] + hi * ux, point_um[1] + hi * uy)
                end_foot = self.foot(end, here.q)
                if hi < MIN_KEPT_FRACTION * self.eps or end_foot.q <= foot.q:
                    return None  # leaves at once, or the sector no longer leads along the curve
                return end, end_foot
            t += step
            here = ahead
            if t > limit:
                return None
        return None

    def _parallel_leg(self, point_um: tuple[float, float], foot: Foot) -> tuple[PlannedLeg, bool]:
        """From outside the planning tube: the leg planned from its boundary's nearest point, driven from here."""
        fx, fy = foot.point_um
        scale = self.eps / foot.distance_um  # on the boundary: the planner takes its contact from there
        boundary = (fx + (point_um[0] - fx) * scale, fy + (point_um[1] - fy) * scale)
        legs, reached = self._inside(boundary, foot.q, 1)
        first = legs[0]
        shift = (point_um[0] - boundary[0], point_um[1] - boundary[1])
        end = (first.end_um[0] + shift[0], first.end_um[1] + shift[1])
        return PlannedLeg(first.sector, point_um, end), reached

    def _inside(self, point_um: tuple[float, float], foot_q: float, legs: int) -> tuple[list[PlannedLeg], bool]:
        """The method's own legs from a point of the planning tube, on a window of the curve ahead of it."""
        c = self.curve
        behind = WINDOW_BEHIND_EPSILONS * self.eps
        ahead = WINDOW_AHEAD_EPSILONS * self.eps
        arc_here = float(np.interp(foot_q, self.q, self.arc))
        q_lo = max(c.q_start, float(np.interp(arc_here - behind, self.arc, self.q)))
        while True:
            q_hi = min(c.q_end, float(np.interp(arc_here + ahead, self.arc, self.q)))
            is_goal = q_hi >= c.q_end
            window = _window(c, q_lo, q_hi)
            try:
                plan = plan_switching_legs(
                    window,
                    epsilon=self.eps,
                    alpha_deg=0.0,
                    sectors=len(self.directions_deg),
                    start=point_um,
                    step=self.step_um,
                    max_legs=legs,
                    samples=sample_curve(window, self.eps / SAMPLES_PER_EPSILON),
                    directions_deg=self.directions_deg,
                    rule_directions_deg=self.rule_directions_deg,
                )
            except PiezodError as err:
                where = f"({point_um[0]:.3f}, {point_um[1]:.3f}) µm"
                raise PlanningError(f"no leg can be planned from {where}: {err}") from err
            if plan.status is PlanStatus.STUCK and not plan.switching_points:
                raise PlanningError(f"no leg can be planned from ({point_um[0]:.3f}, {point_um[1]:.3f}) µm: "
                                    f"{plan.reason}")  # fmt: skip
            out: list[PlannedLeg] = []
            end_arc_limit = float(np.interp(q_hi, self.q, self.arc)) - WINDOW_END_EPSILONS * self.eps
            for sector, start, end in zip(plan.sectors, plan.starts, plan.ends, strict=True):
                if not is_goal and float(np.interp(self.foot((end[0], end[1]), foot_q).q, self.q, self.arc)) > (
                    end_arc_limit
                ):
                    break  # the window's end cap shaped it: the next re-plan plans it on a window further on
                out.append(PlannedLeg(int(sector), (float(start[0]), float(start[1])), (float(end[0]), float(end[1]))))
            if out:
                reached = is_goal and len(out) == plan.switching_points and plan.status is PlanStatus.REACHED
                return out, reached
            if is_goal:
                raise PlanningError(f"no leg can be planned from ({point_um[0]:.3f}, {point_um[1]:.3f}) µm: "
                                    f"{plan.reason}")  # fmt: skip
            ahead *= 4.0  # a leg nearly along the curve: look further

    # --- the goal --------------------------------------------------------------------------------------

    def approach(
        self, point_um: tuple[float, float], epsilon_um: float, near_q: float | None = None
    ) -> list[PlannedLeg]:
        """At most two legs from ``point_um`` to the goal, by the two sectors that enclose the way there,
        in the order that strays least from the curve; none if both orders would leave ``epsilon_um``."""
        gx, gy = self.goal_um
        wx, wy = gx - point_um[0], gy - point_um[1]
        if math.hypot(wx, wy) <= 1e-9 * max(1.0, epsilon_um):
            return []
        best: tuple[float, list[PlannedLeg]] | None = None
        for i, j in _enclosing_pairs(self.units, (wx, wy)):
            a, b = _decompose(self.units[i], self.units[j], (wx, wy))
            for first, second, la in ((i, j, a), (j, i, b)):
                u = self.units[first]
                corner = (point_um[0] + la * u[0], point_um[1] + la * u[1])
                worst = max(
                    self._max_distance(point_um, corner, near_q), self._max_distance(corner, self.goal_um, near_q)
                )
                if worst <= epsilon_um and (best is None or worst < best[0]):
                    legs = [
                        PlannedLeg(first + 1, point_um, corner, True),
                        PlannedLeg(second + 1, corner, self.goal_um, True),
                    ]
                    best = (worst, [leg for leg in legs if leg.length_um > 1e-9 * max(1.0, epsilon_um)])
        return best[1] if best is not None else []

    def _max_distance(self, a: tuple[float, float], b: tuple[float, float], near_q: float | None) -> float:
        pieces = max(2, math.ceil(math.dist(a, b) / (0.25 * self.eps)))
        worst = 0.0
        for t in np.linspace(0.0, 1.0, pieces + 1):
            worst = max(worst, self.distance((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])), near_q))
        return worst


def _enclosing_pairs(units: Sequence[tuple[float, float]], way: tuple[float, float]) -> list[tuple[int, int]]:
    """Pairs of sectors, neighbours in angle, whose directions enclose ``way`` (a cone of positive combinations)."""
    angles = sorted(range(len(units)), key=lambda j: math.atan2(units[j][1], units[j][0]))
    pairs = []
    for n, i in enumerate(angles):
        j = angles[(n + 1) % len(angles)]
        a, b = _decompose(units[i], units[j], way)
        if a >= -1e-12 and b >= -1e-12 and math.isfinite(a) and math.isfinite(b):
            pairs.append((i, j))
    return pairs


def _decompose(u: tuple[float, float], v: tuple[float, float], w: tuple[float, float]) -> tuple[float, float]:
    """a, b with a·u + b·v = w (NaN when u and v are parallel)."""
    det = u[0] * v[1] - u[1] * v[0]
    if abs(det) < 1e-12:
        return math.nan, math.nan
    return (w[0] * v[1] - w[1] * v[0]) / det, (u[0] * w[1] - u[1] * w[0]) / det
