"""Measured motion across processes: ``piezod emulate`` with a camera (``--tracker``) behind its slcan pty, the
daemon reading that camera over TCP, and what the daemon makes of it.

The emulator's execution log (every segment's true start and end) is the ground truth the daemon
never sees: a verdict, a trace or a refusal is checked against it, or against the emulator's
known start. Everything is on loopback; every process is stopped (SIGTERM, then waited for with a
deadline) whatever a test asserts.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import math
import re
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from piezod.jobs.prepare import start_point
from piezod.planning.curves import FunctionCurve
from piezod.planning.tube import CurveDistance
from tests.faults.lab import Watch, until
from tests.processes import Server, piezod

pytestmark = [pytest.mark.timeout(120), pytest.mark.slow]

NODE = 2
ALPHA_DEG = 45.0
EPSILON_UM = 0.1
NOISE_UM = 0.02  # the camera's 1-σ per axis, as emulated and as configured
TIMEOUT_MS = 500.0  # the daemon's tracker: silent this long, stale
#: a start further than this from the measured robot is refused; 5σ of the camera, so that noise alone never does
START_TOLERANCE_UM = 0.1
SINE = FunctionCurve("sin(x)", -math.pi, math.pi)
LOWER_START = start_point(SINE, EPSILON_UM, "lower")

FloatArray = NDArray[np.float64]


# --- the processes ------------------------------------------------------------------------------------------------


class Emulated:
    """``piezod emulate`` with a camera on a free TCP port, behind a pretend slcan adapter; its output drained."""

    def __init__(
        self, log: Path, start_um: tuple[float, float], speed_um_s: float, *extra: str, noise_um: float = NOISE_UM
    ) -> None:
        self.log = log
        self.process = piezod(
            "emulate", "--node", str(NODE), "--alpha", str(ALPHA_DEG), "--speed", str(speed_um_s), "--log", str(log),
            "--quiet", "--start", repr(start_um[0]), repr(start_um[1]), "--tracker", "tcp:127.0.0.1:0",
            "--tracker-noise-um", str(noise_um), *extra,
        )  # fmt: skip
        self.lines: list[str] = []
        self.tracker_port = 0
        self.pty = ""
        started = threading.Event()

        def read() -> None:
            assert self.process.stdout is not None
            for line in self.process.stdout:
                self.lines.append(line)
                port = re.search(r"tracker on tcp:127\.0\.0\.1:(\d+)", line)
                if port:
                    self.tracker_port = int(port.group(1))
                pty = re.search(r"slcan adapter on (/dev/pts/\d+)", line)
                if pty:
                    self.pty = pty.group(1)
                    started.set()

        def read_errors() -> None:
            assert self.process.stderr is not None
            for line in self.process.stderr:
                self.errors.append(line)

        self.errors: list[str] = []
        self._readers = [threading.Thread(target=read, daemon=True), threading.Thread(target=read_errors, daemon=True)]
        for reader in self._readers:
            reader.start()
        if not started.wait(30):
            self.stop()
            raise AssertionError(f"the emulator did not start: {''.join(self.lines + self.errors)}")
        assert self.tracker_port, f"the tracker's port comes before the adapter's line: {self.lines}"

    def executed(self) -> list[dict[str, str]]:
        with self.log.open(newline="") as file:
            return list(csv.DictReader(file))

    def path_um(self) -> FloatArray:
        """The robot's true path: each executed segment's start and end, in order (n, 2)."""
        rows = self.executed()
        assert rows, "the emulator executed nothing"
        return np.array([(float(r[f"{end}_x_um"]), float(r[f"{end}_y_um"])) for r in rows for end in ("start", "end")])

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=10)
        for reader in self._readers:  # to the end of its output: the emulator is gone
            reader.join(5)
        for pipe in (self.process.stdout, self.process.stderr):
            if pipe is not None:
                pipe.close()


@contextlib.contextmanager
def emulated(
    log: Path, start_um: tuple[float, float], speed_um_s: float, *extra: str, noise_um: float = NOISE_UM
) -> Iterator[Emulated]:
    board = Emulated(log, start_um, speed_um_s, *extra, noise_um=noise_um)
    try:
        yield board
    finally:
        board.stop()


def write_config(
    path: Path,
    pty: str,
    tracker_port: int,
    speed_um_s: float,
    *,
    noise_um: float = NOISE_UM,
    start_tolerance_um: float | None = START_TOLERANCE_UM,
) -> Path:
    tolerance = f"start_tolerance_um = {start_tolerance_um}" if start_tolerance_um is not None else ""
    path.write_text(
        f"""
[[robot]]
name = "stage"
link = "slcan:{pty}"
node_id = {NODE}
bitrate = 1000000
interface_options = {{ sleep_after_open = 0 }}
{tolerance}
[robot.calibration]
alpha_deg = {ALPHA_DEG}
speed_um_s = {speed_um_s}
[robot.tracker]
source = "tcp:127.0.0.1:{tracker_port}"
noise_um = {noise_um}
latency_ms = 10
timeout_ms = {TIMEOUT_MS}
""",
        encoding="utf-8",
    )
    return path


@contextlib.contextmanager
def serving(config: Path, state: Path) -> Iterator[Server]:
    """``piezod serve``, its robot connected and measured; SIGTERM at the end (SIGKILL if it does not exit)."""
    server = Server(config, state)
    try:
        until(lambda: robot(server)["connected"], 15, "the robot to connect", server_log(server))
        until(lambda: measured_now(server) is not None, 10, "a current measurement", lambda: robot(server)["tracker"])
        yield server
    finally:
        stop(server)


def stop(server: Server) -> int:
    """SIGTERM, waited for (its exit code); SIGKILL if it does not go within 30 s."""
    if server.process.poll() is not None:
        return server.process.returncode
    try:
        return server.stop(signal.SIGTERM, timeout_s=30)
    except subprocess.TimeoutExpired:
        server.process.kill()
        server.process.wait(timeout=10)
        raise
    finally:
        if server.process.stdout is not None:
            server.process.stdout.close()  # never read (its log is on stderr, drained by Server)


def server_log(server: Server) -> Callable[[], str]:
    return lambda: server.text[-3000:]


# --- the API ---------------------------------------------------------------------------------------------------


def sine_job(**extra: Any) -> dict[str, Any]:
    curve = {"kind": "function", "expr": "sin(x)", "x_start": SINE.x_start, "x_end": SINE.x_end}
    return {"robot": "stage", "curve": curve, "epsilon_um": EPSILON_UM, **extra}


def robot(server: Server) -> dict[str, Any]:
    answer = server.http.get("/v1/robots/stage")
    assert answer.status_code == 200, answer.text
    return dict(answer.json())


def measured_now(server: Server) -> dict[str, Any] | None:
    """The robot's measured position if it is current (not stale)."""
    measured = robot(server)["position"]["measured"]
    return None if measured is None or measured["stale"] else dict(measured)


def submit(server: Server, body: dict[str, Any]) -> int:
    answer = server.http.post("/v1/jobs", json=body)
    assert answer.status_code == 201, answer.text
    return int(answer.json()["id"])


def job(server: Server, job_id: int) -> dict[str, Any]:
    return dict(server.http.get(f"/v1/jobs/{job_id}").json())


def wait_job(
    server: Server, job_id: int, condition: Callable[[dict[str, Any]], bool], timeout_s: float, what: str
) -> dict[str, Any]:
    seen: dict[str, Any] = {}

    def met() -> bool:
        seen.update(job(server, job_id))
        return condition(seen)

    until(met, timeout_s, f"job {job_id} {what}", lambda: (seen.get("state"), seen.get("reason"), server.text[-2000:]))
    return seen


def finished(server: Server, job_id: int, timeout_s: float = 40) -> dict[str, Any]:
    return wait_job(server, job_id, lambda j: j["state"] in ("completed", "failed", "cancelled", "interrupted"),
                    timeout_s, "to finish")  # fmt: skip


def trace(server: Server, job_id: int) -> dict[str, Any]:
    answer = server.http.get(f"/v1/jobs/{job_id}/trace")
    assert answer.status_code == 200, answer.text
    return dict(answer.json())


# --- geometry --------------------------------------------------------------------------------------------------


def distance_to_polyline(points: FloatArray, path: FloatArray) -> FloatArray:
    """Each point's distance to the polyline through ``path`` (its vertices in order)."""
    a, b = path[:-1], path[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30)
    along = np.clip(np.einsum("kij,ij->ki", points[:, None, :] - a[None], ab) / length2, 0.0, 1.0)
    nearest = a[None] + along[..., None] * ab[None]
    return np.asarray(np.min(np.hypot(*(points[:, None, :] - nearest).transpose(2, 0, 1)), axis=1))


def distance_to_sine(points: FloatArray) -> FloatArray:
    distance, _ = CurveDistance(SINE, EPSILON_UM / 8)(points)
    return distance


# --- 1. the verdict on what the camera saw ------------------------------------------------------------------------


@dataclass
class Outcome:
    job: dict[str, Any]
    trace: dict[str, Any]
    path_um: FloatArray


def run_the_sine(tmp_path: Path, *robot_errors: str, noise_um: float = NOISE_UM) -> Outcome:
    """The sine from its lower start at 20 µm/s (the daemon's calibration), the emulated robot with ``robot_errors``
    and a camera of ``noise_um`` (the daemon is told NOISE_UM)."""
    with emulated(tmp_path / "executed.csv", LOWER_START, 20.0, *robot_errors, noise_um=noise_um) as board:
        config = write_config(tmp_path / "piezod.toml", board.pty, board.tracker_port, 20.0)
        with serving(config, tmp_path / "state") as server:
            job_id = submit(server, sine_job(start="lower"))
            done = finished(server, job_id)
            assert done["state"] == "completed", done["reason"]
            return Outcome(done, trace(server, job_id), board.path_um())


def test_a_robot_that_strays_is_measured_leaving_the_tube_while_dead_reckoning_says_it_did_not(
    tmp_path: Path,
) -> None:
    out = run_the_sine(tmp_path, "--direction-offset-deg", "0", "4", "-3", "--speed", "21", "18", "20")
    # the ground truth, from the emulator's own log: its true path leaves the tube, by more than noise could explain
    true_worst_um = float(np.max(distance_to_sine(out.path_um)))
    limit_um = EPSILON_UM + 3 * NOISE_UM  # the daemon's verdict allows for its tracker's noise
    assert true_worst_um > limit_um + 5 * NOISE_UM, true_worst_um
    # the daemon's verdict, from what the camera measured
    quality = out.job["quality"]
    assert quality is not None and quality["source"] == "tracker", out.job
    assert quality["in_tube"] is False, quality
    assert "LEFT THE TUBE" in out.job["reason"], out.job["reason"]
    assert quality["max_deviation_um"] > limit_um
    assert abs(quality["max_deviation_um"] - true_worst_um) < 5 * NOISE_UM, (quality, true_worst_um)
    # the trace is the camera's: every sample on the true path, within its noise (5σ)
    assert out.trace["source"] == "tracker"
    samples = np.array(out.trace["samples"], dtype=np.float64)
    assert len(samples) >= 30, f"{len(samples)} samples of a job of about 0.6 s at 100 Hz"
    assert quality["samples"] == len(samples)
    off_path = distance_to_polyline(samples[:, 1:3], out.path_um)
    assert float(np.max(off_path)) < 5 * NOISE_UM, np.sort(off_path)[-5:]
    assert np.all(np.diff(samples[:, 0]) > 0), "samples in the order they were exposed"
    # dead reckoning believes the plan was followed: it ends where the plan does, far (beyond the camera's noise)
    # from where the robot was measured to end, and as far as the emulator's log says the robot truly ended
    estimated_end = out.job["progress"]["estimated_position_um"]
    assert estimated_end == pytest.approx(out.job["plan"]["expected_end_um"], abs=1e-6)
    true_end = out.path_um[-1]
    measured_end = samples[-1, 1:3]
    assert math.dist(measured_end, true_end) < 5 * NOISE_UM
    assert math.dist(measured_end, estimated_end) > 5 * NOISE_UM, (measured_end, estimated_end, true_end)
    assert abs(math.dist(measured_end, estimated_end) - math.dist(true_end, estimated_end)) < 5 * NOISE_UM


def test_a_robot_that_moves_as_calibrated_is_measured_in_the_tube(tmp_path: Path) -> None:
    # The plan's switching points lie on the tube's edge, and the verdict allows ε + 3σ for every sample: with the
    # camera's noise at the σ the daemon is told, about one run in a hundred or two would have one sample beyond
    # that (measured maxima 0.11-0.147 µm against 0.16). A camera at half that σ makes the control certain.
    out = run_the_sine(tmp_path, noise_um=NOISE_UM / 2)
    assert float(np.max(distance_to_sine(out.path_um))) <= EPSILON_UM + 1e-3  # the truth: in the tube
    quality = out.job["quality"]
    assert quality is not None and quality["source"] == "tracker", out.job
    assert quality["in_tube"] is True, quality
    assert "in the tube" in out.job["reason"], out.job["reason"]
    samples = np.array(out.trace["samples"], dtype=np.float64)
    assert float(np.max(distance_to_polyline(samples[:, 1:3], out.path_um))) < 5 * NOISE_UM
    estimated_end = out.job["progress"]["estimated_position_um"]
    assert math.dist(samples[-1, 1:3], estimated_end) < 5 * NOISE_UM  # dead reckoning and the camera agree


# --- 2. a robot away from the start ---------------------------------------------------------------------------------


def test_a_robot_away_from_the_start_is_refused_and_start_here_runs_from_where_it_is(tmp_path: Path) -> None:
    with emulated(tmp_path / "executed.csv", (0.0, 0.0), 20.0) as board:
        config = write_config(tmp_path / "piezod.toml", board.pty, board.tracker_port, 20.0)
        with serving(config, tmp_path / "state") as server:
            refused = server.http.post("/v1/jobs", json=sine_job(start="lower"))
            assert refused.status_code == 409, refused.text
            detail = refused.json()["detail"]
            assert "use start = here" in detail, detail
            found = re.search(r"robot stage is at \((\S+), (\S+)\) µm", detail)
            assert found, detail
            assert math.dist((float(found.group(1)), float(found.group(2))), (0.0, 0.0)) < 5 * NOISE_UM, detail
            gap = re.search(r", (\S+) µm away", detail)
            assert gap and abs(float(gap.group(1)) - math.dist((0, 0), LOWER_START)) < 5 * NOISE_UM, detail
            assert server.http.get("/v1/jobs").json()["total"] == 0  # nothing was queued
            assert not board.executed()  # nor moved

            job_id = submit(server, sine_job(start="here"))  # (0, 0) is on the sine: inside its tube
            done = finished(server, job_id)
            assert done["state"] == "completed", done["reason"]
            start_um = done["plan"]["start_um"]
            assert math.dist(start_um, (0.0, 0.0)) < 5 * NOISE_UM, start_um
            legs = server.http.get(f"/v1/jobs/{job_id}/plan").json()["legs"]
            assert legs[0]["start"] == pytest.approx(start_um)
            rows = board.executed()
            assert rows and all(r["completed"] == "1" for r in rows)
            first = (float(rows[0]["start_x_um"]), float(rows[0]["start_y_um"]))
            assert math.dist(first, (0.0, 0.0)) < 1e-9, first  # the robot did not move before its first segment
            # and ended as planned, but for where the plan started (the measurement, with its noise) and the robot did
            shift = np.subtract((0.0, 0.0), start_um)
            assert math.dist(board.path_um()[-1], done["plan"]["expected_end_um"] + shift) < 1e-3

            # from where it stands now (the goal, x = π), the first half of the sine is out of reach of "here"
            elsewhere = sine_job(start="here")
            elsewhere["curve"]["x_end"] = 0.0
            away = server.http.post("/v1/jobs", json=elsewhere)
            assert away.status_code == 422, away.text
            assert "outside the tube" in away.json()["detail"], away.text
            assert server.http.get("/v1/jobs").json()["total"] == 1


# --- 3. zero ---------------------------------------------------------------------------------------------------


def test_zero_makes_the_measured_position_the_origin_and_survives_a_restart(tmp_path: Path) -> None:
    true_um = (3.0, -2.0)
    with emulated(tmp_path / "executed.csv", true_um, 20.0) as board:
        config = write_config(tmp_path / "piezod.toml", board.pty, board.tracker_port, 20.0)
        state = tmp_path / "state"
        with serving(config, state) as server:
            before = measured_now(server)
            assert before is not None
            assert math.dist((before["x_um"], before["y_um"]), true_um) < 5 * NOISE_UM, before
            assert robot(server)["tracker"]["frame"]["origin_um"] == [0.0, 0.0]
            answer = server.http.post("/v1/robots/stage/zero")
            assert answer.status_code == 200, answer.text
            origin = answer.json()["tracker"]["frame"]["origin_um"]
            assert math.dist(origin, true_um) < 5 * NOISE_UM, origin
            assert math.dist(origin, (before["x_um"], before["y_um"])) < 7 * NOISE_UM, (origin, before)
            until(lambda: measured_now(server) is not None, 5, "a measurement after zeroing")
            after = measured_now(server)  # its noise and the origin's: 7σ
            assert after is not None and math.hypot(after["x_um"], after["y_um"]) < 7 * NOISE_UM, after
            assert stop(server) == 0, server.text[-3000:]

        with serving(config, state) as again:
            assert robot(again)["tracker"]["frame"]["origin_um"] == pytest.approx(origin, abs=1e-12)
            here = measured_now(again)
            assert here is not None and math.hypot(here["x_um"], here["y_um"]) < 7 * NOISE_UM, here


# --- 4. a camera lost and found again mid-job, with bad lines --------------------------------------------------


#: what a bad camera program or cable sends between its measurements, and how the daemon counts each
GARBAGE: list[tuple[bytes, str]] = [
    (b"this is not JSON\n", "not_json"),
    (b'{"t": NaN, "x_um": 1.0, "y_um": 2.0}\n', "not_finite"),
    (b'{"t": 1.0, "x_um": "' + b"9" * 2048 + b'", "y_um": 0}\n', "too_long"),
    (b"\xff\xfe\x80\x81 not UTF-8\n", "not_json"),
]


@dataclass
class TrackerProxy:
    """A TCP proxy between the emulator's camera and the daemon, on an event loop of its own in a thread.

    It can put bad lines between the good ones (``garble``) and go away: drop the daemon's connection
    and refuse new ones for a while (``outage``), then listen on the same port again.
    """

    upstream_port: int
    port: int = 0
    garble_every: int = 0  # after this many good lines, one bad one (0: none)
    garble_left: int = 0  # bad lines still to send
    injected: dict[str, int] = field(default_factory=dict)
    down_at: float | None = None  # wall clock, as the camera stamps its measurements
    up_at: float | None = None
    down_monotonic: float = math.nan  # the same moments on the clock of tests.faults.lab.Watch
    up_monotonic: float = math.nan
    _loop: asyncio.AbstractEventLoop = field(default_factory=asyncio.new_event_loop)
    _server: asyncio.Server | None = None
    _pumps: set[asyncio.Task[None]] = field(default_factory=set)
    _good_lines: int = 0
    _thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True, name="tracker proxy")
        self._thread.start()
        self._call(self._listen()).result(5)

    def _call(self, coroutine: Any) -> Future[Any]:
        return asyncio.run_coroutine_threadsafe(coroutine, self._loop)

    async def _listen(self) -> None:
        self._server = await asyncio.start_server(self._connected, "127.0.0.1", self.port, reuse_address=True)
        self.port = self._server.sockets[0].getsockname()[1]

    async def _connected(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        pump = asyncio.current_task()
        assert pump is not None
        self._pumps.add(pump)
        upstream: asyncio.StreamWriter | None = None
        try:
            camera, upstream = await asyncio.open_connection("127.0.0.1", self.upstream_port)
            while line := await camera.readline():
                writer.write(line)
                self._good_lines += 1
                if self.garble_left and self.garble_every and self._good_lines % self.garble_every == 0:
                    bad, kind = GARBAGE[self.garble_left % len(GARBAGE)]
                    writer.write(bad)
                    self.injected[kind] = self.injected.get(kind, 0) + 1
                    self.garble_left -= 1
                await writer.drain()
        except (OSError, asyncio.CancelledError):
            pass
        finally:
            self._pumps.discard(pump)
            writer.transport.abort()
            if upstream is not None:
                upstream.transport.abort()

    def garble(self, lines: int, every: int) -> None:
        """Send ``lines`` bad lines (each kind of ``GARBAGE`` in turn), one after every ``every`` good ones."""
        self._loop.call_soon_threadsafe(self._set_garbling, lines, every)

    def _set_garbling(self, lines: int, every: int) -> None:
        self.garble_left, self.garble_every = lines, every

    def outage(self, seconds: float) -> Future[None]:
        """Drop every connection and refuse new ones for ``seconds``; done when it listens again."""
        return self._call(self._outage(seconds))

    async def _outage(self, seconds: float) -> None:
        assert self._server is not None
        self._server.close()  # no more connections: a client's connect is refused
        for pump in list(self._pumps):
            pump.cancel()
        self.down_at, self.down_monotonic = time.time(), time.monotonic()
        await asyncio.sleep(seconds)
        await self._listen()
        self.up_at, self.up_monotonic = time.time(), time.monotonic()

    def close(self) -> None:
        async def closing() -> None:
            if self._server is not None:
                self._server.close()
            for pump in list(self._pumps):
                pump.cancel()

        with contextlib.suppress(Exception):
            self._call(closing()).result(5)
        self._loop.call_soon_threadsafe(self._loop.stop)
        if self._thread is not None:
            self._thread.join(5)
        if not self._loop.is_running():
            self._loop.close()


def test_a_camera_lost_mid_job_goes_stale_and_comes_back_while_bad_lines_are_counted_and_skipped(
    tmp_path: Path,
) -> None:
    speed_um_s = 5.0  # the sine takes about 2.5 s; over three periods, about 8 s: the outage falls well inside
    curve = {"kind": "function", "expr": "sin(x)", "x_start": -3 * math.pi, "x_end": 3 * math.pi}
    start = start_point(FunctionCurve("sin(x)", -3 * math.pi, 3 * math.pi), EPSILON_UM, "lower")
    outage_s = 1.5
    with emulated(tmp_path / "executed.csv", start, speed_um_s) as board:
        proxy = TrackerProxy(board.tracker_port)
        proxy.start()
        watch: Watch | None = None
        try:
            config = write_config(tmp_path / "piezod.toml", board.pty, proxy.port, speed_um_s)
            with serving(config, tmp_path / "state") as server:
                watch = Watch(server.url)
                watch.start()
                proxy.garble(len(GARBAGE) * 3, every=7)
                job_id = submit(server, {"robot": "stage", "curve": curve, "epsilon_um": EPSILON_UM})
                wait_job(server, job_id, lambda j: j["state"] == "running" and j["progress"]["segments_done"] >= 10,
                         15, "to be under way")  # fmt: skip
                until(lambda: proxy.garble_left == 0, 10, "the bad lines to be sent")
                ending = proxy.outage(outage_s)

                # while the camera is away: not connected, with a problem, and the position goes stale
                during: list[dict[str, Any]] = []

                def stale_and_down() -> bool:
                    seen = robot(server)
                    during.append(seen)
                    measured = seen["position"]["measured"]
                    return bool(
                        not seen["tracker"]["connected"] and seen["tracker"]["problem"] and measured["stale"]
                        and measured["age_ms"] > TIMEOUT_MS
                    )  # fmt: skip

                until(stale_and_down, outage_s, "the tracker to be down and its position stale", lambda: during[-1:])
                assert f"127.0.0.1:{proxy.port}" in during[-1]["tracker"]["problem"], during[-1]["tracker"]
                assert job(server, job_id)["state"] == "running", "the job goes on without its camera"
                ending.result(outage_s + 5)
                assert proxy.down_at is not None and proxy.up_at is not None

                # the camera again: connected, reconnected once at least, current
                until(lambda: robot(server)["tracker"]["connected"] and measured_now(server) is not None,
                      10, "the tracker to reconnect", lambda: robot(server)["tracker"])  # fmt: skip
                back_at = time.time()
                assert job(server, job_id)["state"] == "running", "the outage was to end before the job"
                tracker = robot(server)["tracker"]
                assert tracker["reconnects"] >= 1, tracker
                assert tracker["problem"] == "", tracker

                done = finished(server, job_id)
                assert done["state"] == "completed", done["reason"]
                after = robot(server)["tracker"]
                samples = np.array(trace(server, job_id)["samples"], dtype=np.float64)
                watch.stop()
                assert stop(server) == 0, server.text[-3000:]
        finally:
            if watch is not None:
                watch.stop()
            proxy.close()
        path = board.path_um()

    # every bad line counted by its kind, none taken for a measurement
    assert sum(proxy.injected.values()) == len(GARBAGE) * 3
    assert after["bad_lines"] == proxy.injected, (after["bad_lines"], proxy.injected)
    assert np.all(np.isfinite(samples[:, :3]))
    assert float(np.max(distance_to_polyline(samples[:, 1:3], path))) < 6 * NOISE_UM  # 6σ: ten times the samples
    # HTTP answered throughout, the outage included
    assert watch is not None
    watch.assert_answered()
    assert sum(proxy.down_monotonic <= began <= proxy.up_monotonic for began, _, _ in watch.answers) >= 10
    # the job's samples: a gap where the camera was away, and more after it, while the job still ran
    t = samples[:, 0]
    assert not np.any((t > proxy.down_at + 0.001) & (t < proxy.up_at)), "measured while the camera was away?"
    before, resumed = t[t <= proxy.down_at], t[t >= proxy.up_at]
    assert len(before) > 20 and len(resumed) > 20, (len(before), len(resumed))
    assert resumed[0] - before[-1] >= outage_s
    # the daemon tries again with a backoff that doubles from 0.2 s: after an outage of 1.5 s it waits 1.6 s at most
    assert resumed[0] - proxy.up_at < outage_s + 1.0, (resumed[0] - proxy.up_at, "s after the camera was back")
    assert resumed[0] <= back_at  # the daemon said it was back once it measured again
    segments = samples[:, 3]
    resumed_segments = segments[t >= proxy.up_at]
    assert resumed_segments[0] < done["progress"]["segments_total"], "samples resumed while segments remained"
    assert np.all(np.diff(segments) >= 0)


def test_a_calibration_across_processes_finds_the_robots_true_sectors_and_the_next_job_follows_the_curve(
    tmp_path: Path,
) -> None:
    offsets_deg, true_speeds = (0.0, 4.0, -3.0), (21.0, 18.0, 20.0)
    errors = ("--direction-offset-deg", *map(str, offsets_deg), "--speed", *map(str, true_speeds))
    with emulated(tmp_path / "executed.csv", (0.0, 0.0), 20.0, *errors) as board:
        config = write_config(tmp_path / "piezod.toml", board.pty, board.tracker_port, 20.0)
        with serving(config, tmp_path / "state") as server:
            answer = server.http.post(
                "/v1/robots/stage/calibrate", json={"repeats": 2, "move_um": 5.0, "pair_ratios": []}
            )
            assert answer.status_code == 201, answer.text
            done = finished(server, answer.json()["id"], timeout_s=60)
            assert done["state"] == "completed" and "in force now" in done["reason"], done["reason"]
            calibration = robot(server)["calibration"]
            assert calibration["source"] == "measured" and calibration["measured_by_job"] == done["id"]
            for j in range(3):
                true_deg = ALPHA_DEG + 120.0 * j + offsets_deg[j]
                found_deg = calibration["sector_angles_deg"][j]
                assert abs((found_deg - true_deg + 180.0) % 360.0 - 180.0) < 0.5, calibration
                assert calibration["speed_um_s"][j] == pytest.approx(true_speeds[j], rel=0.03), calibration
            # the next job is planned with what was measured: the robot, zeroed where the calibration left it,
            # starts there, on the curve
            assert server.http.post("/v1/robots/stage/zero").status_code == 200
            job_id = submit(server, sine_job(start="here", curve={"kind": "function", "expr": "sin(x)",
                                                                  "x_start": 0.0, "x_end": math.pi}))  # fmt: skip
            followed = finished(server, job_id)
            assert followed["state"] == "completed", followed["reason"]
            quality = followed["quality"]
            assert quality is not None and quality["max_deviation_um"] < EPSILON_UM + 5 * NOISE_UM, quality
