"""The wire-time model any link can switch on: each frame takes its real time on the wire, the most urgent first."""

from __future__ import annotations

import asyncio
import heapq
import itertools
from collections.abc import Awaitable, Callable

from firmware_protocol import Message, encode_can, encode_serial
from firmware_protocol.capacity import SERIAL_BITS_PER_BYTE, can_frame_bits
from piezod.errors import InputError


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
