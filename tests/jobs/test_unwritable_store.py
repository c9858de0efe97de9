"""The job database refuses writes for a while (another program holds its lock): nothing is recorded wrongly.

A change that could not be stored is kept and stored once it can, in order; meanwhile the API
shows jobs as they are, says 503 for a change it could not store, and /healthz is degraded.
(The fault suite does the same with a full disk, on the daemon's process.)
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import sqlite3
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from piezod.api.app import create_app
from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon

pytestmark = pytest.mark.timeout(120)
SINE = {"kind": "function", "expr": "sin(x)", "x_start": -3 * math.pi, "x_end": 3 * math.pi}


@contextlib.asynccontextmanager
async def api(tmp_path: Path) -> AsyncIterator[tuple[httpx.AsyncClient, Daemon]]:
    robot = {"name": "a", "emulated": True, "calibration": {"alpha_deg": 45.0, "speed_um_s": 5.0}}
    daemon = Daemon(parse_config({"daemon": {"state_dir": str(tmp_path)}, "robot": [robot]}))
    await daemon.start()
    transport = httpx.ASGITransport(app=create_app(daemon))
    try:
        async with httpx.AsyncClient(transport=transport, base_url="http://piezod") as client:
            yield client, daemon
    finally:
        await daemon.close()


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    """Another program takes the database's write lock and keeps it."""
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    try:
        yield
    finally:
        other.execute("ROLLBACK")
        other.close()


def stored_state(path: Path, job_id: int) -> str:
    with contextlib.closing(sqlite3.connect(path)) as conn:
        return str(conn.execute("SELECT state FROM jobs WHERE id = ?", (job_id,)).fetchone()[0])


async def until(condition: Any, timeout_s: float = 20.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not await condition():
        assert loop.time() < deadline, "condition not met in time"
        await asyncio.sleep(0.02)


async def test_a_cancel_the_disk_refuses_says_503_and_is_stored_once_it_can(tmp_path: Path) -> None:
    database = tmp_path / "jobs.sqlite3"
    async with api(tmp_path) as (client, daemon):
        job_id = (await client.post("/v1/jobs", json={"robot": "a", "curve": SINE, "epsilon_um": 0.05})).json()["id"]

        async def running() -> bool:
            job = (await client.get(f"/v1/jobs/{job_id}")).json()
            return bool(job["state"] == "running" and job["progress"]["segments_done"] > 3)

        await until(running)
        with locked(database):
            cancel = await client.post(f"/v1/jobs/{job_id}/cancel")
            assert cancel.status_code == 503, cancel.text
            assert "cancelled, but that could not be stored yet" in cancel.json()["detail"]
            assert "locked" in cancel.json()["detail"]
            health = (await client.get("/healthz")).json()
            assert health["status"] == "degraded" and "locked" in health["database"]
            assert (await client.get(f"/v1/jobs/{job_id}")).json()["state"] == "cancelled"  # as it is
            assert stored_state(database, job_id) == "running"  # not on the disk yet
            refused = await client.post("/v1/jobs", json={"robot": "a", "curve": SINE, "epsilon_um": 0.05})
            assert refused.status_code == 503  # not accepted: it could not be stored

        async def converged() -> bool:
            return stored_state(database, job_id) == "cancelled"

        await until(converged)
        assert (await client.get("/healthz")).json()["database"] == "ok"
        states = [e.state for e in daemon.manager.events(job_id)]
        assert [str(s) for s in states][-2:] == ["running", "cancelled"]  # in order, nothing skipped
    assert stored_state(database, job_id) == "cancelled"  # and after a clean shutdown


async def test_progress_and_the_end_of_a_job_are_stored_in_order_after_the_disk_comes_back(tmp_path: Path) -> None:
    database = tmp_path / "jobs.sqlite3"
    async with api(tmp_path) as (client, daemon):
        short = {**SINE, "x_end": -2.5 * math.pi}
        job_id = (await client.post("/v1/jobs", json={"robot": "a", "curve": short, "epsilon_um": 0.05})).json()["id"]

        async def started() -> bool:
            return bool((await client.get(f"/v1/jobs/{job_id}")).json()["state"] == "running")

        await until(started)
        with locked(database):

            async def finished() -> bool:
                return bool((await client.get(f"/v1/jobs/{job_id}")).json()["state"] == "completed")

            await until(finished, 60.0)  # the robot went on: the disk's trouble is not the robot's
            assert stored_state(database, job_id) != "completed"  # behind, in order

        async def converged() -> bool:
            return stored_state(database, job_id) == "completed"

        await until(converged)
        job = (await client.get(f"/v1/jobs/{job_id}")).json()
        assert job["progress"]["segments_done"] == job["progress"]["segments_total"]
        trace = daemon.store.load_trace(job_id)
        assert len(trace) == job["progress"]["segments_total"] + 1  # every point of the path, none lost
