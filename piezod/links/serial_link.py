"""Messages over a byte stream through pyserial: any URL it opens.

``/dev/ttyUSB0``, ``/dev/pts/N``, ``loop://``, ``socket://127.0.0.1:PORT``, ``rfc2217://…``,
at the configured baud rate, opened exclusively. pyserial blocks, so a reader thread and
a writer thread bridge it to the loop; nothing else here touches a thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import queue
import random
import threading
from typing import Any

from firmware_protocol import Direction, Message, SerialDecoder, encode_serial
from firmware_protocol.serial_framing import RESYNC
from piezod.errors import LinkError, LinkLostError
from piezod.links.base import Frame, Link, os_reason
from piezod.threads import in_daemon_thread


class SerialFraming:
    """What every byte-stream link shares: the protocol's serial frames, and bit-flip corruption."""

    side: str
    stats: Any
    _decoder: SerialDecoder

    def _frame(self, message: Message, node_id: int) -> Frame:
        return encode_serial(message, node_id)

    def _corrupt(self, frame: Frame, rng: random.Random) -> Frame | None:
        damaged = bytearray(frame)
        bit = rng.randrange(8 * len(damaged))
        damaged[bit // 8] ^= 1 << (bit % 8)
        return bytes(damaged)

    def _bytes_arrived(self, data: bytes) -> None:
        wanted = Direction.BOARD_TO_HOST if self.side == "host" else Direction.HOST_TO_BOARD
        self.stats.bytes_received += len(data)
        before = self._decoder.dropped
        for node_id, message in self._decoder.feed(data):
            if message.DIRECTION is wanted:
                self._deliver(node_id, message)  # type: ignore[attr-defined]
        if self._decoder.dropped != before:
            self.stats.decode_errors = self._decoder.dropped
            self.stats.crc_errors = self._decoder.drops["crc"]


class SerialLink(SerialFraming, Link):
    kind = "serial"

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 115_200,
        exclusive: bool = True,
        side: str = "host",
        name: str | None = None,
        **options: Any,
    ) -> None:
        super().__init__(name or f"serial:{url}", **options)
        if side not in ("host", "board"):
            raise LinkError(f"side must be 'host' or 'board', not {side!r}")
        self.url = url
        self.baudrate = baudrate
        self.exclusive = exclusive
        self.side = side
        self._port: Any = None
        self._decoder = SerialDecoder()
        self._outgoing: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()

    async def _open_transport(self) -> None:
        import serial

        loop = asyncio.get_running_loop()
        options: dict[str, Any] = {"baudrate": self.baudrate, "timeout": 0.05, "write_timeout": 2.0}
        if self.exclusive and self.url.split("://")[0] not in ("loop", "socket", "rfc2217", "spy", "alt", "hwgrep"):
            options["exclusive"] = True
        try:
            self._port = await in_daemon_thread(lambda: serial.serial_for_url(self.url, **options), discard=_close)
        except (serial.SerialException, OSError, ValueError) as err:
            raise LinkError(f"cannot open {self.url}: {os_reason(err)}") from err
        self._decoder = SerialDecoder()
        self._stop.clear()
        self._outgoing = queue.SimpleQueue()
        self._threads = [
            threading.Thread(target=self._read_loop, args=(loop,), name=f"{self.name} reader", daemon=True),
            threading.Thread(target=self._write_loop, args=(loop,), name=f"{self.name} writer", daemon=True),
        ]
        for thread in self._threads:
            thread.start()
        self._outgoing.put(RESYNC)  # whatever the far end holds, it is back in step

    def _read_loop(self, loop: asyncio.AbstractEventLoop) -> None:
        import serial

        port = self._port
        while not self._stop.is_set():
            try:
                data = port.read(max(port.in_waiting, 1))
            except (serial.SerialException, OSError, TypeError, AttributeError) as err:
                if not self._stop.is_set():
                    loop.call_soon_threadsafe(self._lost, LinkLostError(f"link {self.name}: read failed: {err}"))
                return
            if data:
                loop.call_soon_threadsafe(self._bytes_arrived, data)

    def _write_loop(self, loop: asyncio.AbstractEventLoop) -> None:
        import serial

        port = self._port
        while True:
            data = self._outgoing.get()
            if data is None or self._stop.is_set():
                return
            try:
                port.write(data)
            except (serial.SerialException, OSError) as err:
                if not self._stop.is_set():
                    loop.call_soon_threadsafe(self._lost, LinkLostError(f"link {self.name}: write failed: {err}"))
                return

    async def _close_transport(self) -> None:
        self._stop.set()
        self._outgoing.put(None)
        port, self._port = self._port, None
        for thread in self._threads:
            await asyncio.to_thread(thread.join, 0.5)  # with a timeout: never stuck
        self._threads = []
        if port is not None:
            with contextlib.suppress(Exception):  # the device may be gone already
                port.close()

    def _transmit(self, frame: Frame) -> None:
        if self._port is None:
            raise LinkLostError(f"link {self.name} has no port")
        self._outgoing.put(frame)
        self.stats.bytes_sent += len(frame)


def _close(port: Any) -> None:
    """A port opened after nobody waited for it any more: released at once."""
    port.close()
