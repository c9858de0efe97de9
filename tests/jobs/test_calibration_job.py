"""Calibration as a job: queued, measured by the tracker, fitted, stored, in force, and used by the planner."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from piezod.api.app import create_app
from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon
from piezod.errors import ParameterError, TrackerError
from piezod.jobs.model import CalibrationSpec, Job, JobRequest
from piezod.jobs.states import JobState

OFFSETS_DEG = (0.0, 4.0, -3.0)
TRUE_SPEEDS_UM_S = (210.0, 180.0, 200.0)
SINE = {"kind": "function", "expr": "100*sin(x/100)", "x_start": -314.159, "x_end": 314.159}


def robot(**emulator: Any) -> dict[str, Any]:
    settings = {"direction_offset_deg": list(OFFSETS_DEG), "speed_um_s": list(TRUE_SPEEDS_UM_S),
                "tracker_noise_um": 0.02, **emulator}  # fmt: skip
    return {"name": "a", "emulated": True, "emulator": settings}


@contextlib.asynccontextmanager
async def daemon(tmp_path: Path, settings: dict[str, Any] | None = None) -> AsyncIterator[Daemon]:
    d = Daemon(parse_config({"daemon": {"state_dir": str(tmp_path)}, "robot": [settings or robot()]}))
    await d.start()
    try:
        while "a" in d.trackers and d.trackers["a"].current() is None:
            await asyncio.sleep(0.01)
        yield d
    finally:
        await d.close()


async def finished(d: Daemon, job_id: int, timeout_s: float = 60.0) -> Job:
    deadline = time.monotonic() + timeout_s
    while not (job := d.manager.get(job_id)).state.is_finished:
        assert time.monotonic() < deadline, f"job {job_id} is {job.state}: {job.reason}"
        await asyncio.sleep(0.02)
    return job


def calibrate(spec: CalibrationSpec | None = None) -> JobRequest:
    return JobRequest(robot="a", calibration=spec or CalibrationSpec())


async def test_a_calibration_finds_the_true_directions_and_speeds_and_puts_them_in_force(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d:
        job = await finished(d, (await d.manager.submit(calibrate())).id)
        assert job.state is JobState.COMPLETED and "in force now" in job.reason, job.reason
        # 12 moves of single sectors, then each of the 3 pairs at 5 ratios: 27 moves and 27 rests
        assert job.brief.curve_kind == "calibration" and job.progress.segments_done == 54
        assert "pair 1+2 κ " in job.reason and "pair 3+1 κ " in job.reason, job.reason
        calibration, stored = d.manager.calibration_in_force("a")
        assert calibration.pair_gain == pytest.approx((1.0, 1.0, 1.0), rel=0.03)  # this robot's pairs superpose
        assert calibration.pair_bias_deg == pytest.approx((0.0, 0.0, 0.0), abs=0.7)
        assert stored is not None and stored.job_id == job.id
        truth = [120.0 * j + OFFSETS_DEG[j] for j in range(3)]
        for found, true in zip(calibration.directions_deg, truth, strict=True):
            assert abs((found - true + 180.0) % 360.0 - 180.0) < 0.5
        for found, true in zip(calibration.speeds, TRUE_SPEEDS_UM_S, strict=True):
            assert found == pytest.approx(true, rel=0.03)
        source, samples = d.manager.samples_of(job.id)
        assert source == "tracker" and len(samples) > 200
        # later jobs are planned with the measured directions, and stay in the tube
        request = JobRequest(robot="a", curve=SINE, epsilon_um=10.0, tracking="open")  # the plan as planned
        path = await finished(d, (await d.manager.submit(request)).id)
        plan = d.manager.plan_of(path.id)
        assert plan is not None and plan.settings.directions_deg == calibration.directions_deg
        assert path.quality is not None and path.quality["plan_end_error_um"] < 2.0, path.quality
    async with daemon(tmp_path) as d:  # the journal stored it before the daemon closed: a restart has it in force
        again, stored = d.manager.calibration_in_force("a")
        assert stored is not None and again.directions_deg == calibration.directions_deg
        assert [c.active for c in d.manager.calibration_history("a")] == [True]
        d.manager.reset_calibration("a")
        configured, none = d.manager.calibration_in_force("a")
        assert none is None and configured.direction_deg is None and configured.speeds == (200.0, 200.0, 200.0)
    async with daemon(tmp_path) as d:  # the reset is stored too; the history is kept
        assert d.manager.calibration_in_force("a")[1] is None
        assert [c.active for c in d.manager.calibration_history("a")] == [False]


async def test_a_robot_without_a_tracker_cannot_be_calibrated(tmp_path: Path) -> None:
    async with daemon(tmp_path, robot(tracker=False)) as d:
        with pytest.raises(TrackerError, match="has no tracker: a calibration measures"):
            await d.manager.submit(calibrate())


async def test_a_cancelled_calibration_leaves_the_calibration_in_force(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d:
        job = await d.manager.submit(calibrate(CalibrationSpec(repeats=10, rest_s=0.3)))
        while d.manager.get(job.id).state is not JobState.RUNNING:
            await asyncio.sleep(0.01)
        await d.manager.cancel(job.id)
        done = await finished(d, job.id)
        # cut short on the board ("...; the calibration in force is unchanged"), or before its first segment
        assert done.state is JobState.CANCELLED and done.reason.startswith("cancelled by the user"), done.reason
        assert d.manager.calibration_in_force("a")[1] is None


async def test_a_move_too_long_for_one_segment_is_refused_at_once(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d:
        with pytest.raises(ParameterError, match="segment"):
            await d.manager.submit(calibrate(CalibrationSpec(move_um=10_000.0)))


async def test_the_api_calibrates_lists_and_resets(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d:
        transport = httpx.ASGITransport(app=create_app(d))
        async with httpx.AsyncClient(transport=transport, base_url="http://piezod", timeout=30) as api:
            answer = await api.post("/v1/robots/a/calibrate", json={"repeats": 2, "pair_ratios": []})
            assert answer.status_code == 201 and answer.headers["location"] == f"/v1/jobs/{answer.json()['id']}"
            assert answer.json()["curve"]["kind"] == "calibration" and answer.json()["request"]["calibration"]
            job = await finished(d, answer.json()["id"])
            assert job.state is JobState.COMPLETED, job.reason
            shown = (await api.get("/v1/robots/a")).json()["calibration"]
            assert shown["source"] == "measured" and shown["measured_by_job"] == job.id
            assert len(shown["direction_sigma_deg"]) == 3 and math.isclose(
                shown["sector_angles_deg"][1], 124, abs_tol=1
            )
            for _ in range(100):  # stored by the journal, off the loop
                listed = (await api.get("/v1/robots/a/calibrations")).json()["calibrations"]
                if listed:
                    break
                await asyncio.sleep(0.02)
            assert listed[0]["active"] and listed[0]["job"] == job.id and len(listed[0]["fit"]["sectors"]) == 3
            reset = await api.delete("/v1/robots/a/calibration")
            assert reset.status_code == 200 and reset.json()["calibration"]["source"] == "configuration"
            assert (await api.post("/v1/robots/nobody/calibrate")).status_code == 404
            bad = await api.post("/v1/robots/a/calibrate", json={"repeats": 0})
            assert bad.status_code == 422
