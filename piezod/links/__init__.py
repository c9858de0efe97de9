"""Links to driver boards: one interface (``Link``), many transports, chosen by name.

A link is named as config files and command lines name it:

    socketcan:vcan0            CAN through python-can: any of its interfaces, then the channel
    slcan:/dev/ttyACM0         (virtual, slcan, pcan, kvaser, socketcan, ...)
    virtual:bench              python-can's in-process bus
    serial:/dev/ttyUSB0        the protocol's serial framing through pyserial: any URL it opens
    serial:socket://127.0.0.1:5000
    loopback                   an in-memory pair (see LoopbackLink.pair)

Transports are imported when first used, so naming one costs nothing.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from piezod.errors import InputError
from piezod.links.base import Link, LinkStats, Received
from piezod.links.faults import FaultConfig
from piezod.links.recorder import TrafficRecorder
from piezod.links.wire import WireModel

TRANSPORTS: dict[str, tuple[str, str]] = {
    "loopback": ("piezod.links.loopback", "LoopbackLink"),
    "can": ("piezod.links.can_link", "CanLink"),
    "serial": ("piezod.links.serial_link", "SerialLink"),
    "serial-pty": ("piezod.links.pty", "PtySerialLink"),
}


def transport(kind: str) -> type[Link]:
    module, name = TRANSPORTS[kind]
    cls: type[Link] = getattr(importlib.import_module(module), name)
    return cls


@dataclass(frozen=True)
class LinkSpec:
    """Where a link goes: ``kind`` ("can", "serial" or "loopback"), and for CAN the python-can interface."""

    kind: str
    target: str = ""  # the channel (CAN) or the pyserial URL (serial)
    interface: str | None = None

    @classmethod
    def parse(cls, text: str) -> LinkSpec:
        """``socketcan:vcan0``, ``serial:/dev/ttyUSB0``, ``loopback``, …

        Raises:
            InputError: naming what is wrong with the text.
        """
        if not isinstance(text, str) or not text.strip():
            raise InputError("a link must be named, for example socketcan:can0 or serial:/dev/ttyUSB0", field="link")
        text = text.strip()
        if text == "loopback":
            return cls("loopback")
        head, sep, rest = text.partition(":")
        if not sep or not rest:
            raise InputError(
                f"link {text!r} needs a channel or port: INTERFACE:CHANNEL (socketcan:can0, slcan:/dev/ttyACM0, "
                "virtual:bus1) or serial:URL (serial:/dev/ttyUSB0)",
                field="link",
            )
        if head == "serial":
            return cls("serial", rest)
        return cls("can", rest, head)

    def __str__(self) -> str:
        if self.kind == "loopback":
            return "loopback"
        return f"{self.interface or self.kind}:{self.target}"


def create_link(spec: LinkSpec | str, **options: Any) -> Link:
    """A closed link for ``spec``; ``options`` are the transport's (bitrate, baudrate, node_ids, side, ...)
    and every link's (faults, wire, record, name)."""
    if isinstance(spec, str):
        spec = LinkSpec.parse(spec)
    if spec.kind == "can":
        return transport("can")(spec.interface, spec.target, **options)  # type: ignore[call-arg, arg-type]
    if spec.kind == "serial":
        options.pop("bitrate", None)
        options.pop("node_ids", None)
        return transport("serial")(spec.target, **options)  # type: ignore[call-arg, arg-type]
    raise InputError(f"a {spec.kind} link is made in pairs: use LoopbackLink.pair()", field="link")


__all__ = [
    "TRANSPORTS", "FaultConfig", "Link", "LinkSpec", "LinkStats", "Received", "TrafficRecorder",
    "WireModel", "create_link", "transport",
]  # fmt: skip
