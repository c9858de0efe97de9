"""Messages to and from classic CAN frames: an 11-bit identifier and up to 8 data bytes.

The identifier is ``message type << 5 | node id``: the type in the high bits makes
the bus arbitrate by urgency (ESTOP, type 0, wins), the node id in the low bits
addresses one of 31 boards (0-30); node 31 is the broadcast address, valid for
host-to-board messages only. Pure: bytes in, messages out.
"""

from __future__ import annotations

from firmware_protocol.errors import DecodeError, FieldError, LocalProtocolError
from firmware_protocol.messages import Direction, Message, message_class

NODE_BITS = 5
NODE_MASK = (1 << NODE_BITS) - 1
BROADCAST_NODE = NODE_MASK  # 31
MAX_BOARD_NODE = BROADCAST_NODE - 1  # 30
TYPE_MASK = 0x7FF & ~NODE_MASK  # 0x7E0: the identifier bits that name the message


def can_id(message_type: int, node_id: int) -> int:
    return (message_type << NODE_BITS) | node_id


def check_node(message: Message, node_id: int) -> None:
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id <= BROADCAST_NODE:
        raise LocalProtocolError(f"node id must be an integer from 0 to {BROADCAST_NODE}, not {node_id!r}")
    if node_id == BROADCAST_NODE and message.DIRECTION is not Direction.HOST_TO_BOARD:
        raise LocalProtocolError(f"{type(message).__name__} comes from one board: node {BROADCAST_NODE} is broadcast")


def encode_payload(message: Message) -> bytes:
    """The message's data bytes: its fields packed little-endian at their bit offsets."""
    word = 0
    for spec, raw in zip(message.LAYOUT, message.raw(), strict=True):
        word |= (raw & ((1 << spec.bits) - 1)) << spec.start
    return word.to_bytes(8, "little")[: message.size()]


def decode_payload(cls: type[Message], data: bytes) -> Message:
    """The message of type ``cls`` in ``data``; reserved bits are ignored (a later minor version may use them)."""
    if len(data) != cls.size():
        raise DecodeError(f"{cls.NAME} has {cls.size()} data bytes, not {len(data)}")
    word = int.from_bytes(data, "little")
    values = {}
    for spec in cls.LAYOUT:
        raw = (word >> spec.start) & ((1 << spec.bits) - 1)
        if spec.signed and raw >> (spec.bits - 1):
            raw -= 1 << spec.bits
        if spec.kind is not None and spec.maximum is not None:
            raw &= spec.maximum  # reserved flag bits: ignored by receivers
        values[spec.name] = spec.from_raw(raw) if spec.kind is None else raw
    try:
        return cls(**values)
    except FieldError as err:
        raise DecodeError(f"invalid {cls.NAME}: {err}") from err


def encode_can(message: Message, node_id: int) -> tuple[int, bytes]:
    """``(arbitration_id, data)`` of the CAN frame that carries ``message`` to or from ``node_id``."""
    check_node(message, node_id)
    return can_id(message.TYPE, node_id), encode_payload(message)


def decode_can(arbitration_id: int, data: bytes) -> tuple[int, Message]:
    """``(node_id, message)`` from a received CAN frame.

    Raises:
        DecodeError: an identifier outside 11 bits, an unknown type, a wrong length or field.
    """
    if isinstance(arbitration_id, bool) or not isinstance(arbitration_id, int) or not 0 <= arbitration_id <= 0x7FF:
        raise DecodeError(f"not an 11-bit identifier: {arbitration_id!r}")
    data = bytes(data)
    cls = message_class(arbitration_id >> NODE_BITS, data)  # SEGMENT's variant is in its payload
    if cls is None:
        raise DecodeError(
            f"unknown message type 0x{arbitration_id >> NODE_BITS:02X} in identifier 0x{arbitration_id:03X}"
        )
    node_id = arbitration_id & NODE_MASK
    if node_id == BROADCAST_NODE and cls.DIRECTION is not Direction.HOST_TO_BOARD:
        raise DecodeError(f"{cls.NAME} from the broadcast node {BROADCAST_NODE}")
    return node_id, decode_payload(cls, data)
