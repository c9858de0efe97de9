"""Closed-loop tracking across processes: ``piezod emulate`` as a lab-typical robot (its sectors off by 4°, 10 % fast
and slow, with scatter and slip) with a noisy camera (σ = 0.2 µm, 10 ms late) behind its slcan pty, and
``piezod serve`` re-planning from what the camera says. The emulator's execution log is the truth the daemon never
sees: the same job stays in its tube closed loop, and leaves it open loop.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from piezod.jobs.prepare import start_point
from piezod.planning.curves import FunctionCurve
from piezod.planning.tube import CurveDistance
from tests.integration.test_measured_motion import emulated, finished, serving, submit, write_config

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]

EPSILON_UM = 10.0
NOISE_UM = 0.2
CURVE = FunctionCurve("100*sin(x/100)", -157.08, 157.08)
START = start_point(CURVE, EPSILON_UM, "lower")
LAB_TYPICAL = (
    "--speed", "220", "180", "200", "--direction-offset-deg", "0", "4", "-4", "--speed-scatter", "0.05",
    "--direction-scatter", "2", "--slip", "0.2", "--seed", "5", "--tracker-latency-ms", "10",
)  # fmt: skip


def true_worst_um(path_um: np.ndarray) -> float:
    """The largest distance from the curve of the robot's true path (each segment densely, as it moved)."""
    starts, ends = path_um[0::2], path_um[1::2]
    t = np.linspace(0.0, 1.0, 5)[None, :, None]
    points = (starts[:, None, :] + (ends - starts)[:, None, :] * t).reshape(-1, 2)
    return float(CurveDistance(CURVE, 0.1)(points)[0].max())


def run(tmp_path: Path, tracking: str) -> tuple[dict[str, object], np.ndarray]:
    with emulated(tmp_path / f"{tracking}.csv", START, 200.0, *LAB_TYPICAL, noise_um=NOISE_UM) as board:
        config = write_config(tmp_path / f"{tracking}.toml", board.pty, board.tracker_port, 200.0, noise_um=NOISE_UM,
                              start_tolerance_um=None)  # fmt: skip
        with serving(config, tmp_path / f"state-{tracking}") as server:
            curve = {"kind": "function", "expr": "100*sin(x/100)", "x_start": -157.08, "x_end": 157.08}
            body = {"robot": "stage", "curve": curve, "epsilon_um": EPSILON_UM, "tracking": tracking}
            job_id = submit(server, body)
            done = finished(server, job_id, timeout_s=60)
            assert done["state"] == "completed", done["reason"]
            replans = server.http.get(f"/v1/jobs/{job_id}/replans").json()
            done["replans_listed"] = replans["total"]
            plot = server.http.get(f"/v1/jobs/{job_id}/plot.png")
            assert plot.status_code == 200 and plot.content.startswith(b"\x89PNG")
            return done, board.path_um()


def test_the_noisy_external_robot_stays_in_the_tube_closed_loop_and_leaves_it_open_loop(tmp_path: Path) -> None:
    opened, open_path = run(tmp_path, "open")
    closed, closed_path = run(tmp_path, "closed")
    assert true_worst_um(open_path) > 1.5 * EPSILON_UM
    # it starts where a person put it, on g** (ε from the curve, to the log's 6 decimals), and never goes further
    assert true_worst_um(closed_path) <= EPSILON_UM + 1e-5, true_worst_um(closed_path)
    assert true_worst_um(closed_path[2:]) < EPSILON_UM  # and after its first segment, inside
    goal = (157.08, 100 * math.sin(1.5708))
    assert math.dist(closed_path[-1], goal) <= EPSILON_UM / 2
    tracking = closed["tracking"]
    assert isinstance(tracking, dict) and tracking["mode"] == "closed" and tracking["board_queue"] == "truncate"
    assert tracking["replans"] == closed["replans_listed"] > 5
    assert opened["tracking"] == {"mode": "open", "why": "as asked"}
