"""Where a robot was last measured: one robot's tracker, as the daemon sees it. No I/O.

A source (``piezod.tracking.sources``: TCP, UDP, serial, the board, the emulator) hands each
measurement to ``Tracker.receive`` in the tracker's own frame; the tracker turns it into the
robot's job frame (``TrackerFrame``), keeps the latest, tells its listeners (a running job
records what it hears), and says when it has heard nothing for ``timeout_s`` (stale). Times
are Unix seconds, the tracker's exposure times.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from piezod.tracking.frame import TrackerFrame
from piezod.tracking.lines import LineDecoder, TrackerSample


@dataclass(frozen=True)
class Measurement:
    """A measured position in the robot's job frame."""

    t: float  # exposure time, Unix s
    x_um: float
    y_um: float


@dataclass(frozen=True)
class TrackerSettings:
    source: str  # as configured: "tcp:HOST:PORT", "udp:HOST:PORT", "serial:URL", "board", "emulator"
    frame: TrackerFrame = field(default_factory=TrackerFrame)
    noise_um: float = 0.05  # the tracker's own 1-σ noise
    latency_s: float = 0.010  # exposure to arrival
    timeout_s: float = 0.5  # silent this long: stale
    rate_hz: float = 100.0  # measurements per second (the closed loop's margin depends on it)
    robot_id: str | None = None  # the "id" of this robot's lines on a shared stream


Listener = Callable[[Measurement], None]


class Tracker:
    """One robot's measurements: the latest, whether it is stale, what went wrong, who listens."""

    def __init__(self, settings: TrackerSettings, clock: Callable[[], float] = time.time) -> None:
        self.settings = settings
        self.frame = settings.frame
        self.clock = clock
        self.decoder = LineDecoder(settings.robot_id)  # the stream sources' lines; its bad lines counted here
        self.latest: Measurement | None = None
        self.received = 0
        self.rejected: Counter[str] = Counter()  # measurements refused after decoding (older than the latest)
        self.connected = False  # the source is open (for a listening source: bound)
        self.problem = ""  # why it is not, or the last thing that went wrong
        self.reconnects = 0
        self._listeners: set[Listener] = set()

    @property
    def source(self) -> str:
        return self.settings.source

    def receive(self, sample: TrackerSample) -> None:
        """A measurement in the tracker's frame; one older than the latest is counted and dropped."""
        if self.latest is not None and sample.t <= self.latest.t:
            self.rejected["out_of_order"] += 1
            return
        x, y = self.frame.to_job(sample.x_um, sample.y_um)
        measurement = Measurement(sample.t, x, y)
        self.latest = measurement
        self.received += 1
        for listener in list(self._listeners):
            listener(measurement)

    def feed(self, data: bytes) -> None:
        """Bytes of a line stream (TCP, serial): every complete line's measurement received."""
        for sample in self.decoder.feed(data):
            self.receive(sample)

    def feed_datagram(self, datagram: bytes) -> None:
        for sample in self.decoder.feed_datagram(datagram):
            self.receive(sample)

    def age_s(self) -> float | None:
        """Seconds since the latest measurement's exposure (None before the first)."""
        if self.latest is None:
            return None
        return max(0.0, self.clock() - self.latest.t)

    @property
    def stale(self) -> bool:
        age = self.age_s()
        return age is None or age > self.settings.timeout_s

    def current(self) -> Measurement | None:
        """The latest measurement if it is not stale."""
        return None if self.stale else self.latest

    def zero_here(self) -> TrackerFrame:
        """Make the latest measurement the job frame's origin; the new frame (to be stored)."""
        here = self.current()
        if here is None:
            raise LookupError("no current measurement")
        self.set_frame(self.frame.zeroed_at(here.x_um, here.y_um))
        return self.frame

    def set_frame(self, frame: TrackerFrame) -> None:
        """A new job frame; the latest measurement moves with it."""
        if self.latest is not None:
            raw = self.frame.to_tracker(self.latest.x_um, self.latest.y_um)
            x, y = frame.to_job(*raw)
            self.latest = Measurement(self.latest.t, x, y)
        self.frame = frame

    def listen(self, listener: Listener) -> Callable[[], None]:
        """Call ``listener`` with every measurement from now on; returns what stops it."""
        self._listeners.add(listener)
        return lambda: self._listeners.discard(listener)

    @property
    def bad_lines(self) -> Counter[str]:
        return self.decoder.bad + self.rejected
