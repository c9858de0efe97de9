"""Pair segments (protocol 1.2): two neighbouring sectors at once, a SEGMENT variant whose frequency a
PAIR_FREQUENCY state command sets and each pair segment latches when the board receives it."""

from __future__ import annotations

import itertools
import random
from pathlib import Path
from typing import Any

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import firmware_protocol as fp
from firmware_protocol import (
    PROTOCOL_VERSION,
    TYPE_MASK,
    AnySegment,
    BoardConfig,
    BoardSession,
    BoardState,
    DecodeError,
    Estop,
    FaultCode,
    FieldError,
    Hold,
    HostSession,
    LocalProtocolError,
    Message,
    Nack,
    NackReason,
    PairFrequency,
    PairSegment,
    Segment,
    Start,
    Status,
    Stop,
    Truncate,
    decode_can,
    decode_frame,
    encode_can,
    encode_serial,
    message_class,
    seq_add,
    seq_diff,
)
from firmware_protocol.artefacts import dbc_signal_name
from firmware_protocol.can_codec import decode_payload
from firmware_protocol.session import (
    Acknowledged,
    CommandConfirmed,
    CommandFailed,
    LinkLost,
    Rejected,
    StateChanged,
    StreamAborted,
    Truncated,
)

from .harness import LinkFaults, Transfer
from .test_c_codec import GCC, describe, encoded, fp_check, run  # noqa: F401  (fp_check: the fixture)

HERE = Path(fp.__file__).parent
BOOT = 0x1234


def only(kind: type[Message], messages: list[Message]) -> list[Message]:
    return [m for m in messages if isinstance(m, kind)]


# --- the codecs -----------------------------------------------------------------------------------


def test_the_worked_example_of_the_spec_is_what_the_code_encodes() -> None:
    """PROTOCOL.md section 1.3 gives these bytes; they must be the codec's."""
    frequency = PairFrequency(5, 25_000)
    pair = PairSegment(seq=2, sector=3, amplitude_v=40.0, next_amplitude_v=20.0, duration_us=2_500)
    assert encode_can(frequency, 2) == (0x242, bytes.fromhex("05a86100"))
    assert encode_serial(frequency, 2) == bytes.fromhex("120205a861004b34c0c0")
    assert encode_can(pair, 2) == (0x0C2, bytes.fromhex("0200063264881300"))
    assert encode_serial(pair, 2) == bytes.fromhex("060202000632648813004933c0c0")
    spec = (HERE / "PROTOCOL.md").read_text(encoding="utf-8")
    for text in ("`05 A8 61 00`", "`12 02 05 A8 61 00 4B 34 C0 C0`", "`02 00 06 32 64 88 13 00`",
                 "`06 02 02 00 06 32 64 88 13 00 49 33 C0 C0`", "`0x242`"):  # fmt: skip
        assert text in spec.replace("\n", " "), text
    assert pair.next_sector(4) == 4 and pair.next_sector(3) == 1  # neighbours, m and 1 included
    assert PairSegment.size() == Segment.size() == 8 and PairSegment.TYPE is Segment.TYPE
    assert PairFrequency.size() == 4 and PairFrequency in fp.messages.STATE_COMMANDS


def test_the_sector_field_picks_the_variant_and_names_stay_unique() -> None:
    assert fp.BY_TYPE[fp.MessageType.SEGMENT] is Segment  # existing users of BY_TYPE keep their class
    assert fp.BY_NAME["PAIR_SEGMENT"] is PairSegment and fp.BY_NAME["PAIR_FREQUENCY"] is PairFrequency
    assert len(fp.BY_NAME) == len(fp.MESSAGE_CLASSES) and PairSegment not in fp.BY_TYPE.values()
    _, single = encode_can(Segment(1, 3, 40.0, 25_000, 2_500), 0)
    _, pair = encode_can(PairSegment(1, 3, 40.0, 20.0, 2_500), 0)
    assert message_class(6, single) is Segment and message_class(6, pair) is PairSegment
    assert message_class(0x12, bytes(4)) is PairFrequency and message_class(0x13, b"") is None
    with pytest.raises(FieldError, match="PairSegment.variant must be from 0 to 0"):
        PairSegment(1, 3, 40.0, 20.0, 2_500, variant=1)
    with pytest.raises(FieldError, match="PairFrequency.frequency_hz must be from 1"):
        PairFrequency(1, 0)
    with pytest.raises(DecodeError, match="PAIR_SEGMENT has 8 data bytes, not 7"):
        decode_can(0x0C0, pair[:7])
    with pytest.raises(DecodeError, match="PAIR_FREQUENCY has 4 data bytes, not 3"):
        decode_can(0x240, bytes(3))


@st.composite
def pair_segments(draw: st.DrawFn) -> PairSegment:
    return PairSegment(
        seq=draw(st.integers(0, 8191)),
        sector=draw(st.integers(1, 15)),
        amplitude_v=draw(st.integers(0, 1023)) / 10,
        next_amplitude_v=draw(st.integers(0, 1023)) / 10,
        duration_us=draw(st.integers(1, (1 << 20) - 1)),
    )


pair_frequencies = st.builds(PairFrequency, command=st.integers(0, 255), frequency_hz=st.integers(1, (1 << 17) - 1))
new_messages = st.one_of(pair_segments(), pair_frequencies)


@settings(max_examples=400, deadline=None)
@given(message=new_messages, node=st.integers(0, 31), reserved=st.integers(0, 7))
def test_both_messages_round_trip_on_can_and_serial(message: Message, node: int, reserved: int) -> None:
    arbitration_id, data = encode_can(message, node)
    assert arbitration_id >> 5 == message.TYPE and len(data) == message.size()
    assert decode_can(arbitration_id, data) == (node, message)
    serial = encode_serial(message, node)
    assert fp.SerialDecoder().feed(serial) == [(node, message)]
    assert decode_frame(serial[:-2]) == (node, message)
    if isinstance(message, PairSegment):  # bits 61-63 are reserved: a later minor version may use them
        noisy = (int.from_bytes(data, "little") | reserved << 61).to_bytes(8, "little")
        assert decode_can(arbitration_id, noisy) == (node, message)


@settings(max_examples=300, deadline=None)
@given(pair=pair_segments())
def test_a_receiver_of_1_1_finds_every_pair_segment_invalid(pair: PairSegment) -> None:
    """Read with SEGMENT's own layout, as a 1.0 or 1.1 board reads type 0x06, the sector is 0: invalid."""
    _, data = encode_can(pair, 1)
    with pytest.raises(DecodeError, match="Segment.sector must be from 1 to 15, not 0"):
        decode_payload(Segment, data)


@pytest.fixture(scope="module")
def dbc() -> cantools.database.can.Database:
    return cantools.database.load_file(str(HERE / "piezod.dbc"), frame_id_mask=TYPE_MASK)


def _signals(message: Message) -> dict[str, Any]:
    return {dbc_signal_name(type(message), name): value for name, value in message.values().items()}


@settings(max_examples=200, deadline=None)
@given(message=new_messages, node=st.integers(0, 30))
def test_cantools_decodes_and_encodes_both_messages(
    dbc: cantools.database.can.Database, message: Message, node: int
) -> None:
    arbitration_id, data = encode_can(message, node)
    frame = dbc.get_message_by_frame_id(arbitration_id)
    assert frame.name == message.TYPE.name  # PAIR_SEGMENT is SEGMENT, multiplexed by its sector signal
    decoded = frame.decode(data)
    expected = _signals(message)
    assert set(decoded) == set(expected)
    for name, value in expected.items():
        assert decoded[name] == pytest.approx(value, abs=1e-9), name
    assert frame.encode(expected) == data


@pytest.mark.skipif(GCC is None, reason="gcc is not installed, so the C codec cannot be compiled")
def test_the_c_codec_round_trips_both_messages(fp_check: Path) -> None:  # noqa: F811
    rng = random.Random(12)
    messages: list[Message] = [PairFrequency(5, 25_000), PairSegment(2, 3, 40.0, 20.0, 2_500)]
    for _ in range(200):
        messages.append(PairSegment(rng.randrange(8192), rng.randint(1, 15), rng.randrange(1024) / 10,
                                    rng.randrange(1024) / 10, rng.randint(1, (1 << 20) - 1)))  # fmt: skip
        messages.append(PairFrequency(rng.randrange(256), rng.randint(1, (1 << 17) - 1)))
    commands, expected = [], []
    for index, message in enumerate(messages):
        node = index % 32
        arbitration_id, data = encode_can(message, node)
        raws = " ".join(f"{spec.name}={raw}" for spec, raw in zip(message.LAYOUT, message.raw(), strict=True))
        commands += [f"encode {message.NAME} {node} {raws}", f"can {arbitration_id} {data.hex()}"]
        commands.append(f"serial {encode_serial(message, node).hex()}")
        expected += [encoded(message, node), describe(node, message), describe(node, message)]
    # the C code of the variant is no wire type: a serial frame of type 0x46 is an unknown type
    body = bytes((0x46, 2)) + bytes.fromhex("0200063264881300")
    frame = body + fp.crc16(body).to_bytes(2, "big")
    with pytest.raises(DecodeError, match="unknown message type 0x46"):
        decode_frame(frame)
    commands.append(f"serial {frame.hex()}c0c0")
    expected.append("DROP decode")
    # a single SEGMENT struct with sector 0 is refused: the variant is chosen by its own code
    commands.append("encode SEGMENT 1 seq=2 sector=0 amplitude_v=0 frequency_hz=0 duration_us=1")
    expected.append("ERR -3")
    assert run(fp_check, commands) == expected


def test_senders_order_pair_segments_among_segments_and_before_a_later_truncate() -> None:
    """The reason PAIR_SEGMENT is a SEGMENT variant: the outbox sorts by type, keeping segments in order."""
    t = direct(BoardConfig())
    set_frequency(t, 25_000)
    t.host.send_segment(1, 40.0, 25_000, 1_000, t.now)
    t.host.send_pair_segment(1, 40.0, 20.0, 1_000, t.now)
    t.host.send_segment(2, 40.0, 25_000, 1_000, t.now)
    t.host.send_pair_segment(2, 40.0, 20.0, 1_000, t.now)
    t.host.truncate(3, t.now)
    out = [m for m in t.host.outgoing() if isinstance(m, Segment | PairSegment | Truncate)]
    assert [type(m) for m in out] == [Segment, PairSegment, Segment, PairSegment, Truncate]
    assert [m.seq for m in out[:4]] == [0, 1, 2, 3]  # type: ignore[union-attr]


# --- the board --------------------------------------------------------------------------------------


def pair(seq: int, sector: int = 1, amplitude_v: float = 40.0, next_amplitude_v: float = 20.0) -> PairSegment:
    return PairSegment(seq, sector, amplitude_v, next_amplitude_v, 1_000)


def single(seq: int, tag: int = 0) -> Segment:
    return Segment(seq, 1, 40.0, 25_000 + tag, 1_000)


def board(protocol: tuple[int, int] = PROTOCOL_VERSION, **config: Any) -> BoardSession:
    return BoardSession(BoardConfig(protocol=protocol, **config), boot_id=BOOT)


@pytest.mark.parametrize("protocol", [(1, 0), (1, 1)])
def test_an_older_board_drops_both_unanswered_and_never_queues_a_pair_segment(protocol: tuple[int, int]) -> None:
    b = board(protocol)
    b.receive(Start(1), 0.0)
    b.outgoing()
    received = b.stats.frames_received
    assert b.receive(PairFrequency(2, 25_000), 0.0) == []
    assert b.receive(pair(0), 0.0) == []
    assert not b.queue and not b.early and b.expected_seq == 0 and b.current_segment() is None
    assert b.outgoing() == [] and b.tick(0.01) == [] and b.outgoing() == []  # not even a NACK later
    assert b.stats.frames_received == received and b.stats.too_new == 2  # counted as frames it cannot take
    assert b.pair_frequency_hz is None
    b.receive(single(0), 0.0)  # and single segments go on as before, numbered from 0
    assert [s.seq for s in b.queue] == [0]


def test_a_pair_segment_before_any_pair_frequency_is_refused() -> None:
    b = board()
    b.receive(pair(0), 0.0)
    assert b.outgoing() == [Nack(0, 0, NackReason.BAD_VALUE, BOOT & 0xFF)]
    assert not b.queue and b.stats.rejected == 1


def test_each_pair_segment_runs_at_the_frequency_it_was_received_with() -> None:
    b = board()
    b.receive(PairFrequency(1, 20_000), 0.0)
    b.receive(pair(0), 0.0)
    b.receive(PairFrequency(2, 30_000), 0.0)
    b.receive(pair(1, sector=3, amplitude_v=0.0), 0.0)  # 0 V: sector 3 not excited, only sector 1
    b.receive(single(2, tag=1), 0.0)
    assert b.pair_frequency_hz == 30_000
    assert [b.frequency_hz_of(s) for s in b.queue] == [20_000, 30_000, 25_001]
    b.receive(Start(3), 0.0)
    ran = []
    while (segment := b.current_segment()) is not None:
        ran.append((segment.seq, b.current_frequency_hz()))
        b.segment_finished(segment.seq, 0.0)
    assert ran == [(0, 20_000), (1, 30_000), (2, 25_001)]
    assert b.current_frequency_hz() is None
    with pytest.raises(LocalProtocolError, match="not queued"):
        b.frequency_hz_of(pair(0))


def test_a_pair_segment_kept_ahead_of_a_gap_has_latched_at_reception() -> None:
    b = board()
    b.receive(PairFrequency(1, 20_000), 0.0)
    b.receive(pair(1), 0.0)  # 0 is missing: 1 waits ahead of the gap
    assert set(b.early) == {1} and b.frequency_hz_of(b.early[1]) == 20_000
    b.receive(PairFrequency(2, 30_000), 0.0)
    b.receive(pair(0), 0.0)
    assert [(s.seq, b.frequency_hz_of(s)) for s in b.queue] == [(0, 30_000), (1, 20_000)]


@pytest.mark.parametrize("state", [BoardState.IDLE, BoardState.RUNNING, BoardState.HOLD])
def test_pair_frequency_is_a_state_command_that_changes_no_state(state: BoardState) -> None:
    b = board()
    if state is not BoardState.IDLE:
        b.receive(Start(1), 0.0)
    if state is BoardState.HOLD:
        b.receive(Hold(2), 0.0)
    b.outgoing()
    events = b.receive(PairFrequency(3, 40_000), 0.0)
    assert not any(isinstance(e, StateChanged) for e in events) and b.state is state
    out = b.outgoing()
    assert [type(m).__name__ for m in out] == ["Ack", "Status"] and out[0].command == 3  # type: ignore[attr-defined]
    b.receive(PairFrequency(3, 50_000), 0.0)  # a repeat of the counter: answered, not applied again
    assert b.pair_frequency_hz == 40_000 and only(fp.Ack, b.outgoing())
    b.receive(PairFrequency(4, 50_000), 0.0)
    assert b.pair_frequency_hz == 50_000


@pytest.mark.parametrize("frequency_hz", [999, 100_001, 131_071])
def test_a_pair_frequency_outside_the_limits_is_refused_and_changes_nothing(frequency_hz: int) -> None:
    b = board(min_frequency_hz=1_000, max_frequency_hz=100_000)
    b.receive(PairFrequency(1, 1_000), 0.0)
    b.outgoing()
    b.receive(PairFrequency(2, frequency_hz), 0.0)
    assert b.outgoing() == [Nack(2, 1, NackReason.BAD_VALUE, BOOT & 0xFF)]
    assert b.pair_frequency_hz == 1_000


@pytest.mark.parametrize("stopped", ["estop", "fault"])
def test_in_estop_or_fault_both_are_refused_with_state(stopped: str) -> None:
    b = board()
    b.receive(PairFrequency(1, 25_000), 0.0)
    if stopped == "estop":
        b.receive(Estop(1), 0.0)
    else:
        b.raise_fault(FaultCode.OVERCURRENT, 0.0)
    b.outgoing()
    b.receive(PairFrequency(2, 30_000), 0.0)
    b.receive(pair(0), 0.0)
    assert b.outgoing() == [Nack(2, 1, NackReason.STATE, BOOT & 0xFF), Nack(0, 0, NackReason.STATE, BOOT & 0xFF)]
    assert b.pair_frequency_hz == 25_000 and not b.queue


def test_the_pair_frequency_outlives_stop_and_estop_but_not_a_reset() -> None:
    b = board()
    b.receive(PairFrequency(1, 25_000), 0.0)
    b.receive(Stop(2), 0.0)
    b.receive(Estop(1), 0.0)
    b.receive(fp.ClearFault(3), 0.0)
    assert b.state is BoardState.IDLE and b.pair_frequency_hz == 25_000
    assert board().pair_frequency_hz is None  # a new boot has none


@pytest.mark.parametrize(
    ("segment", "accepted"),
    [
        (pair(0, sector=3), True),
        (pair(0, sector=4), False),  # sector above INFO.sectors
        (pair(0, amplitude_v=60.0, next_amplitude_v=60.0), True),
        (pair(0, amplitude_v=60.1), False),
        (pair(0, next_amplitude_v=60.1), False),
        (pair(0, amplitude_v=0.0, next_amplitude_v=0.0), True),
    ],
)
def test_a_pair_segment_is_validated_like_a_segment(segment: PairSegment, accepted: bool) -> None:
    b = board(sectors=3, max_amplitude_v=60.0)
    b.receive(PairFrequency(1, 25_000), 0.0)
    b.outgoing()
    b.receive(segment, 0.0)
    nacks = only(Nack, b.outgoing())
    assert (list(b.queue) == [segment]) is accepted
    assert nacks == ([] if accepted else [Nack(0, 0, NackReason.BAD_VALUE, BOOT & 0xFF)])


@settings(max_examples=150, deadline=None)
@given(
    steps=st.lists(
        st.one_of(st.tuples(st.just("frequency"), st.integers(500, 120_000)), st.tuples(st.just("pair"), st.just(0))),
        max_size=40,
    )
)
def test_every_queued_pair_segment_keeps_the_frequency_in_force_at_its_reception(steps: list[tuple[str, int]]) -> None:
    b = board(min_frequency_hz=1_000, max_frequency_hz=100_000)
    counter, seq = itertools.count(1), 0
    in_force: int | None = None
    expected: list[int] = []
    for kind, value in steps:
        if kind == "frequency":
            b.receive(PairFrequency(next(counter), value), 0.0)
            if 1_000 <= value <= 100_000:
                in_force = value
        else:
            b.receive(pair(seq), 0.0)
            if in_force is not None:  # otherwise refused, and the number stays expected
                expected.append(in_force)
                seq += 1
    assert b.pair_frequency_hz == in_force
    assert [b.frequency_hz_of(s) for s in b.queue] == expected


# --- the host ----------------------------------------------------------------------------------------


def direct(config: BoardConfig) -> Transfer:
    t = Transfer.create(board=config)
    t.connect()
    t.run_until(lambda: False, 0.01)
    return t


def set_frequency(t: Transfer, frequency_hz: int) -> int:
    counter = t.host.set_pair_frequency(frequency_hz, t.now)
    assert t.run_until(lambda: t.host.pair_frequency_hz == frequency_hz and not t.host.pair_frequency_pending, 1.0)
    assert CommandConfirmed(PairFrequency, counter) in t.host_events
    return counter


@pytest.mark.parametrize("protocol", [(1, 0), (1, 1)])
def test_a_host_sends_neither_to_an_older_board(protocol: tuple[int, int]) -> None:
    t = Transfer.create(board=BoardConfig(protocol=protocol))
    assert not t.host.supports_pairs  # not connected yet
    t.connect()
    assert not t.host.supports_pairs and t.host.window() > 0
    with pytest.raises(LocalProtocolError, match="before 1.2"):
        t.host.send_pair_segment(1, 40.0, 20.0, 1_000, t.now)
    with pytest.raises(LocalProtocolError, match="before 1.2"):
        t.host.set_pair_frequency(25_000, t.now)
    with pytest.raises(LocalProtocolError, match="set_pair_frequency"):
        t.host.command(PairFrequency, t.now)
    assert t.host.next_seq == 0 and t.host.in_flight == 0 and t.host.outgoing() == []


def test_the_host_keeps_the_rules_of_the_pair_frequency() -> None:
    t = direct(BoardConfig())
    assert t.host.supports_pairs and t.host.pair_frequency_hz is None
    with pytest.raises(LocalProtocolError, match="no pair frequency"):
        t.host.send_pair_segment(1, 40.0, 20.0, 1_000, t.now)
    t.host.set_pair_frequency(25_000, t.now)
    assert t.host.pair_frequency_pending and t.host.pair_frequency_hz is None
    with pytest.raises(LocalProtocolError, match="pending"):
        t.host.send_pair_segment(1, 40.0, 20.0, 1_000, t.now)
    t.host.send_segment(1, 40.0, 25_000, 1_000, t.now)  # single segments need no pair frequency
    assert t.run_until(lambda: t.host.pair_frequency_hz == 25_000, 1.0)
    seq = t.host.send_pair_segment(1, 40.0, 20.0, 1_000, t.now)
    assert seq == 1 and t.host.in_flight >= 1  # segment 0 may be acknowledged already, with the command
    with pytest.raises(LocalProtocolError, match="not acknowledged"):
        t.host.set_pair_frequency(30_000, t.now)  # pair segment 1 might still take the new one
    assert t.run_until(lambda: t.host.in_flight == 0, 1.0)
    assert [e for e in t.host_events if isinstance(e, Acknowledged)][-1].seq == 1
    set_frequency(t, 30_000)
    with pytest.raises(FieldError):
        t.host.set_pair_frequency(0, t.now)


def test_a_refused_pair_frequency_fails_the_command_and_keeps_the_one_before() -> None:
    t = direct(BoardConfig(max_frequency_hz=100_000))
    set_frequency(t, 25_000)
    counter = t.host.set_pair_frequency(120_000, t.now)
    assert t.run_until(lambda: not t.host.pair_frequency_pending, 1.0)
    assert CommandFailed(PairFrequency, counter, "BAD_VALUE") in t.host_events
    assert t.host.pair_frequency_hz == 25_000 == t.board.pair_frequency_hz
    assert not any(isinstance(e, StreamAborted) for e in t.host_events)


def test_a_board_reset_makes_the_host_forget_the_pair_frequency() -> None:
    t = direct(BoardConfig())
    set_frequency(t, 25_000)
    t.board = BoardSession(t.board.config, boot_id=0x5678)
    t.board.receive(fp.GetInfo(1, *PROTOCOL_VERSION), t.now)
    assert t.run_until(lambda: t.host.boot_id == 0x5678 and t.host.ready, 2.0)
    assert t.host.pair_frequency_hz is None
    with pytest.raises(LocalProtocolError, match="no pair frequency"):
        t.host.send_pair_segment(1, 40.0, 20.0, 1_000, t.now)


def test_a_pair_frequency_never_confirmed_leaves_it_unknown() -> None:
    t = direct(BoardConfig())
    set_frequency(t, 25_000)
    deliver = t.link.send

    def lose_acks(now: float, to_board: bool, messages: list[Message]) -> None:
        deliver(now, to_board, [m for m in messages if to_board or not isinstance(m, fp.Ack)])

    t.link.send = lose_acks  # type: ignore[method-assign]
    counter = t.host.set_pair_frequency(30_000, t.now)
    assert t.run_until(lambda: any(isinstance(e, CommandFailed) for e in t.host_events), 3.0)
    assert CommandFailed(PairFrequency, counter, "no confirmation from the board") in t.host_events
    assert t.board.pair_frequency_hz == 30_000 and t.host.pair_frequency_hz is None  # applied, never told


# --- streams of both kinds ---------------------------------------------------------------------------


def send_mixed(t: Transfer, rng: random.Random, count: int, tags: itertools.count[int]) -> list[tuple[AnySegment, int]]:
    """Up to ``count`` segments, single or pair at random; each with the frequency it must run at."""
    sent: list[tuple[AnySegment, int]] = []
    for _ in range(min(count, t.host.window())):
        tag = next(tags)
        duration_us = rng.choice((300, 600, 1_000))
        if rng.random() < 0.5 and not t.host.pair_frequency_pending and t.host.pair_frequency_hz is not None:
            seq = t.host.send_pair_segment(1 + tag % 3, (tag % 600) / 10, 20.0, duration_us, t.now)
            sent.append((PairSegment(seq, 1 + tag % 3, (tag % 600) / 10, 20.0, duration_us), t.host.pair_frequency_hz))
        else:
            seq = t.host.send_segment(1 + tag % 3, 40.0, 1_000 + tag % 90_000, duration_us, t.now)
            sent.append((Segment(seq, 1 + tag % 3, 40.0, 1_000 + tag % 90_000, duration_us), 1_000 + tag % 90_000))
    return sent


def executed(t: Transfer) -> list[tuple[AnySegment, int]]:
    return list(zip(t.executed_segments, t.executed_frequencies_hz, strict=True))


@pytest.mark.parametrize(("transport", "seed"), [("serial", 1), ("can", 2), ("serial", 3)])
def test_a_mixed_stream_on_a_lossy_link_executes_in_sequence_order_exactly_once(transport: str, seed: int) -> None:
    """Single and pair segments interleaved, the pair frequency changed between bursts, frames lost,
    duplicated and reordered: everything runs once, in order, each pair at the frequency it was sent for."""
    faults = LinkFaults(drop=0.05, duplicate=0.03, delay=0.03)
    t = Transfer.create(faults, seed=seed, transport=transport)
    t.connect()
    rng, tags = random.Random(seed), itertools.count()
    intended: list[tuple[AnySegment, int]] = []
    t.host.command(Start, t.now)
    changes = 0
    while len(intended) < 1_500:
        assert t.now < 60.0, "the stream did not complete"
        if rng.random() < 0.05:
            intended += send_mixed(t, rng, rng.randint(1, 20), tags)
        no_pair_unacked = not any(isinstance(s, PairSegment) for s, _ in intended[len(intended) - t.host.in_flight :])
        if no_pair_unacked and not t.host.pair_frequency_pending and rng.random() < 0.01:
            t.host.set_pair_frequency(rng.randint(1_000, 100_000), t.now)
            changes += 1
        t.step()
        assert not any(isinstance(e, StreamAborted | CommandFailed | LinkLost | Rejected) for e in t.host_events)
    assert t.run_until(lambda: len(t.executed) >= len(intended) and t.host.in_flight == 0, 30.0)
    assert executed(t) == intended
    assert [s.seq for s, _ in intended] == [i % 8192 for i in range(len(intended))]
    pairs = sum(isinstance(s, PairSegment) for s, _ in intended)
    assert 300 < pairs < len(intended) - 300 and changes > 10
    assert t.link.dropped > 50 and t.host.stats.retransmissions > 0


def test_a_lost_pair_segment_is_resent_and_runs_once_at_its_frequency() -> None:
    t = direct(BoardConfig())
    set_frequency(t, 25_000)
    deliver = t.link.send
    lost: list[int] = []

    def lose_pair_1_once(now: float, to_board: bool, messages: list[Message]) -> None:
        keep = []
        for m in messages:
            if isinstance(m, PairSegment) and m.seq == 1 and not lost:
                lost.append(m.seq)
                continue
            keep.append(m)
        deliver(now, to_board, keep)

    t.link.send = lose_pair_1_once  # type: ignore[method-assign]
    t.host.send_segment(1, 40.0, 20_000, 1_000, t.now)
    t.host.send_pair_segment(2, 40.0, 10.0, 1_000, t.now)
    t.host.send_pair_segment(3, 30.0, 10.0, 1_000, t.now)
    t.host.send_segment(1, 40.0, 21_000, 1_000, t.now)
    t.host.command(Start, t.now)
    assert t.run_until(lambda: len(t.executed) == 4 and t.host.in_flight == 0, 2.0)
    assert lost == [1] and t.host.stats.retransmissions >= 1
    assert t.executed == [0, 1, 2, 3] and t.executed_frequencies_hz == [20_000, 25_000, 25_000, 21_000]


def test_truncate_with_pair_segments_in_flight_behaves_as_with_segments() -> None:
    """Cut pair segments are never sent again, numbering resumes after the last kept, and the pair
    segments kept run at the frequency they were sent with, even when the host changes it after the cut."""
    t = direct(BoardConfig())
    set_frequency(t, 25_000)
    for _ in range(30):
        t.host.send_pair_segment(1, 40.0, 20.0, 20_000, t.now)
    t.host.command(Start, t.now)
    deliver = t.link.send
    sent: list[AnySegment] = []

    def lose_from_20(now: float, to_board: bool, messages: list[Message]) -> None:
        sent.extend(m for m in messages if isinstance(m, Segment | PairSegment))
        deliver(now, to_board, [m for m in messages if not (isinstance(m, PairSegment) and m.seq >= 20)])

    t.link.send = lose_from_20  # type: ignore[method-assign]
    assert t.run_until(lambda: t.host.stats.retransmissions > 0, 2.0)  # 20 was resent: it was owed
    counter = t.host.truncate(20, t.now)
    assert t.host.in_flight == 0 and t.host.window() == 0 and t.host.next_seq == 20
    with pytest.raises(LocalProtocolError, match="no credit"):
        t.host.send_pair_segment(1, 40.0, 20.0, 1_000, t.now)
    sent.clear()
    t.link.send = deliver  # type: ignore[method-assign]
    assert t.run_until(lambda: any(isinstance(e, Truncated) for e in t.host_events), 1.0)
    t.run_until(lambda: False, 1.0)  # long enough for any timeout or NACK to bring an old one back
    assert [s.seq for s in sent if s.seq >= 20] == [], "a pair segment cut was sent again"
    assert Truncated(20, 19, counter) in t.host_events
    set_frequency(t, 30_000)  # nothing unacknowledged now: the kept ones latched 25 000 long ago
    assert t.host.send_pair_segment(2, 10.0, 10.0, 1_000, t.now) == 20
    assert t.host.send_segment(3, 10.0, 12_345, 1_000, t.now) == 21
    assert t.run_until(lambda: len(t.executed) == 22, 2.0)
    assert t.executed == list(range(22))
    assert t.executed_frequencies_hz == [25_000] * 20 + [30_000, 12_345]


@pytest.mark.parametrize(("transport", "seed"), [("serial", 7), ("can", 8)])
def test_truncations_of_mixed_streams_on_a_lossy_link_execute_the_intended_sequence(transport: str, seed: int) -> None:
    """As test_truncate's exactly-once test, with pair segments among the segments cut and kept."""
    t = Transfer.create(LinkFaults(drop=0.05), seed=seed, transport=transport)
    t.connect()
    set_frequency(t, 25_000)
    rng, tags = random.Random(seed), itertools.count()
    intended: list[tuple[AnySegment, int]] = []
    t.host.command(Start, t.now)
    pending = False
    truncations = seen = 0
    while truncations < 30:
        assert t.now < 60.0, "the truncations did not complete"
        if rng.random() < 0.05:
            intended += send_mixed(t, rng, rng.randint(1, 20), tags)
        if not pending and rng.random() < 0.004:
            t.host.truncate(seq_add(t.host.next_seq, -rng.randint(0, 40)), t.now)
            pending = True
        t.step()
        for event in t.host_events[seen:]:
            assert not isinstance(event, StreamAborted | CommandFailed | LinkLost), event
            if isinstance(event, Truncated):
                pending = False
                truncations += 1
                while intended and seq_diff(intended[-1][0].seq, event.kept_seq) > 0:
                    intended.pop()
        seen = len(t.host_events)
    assert t.run_until(lambda: len(t.executed_segments) >= len(intended) and t.host.in_flight == 0, 30.0)
    assert executed(t) == intended, "every segment kept executed once, in order, and nothing cut"
    assert sum(isinstance(s, PairSegment) for s, _ in intended) > 50
    assert t.board.stats.too_new == 0 and t.host.stats.retransmissions > 0


def test_sessions_ignore_pair_messages_meant_for_the_other_end() -> None:
    host = HostSession(1)
    assert host.receive(pair(0), 0.0) == [] and host.receive(PairFrequency(1, 25_000), 0.0) == []
    b = board()
    assert b.receive(Status(BoardState.IDLE, fp.Faults.NONE, 0, 8191, 1, 0), 0.0) == []
