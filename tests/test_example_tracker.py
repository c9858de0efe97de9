"""examples/replay_tracker.py as a lab runs it: a process serving a CSV file, read by piezod's own tcp source."""

from __future__ import annotations

import asyncio
import contextlib
import csv
import itertools
import re
import statistics
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from piezod.tracking.sources import SourceSpec, run_source
from piezod.tracking.tracker import Measurement, Tracker, TrackerSettings

pytestmark = pytest.mark.timeout(30)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCRIPT = EXAMPLES / "replay_tracker.py"
POSITIONS = EXAMPLES / "positions.csv"
BANNER = re.compile(rb"on tcp:127\.0\.0\.1:(\d+)")


def rows_of(path: Path) -> list[tuple[float, float, float]]:
    with path.open(newline="", encoding="utf-8") as file:
        return [(float(r["t"]), float(r["x_um"]), float(r["y_um"])) for r in csv.DictReader(file)]


@contextlib.asynccontextmanager
async def replaying(*args: str) -> AsyncIterator[tuple[asyncio.subprocess.Process, int]]:
    """The script on any free loopback port; yields it and its port, and ends it (bounded) afterwards."""
    process = await asyncio.create_subprocess_exec(
        sys.executable, str(SCRIPT), *args, "--port", "0",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    try:
        assert process.stdout is not None
        async with asyncio.timeout(10):
            banner = await process.stdout.readline()
        match = BANNER.search(banner)
        assert match, banner
        yield process, int(match.group(1))
    finally:
        if process.returncode is None:
            process.terminate()
        async with asyncio.timeout(5):
            await process.communicate()


@contextlib.asynccontextmanager
async def tracking(port: int) -> AsyncIterator[Tracker]:
    tracker = Tracker(TrackerSettings(f"tcp:127.0.0.1:{port}", timeout_s=1.0))
    task = asyncio.create_task(run_source(SourceSpec.parse(tracker.source), tracker))
    try:
        yield tracker
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def hear(tracker: Tracker, count: int, timeout_s: float = 10.0) -> list[tuple[float, Measurement]]:
    """The first ``count`` measurements, each with the wall-clock time it arrived."""
    heard: list[tuple[float, Measurement]] = []
    enough = asyncio.Event()

    def take(measurement: Measurement) -> None:
        heard.append((time.time(), measurement))
        if len(heard) == count:
            enough.set()

    stop = tracker.listen(take)
    try:
        async with asyncio.timeout(timeout_s):
            await enough.wait()
    except TimeoutError:
        pytest.fail(f"{len(heard)} measurements of {count} within {timeout_s:g} s; problem: {tracker.problem!r}")
    finally:
        stop()
    return heard[:count]


async def test_the_files_positions_arrive_in_order_at_its_rate_and_loop() -> None:
    rows = rows_of(POSITIONS)
    assert len(rows) >= 200 and rows[0][0] == 0.0
    speed = 10.0
    async with replaying(str(POSITIONS), "--speed", str(speed), "--loop") as (_, port), tracking(port) as tracker:
        heard = await hear(tracker, len(rows) + 20)  # into the second pass
    measurements = [m for _, m in heard]
    expected = rows + rows[:20]
    assert [(m.x_um, m.y_um) for m in measurements] == [(x, y) for _, x, y in expected]
    # stamped with the time of each row's moment: the file's intervals over the speed, across the loop too
    intervals_s = [b.t - a.t for a, b in itertools.pairwise(measurements)]
    assert intervals_s == pytest.approx([0.01 / speed] * len(intervals_s), abs=2e-6)
    lags_s = [arrived - m.t for arrived, m in heard]
    assert min(lags_s) > -0.002 and statistics.median(lags_s) < 0.05  # a stamp is when the line was due
    assert not tracker.bad_lines and not tracker.rejected


async def test_without_loop_it_ends_after_the_last_row(tmp_path: Path) -> None:
    recording = tmp_path / "recording.csv"
    recording.write_text(
        "t,x_um,y_um,segment\n" + "".join(f"{1765800000 + i * 0.02:.2f},{i},{-i},1\n" for i in range(20)),
        encoding="utf-8",
    )  # a job's trace: Unix seconds, and a column the replay does not need
    async with replaying(str(recording), "--absolute", "--speed", "4") as (process, port), tracking(port) as tracker:
        heard = await hear(tracker, 20)
        async with asyncio.timeout(5):
            assert await process.wait() == 0
        assert [(m.x_um, m.y_um) for _, m in heard] == [(float(i), float(-i)) for i in range(20)]
        assert heard[-1][1].t - heard[0][1].t == pytest.approx(19 * 0.02 / 4, abs=2e-6)
        assert abs(heard[0][0] - heard[0][1].t) < 1.0  # stamped now, not with the recording's times


@pytest.mark.parametrize(
    ("content", "says"),
    [
        ("x,y\n1,2\n", "no column t, x_um, y_um"),
        ("t,x_um,y_um\n0,1,2\n0,2,3\n", ":3: t is 0, not after the row before (0)"),
        ("t,x_um,y_um\n0,1,nan\n", ":2: t, x_um and y_um must be finite"),
        ("t,x_um,y_um\n1765800000,1,2\n", "Unix seconds? Then replay it with --absolute"),
    ],
)
async def test_a_file_it_cannot_replay_is_refused_with_where_and_why(tmp_path: Path, content: str, says: str) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text(content, encoding="utf-8")
    process = await asyncio.create_subprocess_exec(
        sys.executable, str(SCRIPT), str(bad), "--port", "0", stderr=asyncio.subprocess.PIPE
    )
    async with asyncio.timeout(10):
        _, stderr = await process.communicate()
    assert process.returncode == 2
    assert says in stderr.decode(), stderr
