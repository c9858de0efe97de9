"""Every message of the protocol as a frozen dataclass, with its bit layout.

Each message is one classic CAN frame's payload (at most 8 bytes), little-endian:
field ``f`` occupies bits ``f.start .. f.start + f.bits - 1`` of the payload read
as one little-endian integer (Intel order in DBC terms). The layouts here are the
single source of truth for the codecs, the DBC file and the golden vectors, and
PROTOCOL.md documents them. Pure standard library.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, ClassVar, TypeAlias

from firmware_protocol.errors import FieldError

PROTOCOL_VERSION = (1, 2)

SEQ_BITS = 13
SEQ_MODULO = 1 << SEQ_BITS  # segment sequence numbers wrap at 8192
COUNTER_MODULO = 256  # command and frame counters wrap at 256


class MessageType(enum.IntEnum):
    """The 6-bit message type; on CAN the identifier is ``type << 5 | node``, so lower is more urgent."""

    ESTOP = 0x00
    FAULT = 0x01
    STOP = 0x02
    HOLD = 0x03
    NACK = 0x04
    ACK = 0x05
    SEGMENT = 0x06
    RESUME = 0x07
    START = 0x08
    CLEAR_FAULT = 0x09
    HEARTBEAT = 0x0A
    STATUS = 0x0B
    POSITION = 0x0C
    GET_STATUS = 0x0D
    GET_INFO = 0x0E
    INFO = 0x0F
    LIMITS = 0x10
    TRUNCATE = 0x11  # since 1.1
    PAIR_FREQUENCY = 0x12  # since 1.2


class Direction(enum.Enum):
    HOST_TO_BOARD = "host→board"
    BOARD_TO_HOST = "board→host"


class BoardState(enum.IntEnum):
    IDLE = 0  # nothing running; segments may be queued
    RUNNING = 1  # executing the queue (or waiting for more segments with excitation off)
    HOLD = 2  # paused: excitation off, the segment in progress keeps its remaining time
    ESTOP = 3  # emergency stop: excitation off, queue cleared, latched until CLEAR_FAULT
    FAULT = 4  # a fault stopped everything: excitation off, queue cleared, latched


class FaultCode(enum.IntEnum):
    """What a FAULT message reports; fault flag bit ``code - 1`` in STATUS."""

    WATCHDOG = 1  # no valid frame from the host within the watchdog time
    OVERCURRENT = 2
    OPEN_SECTOR = 3  # a sector draws no current: broken electrode or wire
    OVERTEMPERATURE = 4
    SUPPLY = 5  # supply voltage out of range
    INTERNAL = 6  # firmware error


class Faults(enum.IntFlag):
    """The set of active faults in STATUS and FAULT."""

    NONE = 0
    WATCHDOG = 1 << (FaultCode.WATCHDOG - 1)
    OVERCURRENT = 1 << (FaultCode.OVERCURRENT - 1)
    OPEN_SECTOR = 1 << (FaultCode.OPEN_SECTOR - 1)
    OVERTEMPERATURE = 1 << (FaultCode.OVERTEMPERATURE - 1)
    SUPPLY = 1 << (FaultCode.SUPPLY - 1)
    INTERNAL = 1 << (FaultCode.INTERNAL - 1)

    @classmethod
    def of(cls, code: FaultCode) -> Faults:
        return cls(1 << (code - 1))


class NackReason(enum.IntEnum):
    GAP = 1  # a segment arrived out of order; ``seq`` is the one the board expects next
    QUEUE_FULL = 2  # the host sent beyond the advertised credit
    BAD_VALUE = 3  # outside the board's limits (sector, amplitude, frequency), or a pair segment without a frequency
    STATE = 4  # not allowed in the board's current state
    VERSION = 5  # the host's protocol major version differs: nothing but GET_INFO is served


@dataclass(frozen=True)
class Field:
    """One field of a payload: where it sits, its range, its unit and its resolution."""

    name: str
    start: int
    bits: int
    unit: str = ""
    divisor: int = 1  # physical value = raw / divisor
    minimum: int = 0  # raw
    maximum: int | None = None  # raw; all ones by default
    signed: bool = False
    kind: type[enum.IntEnum] | type[enum.IntFlag] | None = None
    doc: str = ""

    @property
    def raw_maximum(self) -> int:
        if self.maximum is not None:
            return self.maximum
        return (1 << (self.bits - 1)) - 1 if self.signed else (1 << self.bits) - 1

    @property
    def raw_minimum(self) -> int:
        return -(1 << (self.bits - 1)) if self.signed and self.minimum == 0 else self.minimum

    def describe_range(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if self.divisor == 1:
            return f"{self.raw_minimum} to {self.raw_maximum}{unit}"
        decimals = len(str(self.divisor)) - 1  # divisors are powers of ten
        lo, hi = self.raw_minimum / self.divisor, self.raw_maximum / self.divisor
        return f"{_trim(lo, decimals)} to {_trim(hi, decimals)}{unit}"

    def to_raw(self, value: Any, message: str) -> int:
        """The raw integer for ``value``, or a FieldError naming the message and field."""
        where = f"{message}.{self.name}"
        if self.kind is not None:
            try:
                if isinstance(value, str):  # by name, as in vectors.json
                    raw = int(self.kind[value])
                elif isinstance(value, bool):
                    raise TypeError("a bool is not an enum value")
                else:
                    raw = int(self.kind(value))
            except (KeyError, ValueError, TypeError) as err:
                raise FieldError(f"{where}: {value!r} is not a valid {self.kind.__name__}") from err
            if self.maximum is not None and raw > self.maximum:  # flags beyond those defined
                raise FieldError(f"{where}: {value!r} sets reserved bits (at most {self.maximum:#x})")
            return raw
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FieldError(f"{where} must be a number, not {type(value).__name__}")
        if isinstance(value, float) and not math.isfinite(value):
            raise FieldError(f"{where} must be finite, not {value}")
        scaled = value * self.divisor
        raw = round(scaled)
        if abs(raw - scaled) > 1e-6 * max(1.0, abs(scaled)):
            unit = f" {self.unit}" if self.unit else ""
            step = "an integer" if self.divisor == 1 else f"a multiple of {1 / self.divisor:g}{unit}"
            raise FieldError(f"{where} must be {step}, not {value!r}")
        if not self.raw_minimum <= raw <= self.raw_maximum:
            raise FieldError(f"{where} must be from {self.describe_range()}, not {value!r}")
        return raw

    def from_raw(self, raw: int) -> Any:
        if self.kind is not None:
            return self.kind(raw)
        return raw if self.divisor == 1 else raw / self.divisor


def _trim(value: float, decimals: int) -> str:
    """``value`` with at most ``decimals`` decimals and no trailing zeros: 0, 102.3, -1342177.28."""
    return f"{value:.{decimals}f}".rstrip("0").rstrip(".")


def _counter(name: str = "counter", start: int = 0, doc: str = "") -> Field:
    return Field(name, start, 8, doc=doc or "frame counter, +1 per frame of this kind, wraps at 256")


def _command_counter() -> Field:
    return Field(
        "command", 0, 8, doc="command counter: +1 for every new state command; a repeat carries the same value"
    )


def _seq(name: str = "seq", doc: str = "segment sequence number, wraps at 8192") -> Field:
    return Field(name, 0, SEQ_BITS, doc=doc)


def _boot_lo(start: int) -> Field:
    return Field("boot_lo", start, 8, doc="low byte of the board's boot id: a reset shows at once")


class Message:
    """Base of all messages: validates every field against the layout when built."""

    TYPE: ClassVar[MessageType]
    DIRECTION: ClassVar[Direction]
    LAYOUT: ClassVar[tuple[Field, ...]]
    DOC: ClassVar[str] = ""
    #: the protocol version that introduced the message: a board of an older minor version drops it
    SINCE: ClassVar[tuple[int, int]] = (1, 0)
    #: the message's name in the spec: its type's, or its variant's (a PAIR_SEGMENT is a SEGMENT)
    NAME: ClassVar[str]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "NAME" not in cls.__dict__ and "TYPE" in cls.__dict__:
            cls.NAME = cls.TYPE.name

    def __post_init__(self) -> None:
        name = type(self).__name__
        raw = []
        for spec in self.LAYOUT:
            value = spec.to_raw(getattr(self, spec.name), name)
            raw.append(value)
            # store the canonical value, so equal messages compare equal (40 == 40.0 V, ints to enums)
            object.__setattr__(self, spec.name, spec.from_raw(value))
        object.__setattr__(self, "_raw", tuple(raw))

    @classmethod
    def size(cls) -> int:
        """The payload length in bytes (the CAN DLC)."""
        return max(((f.start + f.bits + 7) // 8 for f in cls.LAYOUT), default=0)

    def raw(self) -> tuple[int, ...]:
        """The raw field values, in layout order (validated when the message was built)."""
        return self._raw  # type: ignore[attr-defined, no-any-return]

    def values(self) -> dict[str, Any]:
        """The fields as plain JSON-ready values: enums by name, flags as integers."""
        out: dict[str, Any] = {}
        for spec in self.LAYOUT:
            value = getattr(self, spec.name)
            if isinstance(value, enum.IntFlag):
                value = int(value)
            elif isinstance(value, enum.IntEnum):
                value = value.name
            out[spec.name] = value
        return out


# --- host to board ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Segment(Message):
    """One timed excitation of one sector: the unit of motion."""

    TYPE = MessageType.SEGMENT
    DIRECTION = Direction.HOST_TO_BOARD
    LAYOUT = (
        _seq(),
        Field("sector", 13, 4, minimum=1, doc="electrode sector j, 1-based (0 marks a PAIR_SEGMENT, since 1.2)"),
        Field("amplitude_v", 17, 10, unit="V", divisor=10, doc="excitation amplitude, 0.1 V steps"),
        Field("frequency_hz", 27, 17, unit="Hz", doc="excitation frequency, 1 Hz steps"),
        Field("duration_us", 44, 20, unit="us", minimum=1, doc="how long to excite, 1 µs steps"),
    )
    DOC = "Queue one segment; executed in sequence order once the board is RUNNING."
    seq: int
    sector: int
    amplitude_v: float
    frequency_hz: int
    duration_us: int


#: the value of SEGMENT's ``sector`` field (bits 13-16) that marks a PAIR_SEGMENT: out of range for a
#: 1.0 or 1.1 receiver, which drops the frame as invalid and so never moves by it
PAIR_VARIANT = 0


@dataclass(frozen=True)
class PairSegment(Message):
    """Two neighbouring sectors excited at once, at one frequency: a variant of SEGMENT, since 1.2.

    It is a SEGMENT on the wire (type 0x06, DLC 8, the same sequence numbers), so every sender orders
    it among the single SEGMENTs and before a later TRUNCATE. Its frequency is not in the frame: the
    board takes the pair frequency in force (PAIR_FREQUENCY) when it receives the segment.
    """

    TYPE = MessageType.SEGMENT
    NAME = "PAIR_SEGMENT"
    DIRECTION = Direction.HOST_TO_BOARD
    SINCE = (1, 2)
    LAYOUT = (
        _seq(),
        Field("variant", 13, 4, maximum=PAIR_VARIANT, doc="SEGMENT's sector field: 0 marks a two-sector segment"),
        Field("sector", 17, 4, minimum=1, doc="the first sector j, 1-based; the second is j + 1, or 1 after m"),
        Field("amplitude_v", 21, 10, unit="V", divisor=10, doc="sector j's amplitude, 0.1 V steps"),
        Field("next_amplitude_v", 31, 10, unit="V", divisor=10, doc="the next sector's amplitude, 0.1 V steps"),
        Field("duration_us", 41, 20, unit="us", minimum=1, doc="how long to excite, 1 µs steps"),
    )
    DOC = "Queue one segment that excites two neighbouring sectors at once, at the pair frequency."
    seq: int
    sector: int
    amplitude_v: float
    next_amplitude_v: float
    duration_us: int
    variant: int = PAIR_VARIANT

    def next_sector(self, sectors: int) -> int:
        """The second sector on a board of ``sectors`` sectors: ``sector + 1``, or 1 after the last."""
        return self.sector % sectors + 1


@dataclass(frozen=True)
class Estop(Message):
    TYPE = MessageType.ESTOP
    DIRECTION = Direction.HOST_TO_BOARD
    LAYOUT = (_counter(),)
    DOC = "Emergency stop: excitation off at once, queue cleared, latched in ESTOP until CLEAR_FAULT."
    counter: int


@dataclass(frozen=True)
class Stop(Message):
    TYPE = MessageType.STOP
    DIRECTION = Direction.HOST_TO_BOARD
    LAYOUT = (_command_counter(),)
    DOC = "Graceful stop: excitation off, queue cleared, back to IDLE; nothing latched."
    command: int


@dataclass(frozen=True)
class Hold(Message):
    TYPE = MessageType.HOLD
    DIRECTION = Direction.HOST_TO_BOARD
    LAYOUT = (_command_counter(),)
    DOC = "Pause: excitation off; the segment in progress keeps its remaining time; queue kept."
    command: int


@dataclass(frozen=True)
class Resume(Message):
    TYPE = MessageType.RESUME
    DIRECTION = Direction.HOST_TO_BOARD
    LAYOUT = (_command_counter(),)
    DOC = "Continue after HOLD, starting with the rest of the segment that was in progress."
    command: int


@dataclass(frozen=True)
class Start(Message):
    TYPE = MessageType.START
    DIRECTION = Direction.HOST_TO_BOARD
    LAYOUT = (_command_counter(),)
    DOC = "Begin executing the queue (IDLE → RUNNING)."
    command: int


@dataclass(frozen=True)
class ClearFault(Message):
    TYPE = MessageType.CLEAR_FAULT
    DIRECTION = Direction.HOST_TO_BOARD
    LAYOUT = (_command_counter(),)
    DOC = "Leave ESTOP or FAULT for IDLE, if no fault is still active."
    command: int


@dataclass(frozen=True)
class Heartbeat(Message):
    TYPE = MessageType.HEARTBEAT
    DIRECTION = Direction.HOST_TO_BOARD
    LAYOUT = (_counter(),)
    DOC = "The host is alive; resets the board's watchdog (as does every valid host frame)."
    counter: int


@dataclass(frozen=True)
class GetStatus(Message):
    TYPE = MessageType.GET_STATUS
    DIRECTION = Direction.HOST_TO_BOARD
    LAYOUT = (_counter(),)
    DOC = "Ask for STATUS (and ACK) now."
    counter: int


@dataclass(frozen=True)
class GetInfo(Message):
    TYPE = MessageType.GET_INFO
    DIRECTION = Direction.HOST_TO_BOARD
    LAYOUT = (
        _counter(),
        Field("host_major", 8, 8, doc="the host's protocol major version"),
        Field("host_minor", 16, 8, doc="the host's protocol minor version"),
    )
    DOC = "Ask for INFO and LIMITS; tells the board the host's protocol version."
    counter: int
    host_major: int
    host_minor: int


@dataclass(frozen=True)
class Truncate(Message):
    """Replace queued segments: a state command, so it is applied once and confirmed by ACK.command."""

    TYPE = MessageType.TRUNCATE
    DIRECTION = Direction.HOST_TO_BOARD
    SINCE = (1, 1)
    LAYOUT = (
        _command_counter(),
        Field("from_seq", 8, SEQ_BITS, doc="the first segment to discard, if it has not begun"),
    )
    DOC = (
        "Discard the queued segments from from_seq on that have not begun; "
        "answered with the board's new sequence (ACK)."
    )
    command: int
    from_seq: int


@dataclass(frozen=True)
class PairFrequency(Message):
    """The frequency of every PAIR_SEGMENT the board receives from now on: a state command, since 1.2."""

    TYPE = MessageType.PAIR_FREQUENCY
    DIRECTION = Direction.HOST_TO_BOARD
    SINCE = (1, 2)
    LAYOUT = (
        _command_counter(),
        Field("frequency_hz", 8, 17, unit="Hz", minimum=1, doc="the pair frequency, 1 Hz steps"),
    )
    DOC = "Set the frequency of the PAIR_SEGMENTs received from now on; each keeps the one it was received with."
    command: int
    frequency_hz: int


# --- board to host ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Fault(Message):
    TYPE = MessageType.FAULT
    DIRECTION = Direction.BOARD_TO_HOST
    LAYOUT = (
        Field("code", 0, 8, kind=FaultCode, doc="the fault that just occurred"),
        Field("active", 8, 8, kind=Faults, maximum=0x3F, doc="all faults now active (bits 6-7 reserved)"),
        Field("seq", 16, SEQ_BITS, doc="the segment in progress when it occurred (or the last done)"),
        Field("boot_id", 32, 16, doc="the board's boot id"),
        Field("counter", 48, 8, doc="frame counter of FAULT messages"),
    )
    DOC = "A fault occurred: the board is in FAULT with excitation off."
    code: FaultCode
    active: Faults
    seq: int
    boot_id: int
    counter: int


@dataclass(frozen=True)
class Nack(Message):
    TYPE = MessageType.NACK
    DIRECTION = Direction.BOARD_TO_HOST
    LAYOUT = (
        _seq("ref", "segment seq, or command counter if 'command' is set"),
        Field("command", 13, 1, doc="1: 'ref' is a command counter, 0: a segment seq"),
        Field("reason", 16, 8, kind=NackReason, doc="why it was refused"),
        _boot_lo(24),
    )
    DOC = "A segment or command was refused, and why."
    ref: int
    command: int
    reason: NackReason
    boot_lo: int


@dataclass(frozen=True)
class Ack(Message):
    TYPE = MessageType.ACK
    DIRECTION = Direction.BOARD_TO_HOST
    LAYOUT = (
        _seq("seq", "cumulative: every segment up to this seq has been received in order"),
        Field("credit", 16, 8, doc="free queue slots: the host may send up to seq + credit"),
        Field("command", 24, 8, doc="counter of the last state command applied"),
        _boot_lo(32),
    )
    DOC = "Cumulative acknowledgement of segments and of the last state command, with credit."
    seq: int
    credit: int
    command: int
    boot_lo: int


@dataclass(frozen=True)
class Status(Message):
    TYPE = MessageType.STATUS
    DIRECTION = Direction.BOARD_TO_HOST
    LAYOUT = (
        Field("state", 0, 4, kind=BoardState, doc="the board's state"),
        Field("faults", 8, 8, kind=Faults, maximum=0x3F, doc="active faults (bits 6-7 reserved)"),
        Field("queue_depth", 16, 8, doc="segments received and not yet done, the one in progress included"),
        Field("done_seq", 24, SEQ_BITS, doc="the last segment executed to its end (8191 before the first)"),
        Field("boot_id", 40, 16, doc="changes at every reset of the board"),
        Field("counter", 56, 8, doc="frame counter of STATUS messages"),
    )
    DOC = "The board's state; sent on every change, on GET_STATUS, and periodically as its heartbeat."
    state: BoardState
    faults: Faults
    queue_depth: int
    done_seq: int
    boot_id: int
    counter: int


@dataclass(frozen=True)
class Position(Message):
    TYPE = MessageType.POSITION
    DIRECTION = Direction.BOARD_TO_HOST
    LAYOUT = (
        Field("x_um", 0, 28, unit="um", divisor=100, signed=True, doc="measured x, 0.01 µm steps"),
        Field("y_um", 28, 28, unit="um", divisor=100, signed=True, doc="measured y, 0.01 µm steps"),
        Field("counter", 56, 8, doc="the counter of the STATUS this position belongs to"),
    )
    DOC = "Optional: the robot's measured position, for boards with a position sensor."
    x_um: float
    y_um: float
    counter: int


@dataclass(frozen=True)
class Info(Message):
    TYPE = MessageType.INFO
    DIRECTION = Direction.BOARD_TO_HOST
    LAYOUT = (
        Field("protocol_major", 0, 8),
        Field("protocol_minor", 8, 8),
        Field("firmware_major", 16, 8),
        Field("firmware_minor", 24, 8),
        Field("firmware_patch", 32, 8),
        Field("sectors", 40, 8, minimum=1, maximum=15, doc="electrode sectors m"),
        Field("boot_id", 48, 16),
    )
    DOC = "Who the board is: versions, sector count, boot id (first half of the GET_INFO reply)."
    protocol_major: int
    protocol_minor: int
    firmware_major: int
    firmware_minor: int
    firmware_patch: int
    sectors: int
    boot_id: int


@dataclass(frozen=True)
class Limits(Message):
    TYPE = MessageType.LIMITS
    DIRECTION = Direction.BOARD_TO_HOST
    LAYOUT = (
        Field("max_amplitude_v", 0, 10, unit="V", divisor=10),
        Field("min_frequency_hz", 10, 17, unit="Hz"),
        Field("max_frequency_hz", 27, 17, unit="Hz"),
        Field("queue_capacity", 44, 8, minimum=1, doc="segments the board can queue"),
        Field("watchdog_ms", 52, 12, unit="ms", minimum=1, doc="the board's watchdog time T"),
    )
    DOC = "What the board accepts (second half of the GET_INFO reply)."
    max_amplitude_v: float
    min_frequency_hz: int
    max_frequency_hz: int
    queue_capacity: int
    watchdog_ms: int


#: every message in type order (the order of CAN arbitration), each variant after its type's message
MESSAGE_CLASSES: tuple[type[Message], ...] = (
    Estop, Fault, Stop, Hold, Nack, Ack, Segment, PairSegment, Resume, Start, ClearFault,
    Heartbeat, Status, Position, GetStatus, GetInfo, Info, Limits, Truncate, PairFrequency,
)  # fmt: skip
#: the class of each message type; a type with variants maps to the one named after it (SEGMENT to
#: Segment): ``message_class`` picks the variant a payload holds
BY_TYPE: dict[int, type[Message]] = {cls.TYPE: cls for cls in MESSAGE_CLASSES if cls.TYPE.name == cls.NAME}
#: every message by its spec name, variants included ("PAIR_SEGMENT")
BY_NAME: dict[str, type[Message]] = {cls.NAME: cls for cls in MESSAGE_CLASSES}
#: state commands: ordered by their command counter, confirmed by ACK.command
STATE_COMMANDS: tuple[type[Message], ...] = (Stop, Hold, Resume, Start, ClearFault, Truncate, PairFrequency)
#: a segment of either variant: what takes a sequence number and a queue slot
AnySegment: TypeAlias = Segment | PairSegment


def message_class(message_type: int, data: bytes) -> type[Message] | None:
    """The class of the message of type ``message_type`` with payload ``data``; None for an unknown type.

    SEGMENT's ``sector`` field tells its variants apart: 1-15 a Segment, 0 (PAIR_VARIANT) a PairSegment.
    A payload too short to hold the field reads it as 0, and then fails the length check like any other.
    """
    if message_type == MessageType.SEGMENT:
        marker = Segment.LAYOUT[1]
        variant = (int.from_bytes(data, "little") >> marker.start) & ((1 << marker.bits) - 1)
        return PairSegment if variant == PAIR_VARIANT else Segment
    return BY_TYPE.get(message_type)


MAX_SEGMENT_DURATION_US = Segment.LAYOUT[4].raw_maximum
MAX_AMPLITUDE_V = Segment.LAYOUT[2].raw_maximum / 10
MAX_FREQUENCY_HZ = Segment.LAYOUT[3].raw_maximum


def seq_add(seq: int, n: int) -> int:
    return (seq + n) % SEQ_MODULO


def seq_diff(a: int, b: int) -> int:
    """a - b in sequence space, in [-4096, 4095]: positive when a is after b."""
    return (a - b + SEQ_MODULO // 2) % SEQ_MODULO - SEQ_MODULO // 2


def counter_diff(a: int, b: int) -> int:
    """a - b for 8-bit counters, in [-128, 127]."""
    return (a - b + COUNTER_MODULO // 2) % COUNTER_MODULO - COUNTER_MODULO // 2
