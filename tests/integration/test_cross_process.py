"""A host process and a ``piezod emulate`` process, as on a lab machine with a USB-CAN adapter or a serial board.

The host here is the test process: python-can's own ``slcan`` interface (or pyserial) on the
pty the emulator prints. A job's segments go across; the emulator's execution log must
then hold every one of them, once each, in order.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import math
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from piezod.links import create_link
from piezod.links.base import Link
from piezod.planning.curves import FunctionCurve
from piezod.planning.switching_leg import plan_switching_legs
from piezod.segments import Calibration, SegmentSpec, plan_segments
from tests.emulator.driver import HostDriver

NODE = 3


@contextlib.contextmanager
def emulator_process(log: Path, *options: str) -> Iterator[tuple[subprocess.Popen[str], str | None]]:
    """``piezod emulate`` in its own process; yields it and the pty path it printed (if it made one)."""
    process = subprocess.Popen(
        [sys.executable, "-m", "piezod.cli", "emulate", "--node", str(NODE), "--alpha", "45",
         "--execution-speed", "20", "--log", str(log), "--quiet", *options],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert process.stdout is not None
        banner = process.stdout.readline()
        assert banner.startswith(f"piezod emulator: board {NODE}, "), banner + process.stderr.read()  # type: ignore[union-attr]
        path = next((word for word in banner.replace(",", " ").split() if word.startswith("/dev/pts/")), None)
        yield process, path
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
        process.wait(timeout=20)


def job() -> list[SegmentSpec]:
    plan = plan_switching_legs(FunctionCurve("sin(x)", -3 * math.pi, 3 * math.pi), epsilon=0.05, alpha_deg=45.0)
    specs = list(plan_segments(plan, Calibration(alpha_deg=45.0, speed_um_s=(200.0,))))
    assert len(specs) > 3 * 64  # more than three times the queue: credit and flow control across processes
    return specs


def read_log(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as file:
        return list(csv.DictReader(file))


async def stream_job(host: Link) -> list[SegmentSpec]:
    specs = job()
    await host.open()
    try:
        driver = HostDriver(host, NODE)
        await driver.connect()
        assert await driver.run_job(specs, timeout=60.0) == len(specs)
    finally:
        await host.close()
    return specs


def assert_log_complete(process: subprocess.Popen[str], log: Path, specs: list[SegmentSpec]) -> None:
    process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=20)
    assert process.returncode == 0, err
    assert f"stopped after {len(specs)} segments" in out
    rows = read_log(log)
    assert [int(r["seq"]) for r in rows] == list(range(len(specs)))
    assert all(r["completed"] == "1" for r in rows)
    assert [(int(r["sector"]), int(r["duration_us"])) for r in rows] == [(s.sector, s.duration_us) for s in specs]
    # back to back in space: each segment starts where the one before it ended
    for previous, row in itertools.pairwise(rows):
        assert (row["start_x_um"], row["start_y_um"]) == (previous["end_x_um"], previous["end_y_um"])


@pytest.mark.timeout(120)
async def test_a_job_over_slcan_between_processes(tmp_path: Path) -> None:
    log = tmp_path / "executed.csv"
    with emulator_process(log) as (process, path):
        assert path is not None
        host = create_link(f"slcan:{path}", bitrate=1_000_000, node_ids=[NODE], bus_options={"sleep_after_open": 0})
        specs = await stream_job(host)
        assert_log_complete(process, log, specs)


@pytest.mark.timeout(120)
async def test_a_job_over_the_serial_framing_between_processes(tmp_path: Path) -> None:
    log = tmp_path / "executed.csv"
    with emulator_process(log, "--serial-pty") as (process, path):
        assert path is not None
        specs = await stream_job(create_link(f"serial:{path}", baudrate=921_600))
        assert_log_complete(process, log, specs)


@pytest.mark.vcan
@pytest.mark.timeout(180)
async def test_a_job_over_socketcan_between_processes(tmp_path: Path) -> None:
    """As on a lab machine: the daemon's side on vcan0, ``piezod emulate --link socketcan:vcan0`` on the other."""
    log = tmp_path / "executed.csv"
    with emulator_process(log, "--link", "socketcan:vcan0") as (process, _):
        specs = await stream_job(create_link("socketcan:vcan0", node_ids=[NODE]))
        assert_log_complete(process, log, specs)


def test_the_emulator_exits_cleanly_on_sigint_and_reports_bad_options(tmp_path: Path) -> None:
    with emulator_process(tmp_path / "log.csv") as (process, _):
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=20)
        assert process.returncode == 0, err
        assert "stopped after 0 segments" in out
        assert "Traceback" not in err
    bad = subprocess.run([sys.executable, "-m", "piezod.cli", "emulate", "--node", "40"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert bad.returncode == 2
    assert "--node must be from 0 to 30" in bad.stderr and "Traceback" not in bad.stderr
