"""The C99 board codec in firmware_protocol/c against the Python reference codec.

Both C files are compiled once per session with the strict flags the firmware uses; the
driver fp_check answers one line per command (its format is documented at the top of
fp_check.c), and every test sends all its commands to one process at once. Field values
cross the boundary as raw wire integers in layout order, exactly Message.raw().
"""

from __future__ import annotations

import json
import random
import re
import shutil
import subprocess
from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pytest

import firmware_protocol as fp
from firmware_protocol.can_codec import BROADCAST_NODE
from firmware_protocol.errors import DecodeError, FieldError, LocalProtocolError
from firmware_protocol.messages import (
    BY_NAME,
    BY_TYPE,
    MESSAGE_CLASSES,
    BoardState,
    Direction,
    FaultCode,
    Faults,
    Field,
    Message,
    MessageType,
    NackReason,
    message_class,
)
from firmware_protocol.serial_framing import DELIMITER, END, crc16, stuff

C_DIR = Path(fp.__file__).parent / "c"
SOURCES = [C_DIR / "piezod_protocol.c", C_DIR / "fp_check.c"]
VECTORS = json.loads((Path(fp.__file__).parent / "vectors.json").read_text(encoding="utf-8"))["vectors"]
GCC = shutil.which("gcc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]

# the codes of piezod_protocol.h
ERR_UNKNOWN_TYPE, ERR_BAD_LENGTH, ERR_BAD_FIELD, ERR_BAD_NODE, ERR_BAD_ID = -1, -2, -3, -4, -5
#: the C code of SEGMENT's variant PAIR_SEGMENT: not a wire type, sent as PZ_WIRE_TYPE(code) = 0x06
PZ_TYPE_PAIR_SEGMENT = 0x40 | MessageType.SEGMENT

pytestmark = pytest.mark.skipif(GCC is None, reason="gcc is not installed, so the C codec cannot be compiled")


@pytest.fixture(scope="session")
def fp_check(tmp_path_factory: pytest.TempPathFactory) -> Path:
    exe = tmp_path_factory.mktemp("c_codec") / "fp_check"
    assert GCC is not None
    build = subprocess.run(
        [GCC, *CFLAGS, f"-I{C_DIR}", "-o", str(exe), *map(str, SOURCES)], capture_output=True, text=True, timeout=120
    )
    assert build.returncode == 0, f"the C codec does not compile cleanly:\n{build.stderr}"
    return exe


def run(exe: Path, commands: list[str]) -> list[str]:
    """fp_check's answer to every command, in one process."""
    result = subprocess.run(
        [str(exe)], input="".join(f"{c}\n" for c in commands), capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert len(lines) == len(commands), "fp_check must answer every command with exactly one line"
    bad = [(c, line) for c, line in zip(commands, lines, strict=True) if line.startswith("BAD")]
    assert not bad, f"fp_check refused commands: {bad[:5]}"
    return lines


def check(exe: Path, cases: Iterable[tuple[str, str]]) -> int:
    """Run (command, expected answer) pairs; fail listing the first disagreements."""
    commands, expected = zip(*cases, strict=True)
    got = run(exe, list(commands))
    wrong = [(c, e, g) for c, e, g in zip(commands, expected, got, strict=True) if e != g]
    assert not wrong, "C and Python disagree:\n" + "\n".join(
        f"  {c}\n    python: {e}\n    C:      {g}" for c, e, g in wrong[:10]
    )
    return len(commands)


# --- the driver's vocabulary, from the Python side -----------------------------------------------


def describe(node: int, message: Message) -> str:
    fields = " ".join(f"{spec.name}={raw}" for spec, raw in zip(message.LAYOUT, message.raw(), strict=True))
    return f"OK {message.NAME} node={node} {fields}"


def can_command(arbitration_id: int, data: bytes) -> str:
    return f"can {arbitration_id} {data.hex() or '-'}"


def encode_command(name: str, node: int, raws: dict[str, int]) -> str:
    return f"encode {name} {node} " + " ".join(f"{k}={v}" for k, v in raws.items())


def encoded(message: Message, node: int) -> str:
    arbitration_id, data = fp.encode_can(message, node)
    return f"{arbitration_id} {data.hex()} {fp.encode_serial(message, node).hex()}"


def serial_frame(type_code: int, node: int, data: bytes) -> bytes:
    """A correctly stuffed and checksummed frame around anything, valid message or not."""
    body = bytes((type_code, node)) + data
    return stuff(body + crc16(body).to_bytes(2, "big")) + DELIMITER


def expected_can(arbitration_id: int, data: bytes) -> str:
    """What fp_check must answer: Python decides accept or reject; the code follows its check order."""
    try:
        node, message = fp.decode_can(arbitration_id, data)
    except DecodeError:
        if not 0 <= arbitration_id <= 0x7FF:
            return f"ERR {ERR_BAD_ID}"
        cls = message_class(arbitration_id >> 5, data)
        if cls is None:
            return f"ERR {ERR_UNKNOWN_TYPE}"
        if arbitration_id & 31 == BROADCAST_NODE and cls.DIRECTION is not Direction.HOST_TO_BOARD:
            return f"ERR {ERR_BAD_NODE}"
        if len(data) != cls.size():
            return f"ERR {ERR_BAD_LENGTH}"
        return f"ERR {ERR_BAD_FIELD}"
    return describe(node, message)


def build(cls: type[Message], raws: dict[str, int]) -> Message:
    """The Python message with these raw values (enums as their members, scaled fields divided)."""
    return cls(**{spec.name: spec.from_raw(raws[spec.name]) for spec in cls.LAYOUT})


def field_mask(cls: type[Message]) -> int:
    mask = 0
    for spec in cls.LAYOUT:
        mask |= ((1 << spec.bits) - 1) << spec.start
    return mask


def valid_raws(spec: Field) -> list[int] | None:
    """The valid raw values of an enumerated field; None for a plain range (IntFlag: any bits)."""
    if spec.kind is None or spec.kind is Faults:
        return None
    return sorted(int(v) for v in spec.kind)  # type: ignore[attr-defined]


def random_raw(rng: random.Random, spec: Field) -> int:
    choices = valid_raws(spec)
    if choices is not None:
        return rng.choice(choices)
    lo, hi, r = spec.raw_minimum, spec.raw_maximum, rng.random()
    if r < 0.1:
        return lo
    if r < 0.2:
        return hi
    if spec.signed and r < 0.5:
        return rng.randint(lo, -1)
    return rng.randint(lo, hi)


def random_node(rng: random.Random, cls: type[Message]) -> int:
    host = cls.DIRECTION is Direction.HOST_TO_BOARD
    r = rng.random()
    if host and r < 0.15:
        return BROADCAST_NODE
    if r < 0.25:
        return rng.choice((0, 30))
    return rng.randint(0, 30)


def random_message(rng: random.Random, cls: type[Message]) -> tuple[Message, dict[str, int]]:
    raws = {spec.name: random_raw(rng, spec) for spec in cls.LAYOUT}
    message = build(cls, raws)
    assert message.raw() == tuple(raws.values())
    return message, raws


# --- the header ------------------------------------------------------------------------------------


def test_header_constants_match_messages_py() -> None:
    header = (C_DIR / "piezod_protocol.h").read_text(encoding="utf-8")
    define = re.compile(r"^#define (PZ_\w+) \(?(-?(?:0x[0-9A-Fa-f]+|\d+))u?\)?", re.M)
    defines = {m[1]: int(m[2], 0) for m in define.finditer(header)}
    expected: dict[str, int] = {}
    for prefix, kind in (("TYPE", MessageType), ("STATE", BoardState), ("FAULT", FaultCode), ("FAULTS", Faults),
                         ("NACK", NackReason)):  # fmt: skip
        expected |= {f"PZ_{prefix}_{name}": int(member) for name, member in kind.__members__.items()}
    expected |= {"PZ_TYPE_COUNT": len(BY_TYPE), "PZ_BROADCAST_NODE": BROADCAST_NODE}
    expected |= {"PZ_TYPE_PAIR_SEGMENT": PZ_TYPE_PAIR_SEGMENT}
    expected |= {"PZ_PROTOCOL_MAJOR": fp.PROTOCOL_VERSION[0], "PZ_PROTOCOL_MINOR": fp.PROTOCOL_VERSION[1]}
    assert {name: defines.get(name) for name in expected} == expected
    # and nothing in the header's enumerations that Python does not have
    for prefix in ("PZ_TYPE_", "PZ_STATE_", "PZ_FAULT_", "PZ_FAULTS_", "PZ_NACK_"):
        extra = {n for n in defines if n.startswith(prefix) and n not in expected and not n.startswith("PZ_TYPE_MASK")}
        assert not extra, f"C names with no Python counterpart: {extra}"


def test_codec_needs_only_the_allowed_headers_and_has_no_mutable_globals(tmp_path: Path) -> None:
    for name in ("piezod_protocol.h", "piezod_protocol.c"):
        includes = re.findall(r"^\s*#\s*include\s*(\S+)", (C_DIR / name).read_text(encoding="utf-8"), re.M)
        assert set(includes) <= {"<stdint.h>", "<stddef.h>", "<string.h>", '"piezod_protocol.h"'}, name
    assert GCC is not None
    obj = tmp_path / "piezod_protocol.o"
    build = subprocess.run([GCC, *CFLAGS, "-c", "-o", str(obj), str(SOURCES[0])], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    nm = shutil.which("nm")
    if nm is None:
        return
    symbols = subprocess.run([nm, str(obj)], capture_output=True, text=True, check=True).stdout.splitlines()
    writable = [s for s in symbols if len(s.split()) == 3 and s.split()[1] in "bBdDcCgGsS"]
    assert not writable, f"the codec has writable static data: {writable}"
    undefined = [s.split()[-1] for s in symbols if s.split()[0] == "U"]
    allowed = {"memcpy", "memset", "memmove", "memcmp", "__stack_chk_fail", "__stack_chk_guard"}
    assert set(undefined) <= allowed, f"the codec calls outside <string.h>: {undefined}"


# --- (a) golden vectors ----------------------------------------------------------------------------


def test_golden_vectors(fp_check: Path) -> None:
    cases = []
    for vector in VECTORS:
        cls = BY_NAME[vector["message"]]
        message = cls(**vector["fields"])
        node = vector["node_id"]
        raws = dict(zip((spec.name for spec in cls.LAYOUT), message.raw(), strict=True))
        can_data, serial = bytes.fromhex(vector["can_data"]), bytes.fromhex(vector["serial"])
        # the vectors are what the Python codec produces, or the comparison below proves nothing
        assert fp.encode_can(message, node) == (vector["can_id"], can_data)
        assert fp.encode_serial(message, node) == serial
        cases.append((can_command(vector["can_id"], can_data), describe(node, message)))
        cases.append((f"serial {serial.hex()}", describe(node, message)))
        cases.append(
            (encode_command(cls.NAME, node, raws), f"{vector['can_id']} {vector['can_data']} {vector['serial']}")
        )
    assert {v["message"] for v in VECTORS} == set(BY_NAME)
    assert check(fp_check, cases) == 3 * len(VECTORS)


# --- (b) random valid messages -----------------------------------------------------------------------


def test_random_messages_round_trip(fp_check: Path) -> None:
    rng = random.Random(20261212)
    cases = []
    seen: dict[tuple[str, str], set[int]] = {}
    nodes: dict[str, set[int]] = {}
    per_type = 130
    for cls in MESSAGE_CLASSES:
        size = cls.size()
        reserved = ((1 << 8 * size) - 1) & ~field_mask(cls)
        for _ in range(per_type):
            message, raws = random_message(rng, cls)
            node = random_node(rng, cls)
            for name, raw in raws.items():
                seen.setdefault((cls.NAME, name), set()).add(raw)
            nodes.setdefault(cls.NAME, set()).add(node)
            arbitration_id, data = fp.encode_can(message, node)
            serial = fp.encode_serial(message, node)
            assert fp.decode_can(arbitration_id, data) == (node, message)
            assert fp.decode_frame(serial[:-2]) == (node, message)
            cases.append((encode_command(cls.NAME, node, raws), encoded(message, node)))
            cases.append((can_command(arbitration_id, data), describe(node, message)))
            cases.append((f"serial {serial.hex()}", describe(node, message)))
            if reserved and rng.random() < 0.5:
                # reserved bits set by a later minor version: both decoders must ignore them
                noise = rng.getrandbits(8 * size) & reserved
                noisy = (int.from_bytes(data, "little") | noise).to_bytes(size, "little")
                assert fp.decode_can(arbitration_id, noisy) == (node, message)
                cases.append((can_command(arbitration_id, noisy), describe(node, message)))
                frame = serial_frame(cls.TYPE, node, noisy)
                assert fp.decode_frame(frame[:-2]) == (node, message)
                cases.append((f"serial {frame.hex()}", describe(node, message)))

    # the sample covers what it claims to: every type, both ends of every range, negative
    # signed values, every enumeration member, and broadcast for every host-to-board type
    for cls in MESSAGE_CLASSES:
        for spec in cls.LAYOUT:
            values = seen[(cls.NAME, spec.name)]
            choices = valid_raws(spec)
            if choices is not None:
                assert values == set(choices), (cls.NAME, spec.name)
            else:
                assert {spec.raw_minimum, spec.raw_maximum} <= values, (cls.NAME, spec.name)
            if spec.signed:
                assert min(values) < 0 < max(values)
        assert (BROADCAST_NODE in nodes[cls.NAME]) == (cls.DIRECTION is Direction.HOST_TO_BOARD)
        assert {0, 30} <= nodes[cls.NAME]
    assert per_type * len(MESSAGE_CLASSES) >= 2000
    check(fp_check, cases)


# --- (c) invalid frames ----------------------------------------------------------------------------


def _payload(name: str, **raws: int) -> tuple[int, bytes]:
    """Type code and data of a message whose fields may be out of range (packed like encode_payload)."""
    cls = BY_NAME[name]
    word = 0
    for spec in cls.LAYOUT:
        choices = valid_raws(spec)
        raw = raws.get(spec.name, spec.raw_minimum if choices is None else choices[0])
        word |= (raw & ((1 << spec.bits) - 1)) << spec.start
    return cls.TYPE, word.to_bytes(8, "little")[: cls.size()]


INVALID_CAN: list[tuple[str, int, bytes, int]] = [
    ("unknown type 0x13", 0x13 << 5, b"\x00", ERR_UNKNOWN_TYPE),
    ("unknown type 0x3F, broadcast", 0x3F << 5 | 31, bytes(8), ERR_UNKNOWN_TYPE),
    ("unknown type with a wrong length too", 0x20 << 5, b"", ERR_UNKNOWN_TYPE),
    ("identifier beyond 11 bits", 0x800, b"\x00", ERR_BAD_ID),
    ("29-bit identifier", 0x1FFFFFFF, b"\x00", ERR_BAD_ID),
    ("ESTOP without data", 0, b"", ERR_BAD_LENGTH),
    ("ESTOP with 2 bytes", 0, b"\x00\x00", ERR_BAD_LENGTH),
    ("SEGMENT with 7 bytes", 6 << 5, bytes(7), ERR_BAD_LENGTH),
    ("SEGMENT with 9 bytes", 6 << 5, bytes(9), ERR_BAD_LENGTH),
    ("FAULT padded to 8 bytes", 1 << 5, b"\x01" + bytes(7), ERR_BAD_LENGTH),
    ("ACK with 4 bytes", 5 << 5, bytes(4), ERR_BAD_LENGTH),
    ("TRUNCATE with 2 bytes", 0x11 << 5, bytes(2), ERR_BAD_LENGTH),
    ("TRUNCATE with 4 bytes, broadcast", 0x11 << 5 | 31, bytes(4), ERR_BAD_LENGTH),
    ("PAIR_FREQUENCY with 3 bytes", 0x12 << 5, bytes.fromhex("01a861"), ERR_BAD_LENGTH),
    ("PAIR_FREQUENCY with 5 bytes, broadcast", 0x12 << 5 | 31, bytes.fromhex("01a8610000"), ERR_BAD_LENGTH),
    ("PAIR_SEGMENT with 7 bytes", 6 << 5, bytes.fromhex("02000632648813"), ERR_BAD_LENGTH),
    ("SEGMENT of 1 byte: the variant field reads as 0", 6 << 5, b"\x01", ERR_BAD_LENGTH),
    ("GET_INFO with 8 bytes", 14 << 5, bytes(8), ERR_BAD_LENGTH),
    ("ACK from the broadcast node", 5 << 5 | 31, bytes(5), ERR_BAD_NODE),
    ("STATUS from the broadcast node, wrong length too", 11 << 5 | 31, bytes(3), ERR_BAD_NODE),
]
INVALID_FIELDS: list[tuple[str, str, dict[str, int]]] = [
    # sector 0 marks a PAIR_SEGMENT, here one whose own sector (bits 17-20, amplitude 0) is 0
    ("SEGMENT sector 0", "SEGMENT", {"sector": 0, "duration_us": 1}),
    ("PAIR_SEGMENT sector 0", "PAIR_SEGMENT", {"sector": 0, "duration_us": 1}),
    ("PAIR_SEGMENT duration 0", "PAIR_SEGMENT", {"sector": 3, "duration_us": 0}),
    ("PAIR_FREQUENCY frequency 0", "PAIR_FREQUENCY", {"frequency_hz": 0}),
    ("SEGMENT duration 0", "SEGMENT", {"sector": 1, "duration_us": 0}),
    ("STATUS state 5", "STATUS", {"state": 5}),
    ("STATUS state 15", "STATUS", {"state": 15}),
    ("FAULT code 0", "FAULT", {"code": 0}),
    ("FAULT code 7", "FAULT", {"code": 7}),
    ("FAULT code 255", "FAULT", {"code": 255}),
    ("NACK reason 0", "NACK", {"reason": 0}),
    ("NACK reason 6", "NACK", {"reason": 6}),
    ("INFO sectors 0", "INFO", {"sectors": 0}),
    ("INFO sectors 16", "INFO", {"sectors": 16}),
    ("LIMITS queue capacity 0", "LIMITS", {"queue_capacity": 0, "watchdog_ms": 1}),
    ("LIMITS watchdog 0", "LIMITS", {"queue_capacity": 1, "watchdog_ms": 0}),
]


def test_invalid_can_frames_are_rejected_alike(fp_check: Path) -> None:
    cases = []
    frames = [(label, arbitration_id, data, code) for label, arbitration_id, data, code in INVALID_CAN]
    for label, name, raws in INVALID_FIELDS:
        type_code, data = _payload(name, **raws)
        frames.append((label, type_code << 5 | 3, data, ERR_BAD_FIELD))
    for cls in MESSAGE_CLASSES:
        if cls.DIRECTION is Direction.BOARD_TO_HOST:
            frames.append((f"{cls.TYPE.name} from node 31", cls.TYPE << 5 | 31, bytes(cls.size()), ERR_BAD_NODE))
    for label, arbitration_id, data, code in frames:
        with pytest.raises(DecodeError):
            fp.decode_can(arbitration_id, data)
        assert expected_can(arbitration_id, data) == f"ERR {code}", label
        cases.append((can_command(arbitration_id, data), f"ERR {code}"))
        # the same on a serial link, where the whole node byte is checked too
        if arbitration_id <= 0x7FF:
            frame = serial_frame(arbitration_id >> 5, arbitration_id & 31, data)
            events, _ = python_events(frame)
            # nine data bytes make a frame longer than any: a framing error, not a decode error
            assert events == ["DROP framing" if len(data) > 8 else "DROP decode"], label
            cases.append((f"serial {frame.hex()}", events[0]))
    for node in (32, 100, 255):
        frame = serial_frame(MessageType.ESTOP, node, b"\x00")
        with pytest.raises(DecodeError):
            fp.decode_frame(frame[:-2])
        cases.append((f"serial {frame.hex()}", "DROP decode"))

    # and random frames, mostly plausible: Python's verdict on each is the expected answer
    rng = random.Random(1055)
    accepted = rejected = 0
    for _ in range(3000):
        type_code = rng.randrange(0, 20) if rng.random() < 0.95 else rng.randrange(0, 64)
        arbitration_id = type_code << 5 | rng.randrange(0, 32)
        if rng.random() < 0.02:
            arbitration_id = rng.randrange(0x800, 1 << 29)
        known = BY_TYPE.get(type_code)
        size = known.size() if known is not None and rng.random() < 0.85 else rng.randrange(0, 10)
        data = rng.randbytes(size)
        answer = expected_can(arbitration_id, data)
        accepted += answer.startswith("OK")
        rejected += answer.startswith("ERR")
        cases.append((can_command(arbitration_id, data), answer))
    assert accepted > 500 and rejected > 500
    check(fp_check, cases)


def test_invalid_messages_are_not_encoded(fp_check: Path) -> None:
    rng = random.Random(7)
    bad: list[tuple[str, int, dict[str, int], int]] = [
        ("SEGMENT", 1, {"seq": 8192}, ERR_BAD_FIELD),
        ("SEGMENT", 1, {"sector": 0}, ERR_BAD_FIELD),
        ("SEGMENT", 1, {"sector": 16}, ERR_BAD_FIELD),
        ("SEGMENT", 1, {"amplitude_v": 1024}, ERR_BAD_FIELD),
        ("SEGMENT", 1, {"frequency_hz": 1 << 17}, ERR_BAD_FIELD),
        ("SEGMENT", 1, {"duration_us": 0}, ERR_BAD_FIELD),
        ("SEGMENT", 1, {"duration_us": 1 << 20}, ERR_BAD_FIELD),
        ("SEGMENT", 1, {"duration_us": 1 << 40}, ERR_BAD_FIELD),
        ("STATUS", 1, {"state": 5}, ERR_BAD_FIELD),
        ("FAULT", 1, {"code": 0}, ERR_BAD_FIELD),
        ("FAULT", 1, {"code": 7}, ERR_BAD_FIELD),
        ("NACK", 1, {"command": 2}, ERR_BAD_FIELD),
        ("NACK", 1, {"reason": 6}, ERR_BAD_FIELD),
        ("POSITION", 1, {"x_um": 1 << 27}, ERR_BAD_FIELD),
        ("POSITION", 1, {"y_um": -(1 << 27) - 1}, ERR_BAD_FIELD),
        ("POSITION", 1, {"x_um": 1 << 31}, ERR_BAD_FIELD),
        ("INFO", 1, {"sectors": 16}, ERR_BAD_FIELD),
        ("LIMITS", 1, {"watchdog_ms": 4096}, ERR_BAD_FIELD),
        ("LIMITS", 1, {"queue_capacity": 0}, ERR_BAD_FIELD),
        ("ESTOP", 1, {"counter": 256}, ERR_BAD_FIELD),
        ("ESTOP", 1, {"counter": -1}, ERR_BAD_FIELD),
        ("TRUNCATE", 1, {"from_seq": 8192}, ERR_BAD_FIELD),
        ("TRUNCATE", 1, {"command": 256}, ERR_BAD_FIELD),
        ("PAIR_SEGMENT", 1, {"variant": 1}, ERR_BAD_FIELD),
        ("PAIR_SEGMENT", 1, {"variant": 15}, ERR_BAD_FIELD),
        ("PAIR_SEGMENT", 1, {"sector": 0}, ERR_BAD_FIELD),
        ("PAIR_SEGMENT", 1, {"sector": 16}, ERR_BAD_FIELD),
        ("PAIR_SEGMENT", 1, {"amplitude_v": 1024}, ERR_BAD_FIELD),
        ("PAIR_SEGMENT", 1, {"next_amplitude_v": 1024}, ERR_BAD_FIELD),
        ("PAIR_SEGMENT", 1, {"duration_us": 0}, ERR_BAD_FIELD),
        ("PAIR_SEGMENT", 1, {"duration_us": 1 << 20}, ERR_BAD_FIELD),
        ("PAIR_SEGMENT", 31, {"seq": 8192}, ERR_BAD_FIELD),
        ("PAIR_SEGMENT", 32, {}, ERR_BAD_NODE),
        ("PAIR_FREQUENCY", 1, {"frequency_hz": 0}, ERR_BAD_FIELD),
        ("PAIR_FREQUENCY", 1, {"frequency_hz": 1 << 17}, ERR_BAD_FIELD),
        ("PAIR_FREQUENCY", 1, {"command": 256}, ERR_BAD_FIELD),
        ("ACK", 31, {}, ERR_BAD_NODE),
        ("STATUS", 31, {}, ERR_BAD_NODE),
        ("ESTOP", 32, {}, ERR_BAD_NODE),
        ("SEGMENT", 255, {}, ERR_BAD_NODE),
        ("SEGMENT", 31, {"sector": 0}, ERR_BAD_FIELD),  # a bad field is found first
    ]
    cases = []
    for name, node, changes, code in bad:
        cls = BY_NAME[name]
        _, raws = random_message(rng, cls)
        raws |= changes
        with pytest.raises(FieldError if code == ERR_BAD_FIELD else LocalProtocolError):
            values: dict[str, Any] = {
                spec.name: raws[spec.name] if spec.kind is not None else raws[spec.name] / spec.divisor
                for spec in cls.LAYOUT
            }
            fp.encode_can(cls(**values), node)
        cases.append((encode_command(name, node, raws), f"ERR {code}"))
    check(fp_check, cases)


# --- (d) a noisy byte stream -----------------------------------------------------------------------


def noisy_stream(rng: random.Random, pieces: int) -> bytes:
    """Valid frames among garbage, truncated frames, flipped bits, lost ENDs and bad frames."""

    def valid() -> bytes:
        cls = rng.choice(MESSAGE_CLASSES)
        message, _ = random_message(rng, cls)
        return fp.encode_serial(message, random_node(rng, cls))

    out = bytearray()
    for _ in range(pieces):
        kind = rng.choices(
            ["valid", "garbage", "truncated", "flipped", "too long", "empty", "escape", "bad message"],
            weights=[10, 3, 2, 3, 1, 1, 1, 2],
        )[0]
        if kind == "valid":
            out += valid()
        elif kind == "garbage":
            out += bytes(rng.choice((END, 0xDB, 0xDC, 0xDD, rng.randrange(256))) for _ in range(rng.randint(1, 30)))
        elif kind == "truncated":
            frame = valid()
            out += frame[: rng.randrange(1, len(frame) - 2)]
            if rng.random() < 0.5:
                out += DELIMITER  # the sender's flush after a restart
        elif kind == "flipped":
            damaged = bytearray(valid())
            for _ in range(rng.choice((1, 1, 1, 2, 3))):
                damaged[rng.randrange(len(damaged))] ^= 1 << rng.randrange(8)
            out += damaged
        elif kind == "too long":
            out += bytes(rng.choice((0xDB, 0xDD, rng.randrange(256))) for _ in range(rng.randint(25, 60))).replace(
                bytes((END,)), b"\x00"
            )
            if rng.random() < 0.5:
                out += valid()  # its END END only resynchronises: this frame is lost
        elif kind == "empty":
            out += DELIMITER * rng.randint(1, 2)
        elif kind == "escape":
            out += bytes((0x0A, 0x00, 0xDB, rng.choice((0x00, 0xDB, 0xC1)), 0x55)) + DELIMITER
        else:
            cls = rng.choice(MESSAGE_CLASSES)
            size = cls.size() + rng.choice((-1, 1, 0, 0))
            node = rng.choice((31, 40, 255, rng.randrange(31)))
            out += serial_frame(
                rng.choice((cls.TYPE, rng.randrange(len(BY_TYPE), 256))), node, rng.randbytes(max(size, 0))
            )
    return bytes(out)


def python_events(stream: bytes) -> tuple[list[str], fp.SerialDecoder]:
    """Every message and drop of SerialDecoder, fed one byte at a time as the firmware feeds C."""
    decoder = fp.SerialDecoder()
    events = []
    for byte in stream:
        before = Counter(decoder.drops)
        for node, message in decoder.feed(bytes((byte,))):
            events.append(describe(node, message))
        events.extend(f"DROP {reason.replace(' ', '_')}" for reason in sorted(decoder.drops - before))
    return events, decoder


def test_noisy_stream_gives_the_same_messages_and_drops(fp_check: Path) -> None:
    rng = random.Random(2024)
    cases = []
    totals: Counter[str] = Counter()
    frames = 0
    for index in range(40):
        stream = noisy_stream(rng, 60 if index else 5)
        events, decoder = python_events(stream)
        assert len(events) == decoder.frames + decoder.dropped
        # how the bytes are chunked must not matter: the whole stream at once gives the same
        whole = fp.SerialDecoder()
        assert [describe(n, m) for n, m in whole.feed(stream)] == [e for e in events if e.startswith("OK")]
        assert whole.drops == decoder.drops
        frames += decoder.frames
        totals += decoder.drops
        cases.append((f"serial {stream.hex()}", " | ".join(events) or "NONE"))
    # nothing but noise, or nothing but delimiters: no event at all
    cases.append(("serial 0102030405", "NONE"))
    cases.append(("serial c0c0c0", "NONE"))
    # one flipped bit (0xC1 -> 0xC0) in a SEGMENT: with a one-byte delimiter the tail would have
    # passed as a valid START; with END END it is an END alone, and the whole frame is dropped
    flipped = bytes.fromhex("060221dd2043c008020773b8c0c0")
    assert python_events(flipped)[0] == ["DROP framing"]
    cases.append((f"serial {flipped.hex()}", "DROP framing"))
    assert frames > 500
    assert all(totals[reason] > 10 for reason in ("crc", "framing", "decode", "too long")), totals
    check(fp_check, cases)
