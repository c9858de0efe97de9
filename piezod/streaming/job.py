"""One job's stream: its segments on their way to the board, what was executed, and how it ended.

The robot (``streaming.robot``) owns the board's session; a ``JobStream`` is the bookkeeping of
the job it is streaming: it hands the session as many segments as the board's credit allows,
sends START once enough is queued, follows the board's executed count by dead reckoning
(``segments.dead_reckon``: an estimate from the calibration, not a measurement) and reports
progress. No I/O and no clocks of its own: the robot passes the session and the time in.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from firmware_protocol import HostSession, LocalProtocolError, Start, Stop, seq_diff
from piezod.control.closed_loop import ClosedLoop, Wait
from piezod.segments import Calibration, SegmentSpec, dead_reckon


class Outcome(enum.StrEnum):
    """How a stream ended; the job takes the same name as its state."""

    COMPLETED = "completed"
    CANCELLED = "cancelled"
    ESTOPPED = "estopped"
    FAILED = "failed"
    INTERRUPTED = "interrupted"


@dataclass(frozen=True)
class Progress:
    """Where a stream stands; ``trace_um`` holds the positions reached since the last report."""

    segments_sent: int
    segments_acked: int  # in the board's queue or done
    segments_done: int
    leg: int  # the leg of the last segment executed (0 before the first)
    position_um: tuple[float, float]  # dead reckoning: estimated
    trace_um: tuple[tuple[float, float], ...] = ()
    board_boot_id: int | None = None  # the board's boot, and the sequence number of the last segment it executed
    board_done_seq: int | None = None


@dataclass(frozen=True)
class StreamResult:
    outcome: Outcome
    reason: str
    segments_sent: int
    segments_done: int
    leg: int
    position_um: tuple[float, float]  # dead reckoning from the executed segments: estimated
    board_position_um: tuple[float, float] | None  # as the board measured it, if it can
    board_boot_id: int | None = None  # the board's boot, and the sequence number of the last segment it executed
    board_done_seq: int | None = None


ProgressCallback = Callable[[Progress], None]


@dataclass
class JobStream:
    """The job a robot is streaming."""

    specs: Iterator[SegmentSpec]
    calibration: Calibration
    on_progress: ProgressCallback | None
    done: asyncio.Future[StreamResult]
    position_um: tuple[float, float]
    pending: deque[tuple[int, SegmentSpec]] = field(default_factory=deque)  # sent, not yet executed
    sent: int = 0
    first_seq: int | None = None
    executed: int = 0
    leg: int = 0
    queued_us: int = 0  # excitation sent before START
    last_seq: int | None = None
    exhausted: bool = False
    started: bool = False
    finishing: Outcome | None = None  # STOP sent to end the job this way
    finish_reason: str = ""
    stop_refused: str | None = None  # the board's NACK of our STOP: its next STATUS tells why
    trace: list[tuple[float, float]] = field(default_factory=list)
    next_progress: float = 0.0
    boot_id: int | None = None  # the board's boot when the job started: its sequence numbers are that boot's
    done_seq: int | None = None  # the last of this job's segments the board executed
    steering: ClosedLoop | None = None  # closed loop: the segments come from it, and it may replace queued ones
    waiting: SegmentSpec | None = None  # a pair segment taken from the source, held until the pair frequency is set

    @property
    def all_executed(self) -> bool:
        return self.exhausted and not self.pending and self.waiting is None

    def fill(self, session: HostSession, now: float, start_after_s: float) -> None:
        """Hand the session as many segments as the board's credit allows; START once enough is queued.

        A pair segment waits until the board has the pair frequency it needs (PAIR_FREQUENCY, a state
        command sent once the pair segments before it are acknowledged): a job sets it once, before its first.
        """
        if self.finishing is not None or not session.ready:
            return
        window = session.window()
        steering = self.steering
        while window > 0 and not self.exhausted:
            if self.waiting is not None:
                spec: SegmentSpec | Wait | None = self.waiting
            else:
                spec = next(self.specs, None) if steering is None else steering.next_spec(time.time())
            if spec is None:
                self.exhausted = True
                break
            if isinstance(spec, Wait):
                break  # a closed loop with nothing to send now: the job goes on
            if spec.paired and session.pair_frequency_hz != spec.frequency_hz:
                self.waiting = spec
                if not session.pair_frequency_pending:
                    with contextlib.suppress(LocalProtocolError):  # pair segments still unacknowledged: later
                        session.set_pair_frequency(spec.frequency_hz, now)
                break
            self.waiting = None
            if spec.paired:
                seq = session.send_pair_segment(
                    spec.sector, spec.amplitude_v, spec.next_amplitude_v, spec.duration_us, now
                )
            else:
                seq = session.send_segment(spec.sector, spec.amplitude_v, spec.frequency_hz, spec.duration_us, now)
            if steering is not None:
                steering.sent(seq, spec, time.time())
            self.pending.append((seq, spec))
            if self.first_seq is None:
                self.first_seq = seq
            self.last_seq = seq
            self.sent += 1
            self.queued_us += spec.duration_us
            window -= 1
        enough = self.exhausted or window == 0 or self.queued_us >= start_after_s * 1e6
        if not self.started and self.sent and enough:
            session.command(Start, now)
            self.started = True
            if steering is not None:
                steering.started(time.time())

    def finish(self, session: HostSession, outcome: Outcome, reason: str, now: float) -> None:
        """End the job by STOP (back to IDLE, queue empty); the robot reports it once STOP is confirmed."""
        if self.finishing is None:
            self.finishing, self.finish_reason = outcome, reason
            session.command(Stop, now)

    def executed_up_to(self, done_seq: int) -> None:
        """The board has executed every segment up to ``done_seq``: move the estimate on."""
        position = self.position_um
        # a closed loop's estimate is the latest measurement moved on by what ran since: dead reckoning from
        # the start would add up every error the loop has been correcting
        estimate = self.steering.last_estimate_um if self.steering is not None else None
        while self.pending and seq_diff(self.pending[0][0], done_seq) <= 0:
            self.done_seq, spec = self.pending.popleft()
            if estimate is None:
                position = dead_reckon(position, spec, self.calibration)
                if self.on_progress is not None:
                    self.trace.append(position)
            self.executed += 1
            self.leg = spec.leg
        if estimate is not None:
            position = estimate
            if self.on_progress is not None:
                self.trace.append(position)
        self.position_um = position

    def board_status(self, done_seq: int, busy: bool) -> None:
        """Every STATUS of the board (its periodic ones too): a closed loop times the board's schedule by them."""
        if self.steering is not None:
            self.steering.executed(done_seq, time.time(), busy=busy)

    def truncated(self, kept_seq: int) -> None:
        """The board discarded the segments after ``kept_seq`` (a re-plan): they will never be executed."""
        self.pending = deque(entry for entry in self.pending if seq_diff(entry[0], kept_seq) <= 0)
        if self.steering is not None:
            self.steering.truncated(kept_seq, time.time())

    def acked(self, session: HostSession) -> int:
        acked = session.acked_seq
        if self.first_seq is None or acked is None:
            return self.executed
        return min(max(seq_diff(acked, self.first_seq) + 1, self.executed), self.sent)

    def report(self, session: HostSession) -> None:
        """Tell ``on_progress`` where the stream stands, with the positions reached since the last report."""
        if self.on_progress is None:
            self.trace.clear()
            return
        trace, self.trace = tuple(self.trace), []
        self.on_progress(
            Progress(
                self.sent, self.acked(session), self.executed, self.leg, self.position_um, trace,
                self.boot_id, self.done_seq,
            )
        )  # fmt: skip

    def result(self, outcome: Outcome, reason: str, board_position_um: tuple[float, float] | None) -> StreamResult:
        return StreamResult(
            outcome, reason, self.sent, self.executed, self.leg, self.position_um, board_position_um,
            self.boot_id, self.done_seq,
        )  # fmt: skip
