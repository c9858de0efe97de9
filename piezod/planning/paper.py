"""The paper's examples: Table 1's four curves and Fig. 5's grid over α and ε.

The start and end points of the paper's Fig. 4 are lost; the domains below are
the ones that reproduce Table 1 under our reading of the method (see the README).
The paper's published sector sequences are kept here only to print them beside
ours; what ``piezod paper`` shows is always planned afresh.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from piezod.planning.curves import FunctionCurve, sample_curve
from piezod.planning.plan import Plan
from piezod.planning.switching_leg import SAMPLES_PER_EPSILON, plan_switching_legs


@dataclass(frozen=True)
class PaperCase:
    """One curve of Table 1, with the domain that reproduces it."""

    label: str
    expr: str
    alpha_deg: float
    x_start: float
    x_end: float
    epsilon: float = 0.1
    sectors: int = 3

    def curve(self) -> FunctionCurve:
        return FunctionCurve(self.expr, self.x_start, self.x_end)

    def plan(self) -> Plan:
        return plan_switching_legs(self.curve(), epsilon=self.epsilon, alpha_deg=self.alpha_deg, sectors=self.sectors)


TABLE1_CASES: tuple[PaperCase, ...] = (
    PaperCase("y = x², α = 90°", "x**2", 90.0, -1.65, 1.5),
    PaperCase("y = √x, α = 45°", "sqrt(x)", 45.0, 0.5, 3.5),
    PaperCase("y = sin x, α = 45°", "sin(x)", 45.0, -math.pi, math.pi),
    PaperCase("y = sin³x, α = 60°", "sin(x)**3", 60.0, 0.0, 11 * math.pi / 6),
)

#: Table 1 as printed in the paper (sector j for i = 1..n), for comparison only.
PUBLISHED_TABLE1: dict[str, tuple[int, ...]] = {
    TABLE1_CASES[0].label: (3, 2) * 9 + (3, 1) * 9,
    TABLE1_CASES[1].label: (1, 3) * 7 + (1,),
    TABLE1_CASES[2].label: (1, 3) * 19,
    TABLE1_CASES[3].label: (1, 3) * 17 + (1,),
}

FIG5_ALPHAS_DEG: tuple[float, ...] = (45.0, 60.0, 90.0)
FIG5_EPSILONS: tuple[float, ...] = (0.08, 0.1, 0.12)


def table1() -> list[tuple[PaperCase, Plan]]:
    return [(case, case.plan()) for case in TABLE1_CASES]


def format_table1(results: Sequence[tuple[PaperCase, Plan]]) -> str:
    """Table 1 as the paper prints it (i and j per column), with n and agreement with the paper."""
    lines = ["Table 1. Power actuator number j which must be active to move on (ε = 0.1, m = 3)", ""]
    header = "".join(f"{case.label:^22}" for case, _ in results)
    lines.append(header)
    lines.append("".join(f"{'i':>8}{'j':>6}{'':8}" for _ in results))
    longest = max(plan.switching_points for _, plan in results)
    for i in range(longest):
        cells = []
        for _, plan in results:
            if i < plan.switching_points:
                cells.append(f"{i + 1:>8}{plan.sectors[i]:>6}{'':8}")
            else:
                cells.append(" " * 22)
        lines.append("".join(cells).rstrip())
    lines.append("")
    for case, plan in results:
        published = PUBLISHED_TABLE1[case.label]
        verdict = "same as the paper" if plan.sector_sequence == published else "DIFFERS from the paper"
        lines.append(
            f"{case.label}: x from {case.x_start:.6g} to {case.x_end:.6g}, n = {plan.switching_points} "
            f"({plan.status}), {verdict} (paper: n = {len(published)})"
        )
    return "\n".join(lines)


def fig5_grid(
    alphas_deg: Sequence[float] = FIG5_ALPHAS_DEG, epsilons: Sequence[float] = FIG5_EPSILONS
) -> dict[tuple[float, float], Plan]:
    """n for y = x² on Table 1's domain over α × ε: the paper's Fig. 5."""
    case = TABLE1_CASES[0]
    curve = case.curve()
    grid: dict[tuple[float, float], Plan] = {}
    for epsilon in epsilons:
        samples = sample_curve(curve, epsilon / SAMPLES_PER_EPSILON)
        for alpha in alphas_deg:
            grid[(alpha, epsilon)] = plan_switching_legs(
                curve, epsilon=epsilon, alpha_deg=alpha, sectors=case.sectors, samples=samples
            )
    return grid


def format_fig5(grid: dict[tuple[float, float], Plan]) -> str:
    alphas = sorted({a for a, _ in grid})
    epsilons = sorted({e for _, e in grid})
    case = TABLE1_CASES[0]
    lines = [
        f"Fig. 5. Switching points n for y = x², x from {case.x_start:g} to {case.x_end:g}, m = {case.sectors}",
        "",
        "         " + "".join(f"ε = {e:<8g}" for e in epsilons),
    ]
    for alpha in alphas:
        row = "".join(f"{grid[(alpha, e)].switching_points:<12}" for e in epsilons)
        lines.append(f"α = {alpha:>3g}° " + row)
    statuses = {str(p.status) for p in grid.values()}
    lines.append("")
    lines.append(f"every plan: {', '.join(sorted(statuses))}")
    lines.extend(describe_trends(grid))
    return "\n".join(lines)


def describe_trends(grid: dict[tuple[float, float], Plan]) -> list[str]:
    """Say, from the numbers, whether n falls as ε grows and as α grows (the paper's claims)."""
    alphas = sorted({a for a, _ in grid})
    epsilons = sorted({e for _, e in grid})

    def trend(values: list[int]) -> str:
        pairs = list(itertools.pairwise(values))
        if all(b < a for a, b in pairs):
            return "falls"
        if all(b <= a for a, b in pairs):
            return "does not rise"
        if all(b > a for a, b in pairs):
            return "rises"
        if all(b >= a for a, b in pairs):
            return "does not fall"
        return "is not monotonic"

    lines = []
    for alpha in alphas:
        values = [grid[(alpha, e)].switching_points for e in epsilons]
        lines.append(f"at α = {alpha:g}°, n {trend(values)} as ε grows: {values}")
    for epsilon in epsilons:
        values = [grid[(a, epsilon)].switching_points for a in alphas]
        lines.append(f"at ε = {epsilon:g}, n {trend(values)} as α grows: {values}")
    return lines
