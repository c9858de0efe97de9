"""The lab's setup, end to end over HTTP: `piezod serve` in one process, the board (`piezod emulate`) in
another, a pretend USB-CAN adapter's pty between them; jobs submitted, followed on SSE, paused, cancelled,
estopped, and the daemon restarted under a running job."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.processes import Server, board, slcan_robot

KEY = "e2e-key-" + "x" * 24
NODE = 4
SPEED_UM_S = 20.0


def config_file(path: Path, pty: str) -> Path:
    path.write_text(
        f"""
[daemon]
api_key = "{KEY}"
"""
        + slcan_robot(pty, node=NODE, speed_um_s=SPEED_UM_S),
        encoding="utf-8",
    )
    return path


def board_at(log: Path, start_um: tuple[float, float]) -> contextlib.AbstractContextManager[str]:
    return board(log, start_um, node=NODE, speed_um_s=SPEED_UM_S)


def sine(x_start: float, x_end: float) -> dict[str, Any]:
    return {
        "robot": "stage",
        "curve": {"kind": "function", "expr": "sin(x)", "x_start": x_start, "x_end": x_end},
        "epsilon_um": 0.05,
        "alpha_deg": 45,
    }


def wait(server: Server, job_id: int, condition: Any, timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        job: dict[str, Any] = server.http.get(f"/v1/jobs/{job_id}").json()
        if condition(job):
            return job
        assert time.monotonic() < deadline, job
        time.sleep(0.05)


FINISHED = {"completed", "cancelled", "estopped", "failed", "interrupted"}


def board_reports_holding(server: Server, job_id: int, reports: int, timeout_s: float = 10.0) -> int:
    """Wait for ``reports`` more STATUS reports of the board (two frames each: STATUS, POSITION), every one of
    them showing it in HOLD with nothing more executed; returns the job's executed count, which did not move.

    A job's progress is recorded ten times a second: what the board executed before the HOLD reaches the job's
    count within a tenth of a second, so the count is read once it has had three of those to settle."""
    time.sleep(0.3)
    first = server.http.get("/v1/robots/stage").json()
    done = server.http.get(f"/v1/jobs/{job_id}").json()["progress"]["segments_done"]
    deadline = time.monotonic() + timeout_s
    while True:
        robot = server.http.get("/v1/robots/stage").json()
        assert robot["board_state"] == "hold" and robot["done_seq"] == first["done_seq"], robot
        assert server.http.get(f"/v1/jobs/{job_id}").json()["progress"]["segments_done"] == done
        if robot["link_stats"]["frames_received"] >= first["link_stats"]["frames_received"] + 2 * reports:
            return int(done)
        assert time.monotonic() < deadline, robot
        time.sleep(0.02)


class Follower:
    """Everything on GET /v1/events, collected in a thread from before the job is submitted."""

    def __init__(self, server: Server) -> None:
        self.events: list[dict[str, Any]] = []
        self.connected = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(server.url,), daemon=True)
        self.thread.start()
        assert self.connected.wait(10), "no event stream"

    def _run(self, url: str) -> None:
        with contextlib.suppress(httpx.HTTPError), httpx.stream("GET", url + "/v1/events", timeout=120) as response:
            assert response.headers["content-type"].startswith("text/event-stream")
            data: list[str] = []
            for line in response.iter_lines():
                if line.startswith("data:"):
                    data.append(line[5:].strip())
                elif not line and data:
                    self.events.append(json.loads("\n".join(data)))
                    data = []
                    self.connected.set()  # the first event is each robot's state

    def until_finished(self, job_id: int, timeout_s: float = 60.0) -> list[dict[str, Any]]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            mine = [e for e in list(self.events) if e.get("job") == job_id]
            if any(e["type"] == "job" and e["state"] in FINISHED for e in mine):
                return mine
            time.sleep(0.05)
        raise AssertionError(f"job {job_id} did not finish; events: {self.events[-5:]}")


@pytest.fixture
def lab(tmp_path: Path) -> Iterator[tuple[Server, Path, Path, Path]]:
    log = tmp_path / "executed.csv"
    start = (-math.pi - 0.0707, -0.0707)  # near the plan's start on g**; refined below
    from piezod.planning.curves import FunctionCurve
    from piezod.planning.switching_leg import plan_switching_legs

    plan = plan_switching_legs(FunctionCurve("sin(x)", -math.pi, math.pi), epsilon=0.05, alpha_deg=45.0)
    start = plan.start_point or start
    with board_at(log, start) as pty:
        config = config_file(tmp_path / "piezod.toml", pty)
        server = Server(config, tmp_path / "state", KEY)
        try:
            yield server, config, tmp_path / "state", log
        finally:
            if server.process.poll() is None:
                assert server.stop() == 0


@pytest.mark.timeout(240)
def test_the_lab_over_http(lab: tuple[Server, Path, Path, Path]) -> None:
    server, config, state, log = lab
    # 1. submit, follow on SSE to completion, check where the robot really ended up
    follower = Follower(server)
    created = server.http.post("/v1/jobs", json=sine(-math.pi, math.pi))
    assert created.status_code == 201, created.text
    job_id = created.json()["id"]
    events = follower.until_finished(job_id)
    states = [e["state"] for e in events if e["type"] == "job"]
    assert states == ["queued", "planning", "ready", "running", "completed"], states
    done_counts = [e["segments_done"] for e in events if e["type"] == "progress"]
    assert done_counts == sorted(done_counts) and done_counts, "progress only grows"
    job = server.http.get(f"/v1/jobs/{job_id}").json()
    total = job["progress"]["segments_total"]
    assert job["state"] == "completed" and job["progress"]["segments_done"] == total
    assert job["timings"]["running_s"] > 0 and job["timings"]["estimated_duration_s"] > 0
    with log.open(newline="") as file:
        rows = list(csv.DictReader(file))
    assert [int(r["seq"]) for r in rows] == list(range(total))
    true_end = (float(rows[-1]["end_x_um"]), float(rows[-1]["end_y_um"]))
    assert math.dist(true_end, (math.pi, 0.0)) <= 0.05 + 1e-3
    plot = server.http.get(f"/v1/jobs/{job_id}/plot.png")
    assert plot.status_code == 200 and plot.content.startswith(b"\x89PNG")

    # 2. pause and resume a long job, then cancel it
    long_id = server.http.post("/v1/jobs", json=sine(-30.0, 30.0)).json()["id"]
    wait(server, long_id, lambda j: j["state"] == "running" and j["progress"]["segments_done"] > 5)
    paused = server.http.post(f"/v1/jobs/{long_id}/pause")
    assert paused.status_code == 200 and paused.json()["state"] == "paused"
    paused_at = time.monotonic()  # the emulator's log is in the same clock (CLOCK_MONOTONIC, another process)
    held = board_reports_holding(server, long_id, 5)  # five of the board's own reports, all in HOLD, none moving
    resumed_at = time.monotonic()
    assert server.http.post(f"/v1/jobs/{long_id}/resume").json()["state"] == "running"
    wait(server, long_id, lambda j: j["progress"]["segments_done"] > held + 5)
    with log.open(newline="") as file:  # the board's own account: nothing started while it was held
        started = [float(r["started_at"]) for r in csv.DictReader(file)]
    assert not [t for t in started if paused_at < t < resumed_at]
    cancelled = server.http.post(f"/v1/jobs/{long_id}/cancel").json()
    assert cancelled["state"] == "cancelled", cancelled

    # 3. ESTOP in the middle of a job; the robot stays latched until its fault is cleared
    estop_id = server.http.post("/v1/jobs", json=sine(-30.0, 30.0)).json()["id"]
    wait(server, estop_id, lambda j: j["state"] == "running" and j["progress"]["segments_done"] > 5)
    assert server.http.post("/v1/estop").json() == {"estopped": ["stage"], "not_connected": []}
    assert wait(server, estop_id, lambda j: j["state"] in FINISHED)["state"] == "estopped"
    robot = server.http.get("/v1/robots/stage").json()
    assert robot["estopped"] and server.http.get("/healthz").json()["status"] == "degraded"
    cleared = server.http.post("/v1/robots/stage/clear-fault")
    assert cleared.status_code == 200 and not cleared.json()["estopped"]
    assert cleared.json()["queue"] == "held"  # nothing starts from where the ESTOP left the robot, until asked
    assert "piezod_estops_total 1.0" in server.http.get("/metrics").text
    assert server.http.post("/v1/robots/stage/queue/resume").json()["queue"] == "idle"

    # 4. the daemon restarted under a running job: it stops the board, the job is interrupted, the queue is held
    #    (the robot stands where the job was cut off) and runs on once a person resumes it
    running = server.http.post("/v1/jobs", json=sine(-30.0, 30.0)).json()["id"]
    queued = server.http.post("/v1/jobs", json=sine(0.0, 1.0)).json()["id"]
    wait(server, running, lambda j: j["state"] == "running" and j["progress"]["segments_done"] > 5)
    assert server.stop(signal.SIGTERM) == 0
    assert "stopping the robots" in "".join(server.log)
    again = Server(config, state, KEY)
    try:
        interrupted = again.http.get(f"/v1/jobs/{running}").json()
        assert interrupted["state"] == "interrupted" and interrupted["reason"] == "the daemon was stopped"
        robot = again.http.get("/v1/robots/stage").json()
        assert (robot["queue"], robot["next_job"]) == ("held", queued), robot
        assert robot["queue_reason"] == f"job {running} ended interrupted on the robot: the daemon was stopped"
        until_connected = time.monotonic() + 10
        while not again.http.get("/v1/robots/stage").json()["connected"]:
            assert time.monotonic() < until_connected
            time.sleep(0.05)
        assert again.http.post("/v1/robots/stage/queue/resume").status_code == 200
        assert wait(again, queued, lambda j: j["state"] in FINISHED)["state"] == "completed"
    finally:
        assert again.stop() == 0
