"""Single, pair and steered drives, measured: legs, path, time on the robot and how far the robot really strays.

    .venv/bin/python bench/drives_bench.py               # Table 1's four curves and a 2 mm curve
    .venv/bin/python bench/drives_bench.py --markdown    # the README's table

For each curve and each choice of drives (``single``: the paper's method; ``pairs``: and neighbouring pairs at
equal amplitudes; ``steered``: and any direction between two neighbours within the calibrated ratios), the plan
is made for a robot whose pair drives were calibrated (interaction κ = 0.85, bias β = +3°), and then:

- **legs**, the **path length**, and the **planning time** (best of 3, the curve's sampling included), with the
  independent tube check (``check_path``) on every plan;
- **time on the robot**: the plan's segments, each with the board's dead time between segments (``--dead-time-us``,
  500 µs: the piezo ringing down and up again at a switch);
- the **true max deviation** from the curve in an emulated run (the emulator's own execution log, in µm): once by a
  robot that moves exactly as calibrated, and once by a lab-typical one (speed scatter 2 %, direction scatter 0.5°
  per segment, open loop, 5 seeds: the worst).

And the **planning cost per leg** on a long curve (y = sin x over 20 periods, ε = 0.1), where the fixed cost of
sampling the curve is shared by many legs: each drive's time per leg against single's.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

from piezod.emulator.trial import emulate_plan, motion_for
from piezod.planning.curves import FunctionCurve, sample_curve
from piezod.planning.drives import DriveMode
from piezod.planning.paper import TABLE1_CASES
from piezod.planning.plan import Plan, PlanStatus
from piezod.planning.switching_leg import SAMPLES_PER_EPSILON, plan_switching_legs
from piezod.planning.tube import check_path
from piezod.segments import Calibration, plan_segments, summarise

PAIR_GAIN, PAIR_BIAS_DEG = 0.85, 3.0
SEEDS = 5


@dataclass(frozen=True)
class Case:
    label: str
    expr: str
    x_start: float
    x_end: float
    alpha_deg: float
    epsilon_um: float

    def curve(self) -> FunctionCurve:
        return FunctionCurve(self.expr, self.x_start, self.x_end)


@dataclass(frozen=True)
class Row:
    case: str
    drives: str
    legs: int
    pair_legs: int
    length_um: float
    planning_ms: float
    inside: bool
    time_s: float
    exact_um: float
    noisy_um: float
    epsilon_um: float


def cases() -> list[Case]:
    table1 = [Case(c.label, c.expr, c.x_start, c.x_end, c.alpha_deg, c.epsilon) for c in TABLE1_CASES]
    return [*table1, Case("2 mm: y = 150 sin(x/250)", "150*sin(x/250)", 0.0, 1500.0, 0.0, 10.0)]


def calibration_for(case: Case, dead_time_us: int) -> Calibration:
    return Calibration(
        sectors=3, alpha_deg=case.alpha_deg, speed_um_s=(200.0,), threshold_v=5.0, dead_time_us=dead_time_us,
        pair_gain=(PAIR_GAIN,) * 3, pair_bias_deg=(PAIR_BIAS_DEG,) * 3,
    )  # fmt: skip


def plan(case: Case, calibration: Calibration, mode: DriveMode) -> tuple[Plan, float]:
    best = math.inf
    for _ in range(3):
        began = time.perf_counter()
        made = plan_switching_legs(
            case.curve(), epsilon=case.epsilon_um, alpha_deg=case.alpha_deg, sectors=3,
            drives=None if mode is DriveMode.SINGLE else calibration.drive_set(mode),
        )  # fmt: skip
        best = min(best, time.perf_counter() - began)
    return made, best


def deviation_um(case: Case, made: Plan, calibration: Calibration, **noise: object) -> float:
    trial = emulate_plan(made, calibration, motion=motion_for(calibration, **noise), execution_speed=1000.0)
    path = trial.path_um
    return check_path(case.curve(), path[:-1], path[1:], case.epsilon_um).max_distance


def measure(case: Case, mode: DriveMode, dead_time_us: int) -> Row:
    calibration = calibration_for(case, dead_time_us)
    made, planning_s = plan(case, calibration, mode)
    if made.status is not PlanStatus.REACHED or made.start_point is None:
        raise SystemExit(f"{case.label}, {mode}: the plan did not reach the goal: {made.reason}")
    inside = check_path(case.curve(), made.starts, made.ends, case.epsilon_um).inside()
    summary = summarise(plan_segments(made, calibration), calibration, made.start_point)
    exact = deviation_um(case, made, calibration)
    noisy = max(
        deviation_um(case, made, calibration, speed_scatter=0.02, direction_scatter_deg=0.5, seed=seed)
        for seed in range(SEEDS)
    )
    return Row(
        case.label, str(mode), made.switching_points, int(made.paired.sum()), made.total_length, planning_s * 1e3,
        inside, summary.duration_s, exact, noisy, case.epsilon_um,
    )  # fmt: skip


def cost_per_leg() -> dict[str, float]:
    """Planning time per leg (ms) on a long curve, the sampling made once and shared."""
    curve = FunctionCurve("sin(x)", -20 * math.pi, 20 * math.pi)
    samples = sample_curve(curve, 0.1 / SAMPLES_PER_EPSILON)
    calibration = Calibration(sectors=3, alpha_deg=45.0, threshold_v=5.0, pair_gain=(PAIR_GAIN,) * 3,
                              pair_bias_deg=(PAIR_BIAS_DEG,) * 3)  # fmt: skip
    best = {mode: math.inf for mode in DriveMode}
    legs = dict.fromkeys(DriveMode, 0)
    for _ in range(7):  # the drives in turn, each round: the machine's noise falls on all of them alike
        for mode in DriveMode:
            began = time.perf_counter()
            made = plan_switching_legs(
                curve, epsilon=0.1, alpha_deg=45.0, sectors=3, samples=samples,
                drives=None if mode is DriveMode.SINGLE else calibration.drive_set(mode),
            )  # fmt: skip
            best[mode], legs[mode] = min(best[mode], time.perf_counter() - began), made.switching_points
    out: dict[str, float] = {}
    for mode in DriveMode:
        out[str(mode)] = best[mode] * 1e3 / legs[mode]
        out[f"{mode} legs"] = legs[mode]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", action="store_true", help="print the README's table")
    parser.add_argument("--dead-time-us", type=int, default=500, help="the board's time between segments")
    args = parser.parse_args()
    cost = cost_per_leg()  # first: the emulated runs below leave the interpreter slower for a while
    rows = [measure(case, mode, args.dead_time_us) for case in cases() for mode in DriveMode]
    single = {r.case: r for r in rows if r.drives == "single"}
    if args.markdown:
        print("| curve | drives | legs (pair legs) | fewer than single | path | time on the robot | "
              "planning (the curve's sampling too) | "
              "true max deviation: exact robot, lab-typical robot | ε |")  # fmt: skip
        print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        fewer = 1 - r.legs / single[r.case].legs
        tube = "inside" if r.inside else "OUTSIDE"
        if args.markdown:
            print(
                f"| {r.case} | {r.drives} | {r.legs} ({r.pair_legs}) | {fewer:.0%} | {r.length_um:.4g} µm | "
                f"{r.time_s * 1e3:,.1f} ms | {r.planning_ms:.1f} ms | {r.exact_um:.4g}, {r.noisy_um:.4g} µm | "
                f"{r.epsilon_um:g} µm |"
            )
        else:
            print(
                f"{r.case:28} {r.drives:8} legs {r.legs:4} ({r.pair_legs:3} pair, {fewer:4.0%} fewer)  path "
                f"{r.length_um:9.4g} µm  on the robot {r.time_s * 1e3:9.4g} ms  planning {r.planning_ms:6.1f} ms  "
                f"plan {tube}  true max deviation {r.exact_um:.4g} (exact), {r.noisy_um:.4g} (noisy) µm, "
                f"ε {r.epsilon_um:g}"
            )
    table1 = [r for r in rows if r.case in {c.label for c in TABLE1_CASES}]
    for mode, goal in (("pairs", 0.30), ("steered", 0.60)):
        worst = min(1 - r.legs / single[r.case].legs for r in table1 if r.drives == mode)
        print(f"{mode}: at least {worst:.0%} fewer legs than single on every Table 1 curve (goal {goal:.0%})")
    print(f"every plan inside the tube by the independent check: {all(r.inside for r in rows)}")
    for mode in ("pairs", "steered"):
        print(
            f"planning cost per leg, y = sin x over 20 periods: {mode} {cost[mode]:.3f} ms ({cost[f'{mode} legs']:.0f} "
            f"legs) against single {cost['single']:.3f} ms ({cost['single legs']:.0f} legs): "
            f"{cost[mode] / cost['single']:.2f}× (goal ≤ 2×)"
        )


if __name__ == "__main__":
    main()
