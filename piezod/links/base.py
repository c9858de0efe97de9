"""The one interface every link to driver boards offers.

A link carries ``firmware_protocol`` messages to and from boards (by node id) over some
transport: CAN through python-can, a byte stream through pyserial, a pty, or memory.
Any link can be made to take each frame's real time on the wire (``wire.WireModel``), to
lose, corrupt, duplicate and delay frames (``faults.FaultConfig``, seeded), and to record its
traffic in a file standard CAN tools read (``recorder.TrafficRecorder``). Links live on the
daemon's asyncio loop; blocking I/O underneath is bridged here, at the edge, and nowhere else.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from firmware_protocol import Message, can_id, encode_can
from piezod.errors import LinkClosedError, LinkError, LinkLostError, TransmitBusyError
from piezod.links.faults import FaultConfig
from piezod.links.recorder import TrafficRecorder
from piezod.links.wire import WireModel


@dataclass(frozen=True)
class Received:
    """A message from a board (or, on a board's link, from the host)."""

    node_id: int
    message: Message
    at: float  # loop time of arrival


@dataclass
class LinkStats:
    frames_sent: int = 0
    frames_received: int = 0
    bytes_sent: int = 0
    bytes_received: int = 0
    decode_errors: int = 0  # frames that arrived but were not valid messages
    crc_errors: int = 0
    garbled: int = 0  # lines from a serial-port CAN adapter (slcan) that were not frames at all
    dropped_by_faults: int = 0
    corrupted_by_faults: int = 0
    duplicated_by_faults: int = 0
    delayed_by_faults: int = 0
    reconnects: int = 0
    transmit_busy: int = 0  # times the transport's transmit buffer was full and a frame had to wait

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def os_reason(err: BaseException) -> str:
    """What the operating system said, from the OSError somewhere under ``err`` ('No such file or directory').

    The libraries beneath wrap it (pyserial in SerialException, python-can in CanError), each
    adding its own words and the path again; people need the system's sentence.
    """
    reason = str(err)
    seen: BaseException | None = err
    while seen is not None:  # the innermost one: pyserial's SerialException is an OSError that quotes it
        if isinstance(seen, OSError) and seen.strerror:
            reason = seen.strerror
        seen = seen.__cause__ or seen.__context__
    return reason


Frame = Any  # what a transport carries: (arbitration id, data) on CAN, bytes on serial, a message in memory


class Link(ABC):
    """Messages to and from boards over one transport.

    ``open()`` (again, after a LinkLostError, to reconnect), ``send()``, ``receive()``,
    ``close()``. Subclasses provide ``_open``, ``_close`` and ``_transmit`` and call
    ``_deliver`` with what arrives and ``_lost`` when the device goes away.
    """

    kind: ClassVar[str]
    #: how long a frame may wait for a full transmit buffer before the link counts as lost
    busy_timeout_s: float = 1.0

    def __init__(
        self,
        name: str,
        *,
        faults: FaultConfig | None = None,
        wire: WireModel | None = None,
        record: str | Path | None = None,
    ) -> None:
        self.name = name
        self.faults = faults or FaultConfig()
        self.wire = wire
        self.record_path = Path(record) if record is not None else None
        self.stats = LinkStats()
        self._rng = random.Random(self.faults.seed)
        self._queue: asyncio.Queue[Received | BaseException] = asyncio.Queue()
        self._open = False
        self._failure: BaseException | None = None
        self._recorder: TrafficRecorder | None = None
        self._opened_once = False
        self._pending: set[asyncio.Task[None]] = set()
        self._closing_after_loss: asyncio.Task[None] | None = None

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} {'open' if self._open else 'closed'}>"

    @property
    def is_open(self) -> bool:
        return self._open

    async def open(self) -> None:
        """Open the transport (idempotent); after the link was lost, this reconnects."""
        if self._open:
            return
        if self._closing_after_loss is not None:
            await self._closing_after_loss  # what the lost transport held is released first
        self._queue = asyncio.Queue()
        self._failure = None
        await self._open_transport()
        if self.record_path is not None and self._recorder is None:
            self._recorder = TrafficRecorder(self.record_path, self.name)
        if self._opened_once:
            self.stats.reconnects += 1
        self._opened_once = True
        self._open = True

    async def close(self) -> None:
        if self._closing_after_loss is not None:
            await self._closing_after_loss
        if not self._open and self._recorder is None:
            return
        self._open = False
        for task in list(self._pending):
            task.cancel()
        try:
            await self._close_transport()
        finally:
            self._queue.put_nowait(LinkClosedError(f"link {self.name} was closed"))
            if self._recorder is not None:
                self._recorder.close()
                self._recorder = None

    async def __aenter__(self) -> Link:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def send(self, message: Message, node_id: int) -> None:
        """Send one message to (or from) ``node_id``.

        Raises:
            LinkClosedError: the link is not open.
            LinkLostError: the device went away.
            LocalProtocolError: the node id is invalid for this message.
        """
        self._check_usable()
        encode_can(message, node_id)  # validates the node id for this message before any fault
        copies = 1
        if self.faults.active:
            if self._rng.random() < self.faults.drop:
                self.stats.dropped_by_faults += 1
                return
            if self._rng.random() < self.faults.duplicate:
                self.stats.duplicated_by_faults += 1
                copies = 2
        for _ in range(copies):
            corrupt = bool(self.faults.corrupt) and self._rng.random() < self.faults.corrupt
            if corrupt:
                self.stats.corrupted_by_faults += 1
            if self.faults.delay and self._rng.random() < self.faults.delay:
                self.stats.delayed_by_faults += 1
                task = asyncio.get_running_loop().create_task(self._send_later(message, node_id, corrupt))
                self._pending.add(task)
                task.add_done_callback(self._pending.discard)
                continue
            await self._send_now(message, node_id, corrupt)

    def send_urgent(self, message: Message, node_id: int) -> bool:
        """Send now, in the caller's step of the event loop, if the transport takes the frame at once.

        For an ESTOP: it leaves before anything else the loop has to do. False (nothing sent) when
        it cannot go straight out (closed, a full buffer, faults or a wire model to go through):
        then ``send`` it as usual.
        """
        if not self._open or self._failure is not None or self.wire is not None or self.faults.active:
            return False
        try:
            self._transmit(self._frame(message, node_id))
        except LinkError:  # busy, or worse: the ordinary path waits, or reports it
            return False
        self.stats.frames_sent += 1
        if self._recorder is not None:
            self._recorder.record(message, node_id, received=False)
        return True

    async def _send_later(self, message: Message, node_id: int, corrupt: bool) -> None:
        await asyncio.sleep(self.faults.delay_s)
        if self._open:
            await self._send_now(message, node_id, corrupt)

    async def _send_now(self, message: Message, node_id: int, corrupt: bool) -> None:
        frame = self._frame(message, node_id)
        if corrupt:
            frame = self._corrupt(frame, self._rng)

        async def deliver_later() -> None:
            try:
                await self._put(frame)
            except LinkError as err:  # the sender has moved on: the link learns it instead
                self._lost(err)

        if self.wire is not None:
            await self.wire.transmit(can_id(message.TYPE, node_id), self.wire.seconds(message, node_id), deliver_later)
        else:
            await self._put(frame)
        if self._recorder is not None:
            self._recorder.record(message, node_id, received=False)

    async def _put(self, frame: Frame | None) -> None:
        """Hand a frame (None: one the wire destroyed) to the transport, waiting while its buffer is full."""
        loop = asyncio.get_running_loop()
        deadline: float | None = None
        while frame is not None and self._open:
            try:
                self._transmit(frame)
                break
            except TransmitBusyError as busy:
                now = loop.time()
                deadline = deadline if deadline is not None else now + self.busy_timeout_s
                if now >= deadline:
                    lost = LinkLostError(
                        f"link {self.name}: the transmit buffer stayed full for {self.busy_timeout_s:g} s ({busy}); "
                        "is the bus off, or no other node acknowledging frames?"
                    )
                    self._lost(lost)
                    raise lost from busy
                self.stats.transmit_busy += 1
                await asyncio.sleep(0.001)
        self.stats.frames_sent += 1

    async def receive(self, timeout: float | None = None) -> Received | None:
        """The next message that arrived, or None after ``timeout`` seconds.

        Raises:
            LinkClosedError: the link is (or gets) closed.
            LinkLostError: the device went away.
        """
        if self._failure is not None and self._queue.empty():
            raise self._failure
        if not self._open and self._queue.empty():
            raise LinkClosedError(f"link {self.name} is not open")
        if timeout is not None and timeout <= 0:
            return self.receive_nowait()  # a zero timeout would miss what is already there
        try:
            # asyncio.timeout, not wait_for: 3.11's wait_for can swallow the caller's cancellation
            async with asyncio.timeout(timeout):
                item = await self._queue.get()
        except TimeoutError:
            return None
        if isinstance(item, BaseException):
            self._queue.put_nowait(item)  # every later receive sees the same end
            raise item
        return item

    def receive_nowait(self) -> Received | None:
        """A message that already arrived, or None."""
        if self._queue.empty():
            return None
        item = self._queue.get_nowait()
        if isinstance(item, BaseException):
            self._queue.put_nowait(item)
            raise item
        return item

    def abandon(self, reason: str) -> None:
        """Treat the link as lost (its user saw it fail): receivers get LinkLostError, ``open()`` starts afresh."""
        self._lost(LinkLostError(f"link {self.name}: {reason}"))

    # --- for subclasses ------------------------------------------------------------------------

    def _deliver(self, node_id: int, message: Message) -> None:
        """A valid message arrived (call on the loop's thread)."""
        self.stats.frames_received += 1
        if self._recorder is not None:
            self._recorder.record(message, node_id, received=True)
        self._queue.put_nowait(Received(node_id, message, asyncio.get_running_loop().time()))

    def _lost(self, err: BaseException) -> None:
        """The device went away (call on the loop's thread): receivers get a LinkLostError."""
        if self._failure is not None or not self._open:
            return
        self._open = False
        failure = err if isinstance(err, LinkLostError) else LinkLostError(f"link {self.name} was lost: {err}")
        failure.__cause__ = err if failure is not err else None
        self._failure = failure
        self._queue.put_nowait(failure)
        # release the transport; the next open() waits for that and starts afresh
        self._closing_after_loss = asyncio.get_running_loop().create_task(self._close_after_loss())

    async def _close_after_loss(self) -> None:
        try:
            with contextlib.suppress(Exception):  # the device is gone: closing what is left may fail too
                await self._close_transport()
        finally:
            self._closing_after_loss = None

    def _check_usable(self) -> None:
        if self._failure is not None:
            raise self._failure
        if not self._open:
            raise LinkClosedError(f"link {self.name} is not open")

    def _frame(self, message: Message, node_id: int) -> Frame:
        """The transport's frame for a message (CAN by default)."""
        return encode_can(message, node_id)

    def _corrupt(self, frame: Frame, rng: random.Random) -> Frame | None:
        """A corrupted frame, or None where the receiver's hardware would discard it (CAN's CRC-15)."""
        return None

    @abstractmethod
    async def _open_transport(self) -> None: ...

    @abstractmethod
    async def _close_transport(self) -> None: ...

    @abstractmethod
    def _transmit(self, frame: Frame) -> None:
        """Put one frame on the transport now.

        Raises LinkLostError if the device is gone, TransmitBusyError if its buffer is full for now.
        """
