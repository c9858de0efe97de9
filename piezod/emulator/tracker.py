"""The emulated robot seen by a camera: its true position, measured as a tracker would and served as one.

``TrackerFeed`` samples the emulator's true position (mid-segment included) ``rate_hz`` times a
second, adds the camera's noise, loses a fraction of the frames, and delivers each measurement
``latency_ms`` after its exposure, stamped with the exposure time; ``TrackerServer`` serves
them as piezod's tracker lines (``piezod.tracking.lines``) to every TCP client, which is what
``piezod emulate --tracker tcp:HOST:PORT`` runs. The in-process emulated robot of the daemon
hands them to its ``Tracker`` directly.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import time
from collections.abc import Callable
from dataclasses import dataclass

from piezod.emulator.board import Emulator
from piezod.errors import InputError
from piezod.tracking.lines import TrackerSample, format_line

#: a client that has not taken this much is dropped: a camera does not wait for its readers
MAX_CLIENT_BACKLOG_BYTES = 1_000_000


@dataclass(frozen=True)
class TrackerFeedConfig:
    rate_hz: float = 100.0
    noise_um: float = 0.02  # 1-σ, per axis
    latency_ms: float = 10.0
    dropout: float = 0.0  # fraction of the measurements lost
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz <= 10_000:
            raise InputError(f"the tracker's rate must be > 0 and ≤ 10000 Hz, not {self.rate_hz:g}")
        if self.noise_um < 0 or self.latency_ms < 0 or not 0 <= self.dropout < 1:
            raise InputError("the tracker's noise and latency must be ≥ 0, its dropout from 0 to below 1")


class TrackerFeed:
    """Measurements of ``emulator``'s true position, to ``deliver``, until ``run()`` is cancelled."""

    def __init__(self, emulator: Emulator, config: TrackerFeedConfig, deliver: Callable[[TrackerSample], None]) -> None:
        self.emulator = emulator
        self.config = config
        self.deliver = deliver
        self.taken = 0
        self.lost = 0
        self._rng = random.Random(config.seed)

    def measure(self) -> TrackerSample:
        """One exposure now: the true position and the camera's noise."""
        x, y = self.emulator.position_um
        sigma = self.config.noise_um
        if sigma:
            x, y = x + self._rng.gauss(0.0, sigma), y + self._rng.gauss(0.0, sigma)
        return TrackerSample(time.time(), x, y)

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        period_s = 1.0 / self.config.rate_hz
        latency_s = self.config.latency_ms / 1000.0
        due = loop.time()
        while True:
            sample = self.measure()
            self.taken += 1
            if self.config.dropout and self._rng.random() < self.config.dropout:
                self.lost += 1
            elif latency_s:
                loop.call_later(latency_s, self.deliver, sample)
            else:
                self.deliver(sample)
            due += period_s
            now = loop.time()
            if due < now - period_s:  # this process got no CPU for a while: measure from now, not in a burst
                due = now
            await asyncio.sleep(max(0.0, due - now))


class TrackerServer:
    """Serves measurements as tracker lines to every client of a TCP port."""

    def __init__(self, host: str, port: int, robot_id: str | None = None) -> None:
        self.host = host
        self.port = port  # 0: any free port, known once started
        self.robot_id = robot_id
        self.clients: set[asyncio.StreamWriter] = set()
        self._server: asyncio.Server | None = None

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._connected, self.host, self.port)
        self.port = self._server.sockets[0].getsockname()[1]

    async def _connected(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.clients.add(writer)
        try:
            while await reader.read(65_536):  # until the client hangs up; what it sends is ignored, not kept
                pass
        except OSError:
            pass
        finally:
            self.clients.discard(writer)
            writer.close()

    def send(self, sample: TrackerSample) -> None:
        line = format_line(sample, self.robot_id)
        for writer in list(self.clients):
            transport = writer.transport
            if transport.is_closing() or transport.get_write_buffer_size() > MAX_CLIENT_BACKLOG_BYTES:
                self.clients.discard(writer)
                # not close(): that waits to send the backlog to a client that does not read, which
                # keeps its socket and its backlog for as long as the client stays connected
                transport.abort()
                continue
            writer.write(line)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for writer in list(self.clients):
            writer.close()
        self.clients.clear()
        if self._server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 1.0)
