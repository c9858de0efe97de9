"""The disk fills up under the daemon (its files may not grow: RLIMIT_FSIZE, set from outside), then has room again.

While it is full a change that cannot be stored is kept and tried again; the API says so (503)
and /healthz is degraded with the database's error; a job cannot be submitted (it could not be
stored). Once there is room again the database converges to what happened, in order, and stays
so after a clean shutdown. The robot never notices.
"""

from __future__ import annotations

import contextlib
import sqlite3
from pathlib import Path

import pytest

from .lab import SHUTDOWN_WITHIN_S, lab, sine, until

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]


def stored_state(database: Path, job_id: int) -> str:
    with contextlib.closing(sqlite3.connect(f"file:{database}?mode=ro", uri=True)) as conn:
        return str(conn.execute("SELECT state FROM jobs WHERE id = ?", (job_id,)).fetchone()[0])


def test_a_full_disk_is_said_the_state_is_kept_and_stored_once_there_is_room(tmp_path: Path) -> None:
    with lab(tmp_path) as the_lab:
        the_lab.start_stage()
        the_lab.start_daemon()
        database = the_lab.state / "jobs.sqlite3"
        running = the_lab.submit(sine(-60.0, 60.0))
        queued = the_lab.submit(sine(0.0, 1.0))
        the_lab.wait_job(running, lambda j: j["state"] == "running" and j["progress"]["segments_done"] > 5)
        with the_lab.probing():
            the_lab.disk_full(True)
            cancel = the_lab.http.post(f"/v1/jobs/{running}/cancel")
            assert cancel.status_code == 503, cancel.text
            assert "cancelled, but that could not be stored yet" in cancel.json()["detail"]
            health = the_lab.http.get("/healthz").json()
            assert health["status"] == "degraded" and health["database"] != "ok", health
            assert "piezod keeps trying" in health["database"]
            assert the_lab.job(running)["state"] == "cancelled"  # as it is, from memory
            assert stored_state(database, running) == "running"  # not on the disk
            refused = the_lab.http.post("/v1/jobs", json=sine(0.0, 1.0))
            assert refused.status_code == 503, refused.text  # a job that cannot be stored is not accepted
            listing = the_lab.http.get("/v1/jobs", params={"state": "cancelled"}).json()
            assert [j["id"] for j in listing["jobs"]] == [running]  # listings show it as it is too
            the_lab.disk_full(False)
            until(lambda: stored_state(database, running) == "cancelled", 10, "the database to catch up")
            until(lambda: the_lab.http.get("/healthz").json()["database"] == "ok", 5, "the database to be ok")
        # the queue carried on, and every change of the first job is in the database, in order
        assert the_lab.wait_job(queued, lambda j: j["state"] == "completed", 60)["state"] == "completed"
        assert the_lab.sigterm() < SHUTDOWN_WITHIN_S
        the_lab.assert_promises()
    assert stored_state(database, running) == "cancelled"
    with contextlib.closing(sqlite3.connect(database)) as conn:
        states = [r[0] for r in conn.execute("SELECT state FROM events WHERE job_id = ? ORDER BY id", (running,))]
    assert states == ["queued", "planning", "ready", "running", "cancelled"]
