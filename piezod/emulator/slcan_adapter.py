"""The emulator as a USB-CAN adapter: the adapter side of the slcan (LAWICEL) protocol on a pty.

Behind the adapter sits the emulated board; in front of it, whatever opens the pty with
python-can's ``slcan`` interface (the daemon, ``cantools monitor``, ``can.viewer``), as
it would open a CANable on a lab machine. ASCII commands end in CR; the adapter answers
CR for OK and BEL for an error: ``O``/``L`` open (listen only), ``C`` close, ``S0``-``S8``
bit rate, ``s`` bit timing registers, ``V``/``v`` versions, ``N`` serial number, ``F``
status flags, ``Z`` timestamps, ``t``/``T`` standard/extended frames, ``r``/``R`` remote.
"""

from __future__ import annotations

import random
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from firmware_protocol import Direction, RemoteProtocolError, decode_can
from firmware_protocol.can_codec import BROADCAST_NODE, NODE_MASK
from piezod.errors import InputError
from piezod.links.base import Frame, Link
from piezod.links.pty import PtyPort

OK = b"\r"
ERROR = b"\a"
BITRATES = {b"0": 10_000, b"1": 20_000, b"2": 50_000, b"3": 100_000, b"4": 125_000,
            b"5": 250_000, b"6": 500_000, b"7": 750_000, b"8": 1_000_000, b"9": 83_300}  # fmt: skip
HARDWARE_VERSION = b"10"
SOFTWARE_VERSION = b"13"
SERIAL_NUMBER = b"PZ01"


class SlcanAdapterLink(Link):
    """The board's link: CAN frames to and from an slcan client on a new pty (``path``)."""

    kind = "slcan-adapter"

    def __init__(
        self,
        *,
        node_ids: Iterable[int] | None = None,
        name: str = "slcan-adapter",
        alias: str | Path | None = None,
        garble: float = 0.0,
        garble_seed: int = 0,
        **options: Any,
    ) -> None:
        super().__init__(name, **options)
        if not 0.0 <= garble <= 1.0:
            raise InputError(f"garble must be from 0 to 1, not {garble!r}", field="garble")
        self.node_ids = set(node_ids) if node_ids is not None else None
        self._pty = PtyPort(self._bytes_arrived, alias=alias)
        self._line = bytearray()
        self.channel_open = False
        self.listen_only = False
        self.bitrate = 500_000
        self.timestamps = False
        self.garble = garble  # the chance that a line to the host gets a byte that is not ASCII (a bad USB cable)
        self.garbled = 0
        self._garble_rng = random.Random(garble_seed)

    @property
    def path(self) -> str | None:
        return self._pty.path

    def send_raw(self, data: bytes) -> None:
        """Bytes to the host exactly as given: what a bad cable or a confused adapter sends."""
        self._pty.write(data)

    def unplug(self) -> None:
        """The adapter is pulled out: its host's port fails; the board on the bus behind it carries on."""
        self._pty.unplug()
        self.channel_open = False

    def plug(self) -> str:
        """Plugged back in: a new pty under the same alias, its CAN channel closed until the host opens it."""
        self._line.clear()
        self.channel_open = False
        return self._pty.plug()

    async def _open_transport(self) -> None:
        self._pty.open()
        self._line.clear()

    async def _close_transport(self) -> None:
        self._pty.close()
        self.channel_open = False

    def _bytes_arrived(self, data: bytes) -> None:
        self.stats.bytes_received += len(data)
        self._line += data
        while True:
            end = self._line.find(b"\r")
            if end < 0:
                if len(self._line) > 64:  # no command is this long: resynchronise at the next CR
                    self._line.clear()
                return
            command = bytes(self._line[:end]).lstrip(b"\n")
            del self._line[: end + 1]
            self._pty.write(self._answer(command))

    def _answer(self, command: bytes) -> bytes:
        if not command:  # python-can sends an empty command where no data bit rate is set
            return OK
        code, rest = command[:1], command[1:]
        if code in (b"O", b"L"):
            self.channel_open, self.listen_only = True, code == b"L"
            return OK
        if code == b"C":
            self.channel_open = False
            return OK
        if code == b"S":
            if rest in BITRATES:
                self.bitrate = BITRATES[rest]
                return OK
            return ERROR
        if code == b"s":
            return OK if len(rest) == 4 else ERROR
        if code == b"V":
            return b"V" + HARDWARE_VERSION + SOFTWARE_VERSION + OK
        if code == b"v":
            return b"v" + SOFTWARE_VERSION + b"00" + OK
        if code == b"N":
            return b"N" + SERIAL_NUMBER + OK
        if code == b"F":
            return b"F00" + OK
        if code == b"Z":
            self.timestamps = rest == b"1"
            return OK
        if code in (b"X", b"W", b"M", b"m", b"U", b"Q"):
            return OK
        if code == b"t":
            return self._frame_from_host(rest)
        if code in (b"T", b"r", b"R"):  # extended and remote frames: not this protocol's
            return (b"Z" if code in (b"T", b"R") else b"z") + OK
        return ERROR

    def _frame_from_host(self, text: bytes) -> bytes:
        if not self.channel_open or self.listen_only:
            return ERROR
        try:
            arbitration_id = int(text[:3], 16)
            dlc = int(text[3:4], 16)
            data = bytes.fromhex(text[4 : 4 + 2 * dlc].decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            return ERROR
        if dlc > 8 or len(data) != dlc:
            return ERROR
        node = arbitration_id & NODE_MASK
        if self.node_ids is None or node in self.node_ids or node == BROADCAST_NODE:
            try:
                node_id, message = decode_can(arbitration_id, data)
            except RemoteProtocolError:
                self.stats.decode_errors += 1
            else:
                if message.DIRECTION is Direction.HOST_TO_BOARD:
                    self._deliver(node_id, message)
        return b"z" + OK

    def _transmit(self, frame: Frame) -> None:
        arbitration_id, data = frame
        if not self.channel_open:
            return  # the adapter's channel is closed: nothing reaches its host
        line = f"t{arbitration_id:03X}{len(data)}{data.hex().upper()}".encode("ascii")
        if self.timestamps:
            line += b"0000"
        if self.garble and self._garble_rng.random() < self.garble:
            damaged = bytearray(line)
            damaged[self._garble_rng.randrange(len(damaged))] = self._garble_rng.randrange(0x80, 0x100)
            line = bytes(damaged)
            self.garbled += 1
        self._pty.write(line + OK)
        self.stats.bytes_sent += len(line) + 1
