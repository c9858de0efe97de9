"""SIGTERM in each of the fault suite's states: the daemon exits, with status 0, within 2 s, every time.

A service manager stops the daemon whatever it is doing; a daemon that does not stop is killed
and leaves its jobs recorded wrongly. Where a job was running on a board that can be reached,
the board is stopped (STOP) before the daemon exits.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest

from .lab import KEY, SHUTDOWN_WITHIN_S, Lab, lab, sine, until
from .test_load import SLOW, submit_from

pytestmark = [pytest.mark.timeout(120), pytest.mark.slow]


def running_job(the_lab: Lab) -> int:
    job_id = the_lab.submit(sine(-60.0, 60.0))
    the_lab.wait_job(job_id, lambda j: j["state"] == "running" and j["progress"]["segments_done"] > 5)
    return job_id


def adapter_missing(the_lab: Lab) -> None:
    the_lab.start_daemon()
    the_lab.submit(sine(0.0, 1.0))  # a job waits for the robot


def adapter_unplugged_mid_job(the_lab: Lab) -> None:
    the_lab.start_stage()
    the_lab.start_daemon()
    running_job(the_lab)
    assert the_lab.stage is not None
    the_lab.stage.unplug()


def garbling_mid_job(the_lab: Lab) -> None:
    the_lab.start_stage((0.0, 0.0), "--garble", "0.05")
    the_lab.start_daemon()
    running_job(the_lab)


def large_reads_in_flight(the_lab: Lab) -> None:
    the_lab.start_stage()
    the_lab.start_daemon()
    running_job(the_lab)
    plan = {"robot": "stage", "curve": {"kind": "function", "expr": "sin(x)", "x_start": -800, "x_end": 800}}

    def read() -> None:
        with (
            httpx.Client(base_url=the_lab.http.base_url, headers={"X-API-Key": KEY}, timeout=30) as http,
            contextlib.suppress(httpx.HTTPError),  # the daemon stops under it: that is the point
        ):
            http.post("/v1/plan", json=plan)

    for _ in range(8):
        threading.Thread(target=read, daemon=True).start()
    time.sleep(0.3)  # they are being planned and written now


def bombs_in_flight(the_lab: Lab) -> None:
    the_lab.start_stage()
    the_lab.start_daemon()
    for i in range(4):
        threading.Thread(target=submit_from, args=(the_lab, f"127.0.0.{2 + i}", {"robot": "stage", "curve": SLOW}),
                         daemon=True).start()  # fmt: skip
    until(lambda: "piezod_" in the_lab.http.get("/metrics").text, 5, "the daemon")
    time.sleep(0.5)  # their checks are computing


def disk_full_mid_job(the_lab: Lab) -> None:
    the_lab.start_stage()
    the_lab.start_daemon()
    running_job(the_lab)
    the_lab.disk_full(True)
    the_lab.http.post("/v1/robots/stage/queue/hold")  # a change that cannot be stored waits in the journal


STATES: dict[str, Callable[[Lab], None]] = {
    "adapter-missing": adapter_missing,
    "adapter-unplugged-mid-job": adapter_unplugged_mid_job,
    "garbling-mid-job": garbling_mid_job,
    "large-reads-in-flight": large_reads_in_flight,
    "bombs-in-flight": bombs_in_flight,
    "disk-full-mid-job": disk_full_mid_job,
}


@pytest.mark.parametrize("state", list(STATES))
def test_sigterm_is_honoured_within_2_s(tmp_path: Path, state: str) -> None:
    with lab(tmp_path, daemon={"request_timeout_s": 30}) as the_lab:
        STATES[state](the_lab)
        took = the_lab.sigterm()
        assert took < SHUTDOWN_WITHIN_S, f"{state}: the daemon took {took:.2f} s to stop"
        assert the_lab.server is not None
        assert "Traceback" not in the_lab.server.text, the_lab.server.text[-3000:]
        if state in ("garbling-mid-job", "large-reads-in-flight"):  # a reachable board with a job: stopped
            assert the_lab.stage is not None
            until(lambda: any("-> IDLE" in what for _, what in the_lab.stage.events), 2, "the board's STOP")  # type: ignore[union-attr]
