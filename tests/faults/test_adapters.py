"""Adapters as a lab meets them: missing when the daemon starts, pulled out mid-job and plugged back in, a bad cable.

The real daemon process, the boards in processes of their own behind slcan or serial ptys.
Throughout: /healthz answers within 1 s, an ESTOP reaches the probe robot's board within 50 ms,
the stage's board executes no segment twice; at the end SIGTERM is honoured within 2 s.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from .lab import SHUTDOWN_WITHIN_S, lab, sine, until

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]
LINKS = pytest.mark.parametrize("serial", [False, True], ids=["slcan", "serial"])
COUNTED = r"; (\d+) of \d+ segments executed \(counted by the board\)"


def moving(job: dict[str, Any]) -> bool:
    return bool(job["state"] == "running" and job["progress"]["segments_done"] > 5)


@LINKS
def test_an_adapter_missing_at_start_is_waited_for_and_found(tmp_path: Path, serial: bool) -> None:
    with lab(tmp_path, serial=serial) as the_lab:
        the_lab.start_daemon()  # the stage's adapter is not there
        robot = the_lab.robot()
        assert not robot["connected"]
        assert robot["problem"] == f"cannot open {the_lab.stage_alias}: No such file or directory"
        job_id = the_lab.submit(sine(-3.14159, 3.14159))
        with the_lab.probing():
            until(lambda: the_lab.robot()["queue"] == "waiting", 5, "the queue to wait for its robot")
            assert the_lab.job(job_id)["state"] == "queued"
            the_lab.start_stage()  # plugged in
            until(lambda: the_lab.robot()["connected"], 10, "the robot to be found")  # backoff: at most 5 s
            done = the_lab.wait_job(job_id, lambda j: j["state"] in ("completed", "failed", "interrupted"))
        assert done["state"] == "completed", done
        the_lab.assert_promises()
        assert the_lab.sigterm() < SHUTDOWN_WITHIN_S


@LINKS
def test_an_adapter_pulled_mid_job_five_times_interrupts_holds_and_comes_back(tmp_path: Path, serial: bool) -> None:
    with lab(tmp_path, serial=serial) as the_lab:
        the_lab.start_stage()
        the_lab.start_daemon()
        jobs = [the_lab.submit(sine(-30.0, 30.0)) for _ in range(6)]
        with the_lab.probing():
            for round_, job_id in enumerate(jobs[:5], start=1):
                running = the_lab.wait_job(
                    job_id, lambda j: j["state"] == "running" and j["progress"]["segments_done"] > 5
                )
                assert the_lab.stage is not None
                the_lab.stage.unplug()
                ended = the_lab.wait_job(job_id, lambda j: j["state"] not in ("running", "paused"), 10)
                assert ended["state"] == "interrupted" and ended["reason"].startswith("link lost: "), ended
                robot = the_lab.robot()
                assert not robot["connected"] and robot["problem"], robot
                assert robot["queue"] == "held" and f"job {job_id} ended interrupted" in robot["queue_reason"]
                the_lab.stage.plug()
                until(lambda: the_lab.robot()["connected"], 10, f"round {round_}: the robot to come back")
                # the board carried on until its watchdog stopped it: its own count, once it answers again
                counted = the_lab.wait_job(job_id, lambda j: "counted by the board" in j["reason"], 10)
                executed = int(
                    re.findall(r"; (\d+) of \d+ segments executed \(counted by the board\)", counted["reason"])[0]
                )
                assert executed >= running["progress"]["segments_done"]
                assert counted["progress"]["segments_done"] == executed
                assert the_lab.job(jobs[round_])["state"] == "queued"  # held: nothing starts by itself
                resumed = the_lab.http.post("/v1/robots/stage/queue/resume")
                assert resumed.status_code == 200, resumed.text
            done = the_lab.wait_job(jobs[5], lambda j: j["state"] in ("completed", "interrupted", "failed"), 120)
        assert done["state"] == "completed", done
        assert the_lab.stage is not None
        completed = [r for r in the_lab.stage.executed() if r["completed"] == "1"]
        assert len(completed) >= done["progress"]["segments_total"]
        the_lab.assert_promises()
        assert the_lab.sigterm() < SHUTDOWN_WITHIN_S


def test_a_cable_that_garbles_loses_lines_not_the_link(tmp_path: Path) -> None:
    with lab(tmp_path) as the_lab:
        the_lab.start_stage((0.0, 0.0), "--garble", "0.05", "--seed", "3")  # one line in twenty to the host
        the_lab.start_daemon()
        with the_lab.probing():
            job_id = the_lab.submit(sine(-10.0, 10.0))
            done = the_lab.wait_job(job_id, lambda j: j["state"] in ("completed", "failed", "interrupted"), 90)
        assert done["state"] == "completed", done
        robot = the_lab.robot()
        assert robot["link_stats"]["garbled"] > 0 and robot["link_stats"]["reconnects"] == 0, robot["link_stats"]
        metrics = the_lab.http.get("/metrics").text
        assert re.search(r'piezod_link_errors_total\{kind="garbled",robot="stage"\} [1-9]', metrics), metrics
        assert the_lab.server is not None
        told = [line for line in the_lab.server.log if "garbled" in line]
        assert told and "Traceback" not in the_lab.server.text
        the_lab.assert_promises()
        assert the_lab.sigterm() < SHUTDOWN_WITHIN_S
