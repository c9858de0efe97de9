"""What one request may ask the daemon to compute: bounded in time, in number, and per client.

The checks of a submission and the plan of a dry run run in worker processes: one that computes
too long is killed and answered with a 422 that says so; a client with as many requests in
flight as it may have gets 429; the daemon with as many as it takes, 503. A normal submission
does not wait behind slow ones.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from piezod.api.app import create_app
from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon

pytestmark = pytest.mark.timeout(120)
SINE = {"kind": "function", "expr": "sin(x)", "x_start": -math.pi, "x_end": math.pi}
#: legal and within the expression bounds, but its checks sample f'' of ~4 000 nodes over 10 000 µm: seconds of CPU
SLOW = {"kind": "function", "expr": "sin(" * 20 + "x" + ")" * 20, "x_start": 0.0, "x_end": 10_000.0}


def job(curve: dict[str, Any]) -> dict[str, Any]:
    return {"robot": "r1", "curve": curve, "epsilon_um": 0.1}


@contextlib.asynccontextmanager
async def daemon(tmp_path: Path, **settings: Any) -> AsyncIterator[Daemon]:
    config = parse_config(
        {"daemon": {"state_dir": str(tmp_path), **settings}, "robot": [{"name": "r1", "emulated": True}]}
    )
    d = Daemon(config)
    await d.start()
    try:
        yield d
    finally:
        await d.close()


def client(d: Daemon, address: str) -> httpx.AsyncClient:
    transport = httpx.ASGITransport(app=create_app(d), client=(address, 40000))
    return httpx.AsyncClient(transport=transport, base_url="http://piezod", timeout=60)


async def test_a_check_that_computes_too_long_is_killed_and_answered_with_422(tmp_path: Path) -> None:
    async with daemon(tmp_path, request_timeout_s=0.5) as d, client(d, "10.0.0.1") as http:
        answer = await http.post("/v1/jobs", json=job(SLOW))
        assert answer.status_code == 422, answer.text
        body = answer.json()
        assert body["field"] == "curve" and body["detail"].startswith("checking the curve took longer than 0.5 s")
        planned = await http.post("/v1/plan", json=job(SLOW))
        assert planned.status_code == 422 and planned.json()["detail"].startswith("planning took longer than 0.5 s")
        assert (await http.post("/v1/jobs", json=job(SINE))).status_code == 201  # and the next one is fine
        assert d.store.count_jobs() == 1


async def test_a_bomb_is_refused_at_once_by_its_size(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d, client(d, "10.0.0.1") as http:
        bomb = {"kind": "function", "expr": "sin(" * 50 + "x" + ")" * 50, "x_start": 0.0, "x_end": 100.0}
        answer = await http.post("/v1/jobs", json=job(bomb))
        assert answer.status_code == 422 and "too complex" in answer.json()["detail"], answer.text
        assert answer.json()["field"] == "curve.expr"


async def test_checks_in_flight_are_bounded_per_client_and_in_all_and_a_normal_one_does_not_wait(
    tmp_path: Path,
) -> None:
    async with (
        daemon(tmp_path, request_timeout_s=30, max_checks_per_client=2, max_concurrent_checks=3) as d,
        client(d, "10.0.0.1") as greedy,
        client(d, "10.0.0.2") as other,
        client(d, "10.0.0.3") as third,
    ):
        slow = [asyncio.ensure_future(greedy.post("/v1/jobs", json=job(SLOW))) for _ in range(2)]
        while sum(d.manager._computing.values()) < 2:  # both being checked
            await asyncio.sleep(0.01)
        refused = await greedy.post("/v1/jobs", json=job(SLOW))
        assert refused.status_code == 429 and refused.headers["Retry-After"] == "1", refused.text
        assert "2 requests of 10.0.0.1 are being checked" in refused.json()["detail"]
        normal = await other.post("/v1/jobs", json=job(SINE))  # a slot of its own, at a higher CPU priority
        assert normal.status_code == 201, normal.text
        assert not any(task.done() for task in slow)  # it did not wait for the slow ones
        third_slow = asyncio.ensure_future(other.post("/v1/jobs", json=job(SLOW)))
        while sum(d.manager._computing.values()) < 3:
            await asyncio.sleep(0.01)
        full = await third.post("/v1/jobs", json=job(SINE))
        assert full.status_code == 503 and "3 requests are being checked" in full.json()["detail"]
        for task in [*slow, third_slow]:
            task.cancel()
        await asyncio.gather(*slow, third_slow, return_exceptions=True)


async def test_a_frequency_the_board_cannot_run_is_refused_at_submission(tmp_path: Path) -> None:
    async with daemon(tmp_path) as d, client(d, "10.0.0.1") as http:
        await d.robots["r1"].wait_connected()
        answer = await http.post("/v1/jobs", json={**job(SINE), "frequency_hz": 1})
        assert answer.status_code == 422, answer.text
        assert answer.json() == {
            "detail": "frequency_hz: 1 Hz is outside what robot r1's board accepts (1000-100000 Hz)",
            "field": "frequency_hz",
        }
        loud = await http.post("/v1/jobs", json={**job(SINE), "amplitude_v": 90})
        assert loud.status_code == 422 and loud.json()["field"] == "amplitude_v", loud.text
        assert "at most 60 V" in loud.json()["detail"]
        assert d.store.count_jobs() == 0
