"""The fake driver board: firmware_protocol's board session, executed in real time, moving a robot.

It runs on the far side of any link, exactly as a board would: the same protocol code,
board side. Segments execute back to back at their scheduled times (so timing errors
never accumulate), faster than real time by ``execution_speed`` for tests; the robot's
true position is integrated as a camera would see it; every segment executed is logged.
Faults can be injected: over-current, an open sector, a spontaneous reset.
"""

from __future__ import annotations

import asyncio
import csv
import math
import random
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from firmware_protocol import BoardConfig, BoardSession, BoardState, FaultCode, PairSegment, Segment
from firmware_protocol.session import Event as BoardEvent
from firmware_protocol.session import StateChanged
from piezod.emulator.motion import MotionConfig, MotionModel
from piezod.errors import InputError, LinkError, LinkLostError
from piezod.links.base import Link, Received


@dataclass(frozen=True)
class EmulatorConfig:
    node_id: int = 1
    board: BoardConfig = field(default_factory=lambda: BoardConfig(has_position=True))
    motion: MotionConfig = field(default_factory=MotionConfig)
    #: how many times faster than real time segments execute (motion is computed in their real duration)
    execution_speed: float = 1.0
    start_um: tuple[float, float] = (0.0, 0.0)
    #: sectors with a broken electrode: exciting one raises OPEN_SECTOR
    open_sectors: frozenset[int] = frozenset()
    boot_id: int | None = None  # random when not given
    log_path: Path | None = None  # CSV of every segment executed, written as they end
    keep_log: bool = True  # keep ``Emulator.log`` in memory (off for jobs of millions of segments)


@dataclass(frozen=True)
class Execution:
    """One segment as the board executed it."""

    seq: int
    sector: int
    amplitude_v: float
    frequency_hz: int
    duration_us: int
    started_at: float  # loop time
    start_um: tuple[float, float]
    end_um: tuple[float, float]
    completed: bool  # False: cut short by STOP, ESTOP, a fault or a reset
    boot_id: int
    next_amplitude_v: float = 0.0  # a PAIR_SEGMENT's: sector j + 1's amplitude


LOG_FIELDS = (
    "seq", "sector", "amplitude_v", "frequency_hz", "duration_us", "started_at",
    "start_x_um", "start_y_um", "end_x_um", "end_y_um", "completed", "boot_id", "next_amplitude_v",
)  # fmt: skip


@dataclass
class _Running:
    segment: Segment | PairSegment
    frequency_hz: int  # its own, or (a pair segment) the pair frequency it took when received
    resumed_at: float  # loop time the current stretch of excitation began
    done_us: float  # excitation already delivered before that
    velocity: tuple[float, float]  # µm/s
    slip: tuple[float, float]
    start_um: tuple[float, float]
    started_at: float
    paused: bool = False


class Emulator:
    """A driver board on ``link``; ``await run()`` until ``stop()``."""

    def __init__(self, link: Link, config: EmulatorConfig | None = None) -> None:
        self.link = link
        self.config = config or EmulatorConfig()
        self.motion = MotionModel(self.config.motion)
        # boot ids must differ between runs, seed or not, or a restart would not look like a reset
        self._boot_ids = random.SystemRandom()
        boot_id = self.config.boot_id if self.config.boot_id is not None else self._boot_ids.randrange(1, 0x10000)
        self.board = BoardSession(self.config.board, boot_id)
        self._position = self.config.start_um
        self._running: _Running | None = None
        self._last_end: float = -math.inf
        self._starved = True
        self.log: list[Execution] = []
        self.executed = 0
        self.resets = 0
        self._stopping = asyncio.Event()
        self._log_file: IO[str] | None = None
        self._log_writer: csv.DictWriter[str] | None = None
        self.started = asyncio.Event()
        #: told of every change of the board's state (old, new, why): an ESTOP arriving, a watchdog fault, ...
        self.on_state_change: Callable[[BoardState, BoardState, str], None] | None = None

    # --- what the robot does ------------------------------------------------------------------------

    @property
    def position_um(self) -> tuple[float, float]:
        """The robot's true position now, mid-segment included.

        The executor first catches up with now: a segment whose time is up has ended and the next has
        begun, even if this process has not had the CPU to notice yet (a camera sees the robot, not the
        emulator's loop).
        """
        now = asyncio.get_running_loop().time()
        self._advance(now)
        return self._position_at(now)

    def place(self, position_um: tuple[float, float]) -> None:
        """Put the robot down at ``position_um``, as a person does before a job; refused while it moves."""
        if self._running is not None:
            raise InputError("the emulated robot is moving: it can be placed only while it stands still")
        self._position = (float(position_um[0]), float(position_um[1]))

    def _position_at(self, now: float) -> tuple[float, float]:
        run = self._running
        if run is None:
            return self._position
        done = run.done_us if run.paused else run.done_us + (now - run.resumed_at) * 1e6 * self.config.execution_speed
        done_s = min(done, run.segment.duration_us) / 1e6
        return run.start_um[0] + run.velocity[0] * done_s, run.start_um[1] + run.velocity[1] * done_s

    def _advance(self, now: float) -> None:
        """Execute segments up to ``now``: finish those whose time is up, start the next."""
        speed = self.config.execution_speed
        while True:
            head = self.board.current_segment()
            run = self._running
            if run is not None and (head is None or head.seq != run.segment.seq):
                queued = self.board.queue[0].seq if self.board.queue else None
                if self.board.state is BoardState.HOLD and queued == run.segment.seq:
                    if not run.paused:  # HOLD: keep what was done, continue on RESUME
                        run.done_us += (now - run.resumed_at) * 1e6 * speed
                        run.paused = True
                    return
                self._end(run, now, completed=False)  # STOP, ESTOP, a fault: cut short
                continue
            if head is None:
                self._starved = self._running is None  # the queue ran dry: the next one starts when it comes
                return
            if run is None:
                # back to back from the last one's end, unless the queue ran dry in between
                start = now if self._starved else self._last_end
                self._starved = False
                next_amplitude = head.next_amplitude_v if isinstance(head, PairSegment) else 0.0
                excited = {head.sector} | (
                    {self.motion.config.law.next_sector(head.sector)} if next_amplitude else set()
                )
                if excited & set(self.config.open_sectors):
                    self.board.raise_fault(FaultCode.OPEN_SECTOR, now)
                    continue
                frequency = self.board.frequency_hz_of(head)
                velocity, slip = self.motion.segment_motion(head.sector, head.amplitude_v, frequency, next_amplitude)
                run = self._running = _Running(head, frequency, start, 0.0, velocity, slip, self._position, start)
            elif run.paused:  # RESUME
                run.paused = False
                run.resumed_at = now
            end = run.resumed_at + (run.segment.duration_us - run.done_us) / 1e6 / speed
            if end > now:
                return
            self._end(run, end, completed=True)

    def _end(self, run: _Running, at: float, *, completed: bool) -> None:
        position = self._position_at(at)
        if completed:
            position = (position[0] + run.slip[0], position[1] + run.slip[1])
        self._running = None
        self._position = position
        self._last_end = at
        segment = run.segment
        entry = Execution(
            segment.seq, segment.sector, segment.amplitude_v, run.frequency_hz, segment.duration_us, run.started_at,
            run.start_um, position, completed, self.board.boot_id,
            segment.next_amplitude_v if isinstance(segment, PairSegment) else 0.0,
        )  # fmt: skip
        if self.config.keep_log:
            self.log.append(entry)
        if completed:
            self.executed += 1
            self.board.segment_finished(run.segment.seq, at)
        if self._log_writer is not None:
            self._log_writer.writerow(
                {
                    "seq": entry.seq,
                    "sector": entry.sector,
                    "amplitude_v": entry.amplitude_v,
                    "frequency_hz": entry.frequency_hz,
                    "duration_us": entry.duration_us,
                    "started_at": f"{entry.started_at:.6f}",
                    "start_x_um": f"{entry.start_um[0]:.6f}",
                    "start_y_um": f"{entry.start_um[1]:.6f}",
                    "end_x_um": f"{entry.end_um[0]:.6f}",
                    "end_y_um": f"{entry.end_um[1]:.6f}",
                    "completed": int(entry.completed),
                    "boot_id": entry.boot_id,
                    "next_amplitude_v": entry.next_amplitude_v,
                }
            )

    # --- faults ---------------------------------------------------------------------------------------

    def inject_fault(self, code: FaultCode, *, persistent: bool = True) -> None:
        """A hardware fault now (over-current, ...): excitation off, FAULT sent; ``persistent`` until cleared."""
        self.board.raise_fault(code, asyncio.get_running_loop().time(), persistent=persistent)

    def clear_fault_condition(self, code: FaultCode) -> None:
        self.board.set_condition(code, False)

    def reset(self) -> None:
        """A spontaneous reset: a new boot id, the queue lost, excitation off; the robot stays where it is."""
        now = asyncio.get_running_loop().time()
        if self._running is not None:
            self._end(self._running, now, completed=False)
        old = self.board.boot_id
        boot_id = old
        while boot_id == old:
            boot_id = self._boot_ids.randrange(1, 0x10000)
        self.board = BoardSession(self.config.board, boot_id)
        self.resets += 1

    # --- the loop -----------------------------------------------------------------------------------

    def stop(self) -> None:
        self._stopping.set()

    async def run(self) -> None:
        """Serve the link until ``stop()``; a lost link is reopened every second."""
        loop = asyncio.get_running_loop()
        self._open_log()
        try:
            await self.link.open()
            self.started.set()
            while not self._stopping.is_set():
                try:
                    await self._serve(loop)
                except LinkLostError as err:
                    print(f"piezod emulator: {err}; reconnecting", file=sys.stderr)
                    await self._reopen()
        finally:
            await self.link.close()
            if self._log_file is not None:
                self._log_file.close()

    async def _reopen(self) -> None:
        while not self._stopping.is_set():
            try:
                async with asyncio.timeout(1.0):
                    await self._stopping.wait()
                return
            except TimeoutError:
                pass
            try:
                await self.link.open()
                return
            except LinkError:
                continue

    async def _serve(self, loop: asyncio.AbstractEventLoop) -> None:
        while not self._stopping.is_set():
            # What arrived first, as a board takes frames in its interrupts: a host's frame that waited
            # while this process got no CPU must feed the watchdog before the watchdog is looked at.
            self._take(self.link.receive_nowait())
            now = loop.time()
            self._advance(now)
            self.board.set_position(*self._position_at(now))
            self._tell(self.board.tick(now))
            for message in self.board.outgoing():
                await self.link.send(message, self.config.node_id)
            wake = min(self.board.next_deadline(), now + 0.05)
            if self._running is not None and not self._running.paused:
                run = self._running
                wake = min(
                    wake, run.resumed_at + (run.segment.duration_us - run.done_us) / 1e6 / self.config.execution_speed
                )
            self._take(await self.link.receive(max(0.0, wake - loop.time())))

    def _take(self, received: Received | None) -> None:
        """Hand the board this message and every other that has arrived, each at the time it arrived."""
        node = self.config.node_id
        while received is not None:
            if received.node_id == node or received.node_id == 31:
                # the executor runs in real time, frames or not: what it finished before this frame arrived is
                # done when the board answers it (a STATUS must not report a segment long over as in progress)
                self._advance(received.at)
                self._tell(self.board.receive(received.message, received.at))
            received = self.link.receive_nowait()

    def _tell(self, events: list[BoardEvent]) -> None:
        if self.on_state_change is None:
            return
        for event in events:
            if isinstance(event, StateChanged):
                self.on_state_change(event.old, event.new, event.reason)

    def _open_log(self) -> None:
        path = self.config.log_path
        if path is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        self._log_file = path.open("w", newline="", buffering=1)
        self._log_writer = csv.DictWriter(self._log_file, fieldnames=LOG_FIELDS)
        self._log_writer.writeheader()

    def status_line(self) -> str:
        b = self.board
        x, y = self.position_um
        return (
            f"node {self.config.node_id} {b.state.name:<7} boot {b.boot_id:#06x} queue {len(b.queue):>3}/"
            f"{b.config.queue_capacity} done {b.done_seq if self.executed else '-':>4} executed {self.executed:>7} "
            f"at ({x:.3f}, {y:.3f}) µm rx {self.link.stats.frames_received} tx {self.link.stats.frames_sent}"
        )
