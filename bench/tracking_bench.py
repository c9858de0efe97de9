"""How well the robot follows its curves, measured: Table 1's curves scaled ×100 and a 2 mm curve, on emulated robots
that err as real ones do, with the nominal calibration and with the one `calibrate` measures.

    .venv/bin/python bench/tracking_bench.py                 # every curve and robot (about 5 minutes)
    .venv/bin/python bench/tracking_bench.py --quick         # the sine and the lab-typical robot only
    .venv/bin/python bench/tracking_bench.py --markdown      # the README's table

Each robot is the daemon's in-process emulated robot with its camera (100 Hz, σ = 0.02 µm, 10 ms latency),
in real time (a calibration fits the tracker's clock to the board's timing: the emulator must not run faster).
For each curve: a job with the nominal calibration (the configuration's: α + 120°(j − 1), 200 µm/s), then
`calibrate` (4 rounds of 10 µm moves), then the same job with the measured calibration. What is reported
comes from the daemon's own verdict on each job (``quality``, measured by its tracker), and the calibration's
errors against the emulator's truth.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon
from piezod.jobs.model import CalibrationSpec, JobRequest
from piezod.planning.paper import TABLE1_CASES

SCALE = 100.0
NOMINAL_SPEED_UM_S = 200.0


@dataclass(frozen=True)
class RobotKind:
    name: str
    offsets_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    speeds_um_s: tuple[float, float, float] = (200.0, 200.0, 200.0)
    speed_scatter: float = 0.0
    direction_scatter_deg: float = 0.0
    slip_um: float = 0.0

    def emulator(self, seed: int) -> dict[str, Any]:
        return {
            "direction_offset_deg": list(self.offsets_deg), "speed_um_s": list(self.speeds_um_s),
            "speed_scatter": self.speed_scatter, "direction_scatter_deg": self.direction_scatter_deg,
            "slip_um": self.slip_um, "seed": seed, "tracker_noise_um": 0.02, "tracker_latency_ms": 10.0,
        }  # fmt: skip


ROBOTS = (
    RobotKind("ideal"),
    # the lab-typical robot: scatter 5 %, 2°, slip 0.2 µm, offsets ±4°, speed errors ±10 %
    RobotKind("lab-typical", (0.0, 4.0, -4.0), (220.0, 180.0, 200.0), 0.05, 2.0, 0.2),
    RobotKind("harsh", (5.0, -8.0, 6.0), (240.0, 160.0, 210.0), 0.10, 4.0, 0.5),
)
#: the issue's calibration case: systematic errors only
CALIBRATION_CASE = RobotKind("offsets only", (0.0, 4.0, -3.0), (210.0, 180.0, 200.0))


@dataclass(frozen=True)
class Curve:
    label: str
    expr: str
    x_start: float
    x_end: float
    alpha_deg: float
    epsilon_um: float = 10.0


def curves() -> list[Curve]:
    scaled = [
        Curve(
            case.label.split(",")[0] + " ×100",
            f"{SCALE:g}*({case.expr.replace('x', f'(x/{SCALE:g})')})",
            case.x_start * SCALE,
            case.x_end * SCALE,
            case.alpha_deg,
        )
        for case in TABLE1_CASES
    ]
    return [*scaled, Curve("2 mm: y = 150 sin(x/250)", "150*sin(x/250)", 0.0, 1500.0, 0.0)]


@dataclass
class Row:
    robot: str
    curve: str
    calibration: str
    quality: dict[str, Any]
    state: str
    run_s: float
    reason: str = ""


@dataclass
class CalibrationRow:
    robot: str
    direction_error_deg: float  # the worst sector's
    speed_error: float  # relative, the worst sector's
    robot_time_s: float
    reason: str
    found: list[tuple[float, float]] = field(default_factory=list)


async def run_job(d: Daemon, request: JobRequest, timeout_s: float = 300.0) -> tuple[Any, float]:
    start = time.monotonic()
    job = await d.manager.submit(request)
    while not (job := d.manager.get(job.id)).state.is_finished:
        if time.monotonic() - start > timeout_s:
            raise TimeoutError(f"job {job.id} still {job.state}")
        await asyncio.sleep(0.05)
    return job, time.monotonic() - start


async def measure(robot: RobotKind, curve: Curve, seed: int, state_dir: Path) -> tuple[list[Row], CalibrationRow]:
    config = {
        "daemon": {"state_dir": str(state_dir)},
        "robot": [{"name": "r", "emulated": True, "calibration": {"alpha_deg": curve.alpha_deg},
                   "emulator": robot.emulator(seed)}],
    }  # fmt: skip
    d = Daemon(parse_config(config))
    await d.start()
    rows: list[Row] = []
    try:
        while d.trackers["r"].current() is None:
            await asyncio.sleep(0.02)
        body = {"kind": "function", "expr": curve.expr, "x_start": curve.x_start, "x_end": curve.x_end}
        request = JobRequest.model_validate({"robot": "r", "curve": body, "epsilon_um": curve.epsilon_um})
        job, run_s = await run_job(d, request)
        rows.append(Row(robot.name, curve.label, "nominal", job.quality or {}, str(job.state), run_s, job.reason))
        calibration, calibration_s = await run_job(d, JobRequest(robot="r", calibration=CalibrationSpec()))
        found = list(zip(d.robots["r"].calibration.directions_deg, d.robots["r"].calibration.speeds, strict=True))
        truth = [(curve.alpha_deg + 120.0 * j + robot.offsets_deg[j], robot.speeds_um_s[j]) for j in range(3)]
        direction_error = max(abs((f[0] - t[0] + 180.0) % 360.0 - 180.0) for f, t in zip(found, truth, strict=True))
        speed_error = max(abs(f[1] / t[1] - 1.0) for f, t in zip(found, truth, strict=True))
        calibrated = CalibrationRow(robot.name, direction_error, speed_error, calibration_s, calibration.reason, found)
        if str(calibration.state) == "completed":
            job, run_s = await run_job(d, request)
            rows.append(Row(robot.name, curve.label, "measured", job.quality or {}, str(job.state), run_s, job.reason))
    finally:
        await d.close()
    return rows, calibrated


def table(rows: list[Row], markdown: bool) -> str:
    header = ("robot", "curve", "calibration", "max dev / ε", "in tube", "samples in tube", "end error",
              "to plan's end", "verdict")  # fmt: skip
    lines = []
    if markdown:
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    else:
        lines.append("  ".join(header))
    for r in rows:
        q = r.quality
        if not q:
            cells = (r.robot, r.curve, r.calibration, "-", "-", "-", "-", "-", r.state)
        else:
            eps = q["epsilon_um"]
            cells = (
                r.robot, r.curve, r.calibration, f"{q['max_deviation_um'] / eps:.2f}", "yes" if q["in_tube"] else "NO",
                f"{100 * q['fraction_in_tube']:.1f} %", f"{q['end_error_um']:.1f} µm",
                f"{q['plan_end_error_um']:.1f} µm" if q.get("plan_end_error_um") is not None else "-",
                r.state,
            )  # fmt: skip
        lines.append(("| " + " | ".join(cells) + " |") if markdown else "  ".join(cells))
    return "\n".join(lines)


async def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="the sine and the lab-typical robot only")
    parser.add_argument("--markdown", action="store_true", help="tables as Markdown")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    chosen_curves = [c for c in curves() if not args.quick or "sin x" in c.label]
    chosen_robots = [
        r for r in (CALIBRATION_CASE, *ROBOTS) if not args.quick or r.name in ("lab-typical", "offsets only")
    ]
    rows: list[Row] = []
    calibrations: list[CalibrationRow] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, robot in enumerate(chosen_robots):
            for k, curve in enumerate(chosen_curves):
                done, calibrated = await measure(robot, curve, args.seed + 10 * i + k, Path(tmp) / f"{i}-{k}")
                rows += done
                calibrations.append(calibrated)
                if "in force now" not in calibrated.reason:
                    print(f"  calibration of {robot.name} on {curve.label}: {calibrated.reason}", file=sys.stderr)
                for row in done:
                    if row.state != "completed" or not row.quality:
                        print(f"  {row.calibration} job: {row.state}: {row.reason}", file=sys.stderr)
                print(f"{robot.name:>13} {curve.label:<28}: " + "; ".join(
                    f"{r.calibration} max/ε {r.quality.get('max_deviation_um', math.nan) / curve.epsilon_um:.2f} "
                    f"end {r.quality.get('end_error_um', math.nan):.1f} µm" for r in done
                ), file=sys.stderr, flush=True)  # fmt: skip
    print(table(rows, args.markdown))
    print()
    print("calibration (4 rounds of 10 µm moves), worst sector against the emulator's truth:")
    by_robot: dict[str, list[CalibrationRow]] = {}
    for c in calibrations:
        by_robot.setdefault(c.robot, []).append(c)
    for name, runs in by_robot.items():
        print(
            f"  {name}: direction within {max(c.direction_error_deg for c in runs):.2f}°, speed within "
            f"{100 * max(c.speed_error for c in runs):.2f} %, over {len(runs)} calibrations; "
            f"{max(c.robot_time_s for c in runs):.1f} s each at most (queue to verdict)"
        )
    print()
    print("end error (last measured sample to the goal), nominal → measured calibration, per robot and curve:")
    for robot in chosen_robots:
        for curve in chosen_curves:
            pair = [r for r in rows if r.robot == robot.name and r.curve == curve.label]
            if len(pair) == 2 and pair[0].quality and pair[1].quality:
                before, after = pair[0].quality["end_error_um"], pair[1].quality["end_error_um"]
                to_plan = pair[0].quality["plan_end_error_um"], pair[1].quality["plan_end_error_um"]
                print(
                    f"  {robot.name:>13} {curve.label:<28} {before:7.1f} → {after:6.1f} µm ({before / after:4.1f}×); "
                    f"to the plan's end {to_plan[0]:7.1f} → {to_plan[1]:6.1f} µm ({to_plan[0] / to_plan[1]:5.1f}×)"
                )
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
