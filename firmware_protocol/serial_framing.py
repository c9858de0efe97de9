"""Messages over a byte stream: SLIP-style byte stuffing (RFC 1055) with a CRC-16.

A frame is ``type, node, data..., crc_hi, crc_lo`` (the same data bytes as on CAN;
CRC-16/CCITT-FALSE over everything before it), stuffed and ended by END (0xC0).
Together with the fixed length of each message type this catches every single-bit
error: a flipped bit either stays within one byte, which the CRC always detects, or
makes or breaks an escape or a delimiter, which changes the frame's length.
Pure: bytes in, messages out.
"""

from __future__ import annotations

import binascii
from collections import Counter

from firmware_protocol.can_codec import BROADCAST_NODE, check_node, decode_payload, encode_payload
from firmware_protocol.errors import CrcError, DecodeError, FramingError, RemoteProtocolError
from firmware_protocol.messages import BY_TYPE, Direction, Message

END = 0xC0
ESC = 0xDB
ESC_END = 0xDC
ESC_ESC = 0xDD
HEADER_BYTES = 2  # type, node
CRC_BYTES = 2
MAX_FRAME_BYTES = HEADER_BYTES + 8 + CRC_BYTES  # 12 before stuffing
MAX_STUFFED_BYTES = 2 * MAX_FRAME_BYTES  # 24 between delimiters, at worst

_END = bytes((END,))
_ESC = bytes((ESC,))


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: polynomial 0x1021, initial 0xFFFF, no reflection, no final xor."""
    return binascii.crc_hqx(data, 0xFFFF)


def stuff(frame: bytes) -> bytes:
    # ESC first, or the ESC bytes that escape END would themselves be escaped
    return frame.replace(_ESC, bytes((ESC, ESC_ESC))).replace(_END, bytes((ESC, ESC_END)))


def unstuff(stuffed: bytes) -> bytes:
    if ESC not in stuffed:
        return stuffed
    out = bytearray()
    i, n = 0, len(stuffed)
    while i < n:
        byte = stuffed[i]
        if byte != ESC:
            out.append(byte)
            i += 1
            continue
        if i + 1 == n:
            raise FramingError("frame ends inside an escape")
        follower = stuffed[i + 1]
        if follower == ESC_END:
            out.append(END)
        elif follower == ESC_ESC:
            out.append(ESC)
        else:
            raise FramingError(f"invalid escape 0xDB 0x{follower:02X}")
        i += 2
    return bytes(out)


def encode_serial(message: Message, node_id: int = 0) -> bytes:
    """The stuffed frame carrying ``message`` to or from ``node_id``, END included."""
    check_node(message, node_id)
    frame = bytes((message.TYPE, node_id)) + encode_payload(message)
    return stuff(frame + crc16(frame).to_bytes(2, "big")) + _END


def decode_frame(stuffed: bytes) -> tuple[int, Message]:
    """``(node_id, message)`` from one stuffed frame without its END.

    Raises:
        FramingError, CrcError, DecodeError: what is wrong with the frame.
    """
    frame = unstuff(stuffed)
    if len(frame) < HEADER_BYTES + CRC_BYTES:
        raise FramingError(f"frame of {len(frame)} bytes is too short")
    if len(frame) > MAX_FRAME_BYTES:
        raise FramingError(f"frame of {len(frame)} bytes is too long (at most {MAX_FRAME_BYTES})")
    body, received = frame[:-CRC_BYTES], int.from_bytes(frame[-CRC_BYTES:], "big")
    if crc16(body) != received:
        raise CrcError(f"CRC 0x{received:04X} does not match 0x{crc16(body):04X}")
    cls = BY_TYPE.get(body[0])
    if cls is None:
        raise DecodeError(f"unknown message type 0x{body[0]:02X}")
    node_id = body[1]
    if node_id > BROADCAST_NODE or (node_id == BROADCAST_NODE and cls.DIRECTION is not Direction.HOST_TO_BOARD):
        raise DecodeError(f"invalid node id {node_id} for {cls.TYPE.name}")
    return node_id, decode_payload(cls, body[HEADER_BYTES:])


class SerialDecoder:
    """Turns a byte stream into messages, whatever arrives.

    ``feed`` never raises: bytes that do not make a valid frame are dropped, counted
    by reason in ``drops``, and the decoder resynchronises at the next END.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self._discarding = False
        self.frames = 0
        self.drops: Counter[str] = Counter()
        self.last_error: RemoteProtocolError | None = None

    @property
    def dropped(self) -> int:
        return sum(self.drops.values())

    def feed(self, data: bytes) -> list[tuple[int, Message]]:
        """The complete ``(node_id, message)`` pairs found in ``data`` and what came before it."""
        found: list[tuple[int, Message]] = []
        start = 0
        while True:
            end = data.find(END, start)
            if end < 0:
                self._collect(data[start:])
                return found
            self._collect(data[start:end])
            if self._discarding:
                self._discarding = False  # resynchronised: the next byte starts a frame
            elif self._buffer:
                frame = bytes(self._buffer)
                self._buffer.clear()
                self._decode(frame, found)
            start = end + 1

    def _collect(self, chunk: bytes) -> None:
        if self._discarding or not chunk:
            return
        self._buffer += chunk
        if len(self._buffer) > MAX_STUFFED_BYTES:
            # no END where one must have come: a lost delimiter; skip to the next one
            self._buffer.clear()
            self._discarding = True
            self._drop(FramingError(f"more than {MAX_STUFFED_BYTES} bytes without END"), "too long")

    def _decode(self, frame: bytes, found: list[tuple[int, Message]]) -> None:
        try:
            found.append(decode_frame(frame))
            self.frames += 1
        except CrcError as err:
            self._drop(err, "crc")
        except FramingError as err:
            self._drop(err, "framing")
        except DecodeError as err:
            self._drop(err, "decode")

    def _drop(self, err: RemoteProtocolError, reason: str) -> None:
        self.drops[reason] += 1
        self.last_error = err
