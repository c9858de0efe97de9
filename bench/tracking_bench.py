"""How well the robot follows its curves, measured: Table 1's curves scaled ×100 and a 2 mm curve, on emulated robots
that err as real ones do. Two parts:

    .venv/bin/python bench/tracking_bench.py --part closed-loop    # open against closed loop (about 12 minutes)
    .venv/bin/python bench/tracking_bench.py --part calibration    # nominal against measured calibration (5 min)
    .venv/bin/python bench/tracking_bench.py --quick               # the sine only, 3 seeds
    .venv/bin/python bench/tracking_bench.py --markdown            # the README's tables

**closed-loop**: the lab-typical robot (speed scatter 5 %, direction scatter 2°, slip 0.2 µm per segment,
direction offsets 0/+4/−4°, speed errors +10/−10/0 %) and a harsh one, under a tracker of 100 Hz, σ = 0.2 µm and
10 ms latency, each curve over ``--seeds`` seeds (10), every job once open loop and once closed loop, with the
nominal calibration (what closed loop must correct). What is reported comes from each emulator's own execution log:
the true positions of the robot, not the daemon's view of them. The robots of one seed run at once, each in its
own emulator of one daemon (the daemon's loop serves them all, as a lab's would); the correction latency is measured
apart, with one robot at a time (a measurement's arrival at the daemon → the first new segment at the board).

**calibration**: each robot's camera is 100 Hz, σ = 0.02 µm, 10 ms latency, in real time (a calibration fits the
tracker's clock to the board's timing: the emulator must not run faster). For each curve: a job with the nominal
calibration (the configuration's: α + 120°(j − 1), 200 µm/s), then `calibrate` (4 rounds of 10 µm moves), then the
same job with the measured calibration, both open loop. What is reported comes from the daemon's own verdict on each
job (``quality``, measured by its tracker), and the calibration's errors against the emulator's truth.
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

import numpy as np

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
    """The job run to its end; one its closed loop held (beyond the hard limit, stalled) is cancelled there, and
    what it did until then counts (its reason says it was held)."""
    start = time.monotonic()
    job = await d.manager.submit(request)
    held = ""
    while not (job := d.manager.get(job.id)).state.is_finished:
        if time.monotonic() - start > timeout_s:
            raise TimeoutError(f"job {job.id} still {job.state}")
        if str(job.state) == "paused" and job.reason.startswith("held:") and not held:
            held = job.reason
            await d.manager.cancel(job.id, f"the bench cancelled it where it was {job.reason}")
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
        request = JobRequest.model_validate(
            {"robot": "r", "curve": body, "epsilon_um": curve.epsilon_um, "tracking": "open"}
        )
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


# --- open against closed loop ----------------------------------------------------------------------------------------

#: the issue's tracker for the closed-loop comparison: 100 Hz, σ = 0.2 µm, 10 ms latency
CLOSED_LOOP_TRACKER = {"tracker_rate_hz": 100.0, "tracker_noise_um": 0.2, "tracker_latency_ms": 10.0}


@dataclass
class LoopRow:
    robot: str
    curve: str
    seed: int
    mode: str
    state: str
    max_deviation_um: float  # of the true path, from the emulator's log
    fraction_in_tube: float  # of the true path's length
    end_error_um: float  # the true end to the goal
    legs: int  # open: the plan's; closed: executed
    replans: int
    epsilon_um: float
    reason: str = ""


def true_deviation(curve: Any, epsilon: float, log: list[Any]) -> tuple[float, float, tuple[float, float]]:
    """The true path of the robot (each segment from where it began to where it ended, slips included): its
    largest distance from the curve, the fraction of its length within ε, and where it ended."""
    from piezod.planning.tube import CurveDistance

    if not log:
        return math.nan, math.nan, (math.nan, math.nan)
    starts = np.array([e.start_um for e in log])
    ends = np.array([e.end_um for e in log])
    t = np.linspace(0.0, 1.0, 6)
    points = (starts[:, None, :] + (ends - starts)[:, None, :] * t[None, :, None]).reshape(-1, 2)
    distances, _ = CurveDistance(curve, epsilon / 40)(points)
    per = distances.reshape(len(log), len(t))
    inside = (per[:, :-1] <= epsilon) & (per[:, 1:] <= epsilon)
    lengths = np.hypot(*(ends - starts).T)[:, None] / (len(t) - 1) * np.ones((1, len(t) - 1))
    total = float(lengths.sum())
    fraction = float(lengths[inside].sum() / total) if total > 0 else 1.0
    return float(distances.max()), fraction, (float(ends[-1, 0]), float(ends[-1, 1]))


async def loop_seed(robot: RobotKind, seed: int, chosen: list[Curve], state_dir: Path) -> list[LoopRow]:
    """One seed of one robot kind: a robot per curve, all at once, each job open loop and then closed loop."""
    robots = [
        {"name": f"r{k}", "emulated": True, "calibration": {"alpha_deg": c.alpha_deg},
         "emulator": {**robot.emulator(1000 * seed + k), **CLOSED_LOOP_TRACKER}}
        for k, c in enumerate(chosen)
    ]  # fmt: skip
    d = Daemon(parse_config({"daemon": {"state_dir": str(state_dir)}, "robot": robots}))
    await d.start()
    rows: list[LoopRow] = []

    async def one(k: int, c: Curve) -> None:
        name = f"r{k}"
        while d.trackers[name].current() is None:
            await asyncio.sleep(0.02)
        emulator = d.emulators[name]
        body = {"kind": "function", "expr": c.expr, "x_start": c.x_start, "x_end": c.x_end}
        for mode in ("open", "closed"):
            request = JobRequest.model_validate(
                {"robot": name, "curve": body, "epsilon_um": c.epsilon_um, "tracking": mode}
            )
            first = len(emulator.log)
            job, _ = await run_job(d, request)
            built = request.build_curve()
            worst, fraction, end = true_deviation(built, c.epsilon_um, emulator.log[first:])
            x_goal, y_goal, *_ = built.point_at(built.q_end)
            tracking = job.tracking or {}
            legs = (
                tracking.get("legs_executed") if mode == "closed" else (job.plan_summary or {}).get("switching_points")
            )
            rows.append(LoopRow(
                robot.name, c.label, seed, mode, str(job.state), worst, fraction, math.dist(end, (x_goal, y_goal)),
                int(legs or 0), int(tracking.get("replans") or 0), c.epsilon_um, job.reason,
            ))  # fmt: skip

    try:
        await asyncio.gather(*(one(k, c) for k, c in enumerate(chosen)))
    finally:
        await d.close()
    return rows


async def correction_latency(robot: RobotKind, seeds: int, state_dir: Path) -> list[float]:
    """Measurement in (its arrival at the daemon) → the re-plan's first segment at the board, one robot at a time."""
    from firmware_protocol import Segment

    latencies: list[float] = []
    c = next(c for c in curves() if "sin x" in c.label)
    for seed in range(1, seeds + 1):
        config = {"daemon": {"state_dir": str(state_dir / f"latency-{seed}")},
                  "robot": [{"name": "r", "emulated": True, "calibration": {"alpha_deg": c.alpha_deg},
                             "emulator": {**robot.emulator(seed), **CLOSED_LOOP_TRACKER}}]}  # fmt: skip
        d = Daemon(parse_config(config))
        await d.start()
        try:
            while d.trackers["r"].current() is None:
                await asyncio.sleep(0.02)
            arrivals: list[tuple[int, float]] = []
            board = d.emulators["r"].board
            receive = board.receive

            def heard(message: Any, now: float, receive: Any = receive, arrivals: list[Any] = arrivals) -> Any:
                if isinstance(message, Segment):
                    arrivals.append((message.seq, time.time()))
                return receive(message, now)

            board.receive = heard  # type: ignore[method-assign]
            body = {"kind": "function", "expr": c.expr, "x_start": c.x_start, "x_end": c.x_end}
            request = JobRequest.model_validate({"robot": "r", "curve": body, "epsilon_um": c.epsilon_um})
            job, _ = await run_job(d, request)
            for event in d.manager.replans_of(job.id):
                seq = event.get("first_seq")
                if seq is None:
                    continue
                at = next((t for s, t in arrivals if s == seq and t >= event["at"]), None)
                if at is not None:
                    latencies.append(at - event["at"])
        finally:
            await d.close()
    return latencies


def loop_table(rows: list[LoopRow], markdown: bool) -> str:
    header = (
        "robot", "curve", "tracking", "completed", "max true deviation / ε (worst, median)", "runs in the tube",
        "path in the tube (worst)", "end error (worst, median)", "legs (median)", "re-plans (median)",
    )  # fmt: skip
    lines = ["  ".join(header)]
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    keys = sorted({(r.robot, r.curve, r.mode) for r in rows}, key=lambda k: (k[0], k[1], k[2] != "open"))
    for robot, curve, mode in keys:
        group = [r for r in rows if (r.robot, r.curve, r.mode) == (robot, curve, mode)]
        eps = group[0].epsilon_um
        dev = np.array([r.max_deviation_um / eps for r in group])
        end = np.array([r.end_error_um for r in group])
        inside = sum(1 for r in group if r.max_deviation_um <= eps)
        completed = sum(1 for r in group if r.state == "completed")  # the others were held by their closed loop
        cells = (
            robot, curve, mode, f"{completed}/{len(group)}", f"{dev.max():.2f}, {np.median(dev):.2f}",
            f"{inside}/{len(group)}",
            f"{100 * min(r.fraction_in_tube for r in group):.1f} %", f"{end.max():.1f}, {np.median(end):.1f} µm",
            f"{np.median([r.legs for r in group]):.0f}", f"{np.median([r.replans for r in group]):.0f}",
        )  # fmt: skip
        lines.append(("| " + " | ".join(cells) + " |") if markdown else "  ".join(cells))
    return "\n".join(lines)


async def closed_loop_part(args: argparse.Namespace) -> int:
    chosen = [c for c in curves() if not args.quick or "sin x" in c.label]
    seeds = 3 if args.quick else args.seeds
    kinds = [r for r in ROBOTS if r.name in ("lab-typical", "harsh")]
    rows: list[LoopRow] = []
    with tempfile.TemporaryDirectory() as tmp:
        for kind in kinds:
            for seed in range(1, seeds + 1):
                done = await loop_seed(kind, seed, chosen, Path(tmp) / f"{kind.name}-{seed}")
                rows += done
                for r in done:
                    if r.state != "completed":
                        print(f"  {r.robot} {r.curve} {r.mode} seed {seed}: {r.state}: {r.reason}", file=sys.stderr)
                print(f"{kind.name:>12} seed {seed:>2}: " + "; ".join(
                    f"{r.curve.split(':')[0]} {r.mode} {r.max_deviation_um / r.epsilon_um:.2f}" for r in done
                ), file=sys.stderr, flush=True)  # fmt: skip
        latencies = sorted(await correction_latency(kinds[0], 3, Path(tmp)))
    print(loop_table(rows, args.markdown))
    print()
    for kind in kinds:
        closed = [r for r in rows if r.robot == kind.name and r.mode == "closed"]
        opened = {(r.curve, r.seed): r for r in rows if r.robot == kind.name and r.mode == "open"}
        extra = [r.legs / opened[(r.curve, r.seed)].legs - 1 for r in closed if opened[(r.curve, r.seed)].legs]
        eps = closed[0].epsilon_um
        print(
            f"{kind.name}: closed loop in the tube in {sum(r.max_deviation_um <= eps for r in closed)}/{len(closed)} "
            f"runs (worst {max(r.max_deviation_um for r in closed) / eps:.2f} ε), end error ≤ "
            f"{max(r.end_error_um for r in closed):.2f} µm (ε/2 = {eps / 2:g}), legs {100 * np.median(extra):+.0f} % "
            f"(median; {100 * min(extra):+.0f} to {100 * max(extra):+.0f} %) against the open-loop plan"
        )
    if latencies:
        p50, p99 = latencies[len(latencies) // 2], latencies[min(len(latencies) - 1, int(0.99 * len(latencies)))]
        print(
            f"correction latency (measurement in → first new segment at the board), {len(latencies)} re-plans of "
            f"the lab-typical robot on the sine: p50 {1000 * p50:.1f} ms, p99 {1000 * p99:.1f} ms, "
            f"max {1000 * latencies[-1]:.1f} ms"
        )
    return 0


async def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=("closed-loop", "calibration", "both"), default="both")
    parser.add_argument("--quick", action="store_true", help="the sine only (and 3 seeds of closed loop)")
    parser.add_argument("--markdown", action="store_true", help="tables as Markdown")
    parser.add_argument("--seed", type=int, default=1, help="the calibration part's first seed")
    parser.add_argument("--seeds", type=int, default=10, help="seeds of each robot in the closed-loop part")
    args = parser.parse_args()
    if args.part in ("closed-loop", "both"):
        await closed_loop_part(args)
    if args.part == "both":
        print()
    if args.part in ("calibration", "both"):
        await calibration_part(args)
    return 0


async def calibration_part(args: argparse.Namespace) -> int:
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
