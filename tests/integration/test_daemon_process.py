"""The daemon as a process, a board as another: a USB-CAN adapter's pty between them, as on a lab machine.

Jobs are put in the daemon's store beforehand, as an accepted request leaves them; the
daemon runs what it finds queued. The board is ``piezod emulate`` behind its slcan pty.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import math
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from piezod.jobs.model import Job, JobRequest
from piezod.jobs.states import JobState
from piezod.jobs.store import JobStore
from piezod.planning.plan import Plan
from piezod.planning.switching_leg import plan_switching_legs
from piezod.segments import Calibration, plan_segments
from tests.processes import Server, board, piezod, slcan_robot

NODE = 3
SPEED_UM_S = 5.0  # slow enough that 64 queued segments outlast the board's watchdog (0.5 s)
EPSILON = 0.05


def write_config(path: Path, pty: str) -> Path:
    path.write_text(slcan_robot(pty, node=NODE, speed_um_s=SPEED_UM_S), encoding="utf-8")
    return path


def board_at(log: Path, start_um: tuple[float, float]) -> contextlib.AbstractContextManager[str]:
    return board(log, start_um, node=NODE, speed_um_s=SPEED_UM_S)


def sine(x_start: float, x_end: float) -> JobRequest:
    curve = {"kind": "function", "expr": "sin(x)", "x_start": x_start, "x_end": x_end}
    return JobRequest(robot="stage", curve=curve, epsilon_um=EPSILON)  # type: ignore[arg-type]


def plan_of(request: JobRequest) -> Plan:
    return plan_switching_legs(request.build_curve(), epsilon=EPSILON, alpha_deg=45.0)


def start_of(request: JobRequest) -> tuple[float, float]:
    start = plan_of(request).start_point
    assert start is not None
    return start


def wait_for(store: JobStore, job_id: int, condition: Callable[[Job], bool], timeout_s: float = 60.0) -> Job:
    deadline = time.monotonic() + timeout_s
    while True:
        job = store.get(job_id)
        if condition(job):
            return job
        assert time.monotonic() < deadline, f"job {job_id} is {job.state}: {job.reason}"
        time.sleep(0.05)


def executed(log: Path) -> list[dict[str, str]]:
    with log.open(newline="") as file:
        return list(csv.DictReader(file))


def until_cut_short(log: Path, timeout_s: float = 10.0) -> list[dict[str, str]]:
    """The board's log once its last segment was cut short (not completed): what its watchdog does."""
    deadline = time.monotonic() + timeout_s
    while True:
        rows = executed(log)
        if rows and rows[-1]["completed"] == "0":
            return rows
        assert time.monotonic() < deadline, rows[-3:]
        time.sleep(0.05)


def stop(daemon: subprocess.Popen[str]) -> str:
    daemon.send_signal(signal.SIGTERM)
    _, err = daemon.communicate(timeout=30)
    assert daemon.returncode == 0, err
    return err


@pytest.mark.timeout(120)
def test_a_job_runs_across_processes_to_the_goal(tmp_path: Path) -> None:
    job_request = sine(-math.pi, math.pi)
    log = tmp_path / "executed.csv"
    with board_at(log, start_of(job_request)) as pty:
        store = JobStore(tmp_path / "state" / "jobs.sqlite3")
        store.open()
        job = store.add(job_request, time.time())
        daemon = piezod("serve", "--config", str(write_config(tmp_path / "piezod.toml", pty)),
                        "--state-dir", str(tmp_path / "state"), "--port", "0")  # fmt: skip
        try:
            done = wait_for(store, job.id, lambda j: j.state.is_finished)
        finally:
            err = stop(daemon)
        assert done.state is JobState.COMPLETED, done.reason + err
        rows = executed(log)
        assert [int(r["seq"]) for r in rows] == list(range(done.progress.segments_total or -1))
        assert all(r["completed"] == "1" for r in rows)
        end = (float(rows[-1]["end_x_um"]), float(rows[-1]["end_y_um"]))
        assert math.dist(end, (math.pi, 0.0)) <= EPSILON + 1e-3
        assert "board at node 3, protocol 1.2" in err  # the daemon's log names the board it found


@pytest.mark.timeout(180)
def test_sigkill_mid_job_then_restart_interrupts_it_holds_the_queue_and_resumes_on_request(tmp_path: Path) -> None:
    long_job, next_job = sine(-3 * math.pi, 3 * math.pi), sine(0.0, math.pi)
    log = tmp_path / "executed.csv"
    with board_at(log, start_of(long_job)) as pty:
        config = write_config(tmp_path / "piezod.toml", pty)
        state = tmp_path / "state"
        store = JobStore(state / "jobs.sqlite3")
        store.open()
        first, second = store.add(long_job, time.time()), store.add(next_job, time.time())
        daemon = piezod("serve", "--config", str(config), "--state-dir", str(state), "--port", "0")
        try:
            wait_for(store, first.id, lambda j: j.state is JobState.RUNNING and j.progress.segments_done >= 20)
        finally:
            daemon.send_signal(signal.SIGKILL)
            daemon.wait(timeout=10)
        before_restart = until_cut_short(log)  # the board's watchdog (0.5 s) ends the segment in progress
        assert store.get(first.id).state is JobState.RUNNING  # as the killed daemon left it
        server = Server(config, state)
        try:
            interrupted = wait_for(store, first.id, lambda j: "counted by the board" in j.reason, 30.0)
            # the robot stands where the first job was cut off: the next one waits for a person
            robot = server.http.get("/v1/robots/stage").json()
            assert (robot["queue"], robot["next_job"]) == ("held", second.id), robot
            assert robot["queue_reason"] == f"job {first.id} was cut off when the daemon stopped"
            assert store.get(second.id).state is JobState.QUEUED
            answer = server.http.post("/v1/robots/stage/queue/resume")
            assert answer.status_code == 200, answer.text
            done = wait_for(store, second.id, lambda j: j.state.is_finished)
        finally:
            assert server.stop() == 0, server.text
        assert interrupted.state is JobState.INTERRUPTED
        assert "the daemon stopped while the job was running" in interrupted.reason
        # the count stored last lagged behind (progress is stored five times a second); the board's is exact
        executed_before = sum(r["completed"] == "1" for r in before_restart)
        total = interrupted.progress.segments_total
        assert interrupted.progress.segments_done == executed_before >= 20
        assert f"; {executed_before} of {total} segments executed (counted by the board)" in interrupted.reason
        assert done.state is JobState.COMPLETED, done.reason
        # the next job's segments, exactly once and in order, after the ones the first job got done
        after = executed(log)[len(before_restart) :]
        assert len(after) == done.progress.segments_total and all(r["completed"] == "1" for r in after)
        seqs = [int(r["seq"]) for r in after]
        assert all(b == (a + 1) % 8192 for a, b in itertools.pairwise(seqs))
        # and they are the second job's, segment for segment: nothing of the first ran after the restart
        expected = plan_segments(plan_of(next_job), Calibration(alpha_deg=45.0, speed_um_s=(SPEED_UM_S,)))
        assert [(int(r["sector"]), int(r["duration_us"])) for r in after] == [
            (s.sector, s.duration_us) for s in expected
        ]
        assert seqs[0] > int(before_restart[-1]["seq"])
