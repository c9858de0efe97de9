"""What the web console needs of the API: geometry for a window, a thinned trace, a job's events, progress
ten times a second with the deviation, the API key's requirement, faults by name; the page and its assets."""

from __future__ import annotations

import asyncio
import re
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from firmware_protocol import FaultCode
from piezod.api.app import create_app
from piezod.api.routes.console import assets_dir
from piezod.daemon.config import parse_config
from piezod.daemon.daemon import Daemon

KEY = "console-key-" + "k" * 20
SINE = {"kind": "function", "expr": "10*sin(x/10)", "x_start": -31.4, "x_end": 31.4}


async def started(tmp_path: Path, api_key: str | None = None) -> tuple[Daemon, httpx.AsyncClient]:
    robot = {"name": "stage", "emulated": True, "calibration": {"alpha_deg": 0.0, "speed_um_s": 200.0}}
    daemon = Daemon(parse_config({"daemon": {"state_dir": str(tmp_path)}, "robot": [robot]}))
    await daemon.start()
    await daemon.robots["stage"].wait_connected()
    transport = httpx.ASGITransport(app=create_app(daemon, api_key=api_key))
    return daemon, httpx.AsyncClient(transport=transport, base_url="http://piezod", timeout=30)


@pytest.fixture
async def api(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    daemon, client = await started(tmp_path)
    async with client:
        yield client
    await daemon.close()


async def finished(api: httpx.AsyncClient, job_id: int, timeout_s: float = 60) -> dict[str, Any]:
    async with asyncio.timeout(timeout_s):
        while True:
            job = (await api.get(f"/v1/jobs/{job_id}")).json()
            if job["state"] in ("completed", "failed", "cancelled", "estopped", "interrupted"):
                return job
            await asyncio.sleep(0.05)


async def test_a_jobs_geometry_is_its_curve_tube_and_legs(api: httpx.AsyncClient) -> None:
    job = (await api.post("/v1/jobs", json={"robot": "stage", "curve": SINE, "epsilon_um": 1.0})).json()
    assert (await finished(api, job["id"]))["state"] == "completed"
    plan = (await api.get(f"/v1/jobs/{job['id']}/plan")).json()
    drawn = (await api.get(f"/v1/jobs/{job['id']}/geometry", params={"max_points": 3000})).json()
    assert drawn["window_um"] is None and drawn["epsilon_um"] == 1.0
    assert drawn["legs_total"] == plan["switching_points"] and not drawn["decimated"]
    (legs,) = drawn["legs"]
    path = [plan["legs"][0]["start"]] + [leg["end"] for leg in plan["legs"]]
    np.testing.assert_allclose(legs["points_um"], path, atol=1e-3)
    assert legs["sectors"] == [leg["sector"] for leg in plan["legs"]]
    assert drawn["sector_angles_deg"] == plan["sector_angles_deg"]
    (run,) = drawn["curve"]
    centre = np.array(run["centre_um"])
    assert 1000 < len(centre) <= 3000  # a point per pixel
    np.testing.assert_allclose(centre[:, 1], 10 * np.sin(centre[:, 0] / 10), atol=0.01)  # to a tenth of a pixel
    np.testing.assert_allclose(drawn["ends_um"], [[-31.4, 10 * np.sin(-3.14)], [31.4, 10 * np.sin(3.14)]], atol=1e-9)


async def test_a_window_gives_what_is_in_it(api: httpx.AsyncClient) -> None:
    job = (await api.post("/v1/jobs", json={"robot": "stage", "curve": SINE, "epsilon_um": 0.2})).json()
    await finished(api, job["id"])
    window = {"x_min": 0.0, "y_min": -1.0, "x_max": 2.0, "y_max": 3.0}
    drawn = (await api.get(f"/v1/jobs/{job['id']}/geometry", params={**window, "max_points": 500})).json()
    assert drawn["window_um"] == [0.0, -1.0, 2.0, 3.0]
    for run in drawn["legs"]:  # every run's legs cross the window: none lies wholly outside it
        points = np.array(run["points_um"])
        assert points[:, 0].max() >= 0.0 and points[:, 0].min() <= 2.0
    total = sum(len(r["sectors"]) for r in drawn["legs"])
    assert 0 < total < drawn["legs_total"]
    centre = np.vstack([np.array(r["centre_um"]) for r in drawn["curve"]])
    assert centre[:, 0].min() > -1.5 and centre[:, 0].max() < 3.5  # near the window, not the whole curve


@pytest.mark.parametrize(
    ("params", "field", "words"),
    [
        ({"x_min": 0}, "x_min", "all four"),
        ({"x_min": 1, "y_min": 0, "x_max": 1, "y_max": 2}, "x_max", "an empty window"),
        ({"max_points": 1}, "max_points", "greater than or equal to 2"),
        ({"x_min": "nan", "y_min": 0, "x_max": 1, "y_max": 2}, "x_min", "x_min: "),
    ],
)
async def test_a_bad_window_is_refused_with_its_field(
    api: httpx.AsyncClient, params: dict[str, Any], field: str, words: str
) -> None:
    job = (await api.post("/v1/jobs", json={"robot": "stage", "curve": SINE, "epsilon_um": 1.0})).json()
    answer = await api.get(f"/v1/jobs/{job['id']}/geometry", params=params)
    assert answer.status_code == 422, answer.text
    assert answer.json()["field"] == field and words in answer.json()["detail"]


async def test_geometry_of_what_is_not_a_curve_job(api: httpx.AsyncClient) -> None:
    assert (await api.get("/v1/jobs/999/geometry")).status_code == 404
    calibration = await api.post("/v1/robots/stage/calibrate", json={"repeats": 1, "pair_ratios": []})
    answer = await api.get(f"/v1/jobs/{calibration.json()['id']}/geometry")
    assert answer.status_code == 409 and "calibration" in answer.json()["detail"]


async def test_a_requests_geometry_is_its_preview_background(api: httpx.AsyncClient) -> None:
    body = {"robot": "stage", "curve": SINE, "epsilon_um": 0.5}
    drawn = (await api.post("/v1/geometry", json=body, params={"max_points": 200})).json()
    assert drawn["legs"] == [] and drawn["legs_total"] is None
    assert 100 < len(drawn["curve"][0]["upper_um"]) <= 200
    bad = await api.post("/v1/geometry", json={**body, "curve": {**SINE, "expr": "sin(x"}})
    assert bad.status_code == 422 and bad.json()["field"] == "curve.expr", bad.text
    calibration = await api.post("/v1/geometry", json={"robot": "stage", "calibration": {}})
    assert calibration.status_code == 422 and calibration.json()["field"] == "curve"


async def test_a_trace_thinned_to_what_a_picture_needs(api: httpx.AsyncClient) -> None:
    job = (await api.post("/v1/jobs", json={"robot": "stage", "curve": SINE, "epsilon_um": 1.0})).json()
    await finished(api, job["id"])
    whole = (await api.get(f"/v1/jobs/{job['id']}/trace")).json()
    thinned = (await api.get(f"/v1/jobs/{job['id']}/trace", params={"max_samples": 10})).json()
    assert whole["total"] == thinned["total"] == len(whole["samples"]) > 10
    assert len(thinned["samples"]) == 10
    assert thinned["samples"][0] == whole["samples"][0] and thinned["samples"][-1] == whole["samples"][-1]
    assert all(s in whole["samples"] for s in thinned["samples"])


async def test_a_jobs_events_are_its_states_with_reasons(api: httpx.AsyncClient) -> None:
    job = (await api.post("/v1/jobs", json={"robot": "stage", "curve": SINE, "epsilon_um": 1.0})).json()
    await finished(api, job["id"])
    events = (await api.get(f"/v1/jobs/{job['id']}/events")).json()
    assert [e["state"] for e in events["events"]] == ["queued", "planning", "ready", "running", "completed"]
    assert all(e["reason"] for e in events["events"])
    times = [e["at"] for e in events["events"]]
    assert times == sorted(times)
    assert (await api.get("/v1/jobs/999/events")).status_code == 404


async def test_progress_comes_ten_times_a_second_with_the_measured_deviation(tmp_path: Path) -> None:
    """The console draws the robot's path from these (GET /v1/events carries the bus's events as they are)."""
    daemon, api = await started(tmp_path)
    body = {"robot": "stage", "curve": {**SINE, "x_start": -62.8, "x_end": 62.8}, "epsilon_um": 2.0}
    progress: list[dict[str, Any]] = []
    running: dict[str, Any] = {}
    async with api:
        with daemon.manager.bus.subscribe() as queue:
            job = (await api.post("/v1/jobs", json=body)).json()
            async with asyncio.timeout(60):
                while True:
                    event = await queue.get()
                    if event["type"] == "progress" and event["job"] == job["id"]:
                        progress.append(event)
                        if len(progress) == 3:  # running: how it is driven is known already, what it did is not
                            running = (await api.get(f"/v1/jobs/{job['id']}")).json()["tracking"]
                    if event["type"] == "job" and event["job"] == job["id"] and event["state"] == "completed":
                        break
        done = await finished(api, job["id"])
    await daemon.close()
    span_s = progress[-1]["at"] - progress[0]["at"]
    assert span_s > 1.0, span_s
    assert len(progress) / span_s >= 9.0, (len(progress), span_s)  # 10 a second, less a little jitter
    assert done["tracking"]["mode"] == "closed"
    assert running["mode"] == "closed" and running["rule"] == done["tracking"]["rule"] and "replans" not in running
    measured = [e for e in progress if "deviation_um" in e]
    assert len(measured) > len(progress) / 2
    assert all(e["worst_deviation_um"] >= e["deviation_um"] for e in measured)
    assert all(len(e["measured_position_um"]) == 2 for e in measured)
    fractions = [e["curve_fraction"] for e in measured]  # how far along the curve: the loop's own progress
    assert all(0 <= f <= 1 for f in fractions) and fractions[-1] > 0.9
    assert fractions[len(fractions) // 2] < fractions[-1]
    worst = max(e["worst_deviation_um"] for e in measured)
    assert worst <= done["quality"]["max_deviation_um"] + 1e-9  # of fewer samples than the verdict's


async def test_health_says_whether_changes_need_the_key(tmp_path: Path) -> None:
    for key, required in ((None, False), (KEY, True)):
        daemon, client = await started(tmp_path / str(required), api_key=key)
        async with client:
            health = (await client.get("/healthz")).json()
            assert health["api_key_required"] is required and health["estop_needs_key"] is required
            robot = (await client.get("/v1/robots/stage")).json()
            assert robot["fault_names"] == [] and robot["faults"] == 0
        await daemon.close()


async def test_a_daemon_may_let_anyone_stop_its_robots(tmp_path: Path) -> None:
    robot = {"name": "stage", "emulated": True}
    daemon = Daemon(parse_config({"daemon": {"state_dir": str(tmp_path)}, "robot": [robot]}))
    await daemon.start()
    app = create_app(daemon, api_key=KEY, estop_needs_key=False)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://piezod") as anyone:
        assert (await anyone.get("/healthz")).json()["estop_needs_key"] is False
        stopped = await anyone.post("/v1/estop")
        assert stopped.status_code == 200 and stopped.json()["estopped"] == ["stage"]
        assert (await anyone.post("/v1/robots/stage/clear-fault")).status_code == 401  # nothing else opens
        body = {"robot": "stage", "curve": SINE}
        assert (await anyone.post("/v1/jobs", json=body)).status_code == 401
    await daemon.close()


async def test_a_big_picture_never_holds_the_loop(tmp_path: Path) -> None:
    """20 000 points of a 29 000-leg plan: encoded a chunk at a time (in one piece: 250 ms on the loop,
    enough for a closed loop's tracker watchdog to hold its job)."""
    daemon, api = await started(tmp_path)
    async with api:
        body = {"robot": "stage", "curve": {**SINE, "expr": "sin(x)", "x_start": -400.0, "x_end": 400.0},
                "epsilon_um": 0.02}  # fmt: skip
        job = (await api.post("/v1/jobs", json=body)).json()
        async with asyncio.timeout(120):
            while (await api.get(f"/v1/jobs/{job['id']}")).json()["state"] != "running":
                await asyncio.sleep(0.05)
        await api.post(f"/v1/jobs/{job['id']}/cancel")
        gaps_s: list[float] = []  # the loop thread's CPU time between two ticks of a 1 ms ticker

        async def tick() -> None:
            last_s = time.thread_time()
            while True:
                await asyncio.sleep(0.001)
                now_s = time.thread_time()
                gaps_s.append(now_s - last_s)
                last_s = now_s

        ticker = asyncio.create_task(tick())
        answers = [await api.get(f"/v1/jobs/{job['id']}/geometry", params={"max_points": 20000}) for _ in range(3)]
        ticker.cancel()
    await daemon.close()
    assert [a.status_code for a in answers] == [200, 200, 200]
    sizes, drawn = [len(a.content) for a in answers], answers[-1].json()  # read here: the test's own work
    assert drawn["decimated"] and drawn["legs_total"] > 20_000 and sizes[0] > 1_000_000
    assert sum(len(r["points_um"]) for r in drawn["legs"]) <= 20_000
    assert max(gaps_s) < 0.025, f"the loop was held for {max(gaps_s) * 1e3:.1f} ms of CPU"  # here: 3-6 ms


async def test_a_faulted_board_names_its_faults(tmp_path: Path) -> None:
    daemon, api = await started(tmp_path)
    async with api:
        daemon.emulators["stage"].inject_fault(FaultCode.OVERCURRENT)
        async with asyncio.timeout(10):
            while not (robot := (await api.get("/v1/robots/stage")).json())["fault_names"]:
                await asyncio.sleep(0.05)
    await daemon.close()
    assert robot["fault_names"] == ["overcurrent"] and robot["faults"] == 1 << (FaultCode.OVERCURRENT - 1)
    assert robot["board_state"] == "fault"


async def test_the_page_and_its_assets_come_from_the_package(api: httpx.AsyncClient) -> None:
    page = await api.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    policy = page.headers["content-security-policy"]
    assert "default-src 'self'" in policy and "connect-src 'self'" in policy
    referenced = re.findall(r'(?:src|href)="(/console/[^"]+)"', page.text)
    assert "/console/main.js" in referenced and "/console/console.css" in referenced
    imports: list[str] = []
    for path in sorted(assets_dir().glob("*.js")):
        imports += [f"/console/{m}" for m in re.findall(r'from "\./([^"]+)"', path.read_text(encoding="utf-8"))]
    for asset in sorted(set(referenced + imports)):
        answer = await api.get(asset)
        assert answer.status_code == 200, asset
        assert answer.headers["content-security-policy"] == policy
    assert (await api.get("/console/main.js")).headers["content-type"].startswith("text/javascript")
    assert (await api.get("/console/nothing.js")).status_code == 404
    assert (await api.get("/console", follow_redirects=False)).headers["location"] == "/"


def test_no_asset_names_another_origin() -> None:
    """Nothing the page loads, imports or connects to is elsewhere (the browser tests check it in use)."""
    for path in sorted(assets_dir().iterdir()):
        text = path.read_text(encoding="utf-8")
        # the SVG's namespace is a name, not a request
        names = [u for u in re.findall(r"(?:https?:)?//[\w.-]+\.\w+[/\w.-]*", text) if "www.w3.org/2000/svg" not in u]
        assert not names, (path.name, names)
