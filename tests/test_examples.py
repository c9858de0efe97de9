"""The files of examples/ that the README uses: they are what it says, and they work."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from piezod.jobs.model import JobRequest
from tests.processes import Server

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_the_job_body_is_a_valid_request() -> None:
    JobRequest.model_validate(json.loads((EXAMPLES / "job.json").read_text(encoding="utf-8")))


def test_the_waypoints_plan() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "piezod.cli", "plan", "--points", str(EXAMPLES / "waypoints.csv"), "--epsilon", "0.1",
         "--summary"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "status: reached" in done.stdout


@pytest.mark.timeout(120)
def test_the_python_client_example_submits_follows_and_fetches(tmp_path: Path) -> None:
    server = Server(None, tmp_path / "state")
    try:
        env = {**os.environ, "PIEZOD_URL": server.url}
        env.pop("PIEZOD_API_KEY", None)
        done = subprocess.run(
            [sys.executable, str(EXAMPLES / "submit_and_follow.py")], capture_output=True, text=True, timeout=90,
            cwd=tmp_path, env=env,
        )  # fmt: skip
        assert done.returncode == 0, done.stdout + done.stderr
        assert "completed: all " in done.stdout and "in the tube: " in done.stdout
        assert (tmp_path / "job-1.png").read_bytes().startswith(b"\x89PNG")
        trace = (tmp_path / "job-1-trace.csv").read_text(encoding="utf-8").splitlines()
        assert trace[0] == "t,x_um,y_um,segment" and len(trace) > 2 and "source: tracker" in done.stdout
    finally:
        assert server.stop() == 0
