"""Messages over CAN through python-can: any interface it supports, chosen by name.

``socketcan`` on a lab machine, ``virtual`` in-process, ``slcan`` over a serial port or
pty (a CANable-style USB adapter, or the emulator's), ``pcan``, ``kvaser``, … python-can's
Notifier reads on the loop (or on its own thread for buses without a file descriptor)
into an asyncio reader; frames are sent without blocking the loop: SocketCAN's send does
not block, and interfaces that write to a serial port (slcan) get a writer thread. python-can's
errors are translated into LinkError here, at the edge that calls it.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import itertools
import queue
import socket
import threading
from collections.abc import Iterable
from typing import Any

from firmware_protocol import Direction, RemoteProtocolError, decode_can
from firmware_protocol.can_codec import BROADCAST_NODE, NODE_MASK, TYPE_MASK, can_id
from firmware_protocol.messages import MessageType
from piezod.errors import LinkError, LinkLostError, TransmitBusyError
from piezod.links.base import Frame, Link

#: python-can interfaces whose send() is a blocking write to a serial port: when the adapter's buffer
#: is full (a saturated bus, or a slow reader on the far side of a pty) it waits, tens of ms measured
SERIAL_PORT_INTERFACES = frozenset({"slcan", "serial", "robotell", "seeedstudio"})
WRITE_BATCH_FRAMES = 8
ESTOP_IDENTIFIERS = can_id(MessageType.ESTOP, 0)  # the type bits of every node's ESTOP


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
        self._notifier: Any = None
        self._reader: Any = None
        self._pump: asyncio.Task[None] | None = None
        self._writer: _WriterThread | None = None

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
            # creating a bus may block (slcan opens and configures a port): off the loop
            self._bus = await loop.run_in_executor(
                None,
                lambda: can.Bus(interface=self.interface, channel=self.channel, can_filters=self._filters(), **options),
            )
        except (can.CanError, OSError, ValueError, ImportError) as err:
            raise LinkError(f"cannot open CAN {self.interface} channel {self.channel!r}: {err}") from err
        _enlarge_receive_buffer(self._bus)
        self._reader = can.AsyncBufferedReader()
        self._notifier = can.Notifier(self._bus, [self._reader, _error_listener(self, loop)], timeout=0.1, loop=loop)
        self._pump = loop.create_task(self._read_frames(), name=f"{self.name} reader")
        if self.interface in SERIAL_PORT_INTERFACES:
            self._writer = _WriterThread(self, loop)

    async def _read_frames(self) -> None:
        wanted = Direction.BOARD_TO_HOST if self.side == "host" else Direction.HOST_TO_BOARD
        async for frame in self._reader:
            if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id:
                continue
            self.stats.bytes_received += len(frame.data)
            try:
                node_id, message = decode_can(frame.arbitration_id, bytes(frame.data))
            except RemoteProtocolError:
                self.stats.decode_errors += 1
                continue
            if message.DIRECTION is wanted:
                self._deliver(node_id, message)

    async def _close_transport(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            await writer.close()
        if self._pump is not None:
            self._pump.cancel()
            self._pump = None
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        if self._bus is not None:
            bus, self._bus = self._bus, None
            with contextlib.suppress(Exception):  # the device may already be gone; nothing left to release
                await asyncio.get_running_loop().run_in_executor(None, bus.shutdown)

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
        await asyncio.get_running_loop().run_in_executor(None, self.thread.join, 2.0)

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


def _error_listener(link: CanLink, loop: asyncio.AbstractEventLoop) -> Any:
    """A python-can listener that turns an error in its reader into a lost link, on the loop's thread."""
    import can

    class ErrorListener(can.Listener):  # type: ignore[misc]
        def on_message_received(self, msg: can.Message) -> None:
            pass

        def on_error(self, exc: Exception) -> None:
            loop.call_soon_threadsafe(link._lost, exc)

    return ErrorListener()
