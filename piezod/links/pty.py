"""The master side of a new pseudo-terminal, so that a program can pretend to be a device.

The emulator uses it to appear as a serial board or as a USB-CAN adapter: it prints
the slave's path, and the daemon, pyserial or python-can open that path exactly as
they would open /dev/ttyUSB0 or /dev/ttyACM0.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty
from collections.abc import Callable
from pathlib import Path
from typing import Any

from firmware_protocol import SerialDecoder
from firmware_protocol.serial_framing import RESYNC
from piezod.errors import LinkError, LinkLostError
from piezod.links.base import Frame, Link
from piezod.links.serial_link import SerialFraming


class PtyPort:
    """A raw pseudo-terminal on the loop: bytes from the slave to ``on_data``, ``write`` to it.

    With an ``alias``, the slave is also reachable as that path (a symlink, as udev's
    /dev/serial/by-id names are). ``unplug()`` takes the pty away as a pulled USB device goes
    (its host's reads fail, the alias disappears); ``plug()`` brings a new one back under the alias.
    """

    def __init__(self, on_data: Callable[[bytes], None], *, alias: str | Path | None = None) -> None:
        self.on_data = on_data
        self.alias = Path(alias) if alias is not None else None
        self.path: str | None = None
        self.is_plugged = False
        self._master: int | None = None
        self._slave: int | None = None
        self._pending = bytearray()
        self._loop: asyncio.AbstractEventLoop | None = None

    def open(self) -> str:
        try:
            master, slave = os.openpty()
        except OSError as err:
            raise LinkError(f"cannot create a pseudo-terminal: {err}") from err
        tty.setraw(slave)  # no echo, no line editing, no CR/LF translation
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        self._loop = asyncio.get_running_loop()
        # Keeping the slave open ourselves means a client that closes it (and opens it
        # again) never makes the master read fail with EIO.
        self._loop.add_reader(master, self._readable)
        if self.alias is not None:
            staged = self.alias.with_name(f".{self.alias.name}.{os.getpid()}")
            with contextlib.suppress(FileNotFoundError):
                staged.unlink()
            try:
                staged.symlink_to(self.path)
                staged.replace(self.alias)  # atomic: the alias never names a missing pty
            except OSError as err:
                self.close()
                raise LinkError(f"cannot make {self.alias} name the pty {self.path}: {err}") from err
        self.is_plugged = True
        return self.path

    def unplug(self) -> None:
        """Take the pty away: the host's next read fails, and the alias is gone until ``plug()``."""
        self.close()

    def plug(self) -> str:
        """A new pty, under the same alias."""
        self._pending.clear()
        return self.open()

    def _readable(self) -> None:
        assert self._master is not None
        try:
            data = os.read(self._master, 65536)
        except BlockingIOError:
            return
        except OSError:  # nothing holds the slave open: wait for a client
            return
        if data:
            self.on_data(data)

    def write(self, data: bytes) -> None:
        if self._master is None:
            if self.alias is not None and not self.is_plugged:
                return  # unplugged: nothing hears it, as on a bus without its adapter
            raise LinkLostError("the pseudo-terminal is closed")
        if self._pending:
            self._pending += data
            return
        try:
            written = os.write(self._master, data)
        except BlockingIOError:
            written = 0
        except OSError as err:
            raise LinkLostError(f"cannot write to {self.path}: {err}") from err
        if written < len(data):
            self._pending += data[written:]
            assert self._loop is not None
            self._loop.add_writer(self._master, self._writable)

    def _writable(self) -> None:
        assert self._master is not None and self._loop is not None
        try:
            written = os.write(self._master, self._pending)
        except BlockingIOError:
            return
        except OSError:
            self._pending.clear()
            written = 0
        del self._pending[:written]
        if not self._pending:
            self._loop.remove_writer(self._master)

    def close(self) -> None:
        self.is_plugged = False
        if self.alias is not None:
            with contextlib.suppress(FileNotFoundError):
                self.alias.unlink()
        if self._master is not None and self._loop is not None:
            self._loop.remove_reader(self._master)
            self._loop.remove_writer(self._master)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self._pending.clear()


class PtySerialLink(SerialFraming, Link):
    """A board's serial link on a new pty: the host opens ``path`` (or ``alias``) with pyserial."""

    kind = "serial-pty"

    def __init__(
        self, *, side: str = "board", name: str = "serial-pty", alias: str | Path | None = None, **options: Any
    ) -> None:
        super().__init__(name, **options)
        self.side = side
        self._decoder = SerialDecoder()
        self._pty = PtyPort(self._bytes_arrived, alias=alias)

    @property
    def path(self) -> str | None:
        return self._pty.path

    def unplug(self) -> None:
        """The USB cable is pulled: the host's port fails; the board behind it carries on (see PtyPort)."""
        self._pty.unplug()

    def plug(self) -> str:
        self._decoder = SerialDecoder()
        return self._pty.plug()

    async def _open_transport(self) -> None:
        self._decoder = SerialDecoder()
        self._pty.open()
        self._pty.write(RESYNC)

    async def _close_transport(self) -> None:
        self._pty.close()

    def _transmit(self, frame: Frame) -> None:
        self._pty.write(frame)
        self.stats.bytes_sent += len(frame)
