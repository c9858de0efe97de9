"""GET /v1/robots/{name}: what a person needs to know about a robot, its calibration and its queue included."""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import pytest

from piezod.api.app import create_app
from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon


@pytest.fixture
async def api(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    robot = {
        "name": "stage",
        "emulated": True,
        "calibration": {"alpha_deg": 30.0, "speed_um_s": [210.0, 195.0, 205.0], "amplitude_v": 20.0},
    }
    daemon = Daemon(parse_config({"daemon": {"state_dir": str(tmp_path)}, "robot": [robot]}))
    await daemon.start()
    await daemon.robots["stage"].wait_connected()
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=create_app(daemon)), base_url="http://piezod") as c:
        yield c
    await daemon.close()


async def test_a_robot_shows_its_calibration(api: httpx.AsyncClient) -> None:
    robot = (await api.get("/v1/robots/stage")).json()
    c = robot["calibration"]
    assert (c["sectors"], c["alpha_deg"], c["sector_angles_deg"]) == (3, 30.0, [30.0, 150.0, 270.0])
    assert c["speed_um_s"] == [210.0, 195.0, 205.0]  # at the reference excitation, 40 V and 25 kHz
    assert (c["amplitude_v"], c["frequency_hz"]) == (20.0, 25_000)
    assert c["speed_now_um_s"] == pytest.approx([105.0, 97.5, 102.5])  # at the 20 V jobs use
    assert (robot["queue"], robot["queue_reason"], robot["next_job"]) == ("idle", "", None)


async def test_a_held_queue_says_why_and_what_would_start(api: httpx.AsyncClient) -> None:
    held = (await api.post("/v1/robots/stage/queue/hold")).json()
    assert (held["queue"], held["queue_reason"]) == ("held", "held by the user")
    curve = {"kind": "function", "expr": "sin(x)", "x_start": 0.0, "x_end": 1.0}
    job = (await api.post("/v1/jobs", json={"robot": "stage", "curve": curve})).json()
    assert (await api.get("/v1/robots/stage")).json()["next_job"] == job["id"]
    assert (await api.get(f"/v1/jobs/{job['id']}")).json()["state"] == "queued"
    resumed = (await api.post("/v1/robots/stage/queue/resume")).json()
    assert resumed["queue"] in ("running", "idle")
