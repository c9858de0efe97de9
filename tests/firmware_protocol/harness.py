"""Two sessions wired through a simulated, seeded, lossy link, on simulated time.

Serial frames travel as real bytes: a corrupted frame has a bit flipped and must be
caught by the serial decoder. CAN frames travel as (identifier, data): on a real bus the
controller's CRC-15 rejects a corrupted frame, so corruption becomes a loss there.
"""

from __future__ import annotations

import heapq
import random
from dataclasses import dataclass, field

from firmware_protocol import (
    AnySegment,
    BoardConfig,
    BoardSession,
    HostConfig,
    HostSession,
    Message,
    SerialDecoder,
    Start,
    decode_can,
    encode_can,
    encode_serial,
)
from firmware_protocol.session import Event


@dataclass
class LinkFaults:
    drop: float = 0.0
    duplicate: float = 0.0
    corrupt: float = 0.0
    delay: float = 0.0  # fraction of frames held back by ``delay_s`` (they arrive out of order)
    delay_s: float = 0.005
    latency_s: float = 0.0005


@dataclass
class SimulatedLink:
    faults: LinkFaults
    seed: int = 1
    transport: str = "serial"
    node_id: int = 3
    rng: random.Random = field(init=False)
    _queue: list[tuple[float, int, bool, object]] = field(default_factory=list)
    _order: int = 0
    decoders: dict[bool, SerialDecoder] = field(default_factory=lambda: {True: SerialDecoder(), False: SerialDecoder()})
    dropped: int = 0
    corrupted: int = 0

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)

    def send(self, now: float, to_board: bool, messages: list[Message]) -> None:
        for message in messages:
            if self.rng.random() < self.faults.drop:
                self.dropped += 1
                continue
            copies = 2 if self.rng.random() < self.faults.duplicate else 1
            for _ in range(copies):
                when = now + self.faults.latency_s
                if self.rng.random() < self.faults.delay:
                    when += self.faults.delay_s
                payload: object
                if self.transport == "serial":
                    payload = bytearray(encode_serial(message, self.node_id))
                    if self.rng.random() < self.faults.corrupt:
                        self.corrupted += 1
                        bit = self.rng.randrange(8 * (len(payload) - 1))  # not the END
                        payload[bit // 8] ^= 1 << (bit % 8)
                else:
                    if self.rng.random() < self.faults.corrupt:
                        self.corrupted += 1
                        continue
                    payload = encode_can(message, self.node_id)
                self._order += 1
                heapq.heappush(self._queue, (when, self._order, to_board, payload))

    def deliver(self, now: float) -> list[tuple[bool, Message]]:
        out: list[tuple[bool, Message]] = []
        while self._queue and self._queue[0][0] <= now:
            _, _, to_board, payload = heapq.heappop(self._queue)
            if self.transport == "serial":
                for _, message in self.decoders[to_board].feed(bytes(payload)):  # type: ignore[arg-type]
                    out.append((to_board, message))
            else:
                arbitration_id, data = payload  # type: ignore[misc]
                out.append((to_board, decode_can(arbitration_id, data)[1]))
        return out


@dataclass
class Transfer:
    host: HostSession
    board: BoardSession
    link: SimulatedLink
    now: float = 0.0
    step_s: float = 0.0002
    executed: list[int] = field(default_factory=list)  # the board's execution log: seqs in order
    executed_segments: list[AnySegment] = field(default_factory=list)  # the same, whole segments
    executed_frequencies_hz: list[int] = field(default_factory=list)  # what each ran at (a pair's: latched)
    host_events: list[Event] = field(default_factory=list)
    board_events: list[Event] = field(default_factory=list)
    host_alive: bool = True
    _progress: float = 0.0

    @classmethod
    def create(
        cls,
        faults: LinkFaults | None = None,
        *,
        seed: int = 1,
        transport: str = "serial",
        board: BoardConfig | None = None,
        host: HostConfig | None = None,
        boot_id: int = 0x1234,
    ) -> Transfer:
        link = SimulatedLink(faults or LinkFaults(), seed, transport)
        return cls(HostSession(link.node_id, host), BoardSession(board or BoardConfig(), boot_id), link)

    def step(self) -> None:
        """One slice of simulated time: deliver, tick, execute."""
        if self.host_alive:
            self.link.send(self.now, True, self.host.outgoing())
        else:
            self.host.outgoing()
        self.link.send(self.now, False, self.board.outgoing())
        for to_board, message in self.link.deliver(self.now):
            if to_board:
                self.board_events += self.board.receive(message, self.now)
            elif self.host_alive:
                self.host_events += self.host.receive(message, self.now)
        if self.host_alive:
            self.host_events += self.host.tick(self.now)
        self.board_events += self.board.tick(self.now)
        self._execute()
        self.now += self.step_s

    def _execute(self) -> None:
        segment = self.board.current_segment()
        if segment is None:
            self._progress = 0.0
            return
        self._progress += self.step_s
        if self._progress * 1e6 >= segment.duration_us:
            self._progress = 0.0
            self.executed.append(segment.seq)
            self.executed_segments.append(segment)
            self.executed_frequencies_hz.append(self.board.frequency_hz_of(segment))
            self.board.segment_finished(segment.seq, self.now)

    def run_until(self, condition, timeout_s: float = 30.0) -> bool:  # type: ignore[no-untyped-def]
        deadline = self.now + timeout_s
        while self.now < deadline:
            if condition():
                return True
            self.step()
        return bool(condition())

    def connect(self) -> None:
        self.host.connect(self.now)
        assert self.run_until(lambda: self.host.ready, 5.0), "no connection"

    def stream(self, count: int, *, duration_us: int = 200, start: bool = True, timeout_s: float = 60.0) -> int:
        """Send ``count`` segments through the window, START once some are queued; returns how many went."""
        sent = 0
        started = not start
        deadline = self.now + timeout_s
        first = self.host.next_seq
        while self.now < deadline:
            while sent < count and self.host.window() > 0:
                self.host.send_segment(1 + sent % 3, 40.0, 25_000, duration_us, self.now)
                sent += 1
            if not started and sent and self.host.ready:
                self.host.command(Start, self.now)
                started = True
            last = (first + count - 1) % 8192
            if sent == count and self.host.done_seq == last and not self.board.queue:
                return sent
            self.step()
        return sent
