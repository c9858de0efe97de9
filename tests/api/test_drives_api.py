"""Drives over the REST API: a job body's ``drives``, a plan's legs with their amplitudes, a picture's legs by drive,
and a clear 422 for drives that do not exist."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from piezod.api.app import create_app
from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon

SINE = {"kind": "function", "expr": "10*sin(x/10)", "x_start": -31.4, "x_end": 31.4}


@pytest.fixture
async def api(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    robot = {"name": "stage", "emulated": True, "calibration": {"alpha_deg": 0.0, "pair_gain": [0.9] * 3,
             "pair_bias_deg": [2.0] * 3}, "emulator": {"pair_interaction": 0.9, "pair_bias_deg": 2.0}}  # fmt: skip
    daemon = Daemon(parse_config({"daemon": {"state_dir": str(tmp_path)}, "robot": [robot]}))
    await daemon.start()
    await daemon.robots["stage"].wait_connected()
    transport = httpx.ASGITransport(app=create_app(daemon))
    async with httpx.AsyncClient(transport=transport, base_url="http://piezod", timeout=30) as client:
        yield client
    await daemon.close()


async def finished(api: httpx.AsyncClient, job_id: int) -> dict[str, Any]:
    async with asyncio.timeout(60):
        while (job := (await api.get(f"/v1/jobs/{job_id}")).json())["state"] not in (
            "completed", "failed", "cancelled", "estopped", "interrupted",
        ):  # fmt: skip
            await asyncio.sleep(0.05)
    return job


async def test_a_steered_job_says_its_drives_and_its_legs_amplitudes(api: httpx.AsyncClient) -> None:
    body = {"robot": "stage", "curve": SINE, "epsilon_um": 1.0, "drives": "steered"}
    job = (await api.post("/v1/jobs", json=body)).json()
    done = await finished(api, job["id"])
    assert done["state"] == "completed", done["reason"]
    assert done["request"]["drives"] == "steered" and done["plan"]["drives"] == "steered"
    plan = (await api.get(f"/v1/jobs/{job['id']}/plan")).json()
    assert plan["drives"] == "steered" and 0 < plan["pair_legs"] <= plan["switching_points"]
    paired = [leg for leg in plan["legs"] if leg["next_amplitude_v"] > 0]
    assert len(paired) == plan["pair_legs"]
    assert all(max(leg["amplitude_v"], leg["next_amplitude_v"]) == 40.0 for leg in paired)
    drawn = (await api.get(f"/v1/jobs/{job['id']}/geometry")).json()
    assert drawn["drive_labels"][:3] == [f"sector {j} ({a:g}°)" for j, a in ((1, 0), (2, 120), (3, 240))]
    assert drawn["drive_labels"][3:] == ["sectors 1+2 together", "sectors 2+3 together", "sectors 3+1 together"]
    (legs,) = drawn["legs"]
    # a leg of sectors j and j + 1 is drive m + j
    assert legs["sectors"] == [leg["sector"] + (3 if leg["next_amplitude_v"] > 0 else 0) for leg in plan["legs"]]


async def test_a_dry_run_of_pairs_and_a_single_plan_unchanged(api: httpx.AsyncClient) -> None:
    single = (await api.post("/v1/plan", json={"robot": "stage", "curve": SINE, "epsilon_um": 1.0})).json()
    assert single["drives"] == "single" and single["pair_legs"] == 0
    assert all("amplitude_v" not in leg or leg["amplitude_v"] is None for leg in single["legs"])
    drawn_single = single["legs"]
    pairs = (await api.post("/v1/plan", json={"robot": "stage", "curve": SINE, "epsilon_um": 1.0,
                                              "drives": "pairs"})).json()  # fmt: skip
    assert pairs["drives"] == "pairs" and pairs["switching_points"] < 0.7 * len(drawn_single)
    assert {(leg["amplitude_v"], leg["next_amplitude_v"]) for leg in pairs["legs"]} <= {(40.0, 0.0), (40.0, 40.0)}


@pytest.mark.parametrize(
    ("change", "field"),
    [({"drives": "both"}, "drives"), ({"drives": 2}, "drives"), ({"drives": "steered", "tracking": "closed"}, None)],
)
async def test_drives_that_cannot_be_are_refused_with_the_reason(
    api: httpx.AsyncClient, change: dict[str, Any], field: str | None
) -> None:
    answer = await api.post("/v1/jobs", json={"robot": "stage", "curve": SINE, "epsilon_um": 1.0, **change})
    assert answer.status_code in (400, 422), answer.text
    text = answer.text
    assert ("single" in text and "steered" in text) if field else "closed-loop tracking drives single sectors" in text
