"""The one interface every link to driver boards offers, and what every link can switch on.

A link carries ``firmware_protocol`` messages to and from boards (by node id) over some
transport: CAN through python-can, a byte stream through pyserial, a pty, or memory.
Any link can be made to take each frame's real time on the wire (``WireModel``), to
lose, corrupt, duplicate and delay frames (``FaultConfig``, seeded), and to record its
traffic in a file standard CAN tools read. Links live on the daemon's asyncio loop;
blocking I/O underneath is bridged here, at the edge, and nowhere else.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import math
import random
import time
from abc import ABC, abstractmethod
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from firmware_protocol import Message, can_id, encode_can
from firmware_protocol.can_codec import encode_payload
from firmware_protocol.capacity import SERIAL_BITS_PER_BYTE, can_frame_bits
from piezod.errors import InputError, LinkClosedError, LinkError, LinkLostError, TransmitBusyError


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
    dropped_by_faults: int = 0
    corrupted_by_faults: int = 0
    duplicated_by_faults: int = 0
    delayed_by_faults: int = 0
    reconnects: int = 0
    transmit_busy: int = 0  # times the transport's transmit buffer was full and a frame had to wait

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class FaultConfig:
    """Seeded frame faults on sending: each rate is the chance per frame."""

    drop: float = 0.0
    corrupt: float = 0.0
    duplicate: float = 0.0
    delay: float = 0.0
    delay_s: float = 0.005
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt", "duplicate", "delay"):
            rate = getattr(self, name)
            if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0.0 <= rate <= 1.0:
                raise InputError(f"fault rate {name} must be from 0 to 1, not {rate!r}", field=name)
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise InputError(f"delay_s must be ≥ 0, not {self.delay_s!r}", field="delay_s")

    @property
    def active(self) -> bool:
        return any((self.drop, self.corrupt, self.duplicate, self.delay))


Frame = Any  # what a transport carries: (arbitration id, data) on CAN, bytes on serial, a message in memory


class WireModel:
    """Frames take their real time on the wire: one at a time, the most urgent first.

    A CAN bus (``bitrate``) is one medium shared by every node, so the same model may
    serve both ends of a link; waiting frames win arbitration by identifier. A serial
    line (``baud``, full duplex: one model per direction) sends in order. Like a
    controller, the model has a small transmit buffer: ``send`` returns once its frame is
    in it, and waits while it is full, unless its frame is more urgent than everything
    waiting (an ESTOP never waits behind segments). ``time_factor`` > 1 runs the wire faster.
    """

    def __init__(
        self, *, bitrate: int | None = None, baud: int | None = None, time_factor: float = 1.0, buffer_frames: int = 4
    ) -> None:
        if (bitrate is None) == (baud is None):
            raise InputError("a wire model needs exactly one of bitrate (CAN) and baud (serial)")
        rate = bitrate if bitrate is not None else baud
        if not isinstance(rate, int) or isinstance(rate, bool) or rate <= 0:
            raise InputError(f"the wire rate must be a positive integer, not {rate!r}")
        if not (isinstance(time_factor, int | float) and time_factor > 0):
            raise InputError(f"time_factor must be > 0, not {time_factor!r}")
        self.bitrate = bitrate
        self.baud = baud
        self.time_factor = float(time_factor)
        self.buffer_frames = buffer_frames
        self._queue: list[tuple[int, int, float, float, Callable[[], Awaitable[None]]]] = []
        self._order = itertools.count()
        self._free_at = 0.0
        self._space_at = 0.0
        self._wakeup: asyncio.Event | None = None
        self._space: asyncio.Event | None = None
        self._task: asyncio.Task[None] | None = None
        self.busy_s = 0.0
        self.frames = 0

    def seconds(self, message: Message, node_id: int) -> float:
        """How long this message occupies the wire."""
        if self.bitrate is not None:
            arbitration_id, data = encode_can(message, node_id)
            return can_frame_bits(arbitration_id, data) / self.bitrate / self.time_factor
        from firmware_protocol import encode_serial

        assert self.baud is not None
        return len(encode_serial(message, node_id)) * SERIAL_BITS_PER_BYTE / self.baud / self.time_factor

    async def transmit(self, priority: int, seconds: float, deliver: Callable[[], Awaitable[None]]) -> None:
        """Put a frame in the transmit buffer (waiting while it is full); ``deliver`` runs when its last bit is sent."""
        loop = asyncio.get_running_loop()
        rank = priority if self.bitrate is not None else 0  # CAN arbitrates; a UART sends in order
        queued_at = loop.time()
        while len(self._queue) >= self.buffer_frames and not (self._queue and rank < min(q[0] for q in self._queue)):
            self._space = self._space or asyncio.Event()
            await self._space.wait()
            # A sender kept waiting is ready the moment a place frees, on the wire's clock: the
            # loop's late wake-ups (its timers round to a millisecond) must not show up as gaps.
            queued_at = min(loop.time(), self._space_at)
        heapq.heappush(self._queue, (rank, next(self._order), queued_at, seconds, deliver))
        if self._task is None or self._task.done():
            self._wakeup = asyncio.Event()
            self._task = loop.create_task(self._run(), name="wire model")
        assert self._wakeup is not None
        self._wakeup.set()

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        assert self._wakeup is not None
        while True:
            if not self._queue:
                self._wakeup.clear()
                try:
                    async with asyncio.timeout(1.0):
                        await self._wakeup.wait()
                except TimeoutError:
                    if not self._queue:
                        return
                continue
            _, _, queued_at, seconds, deliver = heapq.heappop(self._queue)
            # a frame starts when the wire is free or when it was queued, whichever is later:
            # late wake-ups of this task do not add up while the wire stays busy
            start = max(self._free_at, queued_at)
            if self._space is not None:
                self._space_at = start  # its place in the buffer is free from the moment it starts
                self._space.set()
                self._space = None
            self._free_at = start + seconds
            self.busy_s += seconds
            self.frames += 1
            # Sleep only when ahead of the wire by more than a timer tick: the average rate is
            # the wire's, and frames leave within half a millisecond of their real time.
            now = loop.time()
            if self._free_at - now > 0.0005:
                await asyncio.sleep(self._free_at - now)
            await deliver()
            await asyncio.sleep(0)  # let waiting senders refill the buffer before the next frame


class TrafficRecorder:
    """Every frame of a link, in a log file standard CAN tools read (by suffix: .asc, .blf, .log, .csv).

    Serial and in-memory links are recorded as the CAN frames their messages would be,
    so one viewer, ``cantools decode`` or ``can.player`` serves every link. Text formats are
    flushed every ``flush_interval_s``, so that ``tail -f`` shows the traffic as it happens.
    """

    flush_interval_s = 0.1

    def __init__(self, path: str | Path, channel: str) -> None:
        import can

        self.path = Path(path)
        self.channel = channel
        self._can = can
        try:
            self._writer = can.Logger(str(self.path))
        except (ValueError, OSError) as err:
            raise LinkError(f"cannot record traffic to {self.path}: {err}") from err
        writer = self._writer
        self._text_file = writer.file if isinstance(writer, can.io.generic.TextIOMessageWriter) else None
        self._next_flush = 0.0

    def record(self, message: Message, node_id: int, *, received: bool) -> None:
        frame = self._can.Message(
            timestamp=time.time(),
            arbitration_id=can_id(message.TYPE, node_id),
            data=encode_payload(message),
            is_extended_id=False,
            is_rx=received,
            channel=self.channel,
        )
        self._writer.on_message_received(frame)
        if self._text_file is not None and frame.timestamp >= self._next_flush:
            self._next_flush = frame.timestamp + self.flush_interval_s
            self._text_file.flush()

    def close(self) -> None:
        self._writer.stop()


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

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} {'open' if self._open else 'closed'}>"

    @property
    def is_open(self) -> bool:
        return self._open

    async def open(self) -> None:
        """Open the transport (idempotent); after the link was lost, this reconnects."""
        if self._open:
            return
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
        # release the transport; the next open() starts afresh
        task = asyncio.get_running_loop().create_task(self._close_after_loss())
        self._pending.add(task)
        task.add_done_callback(self._pending.discard)

    async def _close_after_loss(self) -> None:
        with contextlib.suppress(Exception):  # the device is gone: closing what is left may fail too
            await self._close_transport()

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
