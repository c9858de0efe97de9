"""TRUNCATE (protocol 1.1): replacing queued segments that have not begun, exactly once, over lossy links."""

from __future__ import annotations

import itertools
import random

import pytest

from firmware_protocol import (
    PROTOCOL_VERSION,
    Ack,
    BoardConfig,
    BoardSession,
    BoardState,
    Estop,
    FaultCode,
    Hold,
    LocalProtocolError,
    Message,
    Nack,
    NackReason,
    Resume,
    Segment,
    Start,
    Truncate,
    seq_add,
    seq_diff,
)
from firmware_protocol.session import (
    CommandConfirmed,
    CommandFailed,
    Event,
    LinkLost,
    QueueTruncated,
    StreamAborted,
    Truncated,
)

from .harness import LinkFaults, Transfer


def segment(seq: int, tag: int = 0) -> Segment:
    """A segment whose frequency tells it apart from another with the same number."""
    return Segment(seq, 1, 40.0, 25_000 + tag, 1_000)


def board_with(seqs: list[int], *, state: BoardState = BoardState.IDLE, done: int = 0) -> BoardSession:
    """A board that received ``seqs`` and, when running or held, executed the first ``done`` of them."""
    board = BoardSession(BoardConfig(), boot_id=0x1234)
    for seq in seqs:
        board.receive(segment(seq), 0.0)
    if state is not BoardState.IDLE:
        board.receive(Start(1), 0.0)
        for _ in range(done):
            board.segment_finished(board.queue[0].seq, 0.0)
        if state is BoardState.HOLD:
            board.receive(Hold(2), 0.0)
    board.outgoing()
    return board


def queued(board: BoardSession) -> list[int]:
    return [s.seq for s in board.queue]


def only(kind: type[Message], messages: list[Message]) -> list[Message]:
    return [m for m in messages if isinstance(m, kind)]


# --- the board ---------------------------------------------------------------------------------------


def test_in_idle_nothing_has_begun_so_everything_from_from_seq_goes() -> None:
    board = board_with(list(range(41)))
    events = board.receive(Truncate(1, 30), 0.0)
    assert queued(board) == list(range(30)) and board.expected_seq == 30
    assert events == [QueueTruncated(30, 11)]
    out = board.outgoing()
    assert [type(m).__name__ for m in out] == ["Ack", "Status"]  # STATUS and ACK, urgent first
    assert out[0] == Ack(29, 64 - 30, 1, 0x34)
    # a from_seq before the head (already done, or older): the whole queue goes
    board.receive(Truncate(2, 8190), 0.0)
    assert queued(board) == [] and board.expected_seq == 0
    assert only(Ack, board.outgoing()) == [Ack(8191, 64, 2, 0x34)]
    board.receive(segment(0, tag=1), 0.0)  # the numbers discarded are used again
    assert board.queue[0] == segment(0, tag=1)


@pytest.mark.parametrize("state", [BoardState.RUNNING, BoardState.HOLD])
def test_what_has_begun_always_finishes(state: BoardState) -> None:
    board = board_with(list(range(41)), state=state, done=12)  # 12 is in progress (or paused)
    assert board.state is state and queued(board)[0] == 12
    events = board.receive(Truncate(3, 11), 0.0)  # from before the segment that has begun
    assert queued(board) == [12] and board.expected_seq == 13
    assert events == [QueueTruncated(13, 28)]
    assert only(Ack, board.outgoing()) == [Ack(12, 63, 3, 0x34)]
    board.receive(Truncate(4, 12), 0.0)  # naming the one in progress: still after it
    assert queued(board) == [12] and board.state is state


def test_running_truncation_from_a_later_segment_keeps_those_before_it() -> None:
    board = board_with(list(range(41)), state=BoardState.RUNNING, done=12)
    board.receive(Truncate(2, 20), 0.0)
    assert queued(board) == list(range(12, 20))
    assert only(Ack, board.outgoing()) == [Ack(19, 56, 2, 0x34)]
    assert board.current_segment() == segment(12)  # the robot never stopped


def test_segments_kept_ahead_of_a_gap_are_cut_too_and_holes_before_the_cut_stay_open() -> None:
    board = board_with([*range(35), 36, 37, 39, 40])  # 35 and 38 lost
    assert set(board.early) == {36, 37, 39, 40}
    board.receive(Truncate(1, 38), 0.0)
    assert set(board.early) == {36, 37} and queued(board) == list(range(35))
    out = board.outgoing()
    assert only(Ack, out) == [Ack(34, 64 - 35 - 2, 1, 0x34)]
    later: list[Message] = []
    for now in (0.01, 0.05):  # past the ACK delay, then past the re-NACK interval
        board.tick(now)
        later += board.outgoing()
    gaps = [m.ref for m in only(Nack, later) if m.reason is NackReason.GAP]  # type: ignore[attr-defined]
    assert 35 in gaps and 38 not in gaps, "35 is still owed; 38 is not wanted any more"
    board.receive(segment(35), 0.1)
    assert queued(board) == list(range(38)) and board.expected_seq == 38
    board.receive(segment(38, tag=1), 0.1)
    assert board.queue[-1] == segment(38, tag=1)


def test_a_repeat_of_the_counter_is_answered_and_discards_nothing_again() -> None:
    board = board_with(list(range(41)), state=BoardState.RUNNING, done=12)
    board.receive(Truncate(2, 20), 0.0)
    for seq in range(20, 25):
        board.receive(segment(seq, tag=1), 0.0)
    board.outgoing()
    assert board.receive(Truncate(2, 20), 0.0) == []  # the ACK of the first copy was lost
    assert queued(board) == list(range(12, 25)) and board.queue[-1] == segment(24, tag=1)
    assert only(Ack, board.outgoing()) == [Ack(24, 51, 2, 0x34)]


@pytest.mark.parametrize("stopped", ["estop", "fault"])
def test_in_estop_or_fault_truncate_is_refused_like_every_state_command(stopped: str) -> None:
    board = board_with(list(range(10)), state=BoardState.RUNNING)
    if stopped == "estop":
        board.receive(Estop(1), 0.0)
    else:
        board.raise_fault(FaultCode.OVERCURRENT, 0.0)
    board.outgoing()
    assert board.receive(Truncate(5, 3), 0.0) == []
    assert board.outgoing() == [Nack(5, 1, NackReason.STATE, 0x34)]


def test_a_1_0_board_drops_truncate_as_a_type_it_does_not_know() -> None:
    board = BoardSession(BoardConfig(protocol=(1, 0)), boot_id=0x1234)
    for seq in range(10):
        board.receive(segment(seq), 0.0)
    board.outgoing()
    received = board.stats.frames_received
    assert board.receive(Truncate(1, 0), 0.0) == []
    assert queued(board) == list(range(10)) and board.outgoing() == []
    assert board.stats.frames_received == received and board.stats.too_new == 1  # not even a valid frame


# --- the host ----------------------------------------------------------------------------------------


def test_the_host_truncates_only_boards_that_speak_1_1() -> None:
    old = Transfer.create(board=BoardConfig(protocol=(1, 0)))
    assert not old.host.supports_truncate  # not connected yet
    old.connect()
    assert not old.host.supports_truncate
    with pytest.raises(LocalProtocolError, match="before 1.1"):
        old.host.truncate(0, old.now)
    new = Transfer.create()
    new.connect()
    assert new.host.supports_truncate and PROTOCOL_VERSION >= Truncate.SINCE == (1, 1)
    with pytest.raises(LocalProtocolError, match="truncate"):
        new.host.command(Truncate, new.now)
    with pytest.raises(LocalProtocolError, match="never sent"):
        new.host.truncate(1, new.now)  # nothing sent yet: the next segment is 0


def send(t: Transfer, count: int, *, tag: int = 0, duration_us: int = 20_000) -> list[int]:
    return [t.host.send_segment(1, 40.0, 25_000 + tag, duration_us, t.now) for _ in range(count)]


def test_segments_cut_in_flight_are_never_sent_again_and_numbering_resumes_after_the_last_kept() -> None:
    t = Transfer.create()
    t.connect()
    send(t, 30)
    t.host.command(Start, t.now)
    deliver = t.link.send
    sent: list[Segment] = []

    def lose_from_20(now: float, to_board: bool, messages: list[Message]) -> None:
        sent.extend(m for m in messages if isinstance(m, Segment))
        deliver(now, to_board, [m for m in messages if not (isinstance(m, Segment) and m.seq >= 20)])

    t.link.send = lose_from_20  # type: ignore[method-assign]
    assert t.run_until(lambda: t.host.stats.retransmissions > 0, 2.0)  # 20 was resent: it was owed
    counter = t.host.truncate(20, t.now)
    assert t.host.in_flight == 0 and t.host.window() == 0 and t.host.next_seq == 20
    with pytest.raises(LocalProtocolError, match="no credit"):
        t.host.send_segment(1, 40.0, 25_000, 1_000, t.now)
    with pytest.raises(LocalProtocolError, match="pending"):
        t.host.truncate(20, t.now)
    sent.clear()
    t.link.send = deliver  # type: ignore[method-assign]
    assert t.run_until(lambda: any(isinstance(e, Truncated) for e in t.host_events), 1.0)
    t.run_until(lambda: False, 1.0)  # long enough for any timeout or NACK to bring an old one back
    assert [s.seq for s in sent if s.seq >= 20] == [], "a segment cut was sent again"
    events = [e for e in t.host_events if isinstance(e, CommandConfirmed | Truncated)]
    assert events[-2:] == [CommandConfirmed(Truncate, counter), Truncated(20, 19, counter)]
    assert t.host.window() > 0 and send(t, 1, tag=1, duration_us=1_000) == [20]
    assert t.run_until(lambda: len(t.executed) == 21, 2.0)
    assert [(s.seq, s.frequency_hz) for s in t.executed_segments] == [(i, 25_000) for i in range(20)] + [(20, 25_001)]


def test_a_cut_before_the_segment_in_progress_keeps_it_and_tells_the_host() -> None:
    t = Transfer.create()
    t.connect()
    send(t, 10, duration_us=50_000)
    t.host.command(Start, t.now)
    assert t.run_until(lambda: len(t.executed) == 3 and t.host.in_flight == 0, 1.0)  # 3 is in progress
    counter = t.host.truncate(0, t.now)  # from a segment done long ago: everything that has not begun
    assert t.run_until(lambda: any(isinstance(e, Truncated) for e in t.host_events), 1.0)
    assert [e for e in t.host_events if isinstance(e, Truncated)] == [Truncated(0, 3, counter)]
    assert t.host.next_seq == 4 and send(t, 1, tag=1, duration_us=1_000) == [4]
    assert t.run_until(lambda: len(t.executed) == 5, 1.0)
    assert [(s.seq, s.frequency_hz) for s in t.executed_segments] == [(0, 25_000), (1, 25_000), (2, 25_000),
                                                                      (3, 25_000), (4, 25_001)]  # fmt: skip


def test_segments_owed_before_a_hole_stay_in_flight_and_are_kept() -> None:
    t = Transfer.create()
    t.connect()
    deliver = t.link.send
    lost: set[int] = set()

    def lose_5_once(now: float, to_board: bool, messages: list[Message]) -> None:
        keep = [m for m in messages if not (isinstance(m, Segment) and m.seq == 5 and 5 not in lost)]
        lost.update(m.seq for m in messages if isinstance(m, Segment) and m.seq == 5)
        deliver(now, to_board, keep)

    t.link.send = lose_5_once  # type: ignore[method-assign]
    send(t, 10, duration_us=1_000)
    counter = t.host.truncate(8, t.now)  # 8 and 9 are on their way: the TRUNCATE follows and cuts them
    assert t.host.in_flight == 8
    assert t.run_until(lambda: any(isinstance(e, Truncated) for e in t.host_events), 1.0)
    assert [e for e in t.host_events if isinstance(e, Truncated)] == [Truncated(8, 7, counter)]
    assert t.run_until(lambda: t.host.in_flight == 0, 1.0)  # 5 was resent and 5, 6, 7 acknowledged
    assert send(t, 1, tag=1, duration_us=1_000) == [8]
    t.host.command(Start, t.now)
    assert t.run_until(lambda: len(t.executed) == 9, 1.0)
    assert [(s.seq, s.frequency_hz) for s in t.executed_segments] == [(i, 25_000) for i in range(8)] + [(8, 25_001)]


def direct() -> Transfer:
    """A connected host and board whose frames the test carries by hand."""
    t = Transfer.create()
    t.connect()
    t.run_until(lambda: False, 0.01)
    return t


def carry(messages: list[Message], to: BoardSession | Transfer, now: float) -> list[Event]:
    events: list[Event] = []
    for message in messages:
        events += to.receive(message, now) if isinstance(to, BoardSession) else to.host.receive(message, now)
    return events


def test_an_older_ack_in_transit_does_not_move_the_sequence() -> None:
    t = direct()
    now = t.now
    send(t, 10)
    carry(t.host.outgoing(), t.board, now)
    t.board.tick(now + 0.003)
    stale = t.board.outgoing()  # ACK(9), sent before the TRUNCATE arrived
    assert only(Ack, stale) == [Ack(9, 54, 0, 0x34)]
    counter = t.host.truncate(5, now)
    assert t.host.next_seq == 5 and t.host.in_flight == 5
    assert not any(isinstance(e, Truncated) for e in carry(stale, t, now + 0.004))
    assert t.host.next_seq == 5 and t.host.acked_seq == 4 and t.host.window() == 0
    assert t.host.in_flight == 0  # 0 … 4 were acknowledged all the same
    carry(t.host.outgoing(), t.board, now + 0.005)
    events = carry(t.board.outgoing(), t, now + 0.006)
    assert Truncated(5, 4, counter) in events and t.host.next_seq == 5 and t.host.window() == 59


def test_after_an_abort_only_an_ack_that_saw_the_truncate_tells_the_sequence() -> None:
    t = direct()
    now = t.now
    send(t, 10)
    carry(t.host.outgoing(), t.board, now)
    t.board.tick(now + 0.003)
    stale = t.board.outgoing()
    t.host.truncate(5, now)
    truncate = t.host.outgoing()
    t.host.abort_stream("the job was cancelled", now)
    t.host.outgoing()
    carry(stale, t, now + 0.004)
    assert t.host.acked_seq is None and t.host.window() == 0, "ACK(9) predates the cut"
    carry(truncate, t.board, now + 0.005)
    carry(t.board.outgoing(), t, now + 0.006)
    assert t.host.acked_seq == 4 and t.host.next_seq == 5 and t.host.window() > 0


def test_a_refused_truncate_fails_the_command_and_ends_the_stream() -> None:
    t = Transfer.create()
    t.connect()
    send(t, 5, duration_us=50_000)
    t.run_until(lambda: t.host.in_flight == 0, 1.0)
    t.board.receive(Estop(9), t.now)  # an ESTOP from elsewhere, not seen by the host yet
    t.board.outgoing()
    counter = t.host.truncate(2, t.now)
    assert t.run_until(lambda: any(isinstance(e, CommandFailed) for e in t.host_events), 1.0)
    assert CommandFailed(Truncate, counter, "STATE") in t.host_events
    assert any(isinstance(e, StreamAborted) for e in t.host_events)


# --- exactly once, through loss and many truncations ------------------------------------------------


@pytest.mark.parametrize(("transport", "seed"), [("serial", 1), ("serial", 2), ("can", 3), ("can", 4), ("serial", 5)])
def test_truncations_on_a_lossy_link_execute_the_intended_sequence_exactly_once(transport: str, seed: int) -> None:
    """5 % of frames lost each way; the host sends in bursts, truncates at random, holds and resumes."""
    t = Transfer.create(LinkFaults(drop=0.05), seed=seed, transport=transport)
    t.connect()
    rng = random.Random(seed)
    tags = itertools.count()
    intended: list[Segment] = []  # each truncation's kept prefix, then what was sent after it
    t.host.command(Start, t.now)
    held = pending = False
    truncations = seen = 0
    while truncations < 80:
        assert t.now < 60.0, "the truncations did not complete"
        if rng.random() < 0.05:
            for _ in range(min(rng.randint(1, 20), t.host.window())):
                tag = next(tags)
                duration_us = rng.choice((300, 600, 1_000))
                seq = t.host.send_segment(1 + tag % 3, 40.0, 1_000 + tag, duration_us, t.now)
                intended.append(Segment(seq, 1 + tag % 3, 40.0, 1_000 + tag, duration_us))
        if not pending and rng.random() < 0.004:
            t.host.truncate(seq_add(t.host.next_seq, -rng.randint(0, 40)), t.now)
            pending = True
        if rng.random() < 0.001:
            t.host.command(Resume if held else Hold, t.now)
            held = not held
        t.step()
        for event in t.host_events[seen:]:
            assert not isinstance(event, StreamAborted | CommandFailed | LinkLost), event
            if isinstance(event, Truncated):
                pending = False
                truncations += 1
                while intended and seq_diff(intended[-1].seq, event.kept_seq) > 0:
                    intended.pop()
        seen = len(t.host_events)
    if held:
        t.host.command(Resume, t.now)
    assert t.run_until(lambda: len(t.executed_segments) >= len(intended) and t.host.in_flight == 0, 30.0)
    assert t.executed_segments == intended, "every segment kept executed once, in order, and nothing cut"
    assert len({s.frequency_hz for s in t.executed_segments}) == len(t.executed_segments)
    discarded = sum(e.discarded for e in t.board_events if isinstance(e, QueueTruncated))
    assert discarded > 100 and t.link.dropped > 100  # the truncations and the losses really happened
