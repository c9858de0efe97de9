"""A port: one link and the boards on it (several node ids on one CAN bus, or one board on a serial line).

It opens the link, reads it in one task and hands each message to its robot, and sends for
the robots. A link that cannot be opened (an adapter unplugged at boot) or that is lost is
tried again with capped exponential backoff, for ever, without holding the event loop: the
robots wait, and say why (``problem``). ESTOP frames go out through ``send_urgent``, in the
caller's own step of the event loop when the transport takes them at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import TYPE_CHECKING

from firmware_protocol import Estop, Message
from firmware_protocol.can_codec import BROADCAST_NODE
from piezod.errors import BoardIncompatibleError, LinkError
from piezod.links.base import Link

if TYPE_CHECKING:
    from piezod.streaming.robot import Robot

log = logging.getLogger(__name__)

#: the first retry of a link that is down, and the longest wait between retries
RETRY_FIRST_S, RETRY_MAX_S = 0.2, 5.0
#: an open that takes longer than this (a device that does not answer) counts as failed
OPEN_TIMEOUT_S = 5.0


class Port:
    """One link and the robots on it."""

    def __init__(self, link: Link, *, retry_first_s: float = RETRY_FIRST_S, retry_max_s: float = RETRY_MAX_S) -> None:
        self.link = link
        self.retry_first_s = retry_first_s
        self.retry_max_s = retry_max_s
        self.robots: dict[int, Robot] = {}
        self.problem = "not opened yet"  # why the link is down; empty while it is up
        self._task: asyncio.Task[None] | None = None
        self._closing = asyncio.Event()
        self._urgent_tasks: set[asyncio.Task[bool]] = set()

    @property
    def is_up(self) -> bool:
        return self.link.is_open and not self.problem

    @property
    def last_error(self) -> str:
        """The problem, if there is one (the name the API's events use)."""
        return self.problem

    def attach(self, robot: Robot) -> None:
        if robot.node_id in self.robots:
            raise BoardIncompatibleError(
                f"robots {self.robots[robot.node_id].name!r} and {robot.name!r} share node {robot.node_id} "
                f"on {self.link.name}"
            )
        self.robots[robot.node_id] = robot

    async def start(self) -> None:
        """Open the link and read it, in a task of its own: a link that is down does not hold the start."""
        self._closing.clear()
        self._task = asyncio.get_running_loop().create_task(self._run(), name=f"port {self.link.name}")

    async def close(self) -> None:
        self._closing.set()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        await self.link.close()

    async def send(self, message: Message, node_id: int) -> bool:
        """Send; False (and the robots told) when the link is down."""
        if not self.is_up:
            return False
        try:
            await self.link.send(message, node_id)
        except LinkError as err:
            self._down(str(err))
            return False
        return True

    def send_urgent(self, message: Message, node_id: int) -> None:
        """Send now if the link takes it at once (``Link.send_urgent``), or else as soon as the loop can."""
        if not self.is_up or self.link.send_urgent(message, node_id):
            return  # a link that is down gets it from the session's repeats once it is back
        task = asyncio.get_running_loop().create_task(self.send(message, node_id))
        self._urgent_tasks.add(task)
        task.add_done_callback(self._urgent_tasks.discard)

    def estop_all(self, reason: str = "ESTOP of every robot") -> None:
        """ESTOP to every board on this link at once: one broadcast frame, and each board's own."""
        self.send_urgent(Estop(0), BROADCAST_NODE)
        for robot in self.robots.values():
            robot.estop(reason)

    # --- the port's task ---------------------------------------------------------------------------

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        delay_s = self.retry_first_s
        while not self._closing.is_set():
            if not self.link.is_open:
                try:
                    async with asyncio.timeout(OPEN_TIMEOUT_S):
                        await self.link.open()
                except (LinkError, TimeoutError) as err:
                    reason = str(err) or f"opening {self.link.name} took longer than {OPEN_TIMEOUT_S:g} s"
                    self._down(reason)
                    await self._pause(delay_s)
                    delay_s = min(2 * delay_s, self.retry_max_s)
                    continue
                delay_s = self.retry_first_s
                log.info("link %s is up", self.link.name)
                self.problem = ""
                for robot in self.robots.values():
                    robot._link_up(loop.time())
                continue
            try:
                received = await self.link.receive()
            except LinkError as err:
                self._down(str(err))
                await self._pause(delay_s)  # a device that went away may take a moment to come back
                continue
            if received is None:
                continue
            target = self.robots.get(received.node_id)
            if target is not None:
                target._receive(received.message, loop.time())

    async def _pause(self, seconds: float) -> None:
        """Wait before the next try; ``close()`` ends the wait at once."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(seconds):
                await self._closing.wait()

    def _down(self, reason: str) -> None:
        if reason != self.problem:
            log.warning("link %s: %s", self.link.name, reason)
        self.problem = reason
        if self.link.is_open:  # a send failed on a link that still looks open: make it reopen
            self.link.abandon(reason)
        for robot in self.robots.values():
            robot._link_down(reason)
