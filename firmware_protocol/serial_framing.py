"""Messages over a byte stream: SLIP-style byte stuffing (RFC 1055), a CRC-16, and a two-byte delimiter.

A frame is ``type, node, data..., crc_hi, crc_lo`` (the same data bytes as on CAN;
CRC-16/CCITT-FALSE over everything before it), stuffed so that no END (0xC0) is left
in it, and ended by END END. Together with the fixed length of each message type this
catches every single-bit error: a flipped bit either stays within one byte, which the
CRC always detects, or makes or breaks an escape (the frame's length changes), or
makes an END, which is alone (no frame holds one) or cuts the frame short by a byte.
A single END delimiter would not do: the tail of a frame split by a flipped bit could
pass as a frame of its own. Pure: bytes in, messages out.
"""

from __future__ import annotations

import binascii
from collections import Counter

from firmware_protocol.can_codec import BROADCAST_NODE, check_node, decode_payload, encode_payload
from firmware_protocol.errors import CrcError, DecodeError, FramingError, RemoteProtocolError
from firmware_protocol.messages import Direction, Message, message_class

END = 0xC0
ESC = 0xDB
ESC_END = 0xDC
ESC_ESC = 0xDD
HEADER_BYTES = 2  # type, node
CRC_BYTES = 2
MAX_FRAME_BYTES = HEADER_BYTES + 8 + CRC_BYTES  # 12 before stuffing
MAX_STUFFED_BYTES = 2 * MAX_FRAME_BYTES  # 24 between delimiters, at worst
DELIMITER = bytes((END, END))
#: what a sender sends to resynchronise a receiver in any state (after opening a port, say):
#: the 0x00 ends an END the receiver may hold, END END ends whatever frame it was collecting
RESYNC = b"\x00" + DELIMITER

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
    """The stuffed frame carrying ``message`` to or from ``node_id``, its END END delimiter included."""
    check_node(message, node_id)
    frame = bytes((message.TYPE, node_id)) + encode_payload(message)
    return stuff(frame + crc16(frame).to_bytes(2, "big")) + DELIMITER


def decode_frame(stuffed: bytes) -> tuple[int, Message]:
    """``(node_id, message)`` from one stuffed frame without its delimiter.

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
    cls = message_class(body[0], body[HEADER_BYTES:])  # SEGMENT's variant is in its payload
    if cls is None:
        raise DecodeError(f"unknown message type 0x{body[0]:02X}")
    node_id = body[1]
    if node_id > BROADCAST_NODE or (node_id == BROADCAST_NODE and cls.DIRECTION is not Direction.HOST_TO_BOARD):
        raise DecodeError(f"invalid node id {node_id} for {cls.NAME}")
    return node_id, decode_payload(cls, body[HEADER_BYTES:])


class SerialDecoder:
    """Turns a byte stream into messages, whatever arrives.

    ``feed`` never raises: a frame that is not valid is dropped and counted by reason in
    ``drops`` (once, as soon as it is known to be bad), and the decoder resynchronises at
    the next END END.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self._bad = False  # the frame being collected is already known to be invalid
        self._pending_end = False  # an END arrived: a delimiter if another follows
        self.frames = 0
        self.drops: Counter[str] = Counter()
        self.last_error: RemoteProtocolError | None = None

    @property
    def dropped(self) -> int:
        return sum(self.drops.values())

    def feed(self, data: bytes) -> list[tuple[int, Message]]:
        """The complete ``(node_id, message)`` pairs found in ``data`` and what came before it."""
        found: list[tuple[int, Message]] = []
        i, n = 0, len(data)
        while i < n:
            if self._pending_end:
                self._pending_end = False
                if data[i] == END:
                    self._finish(found)
                    i += 1
                    continue
                self._mark_bad(FramingError("an END alone inside a frame"), "framing")
            end = data.find(END, i)
            self._collect(data[i : n if end < 0 else end])
            if end < 0:
                break
            self._pending_end = True
            i = end + 1
        return found

    def _collect(self, chunk: bytes) -> None:
        if self._bad or not chunk:
            return
        self._buffer += chunk
        if len(self._buffer) > MAX_STUFFED_BYTES:
            # no frame is this long: a delimiter was lost; skip to the next one
            self._mark_bad(FramingError(f"more than {MAX_STUFFED_BYTES} bytes without END END"), "too long")

    def _mark_bad(self, err: RemoteProtocolError, reason: str) -> None:
        if not self._bad:
            self._bad = True
            self._buffer.clear()
            self._drop(err, reason)

    def _finish(self, found: list[tuple[int, Message]]) -> None:
        """END END: the frame is complete (an empty one, or the 0x00 of RESYNC, is ignored)."""
        frame, bad = bytes(self._buffer), self._bad
        self._buffer.clear()
        self._bad = False
        if bad or not frame or frame == b"\x00":
            return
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
