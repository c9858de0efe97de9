"""Messages over CAN through python-can: any interface it supports, chosen by name.

``socketcan`` on a lab machine, ``virtual`` in-process, ``slcan`` over a serial port or
pty (a CANable-style USB adapter, or the emulator's), ``pcan``, ``kvaser``, … Frames are
read on the loop for buses with a file descriptor (SocketCAN, slcan) and in a thread for the
others, and sent without blocking the loop: SocketCAN's send does not block, and interfaces
that write to a serial port (slcan) get a writer thread. python-can's errors are translated
into LinkError here, at the edge that calls it; a garbled adapter line is counted and skipped,
and anything else that stops reading ends the link, which its port reopens.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import itertools
import logging
import queue
import socket
import threading
import time
from collections.abc import Iterable
from typing import Any

from firmware_protocol import Direction, RemoteProtocolError, decode_can
from firmware_protocol.can_codec import BROADCAST_NODE, NODE_MASK, TYPE_MASK, can_id
from firmware_protocol.messages import MessageType
from piezod.errors import LinkError, LinkLostError, TransmitBusyError
from piezod.links.base import Frame, Link, os_reason
from piezod.threads import in_daemon_thread

#: python-can interfaces whose send() is a blocking write to a serial port: when the adapter's buffer
#: is full (a saturated bus, or a slow reader on the far side of a pty) it waits, tens of ms measured
SERIAL_PORT_INTERFACES = frozenset({"slcan", "serial", "robotell", "seeedstudio"})
WRITE_BATCH_FRAMES = 8
FRAMES_PER_WAKE = 64  # frames read in one step of the loop before others get their turn
GARBLED_LOG_INTERVAL_S = 1.0
CLOSE_TIMEOUT_S = 1.0  # a bus whose device hangs is abandoned after this long
ESTOP_IDENTIFIERS = can_id(MessageType.ESTOP, 0)  # the type bits of every node's ESTOP

log = logging.getLogger(__name__)


class CanLink(Link):
    """A python-can bus as a link to boards (``side="host"``) or to the host (``side="board"``)."""

    kind = "can"

    def __init__(
        self,
        interface: str,
        channel: str,
        *,
        bitrate: int | None = None,
        node_ids: Iterable[int] | None = None,
        side: str = "host",
        bus_options: dict[str, Any] | None = None,
        name: str | None = None,
        **options: Any,
    ) -> None:
        super().__init__(name or f"{interface}:{channel}", **options)
        if side not in ("host", "board"):
            raise LinkError(f"side must be 'host' or 'board', not {side!r}")
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.node_ids = sorted(set(node_ids)) if node_ids is not None else None
        self.side = side
        self.bus_options = dict(bus_options or {})
        self._bus: Any = None
        self._reader: _BusReader | None = None
        self._writer: _WriterThread | None = None
        self._wanted = Direction.BOARD_TO_HOST if side == "host" else Direction.HOST_TO_BOARD
        self._garbled_log_at = 0.0
        self._garbled_unlogged = 0

    def _filters(self) -> list[dict[str, int]] | None:
        """Receive filters on the node id bits: the host hears its boards, a board its node and broadcasts."""
        if self.node_ids is None:
            return None
        nodes = list(self.node_ids) + ([BROADCAST_NODE] if self.side == "board" else [])
        return [{"can_id": node, "can_mask": NODE_MASK, "extended": False} for node in nodes]

    async def _open_transport(self) -> None:
        import can

        options = dict(self.bus_options)
        if self.bitrate is not None:
            options["bitrate"] = self.bitrate
        loop = asyncio.get_running_loop()
        try:
            # creating a bus may block (slcan opens a port and writes to it): in a thread that may be abandoned
            self._bus = await in_daemon_thread(
                lambda: _make_bus(self.interface, self.channel, self._filters(), options), discard=_shutdown
            )
        except (can.CanError, OSError, ValueError, ImportError) as err:
            where = self.channel if self.interface in SERIAL_PORT_INTERFACES else f"CAN {self.name}"
            raise LinkError(f"cannot open {where}: {os_reason(err)}") from err
        _enlarge_receive_buffer(self._bus)
        self._reader = _BusReader(self, self._bus, loop)
        if self.interface in SERIAL_PORT_INTERFACES:
            self._writer = _WriterThread(self, loop)

    def _frame_arrived(self, frame: Any) -> None:
        """A frame from the bus (on the loop's thread): decoded, and delivered if it is for this side."""
        if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id:
            return
        self.stats.bytes_received += len(frame.data)
        try:
            node_id, message = decode_can(frame.arbitration_id, bytes(frame.data))
        except RemoteProtocolError:
            self.stats.decode_errors += 1
            return
        if message.DIRECTION is self._wanted:
            self._deliver(node_id, message)

    def _garbled(self, count: int, sample: bytes) -> None:
        """Lines from a serial-port adapter that were not frames: counted, skipped, and told at most once a second."""
        self.stats.garbled += count
        self._garbled_unlogged += count
        now = time.monotonic()
        if now >= self._garbled_log_at:
            self._garbled_log_at = now + GARBLED_LOG_INTERVAL_S
            log.warning(
                "link %s: %d garbled line(s) from the adapter skipped (%d in all; the last: %r)",
                self.name, self._garbled_unlogged, self.stats.garbled, sample,
            )  # fmt: skip
            self._garbled_unlogged = 0

    async def _close_transport(self) -> None:
        # all of it taken at once, before any wait: a reopen meanwhile gets a bus of its own
        reader, writer, bus = self._reader, self._writer, self._bus
        self._reader = self._writer = self._bus = None
        if reader is not None:
            reader.stop()
        if writer is not None:
            await writer.close()
        if bus is not None:
            with contextlib.suppress(Exception):  # the device may already be gone; nothing left to release
                await in_daemon_thread(bus.shutdown, timeout_s=CLOSE_TIMEOUT_S)

    def _transmit(self, frame: Frame) -> None:
        import can

        arbitration_id, data = frame
        if self._bus is None:
            raise LinkLostError(f"link {self.name} has no bus")
        message = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        if self._writer is not None:
            self._writer.put(message)  # TransmitBusyError while its queue is full: the caller waits
            self.stats.bytes_sent += len(data)
            return
        try:
            self._bus.send(message, timeout=0)
        except can.CanOperationError as err:
            # SocketCAN: ENOBUFS while the interface's queue is full (txqueuelen, ~10 on can0), or
            # no room in the socket's buffer; both clear as frames leave. Anything else is fatal.
            # (python-can gives a send that found no room within its timeout no error code, only these words)
            if err.error_code in (errno.ENOBUFS, errno.EAGAIN) or str(err).startswith("Transmit buffer full"):
                raise TransmitBusyError(str(err)) from err
            self._lost(err)
            raise LinkLostError(f"link {self.name}: cannot send: {err}") from err
        self.stats.bytes_sent += len(data)


class _WriterThread:
    """Sends a link's frames from a thread of its own, the most urgent (lowest identifier) first.

    Like a controller's transmit mailboxes: an ESTOP overtakes the segments still waiting here.
    The queue is short (``capacity`` frames), and full is TransmitBusyError, so the host's
    credit and backpressure work as with SocketCAN. A failed write ends the link, in the loop.
    """

    def __init__(self, link: CanLink, loop: asyncio.AbstractEventLoop, capacity: int = 32) -> None:
        self.link = link
        self.loop = loop
        self.capacity = capacity
        self._queue: queue.PriorityQueue[tuple[int, int, Any]] = queue.PriorityQueue()
        self._space = threading.BoundedSemaphore(capacity)
        self._order = itertools.count()
        self.thread = threading.Thread(target=self._run, name=f"{link.name} writer", daemon=True)
        self.thread.start()

    def put(self, message: Any) -> None:
        """Queue a frame; an ESTOP always finds room (it is not counted against the capacity)."""
        counted = (message.arbitration_id & TYPE_MASK) != ESTOP_IDENTIFIERS
        if counted and not self._space.acquire(blocking=False):
            raise TransmitBusyError(f"{self.capacity} frames wait for the serial port of {self.link.name}")
        self._queue.put((message.arbitration_id, next(self._order), (message, counted)))

    async def close(self) -> None:
        """Stop the thread (frames still waiting go nowhere now) and wait for it, off the loop."""
        self._queue.put((-1, -1, None))
        await asyncio.to_thread(self.thread.join, CLOSE_TIMEOUT_S)  # join with a timeout: never stuck

    def _run(self) -> None:
        bus = self.link._bus
        port = getattr(bus, "serialPortOrig", None) if self.link.interface == "slcan" else None
        if port is not None:
            port.write_timeout = None  # whole lines, blocking: this thread is the one that waits
        while True:
            # a few more of what waits, if any: fewer wake-ups of this thread and fewer writes, while
            # an ESTOP that comes meanwhile waits behind no more than a batch
            batch = [self._queue.get()]
            with contextlib.suppress(queue.Empty):
                while len(batch) < WRITE_BATCH_FRAMES:
                    batch.append(self._queue.get_nowait())
            batch.sort(key=lambda entry: entry[:2])
            items = [item for _, _, item in batch]
            stop = None in items
            messages = items[: items.index(None)] if stop else items
            try:
                if port is not None:  # the LAWICEL lines python-can would write, without its tcdrain per frame
                    port.write(b"".join(_slcan_line(message) for message, _ in messages))
                else:
                    for message, _ in messages:
                        bus.send(message)
            except Exception as err:  # the port went away: the loop learns it, and the link is lost
                lost = LinkLostError(f"link {self.link.name}: cannot send: {err}")
                with contextlib.suppress(RuntimeError):  # the loop is closed already
                    self.loop.call_soon_threadsafe(self.link._lost, lost)
                return
            finally:
                for item in items:
                    if item is not None and item[1]:
                        self._space.release()
            if stop:
                return


def _slcan_line(message: Any) -> bytes:
    """A classic standard-identifier data frame as an slcan (LAWICEL) transmit command."""
    return b"t%03X%d%s\r" % (message.arbitration_id, len(message.data), bytes(message.data).hex().upper().encode())


#: SocketCAN's default socket buffer holds about 280 frames; ask for room for a few thousand
RECEIVE_BUFFER_BYTES = 4 << 20


def _enlarge_receive_buffer(bus: Any) -> None:
    """Give a SocketCAN socket more room, so a burst from many boards is not dropped by the kernel.

    The kernel caps the request at net.core.rmem_max; that is the best an unprivileged daemon gets.
    """
    sock = getattr(bus, "socket", None)
    if isinstance(sock, socket.socket):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)


def _shutdown(bus: Any) -> None:
    """A bus opened after nobody waited for it any more (the open took too long): released at once."""
    bus.shutdown()


def _make_bus(interface: str, channel: str, filters: list[dict[str, int]] | None, options: dict[str, Any]) -> Any:
    import can

    if interface == "slcan":
        return _tolerant_slcan_bus()(channel=channel, can_filters=filters, **options)
    return can.Bus(interface=interface, channel=channel, can_filters=filters, **options)


def _tolerant_slcan_bus() -> type:
    """python-can's slcan bus, but a garbled line (a bad USB cable) is counted and skipped, not an error for ever.

    python-can 4.6 decodes each line as UTF-8 before clearing its buffer: one byte that is not
    UTF-8 leaves the line in the buffer, and every later read fails on it again; a line that
    is ASCII but not a frame raises ValueError from ``recv`` (python-can issue #1821). Here both
    become ``garbled`` (with the bytes, for the log) and reading goes on with the next line.
    """
    from can.interfaces.slcan import slcanBus

    class TolerantSlcanBus(slcanBus):  # type: ignore[misc]
        garbled = 0
        last_garbled = b""

        def _recv_internal(self, timeout: float | None) -> tuple[Any, bool]:
            import can

            try:
                return super()._recv_internal(timeout)  # type: ignore[no-any-return]
            except can.CanOperationError as err:
                if not isinstance(err.__cause__, UnicodeDecodeError):
                    raise  # the port itself failed: the link is lost
                self.last_garbled = bytes(self._buffer)
                self._buffer.clear()  # python-can's own line buffer: the garbled line must not stay in it
            except (ValueError, IndexError):
                self.last_garbled = b"(a line that is not a frame)"
            self.garbled += 1
            return None, False

    return TolerantSlcanBus


class _BusReader:
    """Reads a python-can bus into its link: on the loop where the bus has a file descriptor, else in a thread.

    Not python-can's Notifier: with a loop and a bus that has a file descriptor (SocketCAN,
    slcan), the Notifier calls ``recv()`` from a loop reader callback, and an exception there goes
    to the loop's exception handler on every readable event (about 85 tracebacks a second for a
    garbled slcan line) while its reader stays registered and the link looks alive. Here any
    failure of ``recv`` ends the link, which its port then reopens.
    """

    def __init__(self, link: CanLink, bus: Any, loop: asyncio.AbstractEventLoop) -> None:
        self.link = link
        self.bus = bus
        self.loop = loop
        self._stopped = threading.Event()
        self._garbled_seen = 0
        self._fd: int | None = None
        self._thread: threading.Thread | None = None
        try:
            self._fd = int(bus.fileno())
        except (NotImplementedError, OSError, ValueError, Exception):  # python-can raises CanOperationError too
            self._fd = None
        if self._fd is not None and self._fd >= 0:
            loop.add_reader(self._fd, self._readable)
        else:
            self._fd = None
            self._thread = threading.Thread(target=self._run, name=f"{link.name} reader", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stopped.set()
        if self._fd is not None:
            with contextlib.suppress(Exception):
                self.loop.remove_reader(self._fd)
            self._fd = None

    def _readable(self) -> None:
        """On the loop: take what is there (a bounded number of frames, so one busy bus cannot hold the loop)."""
        for _ in range(FRAMES_PER_WAKE):
            try:
                frame = self.bus.recv(0)
            except Exception as err:  # whatever python-can raised, the port cannot be read: the link is lost
                self._failed(err)
                return
            self._count_garbled()
            if frame is None:
                return
            self.link._frame_arrived(frame)

    def _run(self) -> None:
        """In a thread, for buses without a file descriptor (virtual, pcan, kvaser, ...)."""
        while not self._stopped.is_set():
            try:
                frame = self.bus.recv(0.1)
            except Exception as err:
                if not self._stopped.is_set():
                    with contextlib.suppress(RuntimeError):  # the loop is closed already
                        self.loop.call_soon_threadsafe(self._failed, err)
                return
            if frame is not None:
                with contextlib.suppress(RuntimeError):
                    self.loop.call_soon_threadsafe(self.link._frame_arrived, frame)

    def _count_garbled(self) -> None:
        garbled = getattr(self.bus, "garbled", 0)
        if garbled != self._garbled_seen:
            self.link._garbled(garbled - self._garbled_seen, getattr(self.bus, "last_garbled", b""))
            self._garbled_seen = garbled

    def _failed(self, err: BaseException) -> None:
        if self._stopped.is_set():
            return
        self.stop()
        self.link._lost(LinkLostError(f"link {self.link.name}: cannot read: {os_reason(err)}"))
