"""REST API latency under load, from another process, while a job streams at full rate.

Run: python bench/api_bench.py [--rate 200] [--post-rate 50] [--seconds 10] [--estops 30]

As in the lab: `piezod serve` in one process, the board of robot "stream" in another
(`piezod emulate` behind an slcan adapter on a pty, recording every frame it receives with
its arrival time). The board executes each segment in its own time and its legs take about
140 µs each, so a job streams as many segments per second as a saturated 1 Mbit/s CAN bus
carries (about 7,000). While a long job (about 190,000 segments) streams, this process sends,
open loop:
1. GET /v1/jobs/{id} of the streaming job, ``--rate`` a second for ``--seconds``;
2. POST /v1/jobs of a 100-leg job, ``--post-rate`` a second for half as long, to robot "queue"
   (emulated in the daemon, e-stopped first, so its jobs stay queued: this measures accepting a
   job, not planning a thousand of them behind it), from eight client addresses in turn
   (127.0.0.2 to 127.0.0.9: one client may have only ``max_checks_per_client`` in flight). Each
   submission's checks run in a worker process at a lower CPU priority than the daemon, here
   sharing CPU 1 with the board and the load generator: at 200 a second they fall behind;
and reports p50/p99 of each (targets: p99 < 20 ms and < 100 ms), with the streaming rate.
3. POST /v1/estop?robot=stream in the middle of a job, ``--estops`` times: from the request to
   the moment the ESTOP frame reaches the board process (its recorder's timestamp),
   p50/p99 (target: p99 < 10 ms).

With two CPUs or more, the daemon runs on CPU 0 and the emulated board and this load generator
on CPU 1 (``--no-pin`` to let them share): on a lab machine the board is hardware and the users
are elsewhere, so their stand-ins should not take the daemon's CPU. The daemon's worker processes
(checks, plans) may run on either, as they would unpinned.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

KEY = "api-bench-key-0123456789"
NODE = 1
SPEED_UM_S = 2000.0  # legs of about 0.3 µm: about 140 µs each
STREAM_CURVE = {"kind": "function", "expr": "sin(x)", "x_start": -20_000.0, "x_end": 20_000.0}
SMALL_JOB = {
    "robot": "queue",
    "curve": {"kind": "function", "expr": "sin(x)", "x_start": 0.0, "x_end": 6.0},
    "epsilon_um": 0.042,
}  # fmt: skip  (102 legs)


def config(pty: str) -> str:
    return f"""
[daemon]
api_key = "{KEY}"
max_plan_legs = 1000000

[[robot]]
name = "stream"
link = "slcan:{pty}"
node_id = {NODE}
bitrate = 1000000
interface_options = {{ sleep_after_open = 0 }}
[robot.calibration]
speed_um_s = {SPEED_UM_S}

[[robot]]
name = "queue"
emulated = true
"""


def pinned(cpu: int | None) -> Any:
    """A preexec_fn that keeps a child process on one CPU (None: anywhere)."""
    return None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))


class Board:
    """`piezod emulate` on an slcan pty, recording the frames it receives."""

    def __init__(self, traffic: Path, cpu: int | None) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "piezod.cli", "emulate", "--node", str(NODE), "--speed", str(SPEED_UM_S),
             "--queue", "128", "--record", str(traffic), "--quiet", "--start", "-20000", "0"],
            stdout=subprocess.PIPE, text=True, preexec_fn=pinned(cpu),
        )  # fmt: skip
        assert self.process.stdout is not None
        banner = self.process.stdout.readline()
        self.pty = next(w for w in banner.replace(",", " ").split() if w.startswith("/dev/pts/"))

    def stop(self) -> None:
        self.process.send_signal(signal.SIGTERM)
        self.process.wait(timeout=30)


class Server:
    def __init__(self, config_path: Path, state: Path, log_path: Path | None, cpu: int | None) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "piezod.cli", "serve", "--config", str(config_path), "--state-dir", str(state),
             "--port", "0"],
            stderr=subprocess.PIPE, text=True, preexec_fn=pinned(cpu),
        )  # fmt: skip
        ready = threading.Event()
        self.url = ""

        def drain() -> None:
            assert self.process.stderr is not None
            log = log_path.open("w", encoding="utf-8") if log_path else None
            for line in self.process.stderr:
                if log:
                    log.write(line)
                    log.flush()
                match = re.search(r"(http://127\.0\.0\.1:\d+)", line)
                if match and not self.url:
                    self.url = match.group(1)
                    ready.set()

        threading.Thread(target=drain, daemon=True).start()
        if not ready.wait(60):
            raise SystemExit("piezod serve did not start")

    def stop(self) -> None:
        self.process.terminate()
        self.process.wait(timeout=60)


def unpin_workers(daemon_pid: int, timeout_s: float = 30.0) -> None:
    """Let the daemon's worker processes run on any CPU: its forkserver (a child of the daemon), once it
    has started, and the children it has forked already (those it forks later inherit this)."""
    every_cpu = set(range(os.cpu_count() or 1))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        forkservers = [
            pid for pid in children_of(daemon_pid) if b"forkserver" in Path(f"/proc/{pid}/cmdline").read_bytes()
        ]
        if forkservers:
            time.sleep(3.0)  # its warm-up: the spares it starts at once
            for pid in [*forkservers, *(c for f in forkservers for c in children_of(f))]:
                os.sched_setaffinity(pid, every_cpu)
            return
        time.sleep(0.1)
    raise SystemExit("the daemon's forkserver did not start")


def children_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


async def open_loop(rate_per_s: float, seconds: float, request: Any) -> list[float]:
    """Send at a fixed schedule (not waiting for answers): latencies in seconds."""
    latencies: list[float] = []
    failures: dict[int, int] = {}

    async def one() -> None:
        started = time.perf_counter()
        response = await request()
        if response.status_code >= 400:
            failures[response.status_code] = failures.get(response.status_code, 0) + 1
        latencies.append(time.perf_counter() - started)

    tasks = []
    begin = time.perf_counter()
    for i in range(int(rate_per_s * seconds)):
        delay = begin + i / rate_per_s - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        tasks.append(asyncio.ensure_future(one()))
    await asyncio.gather(*tasks)
    if failures:
        print(f"  warning: requests that failed, by status: {failures}")
    return latencies


def quantiles_ms(values: list[float]) -> str:
    ordered = sorted(values)
    p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
    return f"p50 {statistics.median(ordered) * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms, max {ordered[-1] * 1e3:.2f} ms"


async def wait_state(
    client: httpx.AsyncClient, job_id: int, wanted: set[str], timeout_s: float = 300
) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        job: dict[str, Any] = (await client.get(f"/v1/jobs/{job_id}")).json()
        if job["state"] in wanted or time.monotonic() > deadline:
            return job
        await asyncio.sleep(0.05)


def estop_frames(traffic: Path) -> list[float]:
    """Arrival times of ESTOP frames (identifier 0x001: type 0, node 1) in the board's candump-style log."""
    times = []
    for line in traffic.read_text().splitlines():
        match = re.match(r"\((\d+\.\d+)\) \S+ 001#", line)
        if match:
            times.append(float(match.group(1)))
    return times


async def run(args: argparse.Namespace, url: str, traffic: Path) -> None:
    limits = httpx.Limits(max_connections=200, max_keepalive_connections=200)
    async with httpx.AsyncClient(base_url=url, headers={"X-API-Key": KEY}, timeout=30, limits=limits) as client:
        body = {"robot": "stream", "curve": STREAM_CURVE, "epsilon_um": 0.1}
        job_id = (await client.post("/v1/jobs", json=body)).json()["id"]
        print("planning the long job ...", flush=True)
        job = await wait_state(client, job_id, {"running", "failed"})
        if job["state"] != "running":
            raise SystemExit(f"the long job did not start: {job['reason']}")
        await asyncio.sleep(1.0)
        before = (await client.get(f"/v1/jobs/{job_id}")).json()["progress"]["segments_done"]
        t0 = time.perf_counter()

        gets = await open_loop(args.rate, args.seconds, lambda: client.get(f"/v1/jobs/{job_id}"))
        await client.post("/v1/estop", params={"robot": "queue"})
        submitters = [
            httpx.AsyncClient(base_url=url, headers={"X-API-Key": KEY}, timeout=30, limits=limits,
                              transport=httpx.AsyncHTTPTransport(local_address=f"127.0.0.{2 + i}", limits=limits))
            for i in range(8)
        ]  # fmt: skip
        turn = itertools.cycle(submitters)
        posts = await open_loop(args.post_rate, args.seconds / 2, lambda: next(turn).post("/v1/jobs", json=SMALL_JOB))
        for submitter in submitters:
            await submitter.aclose()

        after = (await client.get(f"/v1/jobs/{job_id}")).json()
        rate = (after["progress"]["segments_done"] - before) / (time.perf_counter() - t0)
        print(f"streaming meanwhile: {rate:,.0f} segments/s ({after['state']})")
        legs = (await client.post("/v1/plan?legs=false", json=SMALL_JOB)).json()["switching_points"]
        print(f"GET  /v1/jobs/{{id}} at {args.rate:g}/s: {quantiles_ms(gets)} ({len(gets)} requests)")
        print(f"POST /v1/jobs ({legs}-leg job) at {args.post_rate:g}/s: {quantiles_ms(posts)} ({len(posts)} requests)")
        await client.post(f"/v1/jobs/{job_id}/cancel")

        latencies = []
        medium = {"robot": "stream", "curve": {**STREAM_CURVE, "x_start": -300.0, "x_end": 300.0}, "epsilon_um": 0.1}
        for _ in range(args.estops):
            job_id = (await client.post("/v1/jobs", json=medium)).json()["id"]
            await wait_state(client, job_id, {"running"})
            await asyncio.sleep(0.2)
            seen = len(estop_frames(traffic))
            sent_at = time.time()
            await client.post("/v1/estop", params={"robot": "stream"})
            await wait_state(client, job_id, {"estopped"})
            await asyncio.sleep(0.5)  # the recorder's file buffer
            frames = estop_frames(traffic)[seen:]
            if frames:
                latencies.append(frames[0] - sent_at)
            await client.post("/v1/robots/stream/clear-fault")
            await client.post("/v1/robots/stream/queue/resume")  # an ESTOP holds the queue until this
        if latencies:
            print(f"POST /v1/estop to the frame at the board: {quantiles_ms(latencies)} ({len(latencies)} rounds)")
        else:
            print("no ESTOP frames found in the traffic log")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate", type=float, default=200.0, help="GET requests per second (default 200)")
    parser.add_argument(
        "--post-rate", type=float, default=50.0,
        help="submissions per second (default 50: each one's checks take a worker process a few ms of CPU)",
    )  # fmt: skip
    parser.add_argument("--seconds", type=float, default=10.0, help="seconds of GET load (default 10)")
    parser.add_argument("--estops", type=int, default=30, help="ESTOP rounds (default 30)")
    parser.add_argument("--server-log", type=Path, help="write the daemon's log here")
    parser.add_argument("--no-pin", action="store_true", help="do not keep the daemon on a CPU of its own")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        state, traffic = Path(tmp) / "state", Path(tmp) / "traffic.log"
        pin = not args.no_pin and len(os.sched_getaffinity(0)) >= 2
        if pin:
            os.sched_setaffinity(0, {1})
        board = Board(traffic, 1 if pin else None)
        config_path = Path(tmp) / "piezod.toml"
        config_path.write_text(config(board.pty), encoding="utf-8")
        try:
            server = Server(config_path, state, args.server_log, 0 if pin else None)
            if pin:
                unpin_workers(server.process.pid)
            print(f"daemon on CPU 0, board and load on CPU 1: {pin}")
            try:
                asyncio.run(run(args, server.url, traffic))
            finally:
                server.stop()
        finally:
            board.stop()


if __name__ == "__main__":
    main()
