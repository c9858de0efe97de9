"""The protocol's error tree; errors say whose fault it was (after h11).

    ProtocolError
    ├── LocalProtocolError       we are about to do something the protocol forbids
    │   └── FieldError           a message field out of range, at construction (also ValueError)
    └── RemoteProtocolError      the peer sent something the protocol forbids
        ├── DecodeError          a frame that is not a valid message (type, length, field values)
        └── FramingError         a serial frame that cannot be unstuffed, is too long or truncated
            └── CrcError         a serial frame whose CRC-16 does not match

Nothing here imports anything but the standard library.
"""

from __future__ import annotations


class ProtocolError(Exception):
    """Base of every error the protocol package raises."""


class LocalProtocolError(ProtocolError):
    """This side tried something the protocol forbids."""


class FieldError(LocalProtocolError, ValueError):
    """A message field outside its range or resolution; raised when the message is built."""


class RemoteProtocolError(ProtocolError):
    """The peer sent something the protocol forbids."""


class DecodeError(RemoteProtocolError):
    """A frame that does not decode to a valid message."""


class FramingError(RemoteProtocolError):
    """A serial frame that cannot be unstuffed, is too long, or is cut short."""


class CrcError(FramingError):
    """A serial frame whose CRC-16/CCITT-FALSE does not match its contents."""
