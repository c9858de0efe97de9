"""The sessions: exactly-once delivery over lossy links, credit, commands, watchdog, resets, versions."""

from __future__ import annotations

import pytest

from firmware_protocol import (
    PROTOCOL_VERSION,
    Ack,
    BoardConfig,
    BoardState,
    ClearFault,
    FaultCode,
    Faults,
    GetInfo,
    Hold,
    HostConfig,
    HostSession,
    HostState,
    Info,
    LocalProtocolError,
    NackReason,
    Resume,
    Segment,
    Start,
    Stop,
)
from firmware_protocol.session import (
    AbortCause,
    BoardFaulted,
    BoardReset,
    CommandConfirmed,
    CommandFailed,
    Connected,
    LinkLost,
    Rejected,
    StreamAborted,
    VersionMismatch,
)

from .harness import LinkFaults, Transfer


def test_handshake_learns_the_board() -> None:
    t = Transfer.create(board=BoardConfig(sectors=6, queue_capacity=40, watchdog_ms=300))
    t.connect()
    connected = [e for e in t.host_events if isinstance(e, Connected)]
    assert len(connected) == 1
    assert connected[0].info.sectors == 6
    assert connected[0].limits.queue_capacity == 40
    assert t.host.next_seq == 0
    assert t.host.window() == 40
    assert t.host.boot_id == 0x1234


@pytest.mark.parametrize("transport", ["serial", "can"])
def test_clean_link_delivers_every_segment_once_in_order(transport: str) -> None:
    t = Transfer.create(transport=transport)
    t.connect()
    assert t.stream(3000) == 3000
    assert t.executed == list(range(3000))
    assert t.host.stats.retransmissions == 0
    assert t.board.stats.duplicates == 0
    # credit kept the host within the board's queue: never a QUEUE_FULL
    assert not any(isinstance(e, Rejected) for e in t.host_events)


@pytest.mark.parametrize(
    ("transport", "seed"),
    [("serial", 1), ("serial", 2), ("serial", 3), ("can", 4), ("can", 5)],
)
def test_lossy_link_still_delivers_exactly_once_in_order(transport: str, seed: int) -> None:
    faults = LinkFaults(drop=0.05, duplicate=0.03, corrupt=0.02, delay=0.03)
    t = Transfer.create(faults, seed=seed, transport=transport)
    t.connect()
    assert t.stream(3000, timeout_s=120) == 3000
    assert t.executed == list(range(3000)), "every segment executed exactly once, in order"
    assert t.link.dropped > 100 and t.link.corrupted > 30  # the faults really happened
    assert t.host.stats.retransmissions > 0
    if transport == "serial":  # every corrupted frame was caught by the decoders, none slipped through
        caught = sum(d.dropped for d in t.link.decoders.values())
        assert caught >= t.link.corrupted


def test_sequence_numbers_wrap_past_8191() -> None:
    t = Transfer.create(LinkFaults(drop=0.02), seed=7)
    t.connect()
    assert t.stream(9000, duration_us=50, timeout_s=200) == 9000
    assert t.executed == [i % 8192 for i in range(9000)]


def test_window_is_closed_beyond_credit() -> None:
    t = Transfer.create(board=BoardConfig(queue_capacity=8))
    t.connect()
    for _ in range(8):
        t.host.send_segment(1, 40.0, 25_000, 1000, t.now)
    assert t.host.window() == 0
    with pytest.raises(LocalProtocolError, match="no credit"):
        t.host.send_segment(1, 40.0, 25_000, 1000, t.now)


def test_a_lost_ack_that_would_reopen_the_window_is_recovered_by_a_probe() -> None:
    """Credit 0 and nothing in flight: no timeout runs, so only the zero-window probe can recover."""
    t = Transfer.create(board=BoardConfig(queue_capacity=8))
    t.connect()
    for _ in range(8):
        t.host.send_segment(1, 40.0, 25_000, 2000, t.now)
    t.host.command(Start, t.now)
    assert t.run_until(lambda: t.host.window() == 0 and t.host.in_flight == 0, 1.0)  # all queued, credit 0
    send = t.link.send

    def lose_acks(now: float, to_board: bool, messages: list) -> None:  # type: ignore[type-arg]
        send(now, to_board, [m for m in messages if to_board or not isinstance(m, Ack)])

    t.link.send = lose_acks  # type: ignore[method-assign]
    assert t.run_until(lambda: not t.board.queue, 1.0)  # the board worked its queue off; every ACK was lost
    t.run_until(lambda: False, 0.01)  # and the one it sent 2 ms after the last segment
    assert t.host.window() == 0 and t.host.state is HostState.READY
    t.link.send = send  # type: ignore[method-assign]
    assert t.run_until(lambda: t.host.window() == 8, 0.5)


def test_watchdog_stops_the_board_when_the_host_goes_silent() -> None:
    t = Transfer.create(board=BoardConfig(watchdog_ms=200))
    t.connect()
    t.stream(20, duration_us=100_000, timeout_s=0.05)  # long segments: still running after this
    assert t.run_until(lambda: t.board.state is BoardState.RUNNING, 1.0)
    t.host_alive = False
    silent_from = t.now
    assert t.run_until(lambda: t.board.state is BoardState.FAULT, 1.0)
    # T after the board's last valid host frame, which came at most one heartbeat (T/4) before
    assert 0.2 - 0.05 <= t.now - silent_from <= 0.2 + 2 * t.step_s
    assert t.board.faults & Faults.WATCHDOG
    assert t.board.current_segment() is None  # excitation off
    assert not t.board.queue


def test_host_heartbeats_keep_the_watchdog_quiet() -> None:
    t = Transfer.create(board=BoardConfig(watchdog_ms=100))
    t.connect()
    t.host.command(Start, t.now)
    t.run_until(lambda: t.board.state is BoardState.RUNNING, 1.0)
    t.run_until(lambda: False, 2.0)  # two seconds of an idle but running board
    assert t.board.state is BoardState.RUNNING


def test_board_reset_is_reported_and_nothing_is_resent_into_the_new_boot() -> None:
    t = Transfer.create()
    t.connect()
    t.stream(30, duration_us=20_000, timeout_s=0.05)
    assert t.host.in_flight or t.board.queue
    # the board resets: a new session with a new boot id, nothing queued
    t.board = type(t.board)(t.board.config, boot_id=0x5678)
    t.board.receive(GetInfo(1, 1, 0), t.now)  # hears the host again
    assert t.run_until(lambda: any(isinstance(e, BoardReset) for e in t.host_events), 2.0)
    reset = next(e for e in t.host_events if isinstance(e, BoardReset))
    assert (reset.old_boot_id, reset.new_boot_id) == (0x1234, 0x5678)
    assert any(isinstance(e, StreamAborted) for e in t.host_events)
    t.run_until(lambda: t.host.ready, 2.0)
    t.run_until(lambda: False, 0.5)
    assert t.board.stats.segments_accepted == 0, "no old segment was resent into the new boot"
    assert t.host.next_seq == 0  # the new boot numbers from 0


def test_estop_stops_everything_and_latches() -> None:
    t = Transfer.create()
    t.connect()
    t.stream(50, duration_us=50_000, timeout_s=0.1)
    t.run_until(lambda: t.board.state is BoardState.RUNNING, 1.0)
    frame = t.host.estop(t.now)
    assert t.host.outgoing()[0] == frame  # ahead of everything queued
    t.board.receive(frame, t.now)
    assert t.board.state is BoardState.ESTOP
    assert t.board.current_segment() is None and not t.board.queue
    assert t.host.window() == 0
    t.run_until(lambda: t.host.status is not None and t.host.status.state is BoardState.ESTOP, 1.0)
    aborts = [e for e in t.host_events if isinstance(e, StreamAborted)]
    assert aborts and aborts[-1].cause is AbortCause.ESTOP  # typed: the reason's words are for people
    # latched: START is refused until CLEAR_FAULT
    t.host.command(Start, t.now)
    assert t.run_until(lambda: any(isinstance(e, CommandFailed) for e in t.host_events), 1.0)
    failed = next(e for e in t.host_events if isinstance(e, CommandFailed))
    assert failed.command is Start and failed.reason == "STATE"
    t.host.command(ClearFault, t.now)
    assert t.run_until(lambda: t.board.state is BoardState.IDLE, 1.0)
    # and the stream resumes where the board's count stands
    t.run_until(lambda: t.host.window() > 0, 1.0)
    assert t.stream(10, duration_us=100) == 10
    assert t.executed[-10:] == list(range(t.executed[-1] - 9, t.executed[-1] + 1))


def test_hold_resume_and_stop() -> None:
    t = Transfer.create()
    t.connect()
    t.stream(40, duration_us=20_000, timeout_s=0.05)
    t.run_until(lambda: t.board.state is BoardState.RUNNING, 1.0)
    t.host.command(Hold, t.now)
    t.run_until(lambda: t.board.state is BoardState.HOLD, 1.0)
    held_at = len(t.executed)
    t.run_until(lambda: False, 0.3)
    assert len(t.executed) == held_at, "nothing executes while held"
    t.host.command(Resume, t.now)
    t.run_until(lambda: t.board.state is BoardState.RUNNING, 1.0)
    t.run_until(lambda: len(t.executed) > held_at + 2, 1.0)
    t.host.command(Stop, t.now)
    t.run_until(lambda: t.board.state is BoardState.IDLE, 1.0)
    assert not t.board.queue
    assert t.run_until(lambda: sum(isinstance(e, CommandConfirmed) for e in t.host_events) == 4, 1.0)
    confirmed = [e.command for e in t.host_events if isinstance(e, CommandConfirmed)]
    assert confirmed == [Start, Hold, Resume, Stop]
    assert [e.cause for e in t.host_events if isinstance(e, StreamAborted)] == [AbortCause.STOPPED]
    assert t.executed == sorted(set(t.executed)), "no segment twice"


def test_commands_survive_a_lossy_link() -> None:
    t = Transfer.create(LinkFaults(drop=0.3), seed=11)
    t.connect()
    for command, state in ((Start, BoardState.RUNNING), (Hold, BoardState.HOLD), (Resume, BoardState.RUNNING)):
        t.host.command(command, t.now)
        assert t.run_until(lambda s=state: t.board.state is s, 3.0)
    assert t.run_until(lambda: sum(isinstance(e, CommandConfirmed) for e in t.host_events) == 3, 3.0)
    confirmed = [e.command for e in t.host_events if isinstance(e, CommandConfirmed)]
    assert confirmed == [Start, Hold, Resume]


def test_invalid_commands_are_refused_in_each_state() -> None:
    t = Transfer.create()
    t.connect()
    for command in (Hold, Resume):  # nothing to hold or resume in IDLE
        t.host.command(command, t.now)
    t.run_until(lambda: sum(isinstance(e, CommandFailed) for e in t.host_events) == 2, 1.0)
    assert [e.command for e in t.host_events if isinstance(e, CommandFailed)] == [Hold, Resume]


def test_segment_outside_the_board_limits_is_rejected() -> None:
    t = Transfer.create(board=BoardConfig(sectors=3, max_amplitude_v=50.0))
    t.connect()
    t.host.send_segment(4, 40.0, 25_000, 1000, t.now)  # sector 4 of 3
    assert t.run_until(lambda: any(isinstance(e, Rejected) for e in t.host_events), 1.0)
    rejected = next(e for e in t.host_events if isinstance(e, Rejected))
    assert rejected.nack.reason is NackReason.BAD_VALUE and rejected.nack.ref == 0


def test_board_fault_is_reported_and_clears_only_when_gone() -> None:
    t = Transfer.create()
    t.connect()
    t.stream(20, duration_us=50_000, timeout_s=0.05)
    t.board_events += t.board.raise_fault(FaultCode.OVERCURRENT, t.now)
    assert t.board.state is BoardState.FAULT and t.board.current_segment() is None
    assert t.run_until(lambda: any(isinstance(e, BoardFaulted) for e in t.host_events), 1.0)
    t.host.command(ClearFault, t.now)
    assert t.run_until(lambda: any(isinstance(e, CommandFailed) for e in t.host_events), 1.0)
    assert t.board.state is BoardState.FAULT  # the over-current persists
    t.board.set_condition(FaultCode.OVERCURRENT, False)
    t.host.command(ClearFault, t.now)
    assert t.run_until(lambda: t.board.state is BoardState.IDLE, 1.0)
    assert t.board.faults == Faults.NONE


def test_duplicate_segments_execute_once() -> None:
    t = Transfer.create(LinkFaults(duplicate=0.5), seed=3)
    t.connect()
    assert t.stream(500) == 500
    assert t.executed == list(range(500))
    assert t.board.stats.duplicates > 100


def test_version_mismatch_is_refused_politely() -> None:
    board_v2 = BoardConfig(protocol=(2, 0))
    t = Transfer.create(board=board_v2)
    t.host.connect(t.now)
    assert t.run_until(lambda: any(isinstance(e, VersionMismatch) for e in t.host_events), 1.0)
    mismatch = next(e for e in t.host_events if isinstance(e, VersionMismatch))
    assert mismatch.board == (2, 0) and mismatch.host == PROTOCOL_VERSION
    assert t.host.state is HostState.INCOMPATIBLE and t.host.window() == 0
    # and a board refuses a host of another major version
    t2 = Transfer.create()
    t2.board.receive(GetInfo(1, 3, 0), 0.0)
    t2.board.outgoing()
    t2.board.receive(Segment(0, 1, 40.0, 25_000, 100), 0.0)
    nack = t2.board.outgoing()[0]
    assert nack.reason is NackReason.VERSION  # type: ignore[attr-defined]
    assert isinstance(t2.board.outgoing(), list)


def test_silent_board_is_a_lost_link() -> None:
    t = Transfer.create(host=HostConfig(board_silence_s=0.5))
    t.connect()
    t.stream(10, duration_us=100_000, timeout_s=0.02)
    t.link.faults.drop = 1.0  # unplugged
    assert t.run_until(lambda: t.host.state is HostState.LOST, 2.0)
    assert any(isinstance(e, LinkLost) for e in t.host_events)
    assert [e.cause for e in t.host_events if isinstance(e, StreamAborted)] == [AbortCause.LINK_LOST]
    # and the board, unfed, stops itself
    assert t.run_until(lambda: t.board.state is BoardState.FAULT, 2.0)


def test_sessions_ignore_messages_for_the_other_end() -> None:
    host = HostSession(1)
    assert host.receive(Segment(0, 1, 40.0, 25_000, 100), 0.0) == []
    t = Transfer.create()
    assert t.board.receive(Info(1, 0, 1, 0, 0, 3, 9), 0.0) == []
    assert t.board.next_deadline() == float("-inf") or t.board.tick(0.0) == []


def test_next_deadline_tells_when_to_tick() -> None:
    t = Transfer.create()
    t.connect()
    deadline = t.host.next_deadline()
    assert t.now <= deadline <= t.now + 0.2
    assert t.board.next_deadline() <= t.now + 0.2


def test_a_lost_session_has_no_deadline_until_it_connects_again() -> None:
    """A deadline in the past while nothing can be done made the daemon's robot task a busy loop."""
    t = Transfer.create(host=HostConfig(board_silence_s=0.5))
    t.connect()
    t.link.faults.drop = 1.0
    assert t.run_until(lambda: t.host.state is HostState.LOST, 2.0)
    later = t.now + 10.0
    assert t.host.tick(later) == [] and t.host.outgoing() == []
    assert t.host.next_deadline() == float("inf")
    t.host.connect(later)
    assert later < t.host.next_deadline() < later + 1.0


def test_the_transport_going_away_loses_the_session_at_once_and_keeps_an_estop_for_later() -> None:
    t = Transfer.create()
    t.connect()
    t.stream(10, duration_us=100_000, timeout_s=0.02)
    t.host.estop(t.now)
    t.host.outgoing()  # it never got out: the adapter was pulled at that moment
    events = t.host.link_lost("the adapter went away", t.now)
    assert [type(e) for e in events] == [LinkLost, StreamAborted] and t.host.state is HostState.LOST
    assert t.host.link_lost("again", t.now) == []
    t.host.connect(t.now)
    assert t.run_until(lambda: t.board.state is BoardState.ESTOP, 2.0)  # repeated once connected again
