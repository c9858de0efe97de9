"""The daemon while a lab's faults happen, measured: what the fault suite asserts, as numbers.

Run: python bench/fault_bench.py [--only idle,storm,bombs] [--seconds 15]

It uses the fault suite's lab (``tests/faults/lab.py``): the real daemon, the robot ``stage``
on ``piezod emulate`` behind a pretend slcan adapter, an idle robot ``probe`` on another,
whose board prints when each ESTOP reaches it, and a separate process that e-stops the probe
every 0.2 s through the API (the prober). Each case reports the ESTOP latency from the
request to the board, the slowest /healthz answer (asked ten times a second), and its own:

1. idle: the stage's adapter missing for ``--seconds``: the daemon's CPU (from /proc) while
   it waits (nothing else asked of it), and how long after the adapter appears the robot is
   connected.
2. storm: 20 large reads at once (8 dry runs of ~9 000 legs, 12 pages of 1 000 jobs from a
   history of 1 000 jobs of 2 000 waypoints each) while a job streams: how long they take,
   and whether the streaming job's board queue ran dry meanwhile (from the board's log: the
   gaps between one segment's end and the next one's start).
3. bombs: eight clients (127.0.0.2 to 127.0.0.9) each submitting, back to back, a curve whose
   checks would take 14 s of CPU (refused after ``request_timeout_s`` = 3 s), while 127.0.0.1
   submits an ordinary 100-leg job five times a second: its latency (target p99 < 100 ms),
   the first after the start, then alone, then among the bombs; then the SIGTERM's time to exit
   (target < 2 s).
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the fault suite's lab

from tests.faults.lab import KEY, Lab, lab, sine, until
from tests.faults.test_load import SLOW, history_of_long_jobs, submit_from

CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User and system CPU time of a process so far (all its threads), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_PER_S


def ms(values: list[float]) -> str:
    if not values:
        return "none"
    ordered = sorted(values)
    p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
    return f"p50 {statistics.median(ordered) * 1e3:.1f} ms, p99 {p99 * 1e3:.1f} ms, max {ordered[-1] * 1e3:.1f} ms"


@contextmanager
def measured(the_lab: Lab) -> Iterator[None]:
    """Over the block, the prober's ESTOPs (request to board) and its GET /healthz; print both."""
    estops, answers = len(the_lab.estop_latencies), len(the_lab.health_latencies)
    with the_lab.probing(0.2):
        yield
    print(f"  ESTOP to the probe's board: {ms(the_lab.estop_latencies[estops:])}"
          f" ({len(the_lab.estop_latencies) - estops} ESTOPs)")  # fmt: skip
    print(f"  GET /healthz: {ms(the_lab.health_latencies[answers:])}")


def dry_spells(the_lab: Lab) -> tuple[int, float]:
    """How often the stage's board queue ran dry between two segments, and for how long in all (s)."""
    assert the_lab.stage is not None
    rows = [row for row in the_lab.stage.executed() if row["completed"] == "1"]
    gaps = [
        float(b["started_at"]) - float(a["started_at"]) - int(a["duration_us"]) / 1e6
        for a, b in itertools.pairwise(rows)
    ]
    dry = [gap for gap in gaps if gap > 1e-4]
    return len(dry), sum(dry)


def idle(root: Path, seconds: float) -> None:
    print(f"idle: the stage's adapter missing for {seconds:g} s")
    with lab(root) as the_lab:
        server = the_lab.start_daemon()
        assert the_lab.watch is not None
        the_lab.watch.stop()  # nothing asked of the daemon meanwhile
        time.sleep(2.0)  # past the start
        before, began = cpu_s(server.process.pid), time.monotonic()
        time.sleep(seconds)
        used = (cpu_s(server.process.pid) - before) / (time.monotonic() - began)
        print(f"  the daemon's CPU while waiting: {used * 100:.2f} %")
        with measured(the_lab):
            the_lab.start_stage()
            plugged = time.monotonic()
            until(lambda: the_lab.robot()["connected"], 15, "the robot to be found")
            found = time.monotonic() - plugged
        print(f"  connected {found:.2f} s after the adapter came (the backoff's ceiling is 5 s)")


def storm(root: Path) -> None:
    print("storm: 20 large reads at once while a job streams")
    with lab(root, daemon={"request_timeout_s": 60}) as the_lab:
        history_of_long_jobs(the_lab.state, 1000, 2000)
        the_lab.start_stage()
        the_lab.start_daemon()
        job_id = the_lab.submit(sine(-60.0, 60.0))
        the_lab.wait_job(job_id, lambda j: j["state"] == "running" and j["progress"]["segments_done"] > 10)
        big_plan = {"robot": "stage", "epsilon_um": 0.1,
                    "curve": {"kind": "function", "expr": "sin(x)", "x_start": -800, "x_end": 800}}  # fmt: skip
        statuses: list[int] = []

        def read(i: int) -> int:
            with httpx.Client(base_url=the_lab.http.base_url, headers={"X-API-Key": KEY}, timeout=120) as http:
                answer = http.post("/v1/plan", json=big_plan) if i < 8 else http.get("/v1/jobs", params={"limit": 1000})
                statuses.append(answer.status_code)
                return len(answer.content)

        with measured(the_lab):
            began = time.monotonic()
            with ThreadPoolExecutor(20) as pool:
                size = sum(pool.map(read, range(20)))
            took = time.monotonic() - began
        done = the_lab.wait_job(job_id, lambda j: j["state"] not in ("running", "paused"), 120)
        count, total_s = dry_spells(the_lab)
        print(f"  20 reads, {size / 1e6:.0f} MB, in {took:.2f} s (statuses {sorted(set(statuses))})")
        print(f"  the streaming job: {done['state']}; its board's queue ran dry {count} times, {total_s * 1e3:.1f} ms"
              " in all")  # fmt: skip


def bombs(root: Path, seconds: float) -> None:
    print(f"bombs: eight clients with costly checks, one ordinary client at 5/s, for {seconds:g} s")
    with lab(root, daemon={"request_timeout_s": 3}) as the_lab:
        the_lab.start_stage()
        the_lab.start_daemon()
        the_lab.http.post("/v1/robots/stage/queue/hold")  # accepted jobs wait: this is about accepting them
        stop = threading.Event()
        thrown: list[int] = []

        def throw(i: int) -> None:
            while not stop.is_set():
                thrown.append(submit_from(the_lab, f"127.0.0.{2 + i}", {"robot": "stage", "curve": SLOW})[0])

        def ordinary(count: int) -> list[tuple[int, float]]:
            answers: list[tuple[int, float]] = []
            began = time.monotonic()
            for i in range(count):
                time.sleep(max(0.0, began + i / 5 - time.monotonic()))
                code, took, _ = submit_from(the_lab, "127.0.0.1", sine(-3.14159, 3.14159))
                answers.append((code, took))
            return answers

        first = ordinary(1)  # the first after the start: the workers may still be starting
        alone = ordinary(int(5 * seconds))
        throwers = [threading.Thread(target=throw, args=(i,), daemon=True) for i in range(8)]
        with measured(the_lab):
            for thrower in throwers:
                thrower.start()
            time.sleep(0.5)  # all eight computing
            normal = ordinary(int(5 * seconds))
            stop.set()
        print(f"  the first ordinary submission after the start: {first[0][1] * 1e3:.0f} ms")
        print(f"  the ordinary submissions alone: {ms([took for _, took in alone])}")
        codes = {code: sum(1 for c in thrown if c == code) for code in sorted(set(thrown))}
        print(f"  among the costly ones: {ms([took for _, took in normal])}"
              f" ({sum(1 for c, _ in normal if c == 201)} of {len(normal)} accepted)")  # fmt: skip
        print(f"  the costly ones, by status: {codes}")
        print(f"  SIGTERM with the costly checks in flight: exited in {the_lab.sigterm():.2f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", default="idle,storm,bombs", help="the cases, comma-separated")
    parser.add_argument("--seconds", type=float, default=15.0, help="how long idle waits and bombs last (default 15)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.only.split(","):
            root = Path(tmp) / case
            root.mkdir()
            if case == "idle":
                idle(root, args.seconds)
            elif case == "storm":
                storm(root)
            elif case == "bombs":
                bombs(root, args.seconds)
            else:
                raise SystemExit(f"unknown case {case!r}: idle, storm or bombs")


if __name__ == "__main__":
    main()
