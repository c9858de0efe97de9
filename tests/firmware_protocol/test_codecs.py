"""Codecs: golden vectors, the DBC through cantools, round trips, garbage, bit flips, resynchronisation."""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path
from typing import Any

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import firmware_protocol as fp
from firmware_protocol import (
    BY_NAME,
    BY_TYPE,
    MESSAGE_CLASSES,
    TYPE_MASK,
    DecodeError,
    Direction,
    FieldError,
    LocalProtocolError,
    Message,
    ProtocolError,
    RemoteProtocolError,
    Segment,
    SerialDecoder,
    decode_can,
    decode_frame,
    encode_can,
    encode_serial,
)
from firmware_protocol.artefacts import dbc_signal_name
from firmware_protocol.messages import Faults
from firmware_protocol.serial_framing import DELIMITER, RESYNC

HERE = Path(fp.__file__).parent
VECTORS = json.loads((HERE / "vectors.json").read_text())["vectors"]


def vector_id(v: dict[str, Any]) -> str:
    return f"{v['message']}-{v['case']}"


def build(v: dict[str, Any]) -> Message:
    return BY_NAME[v["message"]](**v["fields"])


# --- golden vectors ---------------------------------------------------------------------------------


def test_vectors_cover_every_message_type_with_edges() -> None:
    names = [v["message"] for v in VECTORS]
    for cls in MESSAGE_CLASSES:
        assert names.count(cls.NAME) >= 5, cls.NAME
        cases = {v["case"] for v in VECTORS if v["message"] == cls.NAME}
        assert {"minimum", "maximum"} <= cases
    assert {v["node_id"] for v in VECTORS} >= {0, 7, 30, 31}


@pytest.mark.parametrize("vector", VECTORS, ids=vector_id)
def test_python_codec_matches_the_golden_vectors(vector: dict[str, Any]) -> None:
    message = build(vector)
    arbitration_id, data = encode_can(message, vector["node_id"])
    assert arbitration_id == vector["can_id"]
    assert data.hex() == vector["can_data"]
    assert encode_serial(message, vector["node_id"]).hex() == vector["serial"]
    assert decode_can(vector["can_id"], bytes.fromhex(vector["can_data"])) == (vector["node_id"], message)
    serial = bytes.fromhex(vector["serial"])
    assert serial[-2:] == b"\xc0\xc0" and 0xC0 not in serial[:-2]
    assert decode_frame(serial[:-2]) == (vector["node_id"], message)
    assert message.values() == vector["fields"]


@pytest.fixture(scope="module")
def dbc() -> cantools.database.can.Database:
    return cantools.database.load_file(str(HERE / "piezod.dbc"), frame_id_mask=TYPE_MASK)


def test_dbc_describes_every_message_with_units(dbc: cantools.database.can.Database) -> None:
    assert len(dbc.messages) == len(BY_TYPE)  # a variant is a multiplexed part of its type's message
    for cls in MESSAGE_CLASSES:
        message = dbc.get_message_by_name(cls.TYPE.name)
        assert message.length == cls.size()
        signals = [message.get_signal_by_name(dbc_signal_name(cls, f.name)) for f in cls.LAYOUT]
        if cls is BY_TYPE[cls.TYPE] and not message.is_multiplexed():
            assert [s.name for s in message.signals] == [f.name for f in cls.LAYOUT]
        for spec, signal in zip(cls.LAYOUT, signals, strict=True):
            assert signal.start == spec.start and signal.length == spec.bits
            assert signal.byte_order == "little_endian" and signal.is_signed == spec.signed
            assert math.isclose(signal.scale, 1 / spec.divisor)
            assert (signal.unit or "") == spec.unit
    assert dbc.get_message_by_name("SEGMENT").get_signal_by_name("amplitude_v").unit == "V"


def test_dbc_multiplexes_segment_by_its_sector_field(dbc: cantools.database.can.Database) -> None:
    """SEGMENT's signals for sector 1-15, PAIR_SEGMENT's (renamed, unique in the message) for sector 0."""
    segment = dbc.get_message_by_name("SEGMENT")
    assert segment.is_multiplexed()
    by_name = {s.name: s for s in segment.signals}
    assert by_name["sector"].is_multiplexer and by_name["seq"].multiplexer_ids is None
    assert (by_name["sector"].minimum, by_name["sector"].maximum) == (0, 15)
    for name in ("amplitude_v", "frequency_hz", "duration_us"):
        assert sorted(by_name[name].multiplexer_ids or []) == list(range(1, 16)), name
    pair = {dbc_signal_name(fp.PairSegment, f.name) for f in fp.PairSegment.LAYOUT} - {"seq", "sector"}
    assert pair == {"pair_sector", "pair_amplitude_v", "next_amplitude_v", "pair_duration_us"}
    for name in pair:
        assert by_name[name].multiplexer_ids == [0], name
    assert len(by_name) == len(segment.signals)  # signal names are unique
    assert not dbc.get_message_by_name("PAIR_FREQUENCY").is_multiplexed()  # a message of its own


@pytest.mark.parametrize("vector", VECTORS, ids=vector_id)
def test_cantools_decodes_and_encodes_every_vector_like_our_codec(
    dbc: cantools.database.can.Database, vector: dict[str, Any]
) -> None:
    cls = BY_NAME[vector["message"]]
    message = dbc.get_message_by_frame_id(vector["can_id"])
    assert message.name == cls.TYPE.name
    decoded = message.decode(bytes.fromhex(vector["can_data"]))
    signals = {dbc_signal_name(cls, name): value for name, value in vector["fields"].items()}
    assert set(decoded) == set(signals), "the multiplexer picks exactly the variant's signals"
    for name, expected in signals.items():
        got = decoded[name]
        got = str(got) if hasattr(got, "name") else got  # named choices
        if isinstance(expected, float) or isinstance(got, float):
            assert got == pytest.approx(expected, abs=1e-9), name
        else:
            assert got == expected, name
    assert message.encode(signals).hex() == vector["can_data"]


# --- construction ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"sector": 0}, r"Segment.sector must be from 1 to 15, not 0"),
        ({"sector": 16}, r"Segment.sector must be from 1 to 15"),
        ({"amplitude_v": 102.4}, r"Segment.amplitude_v must be from 0 to 102.3 V"),
        ({"amplitude_v": 40.05}, r"Segment.amplitude_v must be a multiple of 0.1 V"),
        ({"amplitude_v": -1.0}, r"Segment.amplitude_v must be from 0"),
        ({"frequency_hz": 131_072}, r"Segment.frequency_hz must be from 0 to 131071 Hz"),
        ({"frequency_hz": 25_000.5}, r"Segment.frequency_hz must be an integer"),
        ({"duration_us": 0}, r"Segment.duration_us must be from 1 to 1048575 us"),
        ({"duration_us": 1_048_576}, r"Segment.duration_us must be from 1"),
        ({"seq": 8192}, r"Segment.seq must be from 0 to 8191"),
        ({"seq": True}, r"Segment.seq must be a number, not bool"),
        ({"amplitude_v": math.nan}, r"must be finite"),
        ({"duration_us": "100"}, r"must be a number, not str"),
    ],
)
def test_fields_are_validated_when_a_message_is_built(kwargs: dict[str, Any], message: str) -> None:
    fields: dict[str, Any] = {"seq": 0, "sector": 1, "amplitude_v": 40.0, "frequency_hz": 25_000, "duration_us": 10}
    fields.update(kwargs)
    with pytest.raises(FieldError, match=message):
        Segment(**fields)


def test_requirements_of_segment_resolution_and_range() -> None:
    # 0.1 V or finer to at least 60 V, 1 Hz or finer to at least 100 kHz, 1 µs to at least 1 s
    assert Segment(0, 1, 60.0, 100_000, 1_000_000).amplitude_v == 60.0
    assert Segment(0, 1, 12.3, 1, 1).amplitude_v == 12.3
    assert fp.MAX_AMPLITUDE_V >= 60 and fp.MAX_FREQUENCY_HZ >= 100_000 and fp.MAX_SEGMENT_DURATION_US >= 1_000_000
    assert Segment.size() == 8


def test_enum_and_flag_fields() -> None:
    status = fp.Status(state=1, faults=0b101, queue_depth=3, done_seq=8191, boot_id=1, counter=0)
    assert status.state is fp.BoardState.RUNNING
    assert status.faults == Faults.WATCHDOG | Faults.OPEN_SECTOR
    with pytest.raises(FieldError, match="not a valid BoardState"):
        fp.Status(state=9, faults=0, queue_depth=0, done_seq=0, boot_id=0, counter=0)
    with pytest.raises(FieldError, match="NackReason"):
        fp.Nack(ref=1, command=0, reason=0, boot_lo=0)


def test_since_records_the_version_that_added_each_message() -> None:
    assert fp.PROTOCOL_VERSION == (1, 2)
    assert {cls.NAME for cls in MESSAGE_CLASSES if cls.SINCE == (1, 1)} == {"TRUNCATE"}
    assert {cls.NAME for cls in MESSAGE_CLASSES if cls.SINCE == (1, 2)} == {"PAIR_SEGMENT", "PAIR_FREQUENCY"}
    assert all((1, 0) <= cls.SINCE <= fp.PROTOCOL_VERSION for cls in MESSAGE_CLASSES)
    truncate = fp.Truncate(command=7, from_seq=8191)
    assert truncate.size() == 3 and fp.Truncate in fp.messages.STATE_COMMANDS
    assert encode_can(truncate, 2) == (0x222, bytes.fromhex("07ff1f"))
    with pytest.raises(FieldError, match="Truncate.from_seq must be from 0 to 8191"):
        fp.Truncate(command=0, from_seq=8192)


def test_equal_messages_are_equal() -> None:
    assert Segment(1, 2, 40, 25_000, 10) == Segment(1, 2, 40.0, 25_000, 10)
    assert hash(Segment(1, 2, 40, 25_000, 10)) == hash(Segment(1, 2, 40.0, 25_000, 10))


def test_node_ids() -> None:
    estop = fp.Estop(1)
    assert encode_can(estop, 31)[0] == 31  # broadcast: every board stops
    with pytest.raises(LocalProtocolError, match="broadcast"):
        encode_can(fp.Ack(0, 1, 0, 0), 31)
    with pytest.raises(LocalProtocolError, match="node id"):
        encode_can(estop, 32)
    with pytest.raises(LocalProtocolError, match="node id"):
        encode_serial(estop, -1)


def test_estop_has_the_highest_priority_on_the_bus() -> None:
    ids = {cls.NAME: encode_can(build_any(cls), 30)[0] for cls in MESSAGE_CLASSES}
    assert min(ids.values()) == ids["ESTOP"]
    # even an ESTOP to the last board beats every other message to the first
    assert encode_can(fp.Estop(0), 31)[0] < min(encode_can(build_any(c), 0)[0] for c in MESSAGE_CLASSES[1:])


def build_any(cls: type[Message]) -> Message:
    return cls(**{f.name: f.from_raw(max(f.raw_minimum, 1) if f.kind else f.raw_minimum) for f in cls.LAYOUT})


# --- decoding what arrives ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("arbitration_id", "data", "message"),
    [
        (0x7E0, b"", "unknown message type"),
        (0x0C0, bytes(7), "SEGMENT has 8 data bytes, not 7"),
        (0x0C0, bytes(8), "sector must be from 1"),  # sector 0
        (0x0A0 | 31, bytes(5), "broadcast"),
        (0x800, b"", "not an 11-bit identifier"),
        (0x020, bytes.fromhex("07000000000000"), "not a valid FaultCode"),
    ],
)
def test_invalid_can_frames(arbitration_id: int, data: bytes, message: str) -> None:
    with pytest.raises(DecodeError, match=message):
        decode_can(arbitration_id, data)


def test_reserved_bits_are_ignored() -> None:
    _, data = encode_can(fp.Ack(5, 10, 2, 0x34), 1)
    noisy = bytearray(data)
    noisy[1] |= 0xE0  # bits 13-15 are reserved in ACK
    assert decode_can(0x0A1, bytes(noisy)) == (1, fp.Ack(5, 10, 2, 0x34))


def _raw_value(draw: st.DrawFn, spec: fp.messages.Field) -> Any:
    if spec.kind is Faults:
        return spec.from_raw(draw(st.integers(0, 63)))
    if spec.kind is not None:
        return draw(st.sampled_from(list(spec.kind)))  # type: ignore[arg-type]
    return spec.from_raw(draw(st.integers(spec.raw_minimum, spec.raw_maximum)))


@st.composite
def messages(draw: st.DrawFn) -> tuple[int, Message]:
    cls = draw(st.sampled_from(MESSAGE_CLASSES))
    message = cls(**{spec.name: _raw_value(draw, spec) for spec in cls.LAYOUT})
    top = 31 if cls.DIRECTION is Direction.HOST_TO_BOARD else 30
    return draw(st.integers(0, top)), message


@settings(max_examples=600, deadline=None)
@given(item=messages())
def test_every_message_round_trips_through_both_codecs(item: tuple[int, Message]) -> None:
    node, message = item
    assert decode_can(*encode_can(message, node)) == (node, message)
    frame = encode_serial(message, node)
    assert SerialDecoder().feed(frame) == [(node, message)]


@settings(max_examples=800, deadline=None)
@given(arbitration_id=st.integers(0, 0x7FF), data=st.binary(max_size=8))
def test_random_can_frames_raise_only_protocol_errors(arbitration_id: int, data: bytes) -> None:
    try:
        node, message = decode_can(arbitration_id, data)
    except RemoteProtocolError:
        return
    assert decode_can(*encode_can(message, node)) == (node, message)


@settings(max_examples=800, deadline=None)
@given(data=st.binary(max_size=200))
def test_random_bytes_never_break_the_serial_decoder(data: bytes) -> None:
    decoder = SerialDecoder()
    for node, message in decoder.feed(data):
        assert isinstance(message, Message) and 0 <= node <= 31
    with contextlib.suppress(ProtocolError):
        decode_frame(data)


@settings(max_examples=200, deadline=None)
@given(item=messages(), garbage=st.binary(max_size=60), cut=st.integers(0, 30))
def test_serial_decoder_recovers_after_garbage_and_truncation(
    item: tuple[int, Message], garbage: bytes, cut: int
) -> None:
    node, message = item
    frame = encode_serial(message, node)
    truncated = frame[: min(cut, len(frame) - 2)]  # cut before its delimiter
    decoder = SerialDecoder()
    # garbage, a truncated frame, then (after the sender's resynchronising bytes) a good frame
    found = decoder.feed(garbage + truncated + RESYNC + frame)
    assert found[-1] == (node, message)


@pytest.mark.parametrize("vector", VECTORS, ids=vector_id)
def test_every_single_bit_flip_in_a_serial_frame_is_caught(vector: dict[str, Any]) -> None:
    frame = bytes.fromhex(vector["serial"])
    good = (vector["node_id"], build(vector))
    following = encode_serial(fp.Heartbeat(7), 2)
    for bit in range(8 * len(frame)):
        flipped = bytearray(frame)
        flipped[bit // 8] ^= 1 << (bit % 8)
        found = SerialDecoder().feed(DELIMITER + bytes(flipped) + following)
        # nothing wrong comes out: the frame is dropped (and at worst the one after it)
        assert all(item in (good, (2, fp.Heartbeat(7))) for item in found), (bit, found)
        assert good not in found


@settings(max_examples=300, deadline=None)
@given(item=messages())
def test_single_bit_flips_never_make_a_wrong_message(item: tuple[int, Message]) -> None:
    """The framing's guarantee (PROTOCOL.md 2.2), over random messages rather than the golden ones."""
    node, message = item
    frame = encode_serial(message, node)
    for bit in range(8 * len(frame)):
        flipped = bytearray(frame)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert SerialDecoder().feed(RESYNC + bytes(flipped)) == [], bit


def test_a_flip_that_makes_an_end_no_longer_splits_a_frame() -> None:
    # With a one-byte delimiter, 0xC1 -> 0xC0 here left a tail that decoded as START(command=7).
    frame = encode_serial(Segment(seq=7457, sector=6, amplitude_v=40.0, frequency_hz=71720, duration_us=28704), 2)
    assert frame.hex() == "060221dd2043c108020773b8c0c0"
    decoder = SerialDecoder()
    assert decoder.feed(frame.replace(b"\xc1", b"\xc0")) == []
    assert decoder.drops["framing"] == 1


def test_a_lost_byte_costs_one_frame() -> None:
    frames = [encode_serial(Segment(i, 1, 40.0, 25_000, 100), 4) for i in range(5)]
    stream = bytearray(b"".join(frames))
    del stream[len(frames[0]) + 3]  # a byte of the second frame is lost
    decoder = SerialDecoder()
    found = [m.seq for _, m in decoder.feed(bytes(stream))]  # type: ignore[attr-defined]
    assert found == [0, 2, 3, 4]
    assert decoder.dropped == 1


@pytest.mark.parametrize("lost", [1, 2])
def test_a_lost_delimiter_costs_two_frames_and_no_more(lost: int) -> None:
    frames = [encode_serial(Segment(i, 1, 40.0, 25_000, 100), 4) for i in range(5)]
    stream = b"".join(f[:-lost] if i == 1 else f for i, f in enumerate(frames))
    decoder = SerialDecoder()
    assert [m.seq for _, m in decoder.feed(stream)] == [0, 3, 4]  # type: ignore[attr-defined]


def test_long_garbage_without_delimiter_resynchronises() -> None:
    decoder = SerialDecoder()
    good = encode_serial(fp.Heartbeat(1), 0)
    assert decoder.feed(b"\x55" * 1000) == []
    assert decoder.drops["too long"] == 1
    assert decoder.feed(b"\x55\x55" + DELIMITER + good) == [(0, fp.Heartbeat(1))]


def test_escaped_bytes_survive() -> None:
    # data bytes that are END and ESC must be stuffed and come back
    message = fp.Ack(seq=0x00C0, credit=0xC0, command=0xDB, boot_lo=0xDB)
    frame = encode_serial(message, 5)
    assert frame.count(0xC0) == 2 and frame.endswith(DELIMITER)
    assert SerialDecoder().feed(frame) == [(5, message)]


def test_crc_is_ccitt_false() -> None:
    assert fp.crc16(b"123456789") == 0x29B1


def test_feeding_byte_by_byte_gives_the_same_messages() -> None:
    frames = b"".join(encode_serial(Segment(i, 2, 12.5, 1000 + i, 1 + i), 6) for i in range(20))
    decoder = SerialDecoder()
    found = [item for byte in frames for item in decoder.feed(bytes([byte]))]
    assert [m.seq for _, m in found] == list(range(20))  # type: ignore[attr-defined]
