"""The protocol's two ends as state machines: sequence numbers, acknowledgements,
credit, retransmission, heartbeats and the watchdog. Everything that affects the
session's state lives here.

Sans-I/O: nothing here reads a clock, a socket or a thread. The caller passes each
received message and the current time ``now`` (seconds, any monotonic origin) in,
calls ``tick(now)`` by ``next_deadline()``, and sends what ``outgoing()`` returns
(ESTOP first, then by urgency). Both methods return events for the application.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from firmware_protocol.errors import LocalProtocolError
from firmware_protocol.messages import (
    COUNTER_MODULO,
    PROTOCOL_VERSION,
    SEQ_MODULO,
    STATE_COMMANDS,
    Ack,
    AnySegment,
    BoardState,
    ClearFault,
    Direction,
    Estop,
    Fault,
    FaultCode,
    Faults,
    GetInfo,
    GetStatus,
    Heartbeat,
    Hold,
    Info,
    Limits,
    Message,
    Nack,
    NackReason,
    PairFrequency,
    PairSegment,
    Position,
    Resume,
    Segment,
    Start,
    Status,
    Stop,
    Truncate,
    counter_diff,
    seq_add,
    seq_diff,
)

# --- events ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Event:
    """Something the application should know about."""


@dataclass(frozen=True)
class Connected(Event):
    info: Info
    limits: Limits


@dataclass(frozen=True)
class VersionMismatch(Event):
    board: tuple[int, int]
    host: tuple[int, int]


@dataclass(frozen=True)
class StatusReceived(Event):
    status: Status


@dataclass(frozen=True)
class PositionReceived(Event):
    position: Position


@dataclass(frozen=True)
class Acknowledged(Event):
    """Segments up to ``seq`` reached the board's queue; ``count`` of them newly."""

    seq: int
    count: int


@dataclass(frozen=True)
class Executed(Event):
    """The board has executed every segment up to ``done_seq``."""

    done_seq: int


@dataclass(frozen=True)
class Rejected(Event):
    """The board refused a segment or a command."""

    nack: Nack


@dataclass(frozen=True)
class CommandConfirmed(Event):
    command: type[Message]
    counter: int


@dataclass(frozen=True)
class CommandFailed(Event):
    command: type[Message]
    counter: int
    reason: str


@dataclass(frozen=True)
class Truncated(Event):
    """The board confirmed a TRUNCATE: every segment up to ``kept_seq`` stays and will be executed.

    Nothing sent from ``kept_seq + 1`` on will be; the next segment sent is numbered ``kept_seq + 1``.
    ``kept_seq`` is ``from_seq - 1``, or later when the board had already begun a segment from there.
    """

    from_seq: int
    kept_seq: int
    counter: int


@dataclass(frozen=True)
class BoardFaulted(Event):
    fault: Fault


@dataclass(frozen=True)
class BoardReset(Event):
    """The board's boot id changed: it restarted, and everything in flight was lost with it."""

    old_boot_id: int
    new_boot_id: int


class AbortCause(enum.Enum):
    """Why a stream was aborted: what an application chooses a job's outcome from (``reason`` is for people)."""

    STOPPED = "stopped"  # a STOP the board confirmed cleared its queue
    ESTOP = "estop"  # the board is in ESTOP (an ESTOP from any source)
    FAULT = "fault"  # the board faulted (a FAULT message, or its STATUS shows FAULT)
    REJECTED = "rejected"  # the board refused a segment
    RESET = "reset"  # the board restarted: what was in flight is gone
    LINK_LOST = "link lost"  # the board went silent, or the transport went away
    HOST = "host"  # the application aborted it (``abort_stream``)


@dataclass(frozen=True)
class StreamAborted(Event):
    """Segments handed to the session will not all be executed; ``next_seq`` is where sending resumes."""

    reason: str
    next_seq: int
    cause: AbortCause = AbortCause.HOST


@dataclass(frozen=True)
class LinkLost(Event):
    reason: str


# board-side events


@dataclass(frozen=True)
class StateChanged(Event):
    old: BoardState
    new: BoardState
    reason: str


@dataclass(frozen=True)
class QueueCleared(Event):
    discarded: int


@dataclass(frozen=True)
class QueueTruncated(Event):
    """A TRUNCATE discarded ``discarded`` segments (queued or kept ahead of a gap) from ``cut`` on."""

    cut: int
    discarded: int


@dataclass(frozen=True)
class HostSeen(Event):
    """The first valid frame from a host after silence."""


# --- an outbox that puts urgent frames first ------------------------------------------------------


class _Outbox:
    def __init__(self) -> None:
        self._messages: list[Message] = []

    def put(self, message: Message) -> None:
        self._messages.append(message)

    def take(self) -> list[Message]:
        # lower type = more urgent, as on the CAN bus; a stable sort keeps segments in order
        messages, self._messages = self._messages, []
        messages.sort(key=lambda m: m.TYPE)
        return messages

    def __len__(self) -> int:
        return len(self._messages)


# --- the host side --------------------------------------------------------------------------------


class HostState(enum.Enum):
    CONNECTING = "connecting"  # waiting for INFO, LIMITS, STATUS and ACK
    READY = "ready"
    INCOMPATIBLE = "incompatible"  # the board speaks another protocol major version
    LOST = "lost"  # the board went silent or stopped acknowledging


@dataclass(frozen=True)
class HostConfig:
    heartbeat_interval_s: float = 0.1  # also at most a quarter of the board's watchdog time
    request_retry_s: float = 0.05  # repeat GET_INFO/GET_STATUS/commands/ESTOP until answered
    command_attempts: int = 20
    board_silence_s: float = 1.0  # no frame from the board for this long: the link is lost
    rto_initial_s: float = 0.05
    rto_min_s: float = 0.01
    rto_max_s: float = 1.0
    max_timeouts: int = 8  # consecutive retransmission timeouts before the link counts as lost


@dataclass
class HostStats:
    frames_sent: int = 0
    frames_received: int = 0
    segments_sent: int = 0
    retransmissions: int = 0
    timeouts: int = 0
    nacks: int = 0
    rtt_s: float | None = None  # smoothed round-trip time of segments to their ACK


@dataclass
class _InFlight:
    segment: AnySegment  # a pair segment is a segment: numbered, acknowledged and resent alike
    sent_at: float
    retransmitted: bool = False


@dataclass
class _PendingCommand:
    message: Message
    counter: int
    attempts: int = 0
    sent_at: float = -math.inf


@dataclass(frozen=True)
class _Truncation:
    from_seq: int
    counter: int


class HostSession:
    """The host's end of the protocol with one board (one node id)."""

    def __init__(self, node_id: int, config: HostConfig | None = None) -> None:
        self.node_id = node_id
        self.config = config or HostConfig()
        self.state = HostState.CONNECTING
        self.info: Info | None = None
        self.limits: Limits | None = None
        self.status: Status | None = None
        self.position: Position | None = None
        self.stats = HostStats()
        self._out = _Outbox()
        self._boot_id: int | None = None
        self._acked_seq: int | None = None  # cumulative ACK: all up to here are queued on the board
        self._credit = 0
        self._next_seq = 0
        self._in_flight: deque[_InFlight] = deque()
        self._rto_timer: float | None = None  # when the retransmission timer last (re)started
        self._commands: deque[_PendingCommand] = deque()
        self._command_counter: int | None = None
        self._truncation: _Truncation | None = None  # queued or sent, not yet confirmed or refused
        # the counter of a TRUNCATE sent whose effect no ACK has shown yet: until one does, an ACK
        # cannot tell where the board's sequence stands, as the TRUNCATE may take it back
        self._truncate_sent: int | None = None
        self._pair_frequency_hz: int | None = None  # the last PAIR_FREQUENCY the board confirmed
        self._estop_until_confirmed = False
        self._estop_sent_at = -math.inf
        self._estop_counter = 0
        self._request_counter = 0
        self._heartbeat_counter = 0
        self._info_requested_at = -math.inf
        self._status_requested_at = -math.inf
        self._last_sent = -math.inf
        self._last_heard: float | None = None
        self._rto = self.config.rto_initial_s
        self._rttvar: float | None = None
        self._timeouts = 0
        self._done_seq: int | None = None
        self._last_credit_at = -math.inf  # when an ACK last told the credit

    # --- what the application calls -------------------------------------------------------------

    def connect(self, now: float) -> None:
        """Start (or restart) the handshake: GET_INFO, then GET_STATUS."""
        self.state = HostState.CONNECTING
        self.info = self.limits = self.status = None
        self._acked_seq = None
        self._truncate_sent = None
        self._last_heard = now
        self._request_info(now)
        self._request_status(now)

    @property
    def ready(self) -> bool:
        return self.state is HostState.READY

    @property
    def next_seq(self) -> int:
        return self._next_seq

    @property
    def in_flight(self) -> int:
        return len(self._in_flight)

    @property
    def boot_id(self) -> int | None:
        return self._boot_id

    @property
    def acked_seq(self) -> int | None:
        return self._acked_seq

    @property
    def done_seq(self) -> int | None:
        return self._done_seq

    @property
    def estop_pending(self) -> bool:
        """An ESTOP is being repeated until STATUS shows it: clear the fault only after that."""
        return self._estop_until_confirmed

    def window(self) -> int:
        """How many more segments may be sent now without overrunning the board's queue.

        Zero until the board's sequence is known (after connecting or an abort), while an
        ESTOP is being confirmed, while a truncation waits for the board's new sequence, and
        while the board is in ESTOP or FAULT.
        """
        if (
            not self.ready
            or self._acked_seq is None
            or self._truncation is not None
            or self._estop_until_confirmed
            or self.status is None
            or self.status.state in (BoardState.ESTOP, BoardState.FAULT)
        ):
            return 0
        return max(self._credit - len(self._in_flight), 0)

    def send_segment(self, sector: int, amplitude_v: float, frequency_hz: int, duration_us: int, now: float) -> int:
        """Number and queue one segment; returns its sequence number.

        Raises:
            LocalProtocolError: the window is closed (see ``window()``).
            FieldError: a value outside the protocol's ranges.
        """
        if self.window() <= 0:
            raise LocalProtocolError("no credit: wait until window() > 0")
        return self._send_new(Segment(self._next_seq, sector, amplitude_v, frequency_hz, duration_us), now)

    @property
    def supports_pairs(self) -> bool:
        """The board speaks protocol 1.2 or later of our major version: it takes pair segments.

        A 1.0 or 1.1 board drops PAIR_SEGMENT and PAIR_FREQUENCY unseen.
        """
        return (
            self.ready
            and self.info is not None
            and self.info.protocol_major == PROTOCOL_VERSION[0]
            and self.info.protocol_minor >= PairSegment.SINCE[1]
        )

    @property
    def pair_frequency_hz(self) -> int | None:
        """The pair frequency the board confirmed last; None before one is, and after the board reset."""
        return self._pair_frequency_hz

    @property
    def pair_frequency_pending(self) -> bool:
        """A PAIR_FREQUENCY is queued or sent and not yet confirmed or refused: no pair segment may be sent."""
        return any(isinstance(c.message, PairFrequency) for c in self._commands)

    def set_pair_frequency(self, frequency_hz: int, now: float) -> int:
        """Set the frequency of the pair segments sent from now on; returns the command counter.

        A state command (PROTOCOL.md sections 1.3 and 3.4): CommandConfirmed(PairFrequency, counter)
        tells that the board has it, and ``pair_frequency_hz`` is then ``frequency_hz``; CommandFailed
        that it refused it (BAD_VALUE: outside its LIMITS) or never answered (``pair_frequency_hz`` is
        then None: the board may have it or not). Until one of the two, ``send_pair_segment`` refuses.

        Raises:
            LocalProtocolError: not connected, a board older than 1.2, or a pair segment not yet
                acknowledged (it may still be received, and take the new frequency instead of its own).
            FieldError: ``frequency_hz`` outside 1 to 131071 Hz.
        """
        if not self.supports_pairs:
            raise LocalProtocolError(
                "the board does not take pair segments: not connected, or its protocol is before 1.2"
            )
        if self._command_counter is None:
            raise LocalProtocolError("not connected: the board's command counter is not known yet")
        if any(isinstance(entry.segment, PairSegment) for entry in self._in_flight):
            raise LocalProtocolError("a pair segment is not acknowledged yet: change the pair frequency after it is")
        counter = (self._command_counter + 1) % COUNTER_MODULO
        message = PairFrequency(counter, frequency_hz)
        self._command_counter = counter
        self._commands.append(_PendingCommand(message, counter))
        self._pump_commands(now)
        return counter

    def send_pair_segment(
        self, sector: int, amplitude_v: float, next_amplitude_v: float, duration_us: int, now: float
    ) -> int:
        """Number and queue one pair segment (sectors ``sector`` and the next one, at the pair frequency).

        It shares the sequence numbers, the window, acknowledgement, retransmission and TRUNCATE with
        ``send_segment``'s segments, and runs at the pair frequency confirmed last. Returns its sequence number.

        Raises:
            LocalProtocolError: a board older than 1.2, no pair frequency confirmed, a PAIR_FREQUENCY
                pending, or the window closed (see ``window()``).
            FieldError: a value outside the protocol's ranges.
        """
        if not self.supports_pairs:
            raise LocalProtocolError(
                "the board does not take pair segments: not connected, or its protocol is before 1.2"
            )
        if self.pair_frequency_pending:
            raise LocalProtocolError("a PAIR_FREQUENCY is pending: wait until it is confirmed")
        if self._pair_frequency_hz is None:
            raise LocalProtocolError("no pair frequency: set_pair_frequency() first")
        if self.window() <= 0:
            raise LocalProtocolError("no credit: wait until window() > 0")
        return self._send_new(PairSegment(self._next_seq, sector, amplitude_v, next_amplitude_v, duration_us), now)

    def _send_new(self, segment: AnySegment, now: float) -> int:
        self._next_seq = seq_add(self._next_seq, 1)
        if not self._in_flight:
            self._rto_timer = now
        self._in_flight.append(_InFlight(segment, now))
        self._send(segment, now)
        self.stats.segments_sent += 1
        return segment.seq

    def command(self, kind: type[Message], now: float) -> int:
        """Queue a state command (START, HOLD, RESUME, STOP, CLEAR_FAULT); returns its counter.

        Commands go out one at a time, each repeated until the board's ACK confirms it
        (CommandConfirmed) or a NACK refuses it (CommandFailed).
        """
        if kind not in STATE_COMMANDS:
            raise LocalProtocolError(f"{kind.__name__} is not a state command")
        if kind is Truncate:
            raise LocalProtocolError("TRUNCATE names a segment: use truncate(from_seq, now)")
        if kind is PairFrequency:
            raise LocalProtocolError("PAIR_FREQUENCY carries a frequency: use set_pair_frequency(frequency_hz, now)")
        if self._command_counter is None:
            raise LocalProtocolError("not connected: the board's command counter is not known yet")
        self._command_counter = (self._command_counter + 1) % COUNTER_MODULO
        pending = _PendingCommand(kind(self._command_counter), self._command_counter)  # type: ignore[call-arg]
        self._commands.append(pending)
        self._pump_commands(now)
        return pending.counter

    @property
    def truncating(self) -> bool:
        """A TRUNCATE is queued or sent and not yet confirmed: no segment may be sent until it is."""
        return self._truncation is not None

    @property
    def supports_truncate(self) -> bool:
        """The board speaks protocol 1.1 or later of our major version: a 1.0 board drops TRUNCATE unseen."""
        return (
            self.ready
            and self.info is not None
            and self.info.protocol_major == PROTOCOL_VERSION[0]
            and self.info.protocol_minor >= Truncate.SINCE[1]
        )

    def truncate(self, from_seq: int, now: float) -> int:
        """Replace queued segments: the board discards those from ``from_seq`` on that have not begun.

        The segments in flight from ``from_seq`` on are forgotten at once and never sent again, and
        ``window()`` stays 0 until the board's ACK confirms the TRUNCATE (sent as a state command,
        after any pending one): then Truncated tells the last segment kept, and numbering resumes
        after it. Returns the TRUNCATE's command counter.

        Raises:
            LocalProtocolError: not connected, a board older than 1.1, the board's sequence not known
                yet, a truncation already pending, or ``from_seq`` after ``next_seq``.
            FieldError: ``from_seq`` is not a sequence number.
        """
        if not self.supports_truncate:
            raise LocalProtocolError("the board does not take TRUNCATE: not connected, or its protocol is before 1.1")
        if self._acked_seq is None or self._command_counter is None:
            raise LocalProtocolError("the board's sequence is not known yet")
        if self._truncation is not None:
            raise LocalProtocolError("a truncation is pending: wait for Truncated")
        counter = (self._command_counter + 1) % COUNTER_MODULO
        message = Truncate(counter, from_seq)
        if seq_diff(from_seq, self._next_seq) > 0:
            raise LocalProtocolError(f"segment {from_seq} was never sent: the next one is {self._next_seq}")
        self._command_counter = counter
        # Never resent: a copy sent before the TRUNCATE arrives before it (frames keep their order)
        # and is discarded by it, and none is sent after it.
        while self._in_flight and seq_diff(self._in_flight[-1].segment.seq, from_seq) >= 0:
            self._in_flight.pop()
        if not self._in_flight:
            self._rto_timer = None
        if seq_diff(from_seq, self._next_seq) < 0:
            self._next_seq = from_seq  # unless the board has begun one from there: Truncated tells
        self._truncation = _Truncation(from_seq, counter)
        self._commands.append(_PendingCommand(message, counter))
        self._pump_commands(now)
        return counter

    def estop(self, now: float) -> Estop:
        """Emergency stop: queued ahead of everything, repeated until STATUS shows ESTOP.

        Returns the frame, which the caller may also send at once by its fastest path.
        """
        self._estop_counter = (self._estop_counter + 1) % COUNTER_MODULO
        message = Estop(self._estop_counter)
        self._estop_until_confirmed = True
        self._estop_sent_at = now
        self._drop_commands()
        self._truncation = None  # the stream ends in ESTOP: no new sequence to wait for
        self._send(message, now)
        return message

    def request_status(self, now: float) -> None:
        self._request_status(now)

    def abort_stream(self, reason: str, now: float) -> list[Event]:
        """Forget the segments in flight (the board has cleared or will clear its queue)."""
        return self._abort(reason, now, AbortCause.HOST)

    def link_lost(self, reason: str, now: float) -> list[Event]:
        """The transport is gone (an unplugged adapter): the board is unreachable until ``connect()`` again.

        Nothing is sent and no timer runs while the session is lost; an ESTOP not yet confirmed
        is repeated once it is connected again.
        """
        if self.state is HostState.LOST:
            return []
        return self._lose(reason, now)

    # --- what the transport calls ------------------------------------------------------------------

    def outgoing(self) -> list[Message]:
        return self._out.take()

    def receive(self, message: Message, now: float) -> list[Event]:
        """Take one message from the board; messages for boards (an echo, another host) are ignored."""
        if message.DIRECTION is not Direction.BOARD_TO_HOST:
            return []
        self.stats.frames_received += 1
        self._last_heard = now
        events: list[Event] = []
        handler = getattr(self, f"_on_{type(message).__name__.lower()}", None)
        if handler is not None:
            handler(message, now, events)
        self._check_ready(events)
        self._pump_commands(now)
        return events

    def tick(self, now: float) -> list[Event]:
        """Timers: retransmissions, repeats, heartbeats, the board's silence."""
        events: list[Event] = []
        if self.state is HostState.LOST:
            return events
        if self._last_heard is not None and now - self._last_heard > self.config.board_silence_s:
            return self._lose(f"no frame from board {self.node_id} for {now - self._last_heard:.3f} s", now)
        if self._estop_until_confirmed and now - self._estop_sent_at >= self.config.request_retry_s:
            self._estop_sent_at = now
            self._send(Estop(self._estop_counter), now)
        if self.state is HostState.CONNECTING:
            if self.info is None or self.limits is None:
                if now - self._info_requested_at >= self.config.request_retry_s:
                    self._request_info(now)
            elif (self.status is None or self._acked_seq is None) and (
                now - self._status_requested_at >= self.config.request_retry_s
            ):
                self._request_status(now)
        lost = self._retransmit_if_due(now)
        if lost:
            return events + lost
        if self._probe_due(now):
            self._request_status(now)  # its answer carries an ACK with the credit that was lost
        self._pump_commands(now)
        events += self._expire_commands(now)
        if now - self._last_sent >= self._heartbeat_interval():
            self._heartbeat_counter = (self._heartbeat_counter + 1) % COUNTER_MODULO
            self._send(Heartbeat(self._heartbeat_counter), now)
        return events

    def next_deadline(self) -> float:
        """When ``tick`` has something to do next, at the latest (never, while the session is lost)."""
        if self.state is HostState.LOST:
            return math.inf  # tick does nothing until connect(): a deadline in the past would be a busy loop
        deadlines = [self._last_sent + self._heartbeat_interval()]
        if self._last_heard is not None:
            deadlines.append(self._last_heard + self.config.board_silence_s)
        if self._in_flight and self._rto_timer is not None:
            deadlines.append(self._rto_timer + self._rto)
        if self._commands:
            deadlines.append(self._commands[0].sent_at + self.config.request_retry_s)
        if self._estop_until_confirmed:
            deadlines.append(self._estop_sent_at + self.config.request_retry_s)
        if self.state is HostState.CONNECTING:
            deadlines.append(min(self._info_requested_at, self._status_requested_at) + self.config.request_retry_s)
        if self._window_closed_empty():
            deadlines.append(max(self._last_credit_at, self._status_requested_at) + self._rto)
        return min(deadlines)

    # --- receiving ----------------------------------------------------------------------------------

    def _on_info(self, info: Info, now: float, events: list[Event]) -> None:
        self._note_boot(info.boot_id, now, events)
        self.info = info
        if info.protocol_major != PROTOCOL_VERSION[0] and self.state is not HostState.INCOMPATIBLE:
            self.state = HostState.INCOMPATIBLE
            events.append(VersionMismatch((info.protocol_major, info.protocol_minor), PROTOCOL_VERSION))

    def _on_limits(self, limits: Limits, now: float, events: list[Event]) -> None:
        self.limits = limits

    def _on_status(self, status: Status, now: float, events: list[Event]) -> None:
        self._note_boot(status.boot_id, now, events)
        previous, self.status = self.status, status
        events.append(StatusReceived(status))
        if self._estop_until_confirmed and status.state is BoardState.ESTOP:
            self._estop_until_confirmed = False
        if self._done_seq != status.done_seq:
            self._done_seq = status.done_seq
            events.append(Executed(status.done_seq))
        stopped = (BoardState.ESTOP, BoardState.FAULT)
        if status.state in stopped and (previous is None or previous.state not in stopped or self._in_flight):
            cause = AbortCause.ESTOP if status.state is BoardState.ESTOP else AbortCause.FAULT
            events += self._abort(f"the board is in {status.state.name}", now, cause)

    def _on_position(self, position: Position, now: float, events: list[Event]) -> None:
        self.position = position
        events.append(PositionReceived(position))

    def _on_fault(self, fault: Fault, now: float, events: list[Event]) -> None:
        self._note_boot(fault.boot_id, now, events)
        events.append(BoardFaulted(fault))
        events += self._abort(f"board fault {fault.code.name}", now, AbortCause.FAULT)

    def _on_ack(self, ack: Ack, now: float, events: list[Event]) -> None:
        if not self._boot_matches(ack.boot_lo, now):
            return
        if self._command_counter is None:
            self._command_counter = ack.command
        predates_truncate = self._truncate_sent is not None and counter_diff(ack.command, self._truncate_sent) < 0
        if not predates_truncate:
            self._truncate_sent = None
        truncation: _Truncation | None = None
        if self._commands and ack.command == self._commands[0].counter:
            done = self._commands.popleft()
            events.append(CommandConfirmed(type(done.message), done.counter))
            if isinstance(done.message, Stop):
                events += self._abort("STOP cleared the board's queue", now, AbortCause.STOPPED)
            elif isinstance(done.message, PairFrequency):
                self._pair_frequency_hz = done.message.frequency_hz
            elif self._truncation is not None and self._truncation.counter == done.counter:
                truncation, self._truncation = self._truncation, None
        if self._acked_seq is None:
            if predates_truncate:
                return  # the TRUNCATE may still take the board's sequence back
            # the first ACK after connecting or an abort tells where the board's sequence stands
            self._acked_seq = ack.seq
            self._next_seq = seq_add(ack.seq, 1)
            self._credit = ack.credit
            self._last_credit_at = now
            return
        if truncation is not None:
            self._end_truncation(ack, truncation, now, events)
            return
        if seq_diff(ack.seq, self._acked_seq) < 0:
            return  # an older ACK, overtaken by a newer one
        newly = self._acknowledge(ack.seq, now)
        acked = ack.seq
        if self._truncation is not None:
            # sent before the TRUNCATE took effect: what it counts from from_seq on may be discarded
            ceiling = seq_add(self._truncation.from_seq, -1)
            if seq_diff(ceiling, self._acked_seq) < 0:
                ceiling = self._acked_seq
            if seq_diff(acked, ceiling) > 0:
                acked = ceiling
        self._acked_seq = acked
        self._credit = ack.credit
        self._last_credit_at = now
        if self._truncation is None and seq_diff(ack.seq, seq_add(self._next_seq, -1)) > 0:
            self._next_seq = seq_add(ack.seq, 1)  # the board holds more than we remember sending
        self._note_progress(ack.seq, newly, now, events)

    def _end_truncation(self, ack: Ack, truncation: _Truncation, now: float, events: list[Event]) -> None:
        """The ACK that confirms a TRUNCATE carries the board's new sequence, which may have gone back."""
        # The board cut at from_seq, or after a segment that had begun there. Before from_seq a hole
        # may still be open (ACK.seq lower): what is in flight there stays owed and is resent as usual.
        last_kept = seq_add(truncation.from_seq, -1)
        kept = ack.seq if seq_diff(ack.seq, last_kept) >= 0 else last_kept
        newly = self._acknowledge(ack.seq, now)
        while self._in_flight and seq_diff(self._in_flight[-1].segment.seq, kept) > 0:
            self._in_flight.pop()
        if not self._in_flight:
            self._rto_timer = None
        self._acked_seq = ack.seq
        self._next_seq = seq_add(kept, 1)
        self._credit = ack.credit
        self._last_credit_at = now
        self._note_progress(ack.seq, newly, now, events)
        events.append(Truncated(truncation.from_seq, kept, truncation.counter))

    def _acknowledge(self, seq: int, now: float) -> int:
        """Take the segments up to ``seq`` out of flight; returns how many."""
        newly = 0
        while self._in_flight and seq_diff(self._in_flight[0].segment.seq, seq) <= 0:
            sample = self._in_flight.popleft()
            if not sample.retransmitted:  # Karn: a retransmitted segment's RTT is ambiguous
                self._rtt_sample(now - sample.sent_at)
            newly += 1
        return newly

    def _note_progress(self, seq: int, newly: int, now: float, events: list[Event]) -> None:
        if newly:
            self._timeouts = 0
            self._rto_timer = now if self._in_flight else None  # RFC 6298: restart on new data acked
            events.append(Acknowledged(seq, newly))

    def _on_nack(self, nack: Nack, now: float, events: list[Event]) -> None:
        if not self._boot_matches(nack.boot_lo, now):
            return
        self.stats.nacks += 1
        if nack.command:
            if self._commands and self._commands[0].counter == nack.ref:
                failed = self._commands.popleft()
                events.append(CommandFailed(type(failed.message), failed.counter, nack.reason.name))
                events += self._truncation_failed(failed, nack.reason.name, now)
            return
        if nack.reason is NackReason.GAP or nack.reason is NackReason.QUEUE_FULL:
            self._resend(nack.ref, now)
            return
        events.append(Rejected(nack))
        if nack.reason is NackReason.VERSION:
            self.state = HostState.INCOMPATIBLE
        events += self._abort(f"the board refused segment {nack.ref}: {nack.reason.name}", now, AbortCause.REJECTED)

    # --- helpers -----------------------------------------------------------------------------------

    def _send(self, message: Message, now: float) -> None:
        self._out.put(message)
        self.stats.frames_sent += 1
        self._last_sent = now

    def _request_info(self, now: float) -> None:
        self._request_counter = (self._request_counter + 1) % COUNTER_MODULO
        self._info_requested_at = now
        self._send(GetInfo(self._request_counter, *PROTOCOL_VERSION), now)

    def _request_status(self, now: float) -> None:
        self._request_counter = (self._request_counter + 1) % COUNTER_MODULO
        self._status_requested_at = now
        self._send(GetStatus(self._request_counter), now)

    def _heartbeat_interval(self) -> float:
        interval = self.config.heartbeat_interval_s
        if self.limits is not None:
            interval = min(interval, self.limits.watchdog_ms / 4000.0)
        return interval

    def _check_ready(self, events: list[Event]) -> None:
        if (
            self.state is HostState.CONNECTING
            and self.info is not None
            and self.limits is not None
            and self.status is not None
            and self._acked_seq is not None
        ):
            self.state = HostState.READY
            events.append(Connected(self.info, self.limits))

    def _note_boot(self, boot_id: int, now: float, events: list[Event]) -> None:
        if self._boot_id is None:
            self._boot_id = boot_id
            return
        if boot_id != self._boot_id:
            old, self._boot_id = self._boot_id, boot_id
            events.append(BoardReset(old, boot_id))
            # Never resend into the new boot: what was in flight is gone, and the new boot
            # numbers from its own start. Learn its state afresh.
            reason = f"board {self.node_id} reset (boot id {old:#06x} → {boot_id:#06x})"
            events += self._abort(reason, now, AbortCause.RESET)
            self._commands.clear()
            self._pair_frequency_hz = None  # a new boot has none
            self._command_counter = None
            self.connect(now)

    def _boot_matches(self, boot_lo: int, now: float) -> bool:
        """An ACK or NACK from another boot must not count: ask who the board is now."""
        if self._boot_id is None or boot_lo == self._boot_id & 0xFF:
            return True
        if now - self._status_requested_at >= self.config.request_retry_s:
            self._request_status(now)
            self._request_info(now)
        return False

    def _abort(self, reason: str, now: float, cause: AbortCause) -> list[Event]:
        self._in_flight.clear()
        self._rto_timer = None
        self._truncation = None
        # a TRUNCATE not sent yet must not cut the next stream; one sent is repeated until confirmed,
        # and until then no ACK tells the board's sequence (see _truncate_sent)
        self._commands = deque(
            c for i, c in enumerate(self._commands) if not isinstance(c.message, Truncate) or (i == 0 and c.attempts)
        )
        next_seq = self._next_seq
        self._acked_seq = None  # resume from the board's own count, learnt from its next ACK
        self._request_status(now)
        return [StreamAborted(reason, next_seq, cause)]

    def _lose(self, reason: str, now: float) -> list[Event]:
        self.state = HostState.LOST
        self._drop_commands()
        self._truncation = None
        self._truncate_sent = None
        self._in_flight.clear()
        self._rto_timer = None
        self._acked_seq = None
        return [LinkLost(reason), StreamAborted(reason, self._next_seq, AbortCause.LINK_LOST)]

    def _window_closed_empty(self) -> bool:
        """No credit, and nothing in flight whose ACK could bring some: only a lost ACK explains it."""
        open_ = self.state is HostState.READY and self._acked_seq is not None
        return open_ and not self._in_flight and self._credit <= 0

    def _probe_due(self, now: float) -> bool:
        """Zero-window probe (TCP's persist timer): ask for an ACK when the window stayed shut for an RTO."""
        return self._window_closed_empty() and now - max(self._last_credit_at, self._status_requested_at) >= self._rto

    def _rtt_sample(self, rtt: float) -> None:
        # RFC 6298: SRTT, RTTVAR, RTO = SRTT + 4 RTTVAR
        if self.stats.rtt_s is None or self._rttvar is None:
            self.stats.rtt_s, self._rttvar = rtt, rtt / 2
        else:
            self._rttvar = 0.75 * self._rttvar + 0.25 * abs(self.stats.rtt_s - rtt)
            self.stats.rtt_s = 0.875 * self.stats.rtt_s + 0.125 * rtt
        self._rto = min(max(self.stats.rtt_s + 4 * self._rttvar, self.config.rto_min_s), self.config.rto_max_s)

    def _retransmit_if_due(self, now: float) -> list[Event]:
        if not self._in_flight or self._rto_timer is None or now - self._rto_timer < self._rto:
            return []
        self._timeouts += 1
        self.stats.timeouts += 1
        if self._timeouts > self.config.max_timeouts:
            return self._lose(f"no acknowledgement from board {self.node_id} after {self._timeouts - 1} timeouts", now)
        self._rto = min(2 * self._rto, self.config.rto_max_s)  # back off
        # the oldest unacknowledged one is what the board is waiting for; NACKs name the rest
        self._rto_timer = now
        self._resend_entry(self._in_flight[0], now)
        return []

    def _resend(self, seq: int, now: float) -> None:
        """Selective repeat: send again the one segment the board asks for."""
        offset = seq_diff(seq, self._in_flight[0].segment.seq) if self._in_flight else -1
        if not 0 <= offset < len(self._in_flight):
            return  # already acknowledged, or never sent
        entry = self._in_flight[offset]
        if entry.retransmitted and now - entry.sent_at < self._rto / 2:
            return  # asked again before the repeat could have arrived
        self._resend_entry(entry, now)

    def _resend_entry(self, entry: _InFlight, now: float) -> None:
        entry.retransmitted = True
        entry.sent_at = now
        self._send(entry.segment, now)
        self.stats.retransmissions += 1

    def _pump_commands(self, now: float) -> None:
        if not self._commands or self.state is not HostState.READY:
            return
        head = self._commands[0]
        if now - head.sent_at >= self.config.request_retry_s:
            head.sent_at = now
            head.attempts += 1
            self._send(head.message, now)
            if isinstance(head.message, Truncate):
                self._truncate_sent = head.counter

    def _drop_commands(self) -> None:
        """Forget the pending commands; a PAIR_FREQUENCY sent may have been applied: the pair frequency is unknown."""
        if any(isinstance(c.message, PairFrequency) and c.attempts for c in self._commands):
            self._pair_frequency_hz = None
        self._commands.clear()

    def _expire_commands(self, now: float) -> list[Event]:
        if self._commands and self._commands[0].attempts > self.config.command_attempts:
            failed = self._commands.popleft()
            if isinstance(failed.message, PairFrequency):
                self._pair_frequency_hz = None  # applied or not: no answer tells
            reason = "no confirmation from the board"
            return [
                CommandFailed(type(failed.message), failed.counter, reason),
                *self._truncation_failed(failed, reason, now),
            ]
        return []

    def _truncation_failed(self, failed: _PendingCommand, reason: str, now: float) -> list[Event]:
        """A TRUNCATE refused or unconfirmed: what the board holds from from_seq on is unknown, so the stream ends."""
        if not isinstance(failed.message, Truncate):
            return []
        self._truncate_sent = None
        if self._truncation is None or self._truncation.counter != failed.counter:
            return []  # the stream was aborted already
        return self._abort(f"TRUNCATE failed: {reason}", now, AbortCause.REJECTED)


# --- the board side --------------------------------------------------------------------------------


@dataclass(frozen=True)
class BoardConfig:
    """What a board is and how it paces its replies."""

    sectors: int = 3
    queue_capacity: int = 64
    max_amplitude_v: float = 60.0
    min_frequency_hz: int = 1_000
    max_frequency_hz: int = 100_000
    watchdog_ms: int = 500
    firmware: tuple[int, int, int] = (1, 0, 0)
    status_interval_s: float = 0.1
    ack_every: int = 32  # PROTOCOL.md: an ACK at least every 32 accepted segments...
    ack_delay_s: float = 0.002  # ...or this long after the first unacknowledged one
    reorder_segments: int = 3  # a hole is NACKed once this many later segments arrived, or after ack_delay_s
    renack_s: float = 0.02  # a hole still open is asked for again this often
    protocol: tuple[int, int] = PROTOCOL_VERSION
    has_position: bool = False


@dataclass
class BoardStats:
    frames_received: int = 0
    segments_accepted: int = 0
    duplicates: int = 0
    gaps: int = 0
    rejected: int = 0
    # messages of a later minor version than the board's, dropped as invalid frames: an unknown type
    # (TRUNCATE to 1.0, PAIR_FREQUENCY to 1.1), or a SEGMENT whose sector 0 is out of range (PAIR_SEGMENT)
    too_new: int = 0


class BoardSession:
    """The board's end of the protocol: its state machine, segment queue, ACKs and watchdog.

    The application (firmware or emulator) executes ``current_segment()`` at
    ``current_frequency_hz()`` while ``state`` is RUNNING, reports ``segment_finished()``,
    and reports hardware faults with ``raise_fault()`` and ``set_condition()``. A
    PairSegment excites its sector and ``next_sector(config.sectors)`` at once.
    """

    def __init__(self, config: BoardConfig, boot_id: int) -> None:
        self.config = config
        self.boot_id = boot_id & 0xFFFF
        self.state = BoardState.IDLE
        self.faults = Faults.NONE
        self.queue: deque[AnySegment] = deque()
        self.early: dict[int, AnySegment] = {}  # received ahead of a missing one, waiting for it
        #: the frequency of the pair segments received from now on (PAIR_FREQUENCY); none after reset
        self.pair_frequency_hz: int | None = None
        self._latched: dict[int, int] = {}  # seq -> the pair frequency a queued or early pair segment took
        self.expected_seq = 0
        self.done_seq = SEQ_MODULO - 1  # nothing done yet
        self.stats = BoardStats()
        self._out = _Outbox()
        self._conditions: set[FaultCode] = set()
        self._last_command: int = 0
        self._last_command_nack: NackReason | None = None
        self._host_compatible = True
        self._last_host_frame: float | None = None
        self._status_counter = 0
        self._fault_counter = 0
        self._next_status = -math.inf
        self._ack_due: float | None = None
        self._unacked = 0
        self._credit_at_ack = config.queue_capacity
        self._missing: dict[int, list[float]] = {}  # missing seq -> [noticed at, last asked for at]
        self.position: tuple[float, float] | None = (0.0, 0.0) if config.has_position else None

    # --- for the executor ------------------------------------------------------------------------

    def current_segment(self) -> AnySegment | None:
        """The segment to excite now: the head of the queue while RUNNING."""
        return self.queue[0] if self.state is BoardState.RUNNING and self.queue else None

    def current_frequency_hz(self) -> int | None:
        """The frequency of ``current_segment()``: its own, or the pair frequency it took when received."""
        segment = self.current_segment()
        return None if segment is None else self.frequency_hz_of(segment)

    def frequency_hz_of(self, segment: AnySegment) -> int:
        """The frequency a queued segment runs at (the head while HOLD, say).

        Raises:
            LocalProtocolError: a pair segment that is not queued here.
        """
        if isinstance(segment, Segment):
            return segment.frequency_hz
        frequency_hz = self._latched.get(segment.seq)
        queued = self.early.get(segment.seq) or next((s for s in self.queue if s.seq == segment.seq), None)
        if frequency_hz is None or queued != segment:
            raise LocalProtocolError(f"pair segment {segment.seq} is not queued")
        return frequency_hz

    @property
    def credit(self) -> int:
        return self.config.queue_capacity - len(self.queue) - len(self.early)

    def segment_finished(self, seq: int, now: float) -> list[Event]:
        if not self.queue or self.queue[0].seq != seq:
            raise LocalProtocolError(f"segment {seq} is not the one in progress")
        self.queue.popleft()
        self._latched.pop(seq, None)
        self.done_seq = seq
        gained = self.credit - self._credit_at_ack
        if gained >= self.config.ack_every or self._credit_at_ack < self.config.ack_every:
            self._schedule_ack(now + self.config.ack_delay_s)
        if not self.queue:
            self._send_status(now)  # the queue ran dry: tell the host at once
        return []

    def raise_fault(self, code: FaultCode, now: float, *, persistent: bool = True) -> list[Event]:
        """A hardware fault: excitation off, queue cleared, FAULT and STATUS sent."""
        if persistent:
            self._conditions.add(code)
        return self._enter_fault(code, now, f"fault {code.name}")

    def set_condition(self, code: FaultCode, active: bool) -> None:
        """Whether a fault's cause persists (CLEAR_FAULT is refused while one does)."""
        if active:
            self._conditions.add(code)
        else:
            self._conditions.discard(code)

    def set_position(self, x_um: float, y_um: float) -> None:
        if self.position is not None:
            self.position = (x_um, y_um)

    # --- for the transport -----------------------------------------------------------------------------

    def outgoing(self) -> list[Message]:
        return self._out.take()

    def receive(self, message: Message, now: float) -> list[Event]:
        """Take one message from the host; board-to-host messages (other boards') are ignored."""
        if message.DIRECTION is not Direction.HOST_TO_BOARD:
            return []
        if self.config.protocol < message.SINCE:
            # a board of an older version cannot even decode it: an unknown type, dropped unanswered
            self.stats.too_new += 1
            return []
        self.stats.frames_received += 1
        events: list[Event] = []
        if self._last_host_frame is None:
            events.append(HostSeen())
        self._last_host_frame = now  # any valid frame feeds the watchdog
        handler = getattr(self, f"_on_{type(message).__name__.lower()}", None)
        if handler is not None:
            handler(message, now, events)
        return events

    def tick(self, now: float) -> list[Event]:
        events: list[Event] = []
        if (
            self._last_host_frame is not None
            and now - self._last_host_frame >= self.config.watchdog_ms / 1000.0
            and self.state in (BoardState.RUNNING, BoardState.HOLD)
        ):
            events += self._enter_fault(FaultCode.WATCHDOG, now, "watchdog: the host went silent")
        if self._ack_due is not None and now >= self._ack_due:
            self._send_ack(now)
        if self._missing:
            self._nack_missing(now)
        if now >= self._next_status and self._last_host_frame is not None:
            self._send_status(now)
        return events

    def next_deadline(self) -> float:
        deadlines = [self._next_status if self._last_host_frame is not None else math.inf]
        if self._ack_due is not None:
            deadlines.append(self._ack_due)
        for noticed, asked in self._missing.values():
            deadlines.append(noticed + self.config.ack_delay_s if asked == -math.inf else asked + self.config.renack_s)
        if self._last_host_frame is not None and self.state in (BoardState.RUNNING, BoardState.HOLD):
            deadlines.append(self._last_host_frame + self.config.watchdog_ms / 1000.0)
        return min(deadlines)

    # --- messages from the host ------------------------------------------------------------------------

    def _on_segment(self, segment: AnySegment, now: float, events: list[Event]) -> None:
        if not self._host_compatible:
            self._nack(segment.seq, NackReason.VERSION, now)
            return
        if self.state in (BoardState.ESTOP, BoardState.FAULT):
            self._nack(segment.seq, NackReason.STATE, now)
            return
        ahead = seq_diff(segment.seq, self.expected_seq)
        if ahead < 0 or segment.seq in self.early:  # a repeat: executed once, acknowledged again
            self.stats.duplicates += 1
            self._schedule_ack(now)
            return
        if ahead >= self.config.queue_capacity or not self.credit:
            self._nack(segment.seq, NackReason.QUEUE_FULL, now)
            return
        frequency_hz = self._runs_at(segment)
        if frequency_hz is None:
            self.stats.rejected += 1
            self._nack(segment.seq, NackReason.BAD_VALUE, now)
            return
        if isinstance(segment, PairSegment):
            # taken at reception: a PAIR_FREQUENCY received later is for the pair segments after it
            self._latched[segment.seq] = frequency_hz
        if ahead > 0:  # one or more before it are missing: keep it, note the holes
            self.stats.gaps += 1
            self.early[segment.seq] = segment
            self._note_missing(segment.seq, now)
            return
        self._accept(segment, now)
        while self.expected_seq in self.early:  # the gap is filled: the ones kept follow in order
            self._accept(self.early.pop(self.expected_seq), now)

    def _on_pairsegment(self, segment: PairSegment, now: float, events: list[Event]) -> None:
        self._on_segment(segment, now, events)  # a SEGMENT in everything but what it excites

    def _accept(self, segment: AnySegment, now: float) -> None:
        self.queue.append(segment)
        self._missing.pop(segment.seq, None)
        self.expected_seq = seq_add(self.expected_seq, 1)
        self.stats.segments_accepted += 1
        self._unacked += 1
        if self._unacked >= self.config.ack_every:
            self._send_ack(now)
        else:
            self._schedule_ack(now + self.config.ack_delay_s)

    def _note_missing(self, arrived: int, now: float) -> None:
        """Holes before ``arrived``: NACK those enough later segments have overtaken (not mere reordering)."""
        seq = self.expected_seq
        while seq != arrived:
            if seq not in self.early:
                times = self._missing.setdefault(seq, [now, -math.inf])
                overtaken = seq_diff(arrived, seq) >= self.config.reorder_segments
                if overtaken and times[1] == -math.inf:
                    times[1] = now
                    self._nack(seq, NackReason.GAP, now)
            seq = seq_add(seq, 1)

    def _nack_missing(self, now: float) -> None:
        """Holes that stayed open: NACK after the ACK delay, and again while they stay open."""
        for seq, times in self._missing.items():
            noticed, asked = times
            first = asked == -math.inf and now - noticed >= self.config.ack_delay_s
            if first or (asked != -math.inf and now - asked >= self.config.renack_s):
                times[1] = now
                self._nack(seq, NackReason.GAP, now)

    def _on_estop(self, message: Estop, now: float, events: list[Event]) -> None:
        if self.state is not BoardState.ESTOP:
            self._clear_queue(events)
            self._change(BoardState.ESTOP, "ESTOP", events)
        self._send_status(now)

    def _on_heartbeat(self, message: Heartbeat, now: float, events: list[Event]) -> None:
        pass  # the watchdog was fed in receive()

    def _on_getstatus(self, message: GetStatus, now: float, events: list[Event]) -> None:
        self._send_status(now)
        self._send_ack(now)

    def _on_getinfo(self, message: GetInfo, now: float, events: list[Event]) -> None:
        self._host_compatible = message.host_major == self.config.protocol[0]
        c = self.config
        self._out.put(Info(c.protocol[0], c.protocol[1], *c.firmware, c.sectors, self.boot_id))
        self._out.put(
            Limits(c.max_amplitude_v, c.min_frequency_hz, c.max_frequency_hz, c.queue_capacity, c.watchdog_ms)
        )

    def _on_start(self, message: Start, now: float, events: list[Event]) -> None:
        self._command(message.command, now, events, {BoardState.IDLE: BoardState.RUNNING, BoardState.RUNNING: None})

    def _on_hold(self, message: Hold, now: float, events: list[Event]) -> None:
        self._command(message.command, now, events, {BoardState.RUNNING: BoardState.HOLD, BoardState.HOLD: None})

    def _on_resume(self, message: Resume, now: float, events: list[Event]) -> None:
        self._command(message.command, now, events, {BoardState.HOLD: BoardState.RUNNING, BoardState.RUNNING: None})

    def _on_stop(self, message: Stop, now: float, events: list[Event]) -> None:
        moves = {
            BoardState.IDLE: BoardState.IDLE,
            BoardState.RUNNING: BoardState.IDLE,
            BoardState.HOLD: BoardState.IDLE,
        }
        self._command(message.command, now, events, moves, clears_queue=True)

    def _on_clearfault(self, message: ClearFault, now: float, events: list[Event]) -> None:
        moves: dict[BoardState, BoardState | None] = {
            BoardState.IDLE: None,
            BoardState.RUNNING: None,
            BoardState.HOLD: None,
        }
        if not self._conditions:
            moves[BoardState.ESTOP] = moves[BoardState.FAULT] = BoardState.IDLE
        self._command(message.command, now, events, moves, clears_faults=True)

    def _on_truncate(self, message: Truncate, now: float, events: list[Event]) -> None:
        moves: dict[BoardState, BoardState | None] = {
            BoardState.IDLE: None,
            BoardState.RUNNING: None,
            BoardState.HOLD: None,
        }
        self._command(message.command, now, events, moves, truncates_from=message.from_seq)

    def _on_pairfrequency(self, message: PairFrequency, now: float, events: list[Event]) -> None:
        moves: dict[BoardState, BoardState | None] = {
            BoardState.IDLE: None,
            BoardState.RUNNING: None,
            BoardState.HOLD: None,
        }
        self._command(message.command, now, events, moves, pair_frequency_hz=message.frequency_hz)

    # --- helpers -----------------------------------------------------------------------------------

    def _command(
        self,
        counter: int,
        now: float,
        events: list[Event],
        moves: Mapping[BoardState, BoardState | None],
        *,
        clears_queue: bool = False,
        clears_faults: bool = False,
        truncates_from: int | None = None,
        pair_frequency_hz: int | None = None,
    ) -> None:
        """Apply a state command once: a repeat is answered as the original was, a stale one ignored."""
        age = counter_diff(counter, self._last_command)
        if age == 0:
            self._answer_command(counter, self._last_command_nack, now)
            return
        if age < 0:
            self._send_ack(now)
            return
        self._last_command = counter
        reason: NackReason | None = None
        if not self._host_compatible:
            reason = NackReason.VERSION
        elif self.state not in moves:
            reason = NackReason.STATE
        elif pair_frequency_hz is not None and not self._frequency_within_limits(pair_frequency_hz):
            reason = NackReason.BAD_VALUE
        else:
            target = moves[self.state]
            if clears_queue:
                self._clear_queue(events)
            if truncates_from is not None:
                self._truncate(truncates_from, events)
            if pair_frequency_hz is not None:
                self.pair_frequency_hz = pair_frequency_hz
            if clears_faults and target is BoardState.IDLE:
                self.faults = Faults.NONE
            if target is not None and target is not self.state:
                self._change(target, "command", events)
            self._send_status(now)
        self._last_command_nack = reason
        self._answer_command(counter, reason, now)

    def _answer_command(self, counter: int, reason: NackReason | None, now: float) -> None:
        if reason is None:
            self._send_ack(now)
        else:
            self._out.put(Nack(counter, 1, reason, self.boot_id & 0xFF))

    def _runs_at(self, segment: AnySegment) -> int | None:
        """The frequency ``segment`` would run at, or None when it is outside the board's limits (BAD_VALUE).

        A pair segment runs at the pair frequency in force, and is refused while none is set.
        """
        c = self.config
        if isinstance(segment, PairSegment):
            amplitude_v, frequency_hz = max(segment.amplitude_v, segment.next_amplitude_v), self.pair_frequency_hz
        else:
            amplitude_v, frequency_hz = segment.amplitude_v, segment.frequency_hz
        if segment.sector > c.sectors or amplitude_v > c.max_amplitude_v:
            return None
        if frequency_hz is None or not self._frequency_within_limits(frequency_hz):
            return None
        return frequency_hz

    def _frequency_within_limits(self, frequency_hz: int) -> bool:
        return self.config.min_frequency_hz <= frequency_hz <= self.config.max_frequency_hz

    def _nack(self, seq: int, reason: NackReason, now: float) -> None:
        self._out.put(Nack(seq, 0, reason, self.boot_id & 0xFF))

    def _schedule_ack(self, when: float) -> None:
        self._ack_due = when if self._ack_due is None else min(self._ack_due, when)

    def _send_ack(self, now: float) -> None:
        self._ack_due = None
        self._unacked = 0
        self._credit_at_ack = self.credit
        self._out.put(Ack(seq_add(self.expected_seq, -1), self.credit, self._last_command, self.boot_id & 0xFF))

    def _send_status(self, now: float) -> None:
        self._status_counter = (self._status_counter + 1) % COUNTER_MODULO
        self._next_status = now + self.config.status_interval_s
        self._out.put(
            Status(self.state, self.faults, len(self.queue), self.done_seq, self.boot_id, self._status_counter)
        )
        if self.position is not None:
            self._out.put(Position(round(self.position[0], 2), round(self.position[1], 2), self._status_counter))

    def _change(self, new: BoardState, reason: str, events: list[Event]) -> None:
        old, self.state = self.state, new
        events.append(StateChanged(old, new, reason))

    def _clear_queue(self, events: list[Event]) -> None:
        if self.queue or self.early:
            events.append(QueueCleared(len(self.queue) + len(self.early)))
            self.queue.clear()
        # segments kept ahead of a gap are dropped too; the host resends from ACK.seq + 1
        self.early.clear()
        self._latched.clear()
        self._missing.clear()

    def _truncate(self, from_seq: int, events: list[Event]) -> None:
        """Discard what has not begun from ``from_seq`` on: a segment that has begun always finishes."""
        begun = self.state in (BoardState.RUNNING, BoardState.HOLD) and bool(self.queue)
        if self.queue:
            first_discardable = seq_add(self.queue[0].seq, 1) if begun else self.queue[0].seq
        else:
            first_discardable = self.expected_seq
        cut = from_seq if seq_diff(from_seq, first_discardable) >= 0 else first_discardable
        discarded = 0
        while self.queue and seq_diff(self.queue[-1].seq, cut) >= 0:
            self._latched.pop(self.queue.pop().seq, None)
            discarded += 1
        for seq in [seq for seq in self.early if seq_diff(seq, cut) >= 0]:
            del self.early[seq]
            self._latched.pop(seq, None)
            discarded += 1
        for seq in [seq for seq in self._missing if seq_diff(seq, cut) >= 0]:
            del self._missing[seq]
        if seq_diff(cut, self.expected_seq) < 0:
            self.expected_seq = cut  # the host numbers its next segment from here
        # holes before the cut stay open and are still asked for: the host still owes those
        events.append(QueueTruncated(cut, discarded))

    def _enter_fault(self, code: FaultCode, now: float, reason: str) -> list[Event]:
        events: list[Event] = []
        self.faults |= Faults.of(code)
        seq = self.queue[0].seq if self.queue else self.done_seq
        self._clear_queue(events)
        if self.state is not BoardState.FAULT:
            self._change(BoardState.FAULT, reason, events)
        self._fault_counter = (self._fault_counter + 1) % COUNTER_MODULO
        self._out.put(Fault(code, self.faults, seq, self.boot_id, self._fault_counter))
        self._send_status(now)
        return events


def wire_sessions(host: HostSession, board: BoardSession, now: float, *, rounds: int = 100) -> Iterable[Event]:
    """Deliver messages between ``host`` and ``board`` until both are quiet (for tests and examples)."""
    for _ in range(rounds):
        to_board, to_host = host.outgoing(), board.outgoing()
        if not to_board and not to_host:
            return
        for message in to_board:
            yield from board.receive(message, now)
        for message in to_host:
            yield from host.receive(message, now)
