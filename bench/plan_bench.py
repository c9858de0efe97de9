"""Planner speed: µs per leg for plans of about 10², 10³, 10⁴ and 10⁵ legs, and the Table 1 cases.

Run: python bench/plan_bench.py [--sizes 100,1000,10000,100000] [--repeat 3]

Plans are y = sin x over longer and longer ranges with ε = 0.1, α = 45°, m = 3
(about 6 legs per unit of x). Each size reports the whole call (parsing, sampling,
validation, the leg loop) and the leg loop alone; the best of ``--repeat`` runs.
Targets: cost per leg flat within 2x across sizes, at most 100 µs per leg, and each
Table 1 case in at most 10 ms.
"""

from __future__ import annotations

import argparse
import math
import time

from piezod.planning.curves import FunctionCurve, sample_curve
from piezod.planning.paper import TABLE1_CASES
from piezod.planning.switching_leg import SAMPLES_PER_EPSILON, plan_switching_legs

LEGS_PER_UNIT_X = 6.05  # y = sin x, ε = 0.1, α = 45°: Table 1 has 38 legs over 2π


def best_of(repeat: int, fn):  # type: ignore[no-untyped-def]
    best, result = math.inf, None
    for _ in range(repeat):
        started = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - started)
    return best, result


def bench_sizes(sizes: list[int], repeat: int) -> list[tuple[int, float, float]]:
    rows = []
    print(f"{'target legs':>11} {'legs':>8} {'total ms':>10} {'µs/leg':>8} {'loop µs/leg':>12}")
    for size in sizes:
        x_end = size / LEGS_PER_UNIT_X

        def whole(x_end: float = x_end):  # type: ignore[no-untyped-def]
            curve = FunctionCurve("sin(x)", 0.0, x_end)
            return plan_switching_legs(curve, epsilon=0.1, alpha_deg=45, sectors=3)

        total, plan = best_of(repeat, whole)
        curve = FunctionCurve("sin(x)", 0.0, x_end)
        samples = sample_curve(curve, 0.1 / SAMPLES_PER_EPSILON)
        loop, _ = best_of(
            repeat,
            lambda curve=curve, samples=samples: plan_switching_legs(
                curve, epsilon=0.1, alpha_deg=45, sectors=3, samples=samples
            ),
        )
        n = plan.switching_points
        rows.append((n, total / n * 1e6, loop / n * 1e6))
        print(f"{size:>11} {n:>8} {total * 1e3:>10.1f} {total / n * 1e6:>8.1f} {loop / n * 1e6:>12.1f}")
    per_leg = [r[1] for r in rows]
    print(f"per-leg spread (max/min, whole call): {max(per_leg) / min(per_leg):.2f}x")
    return rows


def bench_table1(repeat: int) -> None:
    print(f"\n{'Table 1 case':<34} {'legs':>5} {'ms':>7}")
    for case in TABLE1_CASES:
        elapsed, plan = best_of(repeat, case.plan)
        print(f"{case.label:<34} {plan.switching_points:>5} {elapsed * 1e3:>7.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="100,1000,10000,100000", help="comma-separated leg counts")
    parser.add_argument("--repeat", type=int, default=3, help="runs per measurement; the best is kept")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    bench_sizes(sizes, args.repeat)
    bench_table1(max(args.repeat, 5))


if __name__ == "__main__":
    main()
