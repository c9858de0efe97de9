"""A robot: one driver board's session, its commands, and the job it is streaming.

Built on firmware_protocol's HostSession (sequence numbers, ACK/NACK, selective repeat,
heartbeats) over a ``Port``. A ``Robot`` connects (GET_INFO handshake, version and sector
checks), keeps the board's watchdog fed, and streams one job at a time with ``Robot.stream()``,
lazily, from any iterator of segments (the job's bookkeeping is ``streaming.job``).

ESTOP overtakes everything: ``Robot.estop()`` sends the frame at once, on its own task,
ahead of what the host has queued, and CAN's lowest identifier wins the bus.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from firmware_protocol import (
    PROTOCOL_VERSION,
    BoardState,
    ClearFault,
    FaultCode,
    Hold,
    HostSession,
    Info,
    Limits,
    Message,
    PairFrequency,
    Resume,
    Start,
    Status,
    Stop,
    Truncate,
)
from firmware_protocol.session import (
    AbortCause,
    BoardFaulted,
    BoardReset,
    CommandConfirmed,
    CommandFailed,
    Connected,
    Event,
    Executed,
    HostConfig,
    HostState,
    LinkLost,
    PositionReceived,
    Rejected,
    StatusReceived,
    StreamAborted,
    Truncated,
    VersionMismatch,
)
from piezod.control.closed_loop import ClosedLoop
from piezod.errors import BoardIncompatibleError, BoardLimitError, BoardUnavailableError
from piezod.segments import Calibration, SegmentSpec
from piezod.streaming.job import JobStream, Outcome, ProgressCallback, StreamResult
from piezod.streaming.port import Port
from piezod.streaming.readiness import prepare_board

log = logging.getLogger(__name__)

# Frames a robot sends before it lets the event loop run others: a full credit window of 128
# segments in one go kept the loop for tens of ms (GET p99 78 ms in bench/api_bench.py).
SEND_BURST = 16

#: how each cause of an aborted stream ends the job, and the reason given (None: the session's own words)
ABORT_OUTCOMES: dict[AbortCause, tuple[Outcome, str | None]] = {
    AbortCause.STOPPED: (Outcome.CANCELLED, "the board's queue was cleared by a STOP"),  # one we did not send
    AbortCause.ESTOP: (Outcome.ESTOPPED, "the board reported ESTOP"),
    AbortCause.FAULT: (Outcome.FAILED, None),
    AbortCause.REJECTED: (Outcome.FAILED, None),
    AbortCause.RESET: (Outcome.INTERRUPTED, None),
    AbortCause.LINK_LOST: (Outcome.INTERRUPTED, None),
    AbortCause.HOST: (Outcome.INTERRUPTED, None),
}
#: the shortest a robot's task waits for its next deadline
MIN_WAIT_S = 0.001


@dataclass(frozen=True)
class StreamConfig:
    connect_timeout_s: float = 3.0  # a job waits this long for an unconnected board
    command_timeout_s: float = 2.0  # STOP, HOLD, RESUME, CLEAR_FAULT must be confirmed within this
    progress_interval_s: float = 0.1  # how often a running stream reports progress (a page draws at this rate)
    start_after_s: float = 0.005  # START once this much excitation is queued (or the job is all sent)
    host: HostConfig = field(default_factory=HostConfig)


class Robot:
    """One board: its session, its state, and the job it is streaming."""

    def __init__(
        self, name: str, port: Port, node_id: int, calibration: Calibration, config: StreamConfig | None = None
    ) -> None:
        self.name = name
        self.port = port
        self.node_id = node_id
        self.calibration = calibration
        self.config = config or StreamConfig()
        self.session = HostSession(node_id, self.config.host)
        self.position_um: tuple[float, float] = (0.0, 0.0)
        self.board_position_um: tuple[float, float] | None = None
        self.estopped = False  # ESTOP sent and not yet cleared
        self.estop_reason = ""  # what the ESTOP was given as
        self._job: JobStream | None = None
        self._wakeup = asyncio.Event()
        self._connected = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._command_waiters: dict[int, asyncio.Future[str | None]] = {}
        self._incompatible = ""
        self._known_limits: Limits | None = None
        self._known_info: Info | None = None  # the board's INFO, kept while it is away
        self.needs_stop = True  # make sure the board is stopped before the first job after (re)connecting
        self.on_change: Callable[[Robot], None] | None = None  # connected, board state or ESTOP changed
        self.on_position: Callable[[float, float], None] | None = None  # the board measured the robot (µm)
        self._last_seen: tuple[bool, BoardState | None, bool] = (False, None, False)
        port.attach(self)

    @property
    def segments_executed(self) -> int | None:
        """How many of the streaming job's segments the board has executed; None without a job."""
        return self._job.executed if self._job is not None else None

    # --- lifecycle ----------------------------------------------------------------------------------

    def start(self) -> None:
        """Connect and keep the board's watchdog fed, in a task of its own."""
        loop = asyncio.get_running_loop()
        if self.port.is_up:
            self.session.connect(loop.time())
        self._task = loop.create_task(self._drive(), name=f"robot {self.name}")

    def abandon_job(self, reason: str) -> None:
        """End the job being streamed, if any, as ``interrupted``, without the board's word (it cannot be had)."""
        if self._job is not None:
            self._end(Outcome.INTERRUPTED, reason)

    async def close(self) -> None:
        self.abandon_job("the daemon is shutting down")
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    # --- what the daemon calls ------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self.session.ready

    @property
    def busy(self) -> bool:
        return self._job is not None

    @property
    def board_state(self) -> BoardState | None:
        return self.session.status.state if self.session.status is not None else None

    @property
    def is_estopped(self) -> bool:
        """ESTOP sent and not cleared, or the board says it is in ESTOP."""
        return self.estopped or self.board_state is BoardState.ESTOP

    @property
    def problem(self) -> str:
        """Why the robot cannot take a job, if that is known: an incompatible board, a link that is down."""
        return self._incompatible or (self.port.problem if not self.session.ready else "")

    async def wait_connected(self, timeout_s: float | None = None) -> None:
        """Wait for the handshake; raises BoardUnavailableError or BoardIncompatibleError."""
        timeout_s = self.config.connect_timeout_s if timeout_s is None else timeout_s
        if self._incompatible:
            raise BoardIncompatibleError(self._incompatible)
        try:
            async with asyncio.timeout(timeout_s):
                await self._connected.wait()
        except TimeoutError:
            detail = self.port.problem or "it does not answer"
            raise BoardUnavailableError(
                f"robot {self.name}: no board at node {self.node_id} on {self.port.link.name} ({detail})"
            ) from None
        if self._incompatible:
            raise BoardIncompatibleError(self._incompatible)

    def check_calibration(self, calibration: Calibration | None = None) -> None:
        """Every segment this calibration (default: the robot's) makes must be one the board accepts.

        All of a job's segments share the calibration's amplitude and frequency and use
        sectors 1..m, so checking those checks every segment without building them.
        """
        info, limits = self.session.info, self.session.limits
        if info is None or limits is None:
            raise BoardUnavailableError(f"robot {self.name}: not connected")
        c = calibration or self.calibration
        if info.sectors != c.sectors:
            raise BoardIncompatibleError(
                f"robot {self.name}: the board has {info.sectors} sectors, the calibration {c.sectors}"
            )
        if c.amplitude_v > limits.max_amplitude_v:
            raise BoardLimitError(
                f"robot {self.name}: amplitude {c.amplitude_v:g} V exceeds the board's {limits.max_amplitude_v:g} V"
            )
        if not limits.min_frequency_hz <= c.frequency_hz <= limits.max_frequency_hz:
            raise BoardLimitError(
                f"robot {self.name}: {c.frequency_hz} Hz is outside the board's "
                f"{limits.min_frequency_hz}-{limits.max_frequency_hz} Hz"
            )

    async def stream(
        self,
        specs: Iterable[SegmentSpec],
        *,
        calibration: Calibration | None = None,
        start_um: tuple[float, float] | None = None,
        on_progress: ProgressCallback | None = None,
        steering: ClosedLoop | None = None,
    ) -> StreamResult:
        """Stream a job's segments until the board has executed them all, or the job ends otherwise.

        Raises (before anything is sent): BoardUnavailableError (not connected, estopped,
        faulted, busy), BoardIncompatibleError, BoardLimitError.
        """
        if self._job is not None:
            raise BoardUnavailableError(f"robot {self.name} is already running a job")
        calibration = calibration or self.calibration
        await self.wait_connected()
        self.check_calibration(calibration)
        await prepare_board(self)
        loop = asyncio.get_running_loop()
        if start_um is not None:
            self.position_um = start_um
        job = JobStream(
            iter(specs), calibration, on_progress, loop.create_future(), self.position_um, next_progress=loop.time(),
            boot_id=self.session.boot_id, steering=steering,
        )  # fmt: skip
        self._job = job
        self._wakeup.set()
        return await job.done

    @property
    def supports_pairs(self) -> bool:
        """Whether the board takes two-sector segments (protocol 1.2), as it last said."""
        return self.pairs_unsupported is None

    @property
    def pairs_unsupported(self) -> str | None:
        """Why this robot cannot take pair drives now (its board's protocol), or None if it can.

        A board not heard from yet is taken to: its job starts only once it answers, and is planned then.
        """
        info = self.session.info or self._known_info
        if info is None or (info.protocol_major, info.protocol_minor) >= (PROTOCOL_VERSION[0], 2):
            return None
        return (
            f"robot {self.name}'s board speaks protocol {info.protocol_major}.{info.protocol_minor}, "
            "which has no two-sector segments (they came with 1.2)"
        )

    @property
    def supports_truncate(self) -> bool:
        """Whether the board can discard queued segments (protocol 1.1): else a closed loop keeps its queue short."""
        return self.session.supports_truncate

    def replace(self, from_seq: int | None) -> None:
        """A closed loop re-planned: discard the board's segments from ``from_seq`` on (if any were sent) and
        send the new ones as soon as the board has said which it kept."""
        if self._job is None:
            return
        if from_seq is not None:
            self.session.truncate(from_seq, asyncio.get_running_loop().time())
        self._wakeup.set()

    def nudge(self) -> None:
        """The job's source has something new (a closed loop decided): look at it now."""
        self._wakeup.set()

    def estop(self, reason: str = "ESTOP") -> None:
        """Emergency stop, now: the frame leaves ahead of anything queued; the job ends ``estopped``."""
        loop = asyncio.get_running_loop()
        message = self.session.estop(loop.time())
        self.estopped = True  # latched here at once, before the board's STATUS confirms it
        self.estop_reason = reason
        self.port.send_urgent(message, self.node_id)  # before this step of the loop ends, if it can
        if self._job is not None:
            self._end(Outcome.ESTOPPED, reason)
        self._note_change()
        self._wakeup.set()

    async def hold(self) -> None:
        """Pause the running job where it is (the segment in progress keeps its remaining time)."""
        self._require_job("hold")
        await self.command(Hold)

    async def resume(self) -> None:
        self._require_job("resume")
        await self.command(Resume)

    async def stop(self, reason: str = "cancelled", outcome: Outcome = Outcome.CANCELLED) -> None:
        """End the running job gracefully: STOP clears the board's queue; the job ends ``outcome``."""
        job = self._require_job("stop")
        job.finishing, job.finish_reason = outcome, reason
        await self.command(Stop)
        if self._job is job:
            self._end(outcome, reason)

    async def clear_fault(self) -> None:
        """Release a latched ESTOP or FAULT (refused by the board while a fault's cause persists)."""
        await self.wait_connected()
        if self.session.estop_pending:  # a CLEAR_FAULT ahead of the ESTOP's last repeat would be undone by it
            await self.status_shows(lambda state: state is BoardState.ESTOP, "the ESTOP")
        await self.command(ClearFault)
        self.estopped = False
        self._note_change()
        # the board's ACK confirms the command ahead of the STATUS that shows it: wait for that too
        await self.status_shows(lambda state: state not in (BoardState.ESTOP, BoardState.FAULT), "the fault cleared")

    # --- the driver task ----------------------------------------------------------------------------

    async def _drive(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            if not self.port.is_up:
                # nothing can be sent: wait for the port to bring the link back (it wakes us), not for a deadline
                self._wakeup.clear()
                await self._wakeup.wait()
                continue
            now = loop.time()
            self._handle(self.session.tick(now), now)
            if self.session.state is HostState.LOST:
                self.session.connect(now)  # keep asking; the board answers when it is back
            self._fill(now)
            self._wakeup.clear()
            for count, message in enumerate(self.session.outgoing(), start=1):
                if not await self.port.send(message, self.node_id):
                    break
                if count % SEND_BURST == 0:
                    await asyncio.sleep(0)  # the API, an ESTOP and the other robots get the loop between bursts
                    if self.estopped:
                        break  # the rest would only be refused by the latched board
            job = self._job
            if job is not None and job.on_progress is not None and loop.time() >= job.next_progress:
                # at a fixed rate (a page draws at it), not drifting later by each report's own lateness
                now, following = loop.time(), job.next_progress + self.config.progress_interval_s
                job.next_progress = following if following > now else now + self.config.progress_interval_s
                job.report(self.session)
            deadline = self.session.next_deadline()
            if job is not None and job.on_progress is not None:
                deadline = min(deadline, job.next_progress)
            if self._wakeup.is_set():
                await asyncio.sleep(0)  # more to do at once; others still get their turn
                continue
            # never less than MIN_WAIT_S: a deadline that is already due must not turn this into a busy loop
            with contextlib.suppress(TimeoutError):
                # asyncio.timeout, not wait_for: 3.11's wait_for can swallow a cancellation
                async with asyncio.timeout(max(deadline - loop.time(), MIN_WAIT_S)):
                    await self._wakeup.wait()

    def _fill(self, now: float) -> None:
        job = self._job
        if job is None:
            return
        job.fill(self.session, now, self.config.start_after_s)
        if job.all_executed:
            job.finish(self.session, Outcome.COMPLETED, f"all {job.executed} segments executed", now)

    # --- what the port calls ----------------------------------------------------------------------------

    def _receive(self, message: Message, now: float) -> None:
        self._handle(self.session.receive(message, now), now)
        self._wakeup.set()

    def _link_down(self, reason: str) -> None:
        now = asyncio.get_running_loop().time()
        self._handle(self.session.link_lost(reason, now), now)  # the job, if any, ends interrupted
        self._connected.clear()
        self.needs_stop = True
        self._wakeup.set()

    def _link_up(self, now: float) -> None:
        self.session.connect(now)
        self._wakeup.set()

    # --- events -----------------------------------------------------------------------------------------

    def _handle(self, events: list[Event], now: float) -> None:
        self._dispatch(events, now)
        self._note_change()

    def _note_change(self) -> None:
        seen = (self.session.ready, self.board_state, self.estopped)
        if seen != self._last_seen:
            self._last_seen = seen
            if self.on_change is not None:
                self.on_change(self)

    def _dispatch(self, events: list[Event], now: float) -> None:
        for event in events:
            if isinstance(event, Connected):
                self._on_connected(event.info, event.limits)
            elif isinstance(event, VersionMismatch):
                self._incompatible = (
                    f"robot {self.name}: the board speaks protocol {event.board[0]}.{event.board[1]}, "
                    f"piezod {PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}: update one of them"
                )
                self._connected.set()  # wake waiters: they raise the error
            elif isinstance(event, Executed):
                self._on_executed(event.done_seq)
            elif isinstance(event, Truncated):
                if self._job is not None:
                    self._job.truncated(event.kept_seq)
            elif isinstance(event, PositionReceived):
                self.board_position_um = (event.position.x_um, event.position.y_um)
                if self.on_position is not None:
                    self.on_position(event.position.x_um, event.position.y_um)
            elif isinstance(event, BoardReset):
                self.needs_stop = True
                self._connected.clear()
                if self._job is not None:
                    self._end(
                        Outcome.INTERRUPTED,
                        f"the board reset (boot id {event.old_boot_id:#06x} → {event.new_boot_id:#06x}); "
                        "nothing was resent into the new boot",
                    )
            elif isinstance(event, BoardFaulted):
                if self._job is not None:
                    code = event.fault.code
                    outcome = Outcome.INTERRUPTED if code is FaultCode.WATCHDOG else Outcome.FAILED
                    self._end(outcome, f"board fault {code.name} during segment {event.fault.seq}")
            elif isinstance(event, Rejected):
                if self._job is not None:
                    self._end(Outcome.FAILED, f"the board refused segment {event.nack.ref}: {event.nack.reason.name}")
            elif isinstance(event, LinkLost):
                self._connected.clear()
                self.needs_stop = True
                if self._job is not None:
                    self._end(Outcome.INTERRUPTED, f"link lost: {event.reason}")
            elif isinstance(event, StreamAborted):
                self._on_aborted(event)
            elif isinstance(event, StatusReceived):
                self._on_status(event.status)
            elif isinstance(event, CommandConfirmed):
                self._answered(event.counter, None)
                self._on_confirmed(event.command)
            elif isinstance(event, CommandFailed):
                self._answered(event.counter, event.reason)
                self._on_command_failed(event.command, event.reason)

    def _answered(self, counter: int, refused: str | None) -> None:
        waiter = self._command_waiters.get(counter)
        if waiter is not None and not waiter.done():
            waiter.set_result(refused)

    @property
    def known_limits(self) -> Limits | None:
        """The board's limits as it last told them (kept while it is away), None before it ever answered."""
        return self.session.limits or self._known_limits

    def _on_connected(self, info: Info, limits: Limits) -> None:
        self._known_limits = limits
        self._known_info = info
        log.info(
            "robot %s: board at node %d, protocol %d.%d, firmware %d.%d.%d, %d sectors, queue %d",
            self.name, self.node_id, info.protocol_major, info.protocol_minor, info.firmware_major,
            info.firmware_minor, info.firmware_patch, info.sectors, limits.queue_capacity,
        )  # fmt: skip
        self._incompatible = ""
        self._connected.set()

    def _on_executed(self, done_seq: int) -> None:
        job = self._job
        if job is not None:
            job.executed_up_to(done_seq)
            self.position_um = job.position_um

    def _on_aborted(self, event: StreamAborted) -> None:
        job = self._job
        if job is None:
            return
        if event.cause is AbortCause.STOPPED and job.finishing is not None:
            return  # our own STOP, ending the job: its confirmation ends it
        outcome, words = ABORT_OUTCOMES[event.cause]
        self._end(outcome, words or event.reason)

    def _on_status(self, status: Status) -> None:
        job = self._job
        if job is not None:
            job.board_status(status.done_seq, status.state is BoardState.RUNNING and status.queue_depth > 0)
        if job is None or job.stop_refused is None or status.state in (BoardState.ESTOP, BoardState.FAULT):
            return  # an ESTOP or FAULT is an abort with its own cause, which ends the job
        self._end(Outcome.FAILED, f"the board refused STOP ({job.stop_refused}) in state {status.state.name}")

    def _on_confirmed(self, command: type[Message]) -> None:
        job = self._job
        if command is PairFrequency:
            self._wakeup.set()  # the pair segment waiting for it goes now
        elif command is Stop:
            self.needs_stop = False
            if job is not None and job.finishing is not None:
                self._end(job.finishing, job.finish_reason)

    def _on_command_failed(self, command: type[Message], reason: str) -> None:
        job = self._job
        if job is None or command not in (Start, Stop, Truncate, PairFrequency):
            return
        if job.finishing is Outcome.COMPLETED:  # every segment was executed: the STOP was a formality
            self._end(Outcome.COMPLETED, f"{job.finish_reason} (the closing STOP failed: {reason})")
        elif command is Stop:
            # Refused for the board's state: an ESTOP or a fault got there first, and the board's NACK
            # (more urgent than its STATUS) may arrive before the STATUS that says which. Ask, and let
            # that STATUS decide (see _on_status).
            job.stop_refused = reason
            self.session.request_status(asyncio.get_running_loop().time())
            self._wakeup.set()
        else:
            self._end(Outcome.FAILED, f"the board refused {command.__name__.upper()}: {reason}")

    def _end(self, outcome: Outcome, reason: str) -> None:
        job, self._job = self._job, None
        if job is None or job.done.done():
            return
        # what was sent and not executed is forgotten: it is never resent into another job
        job.pending.clear()
        job.report(self.session)
        job.done.set_result(job.result(outcome, reason, self.board_position_um))
        self._wakeup.set()

    # --- helpers ------------------------------------------------------------------------------------------

    def _require_job(self, what: str) -> JobStream:
        if self._job is None:
            raise BoardUnavailableError(f"robot {self.name} has no job to {what}")
        return self._job

    async def command(self, kind: type[Message]) -> None:
        """Send a state command and wait for the board's confirmation."""
        if not self.session.ready:
            raise BoardUnavailableError(f"robot {self.name}: not connected")
        loop = asyncio.get_running_loop()
        counter = self.session.command(kind, loop.time())
        waiter: asyncio.Future[str | None] = loop.create_future()
        self._command_waiters[counter] = waiter
        self._wakeup.set()
        try:
            async with asyncio.timeout(self.config.command_timeout_s):
                refused = await waiter
        except TimeoutError:
            name = kind.__name__.upper()
            raise BoardUnavailableError(f"robot {self.name}: the board did not confirm {name}") from None
        finally:
            self._command_waiters.pop(counter, None)
        if refused is not None:
            raise BoardUnavailableError(f"robot {self.name}: the board refused {kind.__name__.upper()}: {refused}")

    async def status_shows(self, wanted: Callable[[BoardState], bool], what: str) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.command_timeout_s
        while (state := self.board_state) is None or not wanted(state):
            if loop.time() >= deadline:
                raise BoardUnavailableError(f"robot {self.name}: the board's STATUS never showed {what}")
            self.session.request_status(loop.time())
            self._wakeup.set()
            await asyncio.sleep(0.01)
