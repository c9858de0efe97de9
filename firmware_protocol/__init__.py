"""The host ↔ driver-board frame protocol of piezod: messages, CAN and serial codecs, sessions.

Sans-I/O and standard library only: bytes and messages in, messages and events out,
time passed in. Importable without piezod. The specification is PROTOCOL.md beside
this file; the DBC file, golden vectors and a C99 codec for the board live here too.
"""

from __future__ import annotations

from firmware_protocol.can_codec import BROADCAST_NODE, MAX_BOARD_NODE, TYPE_MASK, can_id, decode_can, encode_can
from firmware_protocol.errors import (
    CrcError,
    DecodeError,
    FieldError,
    FramingError,
    LocalProtocolError,
    ProtocolError,
    RemoteProtocolError,
)
from firmware_protocol.messages import (
    BY_NAME,
    BY_TYPE,
    MAX_AMPLITUDE_V,
    MAX_FREQUENCY_HZ,
    MAX_SEGMENT_DURATION_US,
    MESSAGE_CLASSES,
    PAIR_VARIANT,
    PROTOCOL_VERSION,
    SEQ_MODULO,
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
    MessageType,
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
    message_class,
    seq_add,
    seq_diff,
)
from firmware_protocol.serial_framing import SerialDecoder, crc16, decode_frame, encode_serial
from firmware_protocol.session import (
    BoardConfig,
    BoardSession,
    HostConfig,
    HostSession,
    HostState,
)

__all__ = [
    "BROADCAST_NODE", "BY_NAME", "BY_TYPE", "MAX_AMPLITUDE_V", "MAX_BOARD_NODE", "MAX_FREQUENCY_HZ",
    "MAX_SEGMENT_DURATION_US", "MESSAGE_CLASSES", "PAIR_VARIANT", "PROTOCOL_VERSION", "SEQ_MODULO", "TYPE_MASK",
    "Ack", "AnySegment", "BoardConfig", "BoardSession", "BoardState", "ClearFault", "CrcError", "DecodeError",
    "Direction", "Estop", "Fault", "FaultCode", "Faults", "FieldError", "FramingError", "GetInfo", "GetStatus",
    "Heartbeat", "Hold", "HostConfig", "HostSession", "HostState", "Info", "Limits", "LocalProtocolError",
    "Message", "MessageType", "Nack", "NackReason", "PairFrequency", "PairSegment", "Position", "ProtocolError",
    "RemoteProtocolError", "Resume", "Segment", "SerialDecoder", "Start", "Status", "Stop", "Truncate",
    "can_id", "crc16", "decode_can", "decode_frame", "encode_can", "encode_serial", "message_class", "seq_add",
    "seq_diff",
]  # fmt: skip
