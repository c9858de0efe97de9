"""Tracker sources over real loopback sockets (TCP, UDP, serial's socket://) and the emulator as a tracker.

Every test is bounded: waits go through ``until``/``Heard.wait`` with a deadline, and the module's
pytest timeout catches anything else. The few fixed sleeps are the thing measured (a window of a
feed, a pause that makes a line arrive in two reads), never a stand-in for an event.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import itertools
import os
import socket
import statistics
import time
import tty
import warnings
from collections import Counter
from collections.abc import AsyncIterator, Callable
from typing import cast

import pytest

import piezod.emulator.tracker as emulator_tracker
import piezod.tracking.sources as sources
from piezod.emulator.board import Emulator
from piezod.emulator.tracker import TrackerFeed, TrackerFeedConfig, TrackerServer
from piezod.tracking.frame import TrackerFrame
from piezod.tracking.lines import MAX_LINE_BYTES, LineDecoder, TrackerSample, format_line
from piezod.tracking.sources import SourceSpec, run_source
from piezod.tracking.tracker import Measurement, Tracker, TrackerSettings

pytestmark = pytest.mark.timeout(20)

HOST = "127.0.0.1"
T0 = 1_765_800_000.0  # an exposure time of the README's kind


def free_port(kind: socket.SocketKind = socket.SOCK_STREAM) -> int:
    """A loopback port nothing listens on (for a test that binds it later, or never)."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind((HOST, 0))
        port: int = probe.getsockname()[1]
        return port


def line(t: float, x_um: float, y_um: float) -> bytes:
    return format_line(TrackerSample(t, x_um, y_um))


async def until(condition: Callable[[], bool], what: str, timeout_s: float = 3.0) -> None:
    """Wait for a tracker's state (``connected``, ``problem``, ``stale``): it changes without an event to await."""
    try:
        async with asyncio.timeout(timeout_s):
            while not condition():
                await asyncio.sleep(0.001)
    except TimeoutError:
        pytest.fail(f"not {what} within {timeout_s:g} s")


class Heard:
    """Every measurement a tracker passes on, each with the wall-clock time it arrived."""

    def __init__(self, tracker: Tracker) -> None:
        self.measurements: list[Measurement] = []
        self.arrivals_s: list[float] = []
        self._changed = asyncio.Event()
        tracker.listen(self._heard)

    def _heard(self, measurement: Measurement) -> None:
        self.arrivals_s.append(time.time())
        self.measurements.append(measurement)
        self._changed.set()

    async def wait(self, count: int, timeout_s: float = 3.0) -> list[Measurement]:
        """The first ``count`` measurements, once they are all here."""
        try:
            async with asyncio.timeout(timeout_s):
                while len(self.measurements) < count:
                    self._changed.clear()
                    await self._changed.wait()
        except TimeoutError:
            pytest.fail(f"{len(self.measurements)} measurements of {count} within {timeout_s:g} s")
        return self.measurements[:count]


class LineServer:
    """A tracker's program on a loopback port: hands each accepted connection to the test."""

    def __init__(self) -> None:
        self.connections: asyncio.Queue[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = asyncio.Queue()
        self.writers: list[asyncio.StreamWriter] = []
        self.accepted_at_s: list[float] = []
        self.close_at_once = False  # a program that accepts and hangs up straight away
        self._server: asyncio.Server | None = None
        self.port = 0

    async def start(self, port: int = 0) -> LineServer:
        self._server = await asyncio.start_server(self._accepted, HOST, port)
        self.port = self._server.sockets[0].getsockname()[1]
        return self

    async def _accepted(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.accepted_at_s.append(asyncio.get_running_loop().time())
        if self.close_at_once:
            writer.close()
            return
        self.writers.append(writer)
        await self.connections.put((reader, writer))

    async def accept(self, timeout_s: float = 3.0) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        try:
            async with asyncio.timeout(timeout_s):
                return await self.connections.get()
        except TimeoutError:
            pytest.fail(f"no connection to port {self.port} within {timeout_s:g} s")

    async def stop_listening(self) -> None:
        if self._server is not None:
            self._server.close()
            self._server = None

    async def close(self) -> None:
        await self.stop_listening()
        for writer in self.writers:
            writer.transport.abort()


@contextlib.asynccontextmanager
async def line_server(port: int = 0) -> AsyncIterator[LineServer]:
    server = await LineServer().start(port)
    try:
        yield server
    finally:
        await server.close()


@contextlib.asynccontextmanager
async def running(tracker: Tracker) -> AsyncIterator[asyncio.Task[None]]:
    """``run_source`` for the tracker's source, cancelled (and awaited) at the end."""
    task = asyncio.create_task(run_source(SourceSpec.parse(tracker.source), tracker))
    try:
        yield task
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def eof(reader: asyncio.StreamReader, timeout_s: float = 2.0) -> bool:
    """Whether the peer closed its end within ``timeout_s`` (whatever it sent before is skipped)."""
    try:
        async with asyncio.timeout(timeout_s):
            while await reader.read(65_536):
                pass
    except TimeoutError:
        return False
    except ConnectionResetError:
        return True
    return True


# TCP: the daemon connects to the tracker's program


async def test_tcp_lines_split_across_writes_arrive_in_the_job_frame() -> None:
    async with line_server() as server:
        frame = TrackerFrame(offset_um=(100.0, -50.0))
        tracker = Tracker(TrackerSettings(f"tcp:{HOST}:{server.port}", frame))
        heard = Heard(tracker)
        async with running(tracker):
            _, writer = await server.accept()
            await until(lambda: tracker.connected, "connected")
            assert tracker.problem == ""
            first, second, third = line(T0, 1.0, 2.0), line(T0 + 0.01, 3.5, -4.25), line(T0 + 0.02, 0.0, 0.0)
            writer.write(first + second[:11])
            await writer.drain()
            assert (await heard.wait(1))[0] == Measurement(T0, 101.0, -48.0)
            await asyncio.sleep(0.05)  # time for the tracker to read the half line on its own
            assert tracker.received == 1  # half a line is not a measurement
            writer.write(second[11:-1])
            await writer.drain()
            await asyncio.sleep(0.05)  # the newline alone, in a read of its own
            writer.write(b"\n" + third[:-1] + b"\r\n")  # a camera program on Windows ends its lines so
            await writer.drain()
            assert await heard.wait(3) == [
                Measurement(T0, 101.0, -48.0),
                Measurement(T0 + 0.01, 103.5, -54.25),
                Measurement(T0 + 0.02, 100.0, -50.0),
            ]
            assert tracker.connected and tracker.problem == "" and not tracker.bad_lines


async def test_tcp_bad_lines_are_counted_by_kind_and_the_good_ones_around_them_arrive() -> None:
    async with line_server() as server:
        tracker = Tracker(TrackerSettings(f"tcp:{HOST}:{server.port}"))
        heard = Heard(tracker)
        async with running(tracker):
            _, writer = await server.accept()
            long_line = b'{"t": 1, "x_um": 2, "y_um": 3, "note": "' + b"x" * 2048 + b'"}\n'
            writer.write(
                line(T0, 1.0, 1.0)
                + b"not json\n"
                + b'{"t": NaN, "x_um": 2, "y_um": 3}\n'
                + b'{"t": 1765800000.5, "x_um": 2}\n'
                + long_line
                + b'{"t": 1765800000.5, "x_um": "\xff\xfe", "y_um": 3}\n'
                + line(T0 + 1, 2.0, 2.0)
            )
            await writer.drain()
            await heard.wait(2)
            # a long line that arrives in pieces: dropped from its first kilobyte to its newline
            writer.write(long_line[: MAX_LINE_BYTES + 10])
            await writer.drain()
            await asyncio.sleep(0.05)  # the tracker reads the piece without its newline
            writer.write(long_line[MAX_LINE_BYTES + 10 :] + line(T0 + 2, 3.0, 3.0))
            await writer.drain()
            assert [(m.t, m.x_um) for m in await heard.wait(3)] == [(T0, 1.0), (T0 + 1, 2.0), (T0 + 2, 3.0)]
        assert tracker.bad_lines == Counter({"not_json": 2, "not_finite": 1, "missing": 1, "too_long": 2})
        assert tracker.received == 3


async def test_tcp_a_closed_connection_is_a_problem_and_it_reconnects_by_itself() -> None:
    async with line_server() as server:
        tracker = Tracker(TrackerSettings(f"tcp:{HOST}:{server.port}"))
        heard = Heard(tracker)
        async with running(tracker):
            _, writer = await server.accept()
            writer.write(line(T0, 1.0, 1.0) + b'{"t": 1765800009, "x_')  # hangs up in the middle of a line
            await writer.drain()
            await heard.wait(1)
            writer.close()
            await until(lambda: not tracker.connected, "disconnected")
            assert tracker.problem == f"{HOST}:{server.port} closed the connection"
            assert tracker.reconnects == 1
            _, writer = await server.accept()  # by itself, after its backoff
            writer.write(line(T0 + 1, 2.0, 2.0))
            await writer.drain()
            assert (await heard.wait(2))[1] == Measurement(T0 + 1, 2.0, 2.0)
            assert tracker.connected and tracker.problem == ""
            # the half line of the last connection was not taken for the start of this one's
            assert not tracker.bad_lines


async def test_tcp_refused_until_a_server_starts_on_the_port() -> None:
    port = free_port()
    tracker = Tracker(TrackerSettings(f"tcp:{HOST}:{port}"))
    heard = Heard(tracker)
    async with running(tracker):
        await until(lambda: tracker.problem != "", "a problem")
        assert tracker.problem == f"cannot connect to {HOST}:{port}: Connection refused"
        assert not tracker.connected and tracker.reconnects == 0
        async with line_server(port) as server:
            _, writer = await server.accept()
            writer.write(line(T0, 5.0, 6.0))
            await writer.drain()
            assert await heard.wait(1) == [Measurement(T0, 5.0, 6.0)]
            assert tracker.connected and tracker.problem == ""


async def test_tcp_a_silent_tracker_goes_stale_then_is_reconnected(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sources, "SILENT_MIN_S", 0.3)
    timeout_s = 0.15
    silent_s = max(0.3, sources.SILENT_TIMEOUTS * timeout_s)  # 0.6 s
    async with line_server() as server:
        tracker = Tracker(TrackerSettings(f"tcp:{HOST}:{server.port}", timeout_s=timeout_s))
        heard = Heard(tracker)
        async with running(tracker):
            reader, writer = await server.accept()
            writer.write(line(time.time(), 1.0, 1.0))
            await writer.drain()
            await heard.wait(1)
            heard_at_s = time.monotonic()
            assert not tracker.stale and tracker.current() is not None
            await until(lambda: tracker.stale, "stale")
            assert tracker.connected and tracker.current() is None  # stale is not yet lost
            await until(lambda: tracker.reconnects == 1, "reconnecting")
            dropped_after_s = time.monotonic() - heard_at_s
            assert tracker.problem == f"nothing from {HOST}:{server.port} for {silent_s:g} s: reconnecting"
            assert silent_s - 0.01 <= dropped_after_s < silent_s + 0.5
            assert await eof(reader)  # the silent connection is given up, not left open
            _, writer = await server.accept()
            writer.write(line(time.time(), 2.0, 2.0))
            await writer.drain()
            await heard.wait(2)
            assert not tracker.stale and tracker.connected


@pytest.mark.parametrize("failure", ["refused", "closed at once"])
async def test_tcp_backoff_doubles_up_to_its_cap(monkeypatch: pytest.MonkeyPatch, failure: str) -> None:
    first_s, max_s = 0.01, 0.08
    monkeypatch.setattr(sources, "RETRY_FIRST_S", first_s)
    monkeypatch.setattr(sources, "RETRY_MAX_S", max_s)
    loop = asyncio.get_running_loop()
    async with contextlib.AsyncExitStack() as stack:
        if failure == "refused":
            port = free_port()
            attempts_s: list[float] = []
            connect = asyncio.open_connection

            async def counted(*args: object, **kwargs: object) -> object:
                attempts_s.append(loop.time())
                return await connect(*args, **kwargs)  # type: ignore[arg-type]

            monkeypatch.setattr(asyncio, "open_connection", counted)
        else:
            server = await stack.enter_async_context(line_server())
            server.close_at_once = True
            port, attempts_s = server.port, server.accepted_at_s
        tracker = Tracker(TrackerSettings(f"tcp:{HOST}:{port}"))
        async with running(tracker):
            await asyncio.sleep(1.0)  # the window in which attempts are counted
    waits_s = [b - a for a, b in itertools.pairwise(attempts_s)]
    # without a cap the waits would be 0.16, 0.32, 0.64 s by now: at most 8 attempts in the window
    assert len(attempts_s) >= 10, waits_s
    assert max(waits_s) < max_s + 0.06, waits_s  # the cap, and slack for a busy machine
    assert waits_s[0] >= first_s and min(waits_s[-3:]) >= 0.9 * max_s, waits_s  # it waits: it does not spin
    if failure == "closed at once":
        assert tracker.reconnects >= len(attempts_s) - 1
        assert tracker.problem == f"{HOST}:{port} closed the connection"
    else:
        assert tracker.problem == f"cannot connect to {HOST}:{port}: Connection refused"


async def test_tcp_a_flood_of_lines_does_not_hold_the_event_loop() -> None:
    count = 400_000  # 21 MB
    data = "".join(f'{{"t":{T0 + i * 1e-6:.6f},"x_um":{i * 1e-3:.5f},"y_um":-1.5}}\n' for i in range(count)).encode()
    assert len(data) > 20_000_000
    everything = asyncio.Event()
    # Between two ticks of a 1 ms ticker, counted in the loop thread's CPU time: what the loop did
    # before the ticker had its turn. Wall time would count the scheduler too: on a busy machine it
    # stalls the whole process for 100 ms and more (seen with two copies of this file running).
    gaps_s: list[float] = []
    wall_gaps_s: list[float] = []

    async def tick() -> None:
        last_s, last_wall_s = time.thread_time(), time.perf_counter()
        while True:
            await asyncio.sleep(0.001)
            now_s, now_wall_s = time.thread_time(), time.perf_counter()
            gaps_s.append(now_s - last_s)
            wall_gaps_s.append(now_wall_s - last_wall_s)
            last_s, last_wall_s = now_s, now_wall_s

    async def flood(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        chunk_bytes = 1 << 20
        for start in range(0, len(data), chunk_bytes):
            writer.write(data[start : start + chunk_bytes])
            await writer.drain()
        writer.close()

    server = await asyncio.start_server(flood, HOST, 0)
    try:
        port = server.sockets[0].getsockname()[1]
        tracker = Tracker(TrackerSettings(f"tcp:{HOST}:{port}"))
        tracker.listen(lambda m: everything.set() if tracker.received == count else None)
        ticker = asyncio.create_task(tick())
        async with running(tracker):
            async with asyncio.timeout(15):
                await everything.wait()
        ticker.cancel()
    finally:
        server.close()
    assert tracker.received == count and not tracker.bad_lines
    assert tracker.latest == Measurement(round(T0 + (count - 1) * 1e-6, 6), round((count - 1) * 1e-3, 5), -1.5)
    # 6-10 ms here (a 16 KiB chunk per step); 55-80 ms when 256 KiB were parsed in one step
    held = f"the loop was held for {max(gaps_s) * 1e3:.1f} ms of CPU ({max(wall_gaps_s) * 1e3:.1f} ms of wall time)"
    assert max(gaps_s) < 0.025, held
    assert len(gaps_s) > 100


# UDP: the daemon listens


async def test_udp_datagrams_of_one_and_of_several_lines_and_a_bad_one() -> None:
    port = free_port(socket.SOCK_DGRAM)
    tracker = Tracker(TrackerSettings(f"udp:{HOST}:{port}", TrackerFrame(offset_um=(0.0, 10.0))))
    heard = Heard(tracker)
    async with running(tracker):
        await until(lambda: tracker.connected, "listening")
        assert tracker.problem == ""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as camera:
            camera.sendto(line(T0, 1.0, 1.0), (HOST, port))
            camera.sendto(line(T0 + 1, 2.0, 2.0) + line(T0 + 2, 3.0, 3.0) + line(T0 + 3, 4.0, 4.0)[:-1], (HOST, port))
            camera.sendto(b"garbage\n", (HOST, port))
            camera.sendto(line(T0 + 4, 5.0, 5.0), (HOST, port))
            measurements = await heard.wait(5)
    assert [(m.t, m.x_um, m.y_um) for m in measurements] == [(T0 + i, i + 1.0, i + 11.0) for i in range(5)]
    assert tracker.bad_lines == Counter({"not_json": 1})


async def test_udp_a_port_in_use_is_a_problem_until_it_is_free() -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind((HOST, 0))
    port = holder.getsockname()[1]
    tracker = Tracker(TrackerSettings(f"udp:{HOST}:{port}"))
    heard = Heard(tracker)
    try:
        async with running(tracker):
            await until(lambda: tracker.problem != "", "a problem")
            assert tracker.problem == f"cannot listen on {HOST}:{port}: Address already in use"
            assert not tracker.connected
            holder.close()
            await until(lambda: tracker.connected, "listening once the port is free")
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as camera:
                camera.sendto(line(T0, 1.0, 2.0), (HOST, port))
                assert await heard.wait(1) == [Measurement(T0, 1.0, 2.0)]
    finally:
        holder.close()


# serial: pyserial's socket:// stands in for a port


async def test_serial_lines_arrive_at_once_and_the_port_is_reopened_when_it_is_back() -> None:
    async with line_server() as server:
        url = f"socket://{HOST}:{server.port}"
        tracker = Tracker(TrackerSettings(f"serial:{url}"))
        heard = Heard(tracker)
        async with running(tracker):
            _, writer = await server.accept()
            await until(lambda: tracker.connected, "open")
            lags_s = []
            for i in range(5):  # each line sent once the last has arrived: a read started afresh
                sent_s = time.time()
                writer.write(line(T0 + i, float(i), 0.0)[:7])
                writer.write(line(T0 + i, float(i), 0.0)[7:])
                await writer.drain()
                await heard.wait(i + 1)
                lags_s.append(heard.arrivals_s[i] - sent_s)
            # a line is handed on when it arrives, not when a read of 16 KiB has waited out its timeout
            assert max(lags_s) < 0.05, lags_s
            assert [m.x_um for m in heard.measurements] == [0.0, 1.0, 2.0, 3.0, 4.0]
            await server.close()  # the device is gone
            await until(lambda: not tracker.connected, "lost")
            assert tracker.problem.startswith(f"{url}: ") and "disconnected" in tracker.problem  # pyserial's words
            assert tracker.reconnects == 1
            await until(lambda: tracker.problem.startswith(f"cannot open {url}: "), "failing to reopen")
            async with line_server(server.port) as back:
                _, writer = await back.accept()
                await until(lambda: tracker.connected, "reopened")
                writer.write(line(T0 + 10, 10.0, 0.0))
                await writer.drain()
                assert (await heard.wait(6))[5] == Measurement(T0 + 10, 10.0, 0.0)
                assert tracker.problem == ""


async def test_serial_a_tty_hands_on_each_line_at_once_and_a_burst_whole() -> None:
    """A pty is a tty as a USB adapter's is: pyserial's posix port rather than its socket:// one."""
    device, port_fd = os.openpty()
    try:
        tty.setraw(port_fd)
        tracker = Tracker(TrackerSettings(f"serial:{os.ttyname(port_fd)}"))
        heard = Heard(tracker)
        async with running(tracker):
            await until(lambda: tracker.connected, "open")
            lags_s = []
            for i in range(5):
                sent_s = time.time()
                os.write(device, line(T0 + i, float(i), 0.0))
                await heard.wait(i + 1)
                lags_s.append(heard.arrivals_s[i] - sent_s)
            assert max(lags_s) < 0.05, lags_s
            burst = b"".join(line(T0 + 10 + i * 1e-3, float(i), 1.0) for i in range(1000))  # 45 kB
            await asyncio.to_thread(os.write, device, burst)
            measurements = await heard.wait(1005)
        assert [m.x_um for m in measurements[5:]] == [float(i) for i in range(1000)]
        assert not tracker.bad_lines
    finally:
        os.close(device)
        os.close(port_fd)


# cancelling: the daemon stops


@pytest.mark.parametrize("kind", ["tcp", "serial", "udp", "tcp retrying"])
async def test_cancelling_the_source_ends_it_cleanly_and_closes_its_socket(
    kind: str, caplog: pytest.LogCaptureFixture
) -> None:
    gc.collect()  # what earlier tests left is not this one's
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        async with line_server() as server:
            source = {
                "tcp": f"tcp:{HOST}:{server.port}",
                "serial": f"serial:socket://{HOST}:{server.port}",
                "udp": f"udp:{HOST}:{free_port(socket.SOCK_DGRAM)}",
                "tcp retrying": f"tcp:{HOST}:{free_port()}",  # nothing listens: it is between attempts
            }[kind]
            spec = SourceSpec.parse(source)
            tracker = Tracker(TrackerSettings(source))
            task = asyncio.create_task(run_source(spec, tracker))
            if kind == "tcp retrying":
                await until(lambda: tracker.problem != "", "refused")
            else:
                await until(lambda: tracker.connected, "connected")
            reader = (await server.accept())[0] if kind in ("tcp", "serial") else None
            task.cancel()
            async with asyncio.timeout(1.0):
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            assert task.cancelled()
            if reader is not None:
                assert await eof(reader, 1.0)  # the daemon's end is closed (serial's within its read wait)
            if kind == "udp":
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
                    again.bind((HOST, spec.port))  # free again: the endpoint was closed
        gc.collect()  # an unclosed socket or transport says so when it is collected
    assert [str(w.message) for w in caught] == []
    assert [r.getMessage() for r in caplog.records if r.levelname in ("ERROR", "CRITICAL")] == []


# the emulator as a tracker: TrackerFeed measuring a robot, TrackerServer serving the lines


class StandingRobot:
    """What TrackerFeed reads of an emulator: where the robot truly is."""

    def __init__(self, x_um: float, y_um: float) -> None:
        self.position_um = (x_um, y_um)


def feed_of(robot: StandingRobot, config: TrackerFeedConfig, deliver: Callable[[TrackerSample], None]) -> TrackerFeed:
    return TrackerFeed(cast(Emulator, robot), config, deliver)


async def test_the_emulator_as_a_tracker_keeps_its_rate_noise_and_latency() -> None:
    config = TrackerFeedConfig(rate_hz=200.0, noise_um=0.5, latency_ms=20.0, seed=3)
    server = TrackerServer(HOST, 0)
    await server.start()
    try:
        tracker = Tracker(TrackerSettings(f"tcp:{HOST}:{server.port}", timeout_s=1.0))
        heard = Heard(tracker)
        async with running(tracker):
            await until(lambda: tracker.connected and len(server.clients) == 1, "connected")
            feed = feed_of(StandingRobot(5.0, -2.0), config, server.send)
            feeding = asyncio.create_task(feed.run())
            await asyncio.sleep(0.5)  # the window measured
            feeding.cancel()
            await heard.wait(feed.taken - feed.lost)  # those still on their way, 20 ms behind
    finally:
        await server.close()
    assert 80 <= feed.taken <= 120 and feed.lost == 0
    xs, ys = [m.x_um for m in heard.measurements], [m.y_um for m in heard.measurements]
    assert statistics.fmean(xs) == pytest.approx(5.0, abs=0.2) and statistics.fmean(ys) == pytest.approx(-2.0, abs=0.2)
    assert statistics.stdev(xs) == pytest.approx(0.5, rel=0.3) and statistics.stdev(ys) == pytest.approx(0.5, rel=0.3)
    lags_s = [arrived - m.t for arrived, m in zip(heard.arrivals_s, heard.measurements, strict=True)]
    assert statistics.median(lags_s) == pytest.approx(0.020, abs=0.005)
    assert not tracker.bad_lines and not tracker.rejected


async def test_the_emulator_as_a_tracker_loses_its_dropout_fraction() -> None:
    delivered: list[TrackerSample] = []
    feed = feed_of(
        StandingRobot(0.0, 0.0), TrackerFeedConfig(rate_hz=200.0, latency_ms=0.0, dropout=0.5), delivered.append
    )
    feeding = asyncio.create_task(feed.run())
    await asyncio.sleep(0.5)  # the window measured
    feeding.cancel()
    assert 80 <= feed.taken <= 120
    assert len(delivered) == feed.taken - feed.lost
    assert 0.35 <= feed.lost / feed.taken <= 0.65


async def read_lines(reader: asyncio.StreamReader, into: list[TrackerSample]) -> None:
    decoder = LineDecoder()
    while data := await reader.read(65_536):
        into.extend(decoder.feed(data))


async def test_the_emulator_serves_every_client_the_same_lines() -> None:
    server = TrackerServer(HOST, 0, robot_id="stage-a")
    await server.start()
    got: tuple[list[TrackerSample], list[TrackerSample]] = ([], [])
    try:
        streams = [await asyncio.open_connection(HOST, server.port) for _ in got]
        readers = [
            asyncio.create_task(read_lines(reader, into)) for (reader, _), into in zip(streams, got, strict=True)
        ]
        await until(lambda: len(server.clients) == 2, "both clients accepted")
        feed = feed_of(StandingRobot(1.0, 2.0), TrackerFeedConfig(rate_hz=200.0, latency_ms=0.0), server.send)
        feeding = asyncio.create_task(feed.run())
        await asyncio.sleep(0.2)  # the window served
        feeding.cancel()
        await until(lambda: all(len(lines) == feed.taken for lines in got), "every line at both clients")
        for task in readers:
            task.cancel()
        for _, writer in streams:
            writer.close()
    finally:
        await server.close()
    assert got[0] == got[1] and len(got[0]) >= 30


async def test_a_client_that_never_reads_is_dropped_and_the_others_keep_receiving(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(emulator_tracker, "MAX_CLIENT_BACKLOG_BYTES", 5_000)
    loop = asyncio.get_running_loop()
    server = TrackerServer(HOST, 0)
    await server.start()
    stalled = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        # small kernel buffers at both ends: the backlog builds in the server, not in megabytes of the kernel's
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.setblocking(False)
        await loop.sock_connect(stalled, (HOST, server.port))
        await until(lambda: len(server.clients) == 1, "the stalled client accepted")
        (to_stalled,) = server.clients
        to_stalled.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        reader, writer = await asyncio.open_connection(HOST, server.port)
        got: list[TrackerSample] = []
        reading = asyncio.create_task(read_lines(reader, got))
        await until(lambda: len(server.clients) == 2, "the reading client accepted")
        feed = feed_of(StandingRobot(0.0, 0.0), TrackerFeedConfig(rate_hz=2000.0, latency_ms=0.0), server.send)
        feeding = asyncio.create_task(feed.run())
        await until(lambda: to_stalled not in server.clients, "the stalled client dropped", timeout_s=5.0)
        at_drop = len(got)
        await until(lambda: to_stalled.get_extra_info("socket").fileno() == -1, "its socket closed", timeout_s=1.0)
        await until(lambda: len(got) >= at_drop + 100, "lines after the drop")
        feeding.cancel()
        reading.cancel()
        writer.close()
        assert len(server.clients) == 1
    finally:
        stalled.close()
        await server.close()


async def test_the_emulators_lines_are_what_the_daemons_tracker_reads() -> None:
    """The emulator's --tracker-id lines through the daemon's source: another robot's lines are not this one's."""
    server = TrackerServer(HOST, 0, robot_id="stage-a")
    await server.start()
    try:
        tracker = Tracker(TrackerSettings(f"tcp:{HOST}:{server.port}", robot_id="stage-b"))
        heard = Heard(tracker)
        async with running(tracker):
            await until(lambda: len(server.clients) == 1, "connected")
            server.send(TrackerSample(T0, 1.0, 2.0))
            server.robot_id = "stage-b"
            server.send(TrackerSample(T0 + 1, 3.0, 4.0))
            assert await heard.wait(1) == [Measurement(T0 + 1, 3.0, 4.0)]  # stage-a's line is not this robot's
    finally:
        await server.close()
