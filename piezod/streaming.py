"""Streaming: a robot's segments to its board, reliably, fast enough that its queue never runs dry.

Built on firmware_protocol's HostSession (sequence numbers, ACK/NACK, selective repeat,
heartbeats) over any link. A ``Port`` is one link and the boards on it (several node ids
on one CAN bus, or one board on a serial line): it reads the link in one task and hands each
message to its robot. A ``Robot`` is one board: it connects (GET_INFO handshake, version and
sector checks), keeps the board's watchdog fed, and streams one job at a time with
``Robot.stream()``, lazily, from any iterator of segments.

ESTOP overtakes everything: ``Robot.estop()`` sends the frame at once, on its own task,
ahead of what the host has queued, and CAN's lowest identifier wins the bus.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

from firmware_protocol import (
    PROTOCOL_VERSION,
    BoardState,
    ClearFault,
    Estop,
    FaultCode,
    Hold,
    HostSession,
    Info,
    Limits,
    Message,
    Resume,
    Start,
    Stop,
    seq_diff,
)
from firmware_protocol.can_codec import BROADCAST_NODE
from firmware_protocol.session import (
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
    StreamAborted,
    VersionMismatch,
)
from piezod.errors import (
    BoardIncompatibleError,
    BoardLimitError,
    BoardUnavailableError,
    LinkError,
)
from piezod.links.base import Link
from piezod.segments import Calibration, SegmentSpec

log = logging.getLogger(__name__)

# Frames a robot sends before it lets the event loop run others: a full credit window of 128
# segments in one go kept the loop for tens of ms (GET p99 78 ms in bench/api_bench.py).
SEND_BURST = 16


class Outcome(enum.StrEnum):
    """How a stream ended; the job takes the same name as its state."""

    COMPLETED = "completed"
    CANCELLED = "cancelled"
    ESTOPPED = "estopped"
    FAILED = "failed"
    INTERRUPTED = "interrupted"


@dataclass(frozen=True)
class StreamConfig:
    connect_timeout_s: float = 3.0  # a job waits this long for an unconnected board
    command_timeout_s: float = 2.0  # STOP, HOLD, RESUME, CLEAR_FAULT must be confirmed within this
    reconnect_interval_s: float = 0.5  # how often a lost link is reopened
    progress_interval_s: float = 0.2  # how often a running stream reports progress
    start_after_s: float = 0.005  # START once this much excitation is queued (or the job is all sent)
    host: HostConfig = field(default_factory=HostConfig)


@dataclass(frozen=True)
class Progress:
    """Where a stream stands; ``trace_um`` holds the positions reached since the last report."""

    segments_sent: int
    segments_acked: int  # in the board's queue or done
    segments_done: int
    leg: int  # the leg of the last segment executed (0 before the first)
    position_um: tuple[float, float]
    trace_um: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class StreamResult:
    outcome: Outcome
    reason: str
    segments_sent: int
    segments_done: int
    leg: int
    position_um: tuple[float, float]  # dead reckoning from the executed segments
    board_position_um: tuple[float, float] | None  # as the board measured it, if it can


ProgressCallback = Callable[[Progress], None]


@dataclass
class _Job:
    specs: Iterator[SegmentSpec]
    calibration: Calibration
    on_progress: ProgressCallback | None
    done: asyncio.Future[StreamResult]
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
    trace: list[tuple[float, float]] = field(default_factory=list)
    next_progress: float = 0.0


class Port:
    """One link and the robots on it. Reads in one task; reopens the link when it is lost."""

    def __init__(self, link: Link, *, reconnect_interval_s: float = 0.5) -> None:
        self.link = link
        self.reconnect_interval_s = reconnect_interval_s
        self.robots: dict[int, Robot] = {}
        self._reader: asyncio.Task[None] | None = None
        self._closing = False
        self._urgent_tasks: set[asyncio.Task[bool]] = set()
        self.last_error: str = ""

    def attach(self, robot: Robot) -> None:
        if robot.node_id in self.robots:
            raise BoardIncompatibleError(
                f"robots {self.robots[robot.node_id].name!r} and {robot.name!r} share node {robot.node_id} "
                f"on {self.link.name}"
            )
        self.robots[robot.node_id] = robot

    async def start(self) -> None:
        """Open the link (trying again in the background if it fails) and start reading."""
        self._closing = False
        try:
            await self.link.open()
        except LinkError as err:
            self.last_error = str(err)
            log.warning("%s", err)
        self._reader = asyncio.get_running_loop().create_task(self._read(), name=f"port {self.link.name}")

    async def close(self) -> None:
        self._closing = True
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
            self._reader = None
        await self.link.close()

    async def send(self, message: Message, node_id: int) -> bool:
        """Send; False (and the robots told) when the link is down."""
        try:
            await self.link.send(message, node_id)
        except LinkError as err:
            self._link_down(str(err))
            return False
        return True

    def send_urgent(self, message: Message, node_id: int) -> None:
        """Send now if the link takes it at once (``Link.send_urgent``), or else as soon as the loop can."""
        if self.link.send_urgent(message, node_id):
            return
        task = asyncio.get_running_loop().create_task(self.send(message, node_id))
        self._urgent_tasks.add(task)
        task.add_done_callback(self._urgent_tasks.discard)

    async def _read(self) -> None:
        loop = asyncio.get_running_loop()
        while not self._closing:
            if not self.link.is_open:
                await asyncio.sleep(self.reconnect_interval_s)
                try:
                    await self.link.open()
                except LinkError as err:
                    self.last_error = str(err)
                    continue
                log.info("link %s is back", self.link.name)
                self.last_error = ""
                for robot in self.robots.values():
                    robot._link_up(loop.time())
                continue
            try:
                received = await self.link.receive()
            except LinkError as err:
                self._link_down(str(err))
                continue
            if received is None:
                continue
            target = self.robots.get(received.node_id)
            if target is not None:
                target._receive(received.message, loop.time())

    def _link_down(self, reason: str) -> None:
        if reason != self.last_error:
            log.warning("link %s: %s", self.link.name, reason)
        self.last_error = reason
        for robot in self.robots.values():
            robot._link_down(reason)

    def estop_all(self, reason: str = "ESTOP of every robot") -> None:
        """ESTOP to every board on this link at once: one broadcast frame, and each board's own."""
        self.send_urgent(Estop(0), BROADCAST_NODE)
        for robot in self.robots.values():
            robot.estop(reason)


class Robot:
    """One board: its session, its telemetry, and the job it is streaming."""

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
        self.problem = ""  # why the robot cannot take a job, if it cannot
        self.estopped = False  # ESTOP sent and not yet cleared
        self._job: _Job | None = None
        self._wakeup = asyncio.Event()
        self._connected = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._command_waiters: dict[int, asyncio.Future[str | None]] = {}
        self._incompatible = ""
        self._needs_stop = True  # make sure the board is stopped before the first job after (re)connecting
        self.on_change: Callable[[Robot], None] | None = None  # connected, board state or ESTOP changed
        self._last_seen: tuple[bool, BoardState | None, bool] = (False, None, False)
        port.attach(self)

    # --- lifecycle ----------------------------------------------------------------------------------

    def start(self) -> None:
        """Connect and keep the board's watchdog fed, in a task of its own."""
        loop = asyncio.get_running_loop()
        if self.port.link.is_open:
            self.session.connect(loop.time())
        self._task = loop.create_task(self._drive(), name=f"robot {self.name}")

    async def close(self) -> None:
        if self._job is not None:
            self._end(Outcome.INTERRUPTED, "the daemon is shutting down")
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

    async def wait_connected(self, timeout_s: float | None = None) -> None:
        """Wait for the handshake; raises BoardUnavailableError or BoardIncompatibleError."""
        timeout_s = self.config.connect_timeout_s if timeout_s is None else timeout_s
        if self._incompatible:
            raise BoardIncompatibleError(self._incompatible)
        try:
            async with asyncio.timeout(timeout_s):
                await self._connected.wait()
        except TimeoutError:
            detail = self.port.last_error or "it does not answer"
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
        await self._prepare_board()
        loop = asyncio.get_running_loop()
        if start_um is not None:
            self.position_um = start_um
        job = _Job(iter(specs), calibration, on_progress, loop.create_future(), next_progress=loop.time())
        self._job = job
        self._wakeup.set()
        return await job.done

    def estop(self, reason: str = "ESTOP") -> None:
        """Emergency stop, now: the frame leaves ahead of anything queued; the job ends ``estopped``."""
        loop = asyncio.get_running_loop()
        message = self.session.estop(loop.time())
        self.estopped = True  # latched here at once, before the board's STATUS confirms it
        self.port.send_urgent(message, self.node_id)  # before this step of the loop ends, if it can
        if self._job is not None:
            self._end(Outcome.ESTOPPED, reason)
        self._note_change()
        self._wakeup.set()

    async def hold(self) -> None:
        """Pause the running job where it is (the segment in progress keeps its remaining time)."""
        self._require_job("hold")
        await self._command(Hold)

    async def resume(self) -> None:
        self._require_job("resume")
        await self._command(Resume)

    async def stop(self, reason: str = "cancelled", outcome: Outcome = Outcome.CANCELLED) -> None:
        """End the running job gracefully: STOP clears the board's queue; the job ends ``outcome``."""
        job = self._require_job("stop")
        job.finishing, job.finish_reason = outcome, reason
        await self._command(Stop)
        if self._job is job:
            self._end(outcome, reason)

    async def clear_fault(self) -> None:
        """Release a latched ESTOP or FAULT (refused by the board while a fault's cause persists)."""
        await self.wait_connected()
        if self.session.estop_pending:  # a CLEAR_FAULT ahead of the ESTOP's last repeat would be undone by it
            await self._status_shows(lambda state: state is BoardState.ESTOP, "the ESTOP")
        await self._command(ClearFault)
        self.estopped = False
        self._note_change()
        # the board's ACK confirms the command ahead of the STATUS that shows it: wait for that too
        await self._status_shows(lambda state: state not in (BoardState.ESTOP, BoardState.FAULT), "the fault cleared")

    def telemetry(self) -> dict[str, object]:
        s, stats, link = self.session, self.session.stats, self.port.link.stats
        info = s.info
        return {
            "name": self.name,
            "node_id": self.node_id,
            "link": self.port.link.name,
            "connected": s.ready,
            "problem": self.problem or self._incompatible or (self.port.last_error if not s.ready else ""),
            "board_state": self.board_state.name.lower() if self.board_state is not None else None,
            "faults": int(s.status.faults) if s.status is not None else None,
            "queue_depth": s.status.queue_depth if s.status is not None else None,
            "boot_id": s.boot_id,
            "protocol": f"{info.protocol_major}.{info.protocol_minor}" if info else None,
            "firmware": f"{info.firmware_major}.{info.firmware_minor}.{info.firmware_patch}" if info else None,
            "acked_seq": s.acked_seq,
            "done_seq": s.done_seq,
            "position_um": list(self.position_um),
            "board_position_um": list(self.board_position_um) if self.board_position_um else None,
            "busy": self.busy,
            "estopped": self.estopped or self.board_state is BoardState.ESTOP,
            "link_stats": {
                "frames_sent": link.frames_sent,
                "frames_received": link.frames_received,
                "crc_errors": link.crc_errors,
                "decode_errors": link.decode_errors,
                "reconnects": link.reconnects,
                "segments_sent": stats.segments_sent,
                "retransmissions": stats.retransmissions,
                "timeouts": stats.timeouts,
                "nacks": stats.nacks,
                "rtt_ms": stats.rtt_s * 1e3 if stats.rtt_s is not None else None,
            },
        }

    # --- the driver task ----------------------------------------------------------------------------

    async def _drive(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            now = loop.time()
            self._handle(self.session.tick(now), now)
            if self.session.state is HostState.LOST and self.port.link.is_open:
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
                job.next_progress = loop.time() + self.config.progress_interval_s
                self._report(job)
            deadline = self.session.next_deadline()
            if job is not None and job.on_progress is not None:
                deadline = min(deadline, job.next_progress)
            timeout = max(deadline - loop.time(), 0.0)
            if timeout > 0 and not self._wakeup.is_set():
                # asyncio.timeout, not wait_for: 3.11's wait_for can swallow a cancellation
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(timeout):
                        await self._wakeup.wait()

    def _fill(self, now: float) -> None:
        """Hand the session as many of the job's segments as the board's credit allows."""
        job = self._job
        if job is None or job.finishing is not None or not self.session.ready:
            return
        session = self.session
        window = session.window()
        while window > 0 and not job.exhausted:
            spec = next(job.specs, None)
            if spec is None:
                job.exhausted = True
                break
            seq = session.send_segment(spec.sector, spec.amplitude_v, spec.frequency_hz, spec.duration_us, now)
            job.pending.append((seq, spec))
            if job.first_seq is None:
                job.first_seq = seq
            job.last_seq = seq
            job.sent += 1
            job.queued_us += spec.duration_us
            window -= 1
        enough = job.exhausted or window == 0 or job.queued_us >= self.config.start_after_s * 1e6
        if not job.started and job.sent and enough:
            session.command(Start, now)
            job.started = True
        if job.exhausted and not job.pending:
            self._finish(job, Outcome.COMPLETED, f"all {job.executed} segments executed", now)

    def _finish(self, job: _Job, outcome: Outcome, reason: str, now: float) -> None:
        """End a job by STOP (back to IDLE, queue empty), then report it."""
        if job.finishing is None:
            job.finishing, job.finish_reason = outcome, reason
            self.session.command(Stop, now)

    # --- what the port calls ----------------------------------------------------------------------------

    def _receive(self, message: Message, now: float) -> None:
        self._handle(self.session.receive(message, now), now)
        self._wakeup.set()

    def _link_down(self, reason: str) -> None:
        if self._job is not None:
            self._end(Outcome.INTERRUPTED, f"link lost: {reason}")
        self._connected.clear()
        self._needs_stop = True
        self._note_change()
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
            elif isinstance(event, PositionReceived):
                self.board_position_um = (event.position.x_um, event.position.y_um)
            elif isinstance(event, BoardReset):
                self._needs_stop = True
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
                self._needs_stop = True
                if self._job is not None:
                    self._end(Outcome.INTERRUPTED, f"link lost: {event.reason}")
            elif isinstance(event, StreamAborted):
                self._on_aborted(event.reason)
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

    def _on_connected(self, info: Info, limits: Limits) -> None:
        log.info(
            "robot %s: board at node %d, protocol %d.%d, firmware %d.%d.%d, %d sectors, queue %d",
            self.name, self.node_id, info.protocol_major, info.protocol_minor, info.firmware_major,
            info.firmware_minor, info.firmware_patch, info.sectors, limits.queue_capacity,
        )  # fmt: skip
        self._incompatible = ""
        self._connected.set()

    def _on_executed(self, done_seq: int) -> None:
        job = self._job
        if job is None:
            return
        cal = job.calibration
        x, y = self.position_um
        while job.pending and seq_diff(job.pending[0][0], done_seq) <= 0:
            _, spec = job.pending.popleft()
            distance_um = cal.speed(spec.sector) * spec.duration_us / 1e6
            angle = math.radians(cal.direction_deg(spec.sector))
            x += distance_um * math.cos(angle)
            y += distance_um * math.sin(angle)
            if job.on_progress is not None:
                job.trace.append((x, y))
            job.executed += 1
            job.leg = spec.leg
        self.position_um = (x, y)

    def _on_aborted(self, reason: str) -> None:
        job = self._job
        if job is None:
            return
        if job.finishing is not None and "STOP" in reason:
            return  # our own STOP, ending the job: its confirmation ends it
        if "ESTOP" in reason:
            self._end(Outcome.ESTOPPED, "the board reported ESTOP")
        elif "FAULT" in reason:
            self._end(Outcome.FAILED, reason)
        elif "STOP" in reason:
            self._end(Outcome.CANCELLED, "the board's queue was cleared by a STOP")
        else:
            self._end(Outcome.INTERRUPTED, reason)

    def _on_confirmed(self, command: type[Message]) -> None:
        job = self._job
        if command is Stop:
            self._needs_stop = False
            if job is not None and job.finishing is not None:
                self._end(job.finishing, job.finish_reason)

    def _on_command_failed(self, command: type[Message], reason: str) -> None:
        job = self._job
        if job is None or command not in (Start, Stop):
            return
        if job.finishing is Outcome.COMPLETED:  # every segment was executed: the STOP was a formality
            self._end(Outcome.COMPLETED, f"{job.finish_reason} (the closing STOP failed: {reason})")
        else:
            self._end(Outcome.FAILED, f"the board refused {command.__name__.upper()}: {reason}")

    def _end(self, outcome: Outcome, reason: str) -> None:
        job, self._job = self._job, None
        if job is None or job.done.done():
            return
        # what was sent and not executed is forgotten: it is never resent into another job
        job.pending.clear()
        self._report(job)
        job.done.set_result(
            StreamResult(outcome, reason, job.sent, job.executed, job.leg, self.position_um, self.board_position_um)
        )
        self._wakeup.set()

    def _acked(self, job: _Job) -> int:
        acked = self.session.acked_seq
        if job.first_seq is None or acked is None:
            return job.executed
        return min(max(seq_diff(acked, job.first_seq) + 1, job.executed), job.sent)

    def _report(self, job: _Job) -> None:
        if job.on_progress is None:
            job.trace.clear()
            return
        trace, job.trace = tuple(job.trace), []
        job.on_progress(Progress(job.sent, self._acked(job), job.executed, job.leg, self.position_um, trace))

    # --- helpers ------------------------------------------------------------------------------------------

    def _require_job(self, what: str) -> _Job:
        if self._job is None:
            raise BoardUnavailableError(f"robot {self.name} has no job to {what}")
        return self._job

    async def _command(self, kind: type[Message]) -> None:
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

    async def _status_shows(self, wanted: Callable[[BoardState], bool], what: str) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.command_timeout_s
        while (state := self.board_state) is None or not wanted(state):
            if loop.time() >= deadline:
                raise BoardUnavailableError(f"robot {self.name}: the board's STATUS never showed {what}")
            self.session.request_status(loop.time())
            self._wakeup.set()
            await asyncio.sleep(0.01)

    async def _prepare_board(self) -> None:
        """Before a job: a board left running is stopped; a watchdog fault from a host crash is cleared.

        ESTOP and every other fault stay latched until a person clears them.
        """
        status = self.session.status
        if status is None:
            raise BoardUnavailableError(f"robot {self.name}: no status from the board yet")
        if self.estopped or status.state is BoardState.ESTOP:
            raise BoardUnavailableError(f"robot {self.name} is estopped: clear the fault first")
        if status.state is BoardState.FAULT:
            if status.faults and int(status.faults) == 1 << (FaultCode.WATCHDOG - 1):
                log.info("robot %s: clearing the watchdog fault left by a silent host", self.name)
                await self._command(ClearFault)
                await self._status_shows(lambda state: state is not BoardState.FAULT, "the fault cleared")
            else:
                raise BoardUnavailableError(f"robot {self.name} is in FAULT ({status.faults!r}): clear the fault first")
        if self._needs_stop or status.state is not BoardState.IDLE or status.queue_depth:
            await self._command(Stop)
            self._needs_stop = False
