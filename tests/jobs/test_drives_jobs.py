"""Jobs of pair and steered drives in one process: planned for the robot's calibrated pairs, streamed as PAIR_SEGMENTs
at the pair frequency, driven inside the tube by an emulated robot whose pairs are not ideal; an older board gets
single drives with a warning; a calibration measures the pairs and the planner uses what it found."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon
from piezod.errors import ParameterError
from piezod.jobs.model import CalibrationSpec, Job, JobRequest
from piezod.jobs.states import JobState
from piezod.planning.tube import CurveDistance

EPSILON_UM = 5.0
SINE = {"kind": "function", "expr": "100*sin(x/100)", "x_start": -157.08, "x_end": 157.08}
PAIRS = {"pair_interaction": 0.85, "pair_bias_deg": 3.0}  # the emulated robot's true pairs


def robot(calibrated: bool = True, **emulator: Any) -> dict[str, Any]:
    calibration: dict[str, Any] = {"alpha_deg": 45.0}
    if calibrated:
        calibration.update(pair_gain=[0.85] * 3, pair_bias_deg=[3.0] * 3)
    return {"name": "a", "emulated": True, "calibration": calibration,
            "emulator": {"execution_speed": 4.0, "tracker_noise_um": 0.02, **PAIRS, **emulator}}  # fmt: skip


@contextlib.asynccontextmanager
async def daemon(tmp_path: Path, settings: dict[str, Any]) -> AsyncIterator[Daemon]:
    d = Daemon(parse_config({"daemon": {"state_dir": str(tmp_path)}, "robot": [settings]}))
    await d.start()
    try:
        while d.trackers["a"].current() is None or not d.robots["a"].session.ready:
            await asyncio.sleep(0.01)
        yield d
    finally:
        await d.close()


def request(**options: Any) -> JobRequest:
    return JobRequest.model_validate({"robot": "a", "curve": SINE, "epsilon_um": EPSILON_UM, **options})


async def finished(d: Daemon, job_id: int, timeout_s: float = 60.0) -> Job:
    deadline = time.monotonic() + timeout_s
    while not (job := d.manager.get(job_id)).state.is_finished:
        assert time.monotonic() < deadline, f"job {job_id} is {job.state}: {job.reason}"
        await asyncio.sleep(0.02)
    return job


def true_deviation_um(d: Daemon, first: int) -> float:
    """The largest distance from the curve of the robot's true path (the emulator's log) from entry ``first`` on."""
    log = d.emulators["a"].log[first:]
    starts, ends = np.array([e.start_um for e in log]), np.array([e.end_um for e in log])
    t = np.linspace(0.0, 1.0, 9)[None, :, None]
    points = (starts[:, None, :] + (ends - starts)[:, None, :] * t).reshape(-1, 2)
    return float(CurveDistance(request().build_curve(), 0.1)(points)[0].max())


@pytest.mark.parametrize("drives", ["pairs", "steered"])
async def test_a_job_of_pair_drives_runs_in_the_tube_on_two_sectors_at_once(tmp_path: Path, drives: str) -> None:
    async with daemon(tmp_path, robot()) as d:
        first = len(d.emulators["a"].log)
        single = await finished(d, (await d.manager.submit(request(tracking="open"))).id)
        middle = len(d.emulators["a"].log)
        job = await finished(d, (await d.manager.submit(request(drives=drives))).id)
        assert single.state is JobState.COMPLETED and job.state is JobState.COMPLETED, job.reason
        assert job.plan_summary is not None and single.plan_summary is not None
        assert job.plan_summary["drives"] == drives and job.plan_summary["pair_legs"] > 0
        assert job.plan_summary["switching_points"] < 0.7 * single.plan_summary["switching_points"]
        executed = d.emulators["a"].log[middle:]
        pairs = [e for e in executed if e.next_amplitude_v > 0]
        assert len(pairs) >= job.plan_summary["pair_legs"]
        assert {e.frequency_hz for e in pairs} == {25_000}  # the pair frequency, set once
        # the robot's pairs are 15 % slower and 3° off superposition; the calibration knows it, so it stays in
        assert true_deviation_um(d, middle) <= EPSILON_UM * 1.001
        assert true_deviation_um(d, first) <= EPSILON_UM * 1.001
        assert job.tracking is not None and job.tracking["mode"] == "open"
        assert "drives run open loop" in job.tracking["why"]
        plan = d.manager.plan_of(job.id)
        assert plan is not None and plan.amplitudes_v is not None  # stored with the legs' amplitudes


async def test_an_older_board_gets_single_drives_with_a_warning(tmp_path: Path) -> None:
    async with daemon(tmp_path, robot(protocol_minor=1)) as d:
        assert not d.robots["a"].supports_pairs and d.robots["a"].supports_truncate
        first = len(d.emulators["a"].log)
        job = await finished(d, (await d.manager.submit(request(drives="steered"))).id)
        assert job.state is JobState.COMPLETED, job.reason
        planning = [e.reason for e in d.manager.events(job.id) if e.state is JobState.PLANNING]
        assert any("planning single drives" in r and "protocol 1.1" in r for r in planning), planning
        plan = d.manager.plan_of(job.id)
        assert plan is not None and plan.settings.drives == "single" and plan.amplitudes_v is None
        assert any("steered drives were asked for" in w and "single drives" in w for w in plan.warnings)
        assert all(e.next_amplitude_v == 0 for e in d.emulators["a"].log[first:])
        # a dry run says the same before anything is queued
        dry, _ = await d.manager.dry_run(request(drives="pairs"))
        assert dry.settings.drives == "single" and any("protocol 1.1" in w for w in dry.warnings)


async def test_an_uncalibrated_robot_plans_pairs_with_a_warning(tmp_path: Path) -> None:
    async with daemon(tmp_path, robot(calibrated=False)) as d:
        plan, summary = await d.manager.dry_run(request(drives="pairs"))
        assert summary["drives"] == "pairs"
        assert any("pair drives are not calibrated" in w for w in plan.warnings)


async def test_pair_drives_are_not_tracked_in_closed_loop(tmp_path: Path) -> None:
    async with daemon(tmp_path, robot()) as d:
        with pytest.raises(ParameterError, match="closed-loop tracking drives single sectors only") as refused:
            await d.manager.submit(request(drives="steered", tracking="closed"))
        assert refused.value.field == "tracking"
        with pytest.raises(ParameterError, match="closed-loop tracking drives single sectors only"):
            await d.manager.dry_run(request(drives="pairs", tracking="closed"))  # as the job would be


async def test_a_calibration_measures_the_pairs_and_steered_plans_use_them(tmp_path: Path) -> None:
    settings = robot(calibrated=False, execution_speed=1.0, pair_interaction=[0.8, 0.9, 0.85],
                     pair_bias_deg=[2.0, -3.0, 1.0])  # fmt: skip
    async with daemon(tmp_path, settings) as d:
        spec = CalibrationSpec(repeats=2, pair_ratios=[0.25, 1.0, 4.0])
        job = await finished(d, (await d.manager.submit(JobRequest(robot="a", calibration=spec))).id, 90.0)
        assert job.state is JobState.COMPLETED, job.reason
        assert "pair 1+2 κ 0.8" in job.reason and "pair 2+3 κ 0.9" in job.reason
        calibration, stored = d.manager.calibration_in_force("a")
        assert stored is not None and calibration.pair_gain is not None and calibration.pair_bias_deg is not None
        assert calibration.pair_gain == pytest.approx((0.8, 0.9, 0.85), rel=0.03)
        assert calibration.pair_bias_deg == pytest.approx((2.0, -3.0, 1.0), abs=0.7)
        assert calibration.pair_ratio_range == pytest.approx((0.25, 4.0))
        plan, _ = await d.manager.dry_run(request(drives="steered"))
        assert not any("not calibrated" in w for w in plan.warnings)
