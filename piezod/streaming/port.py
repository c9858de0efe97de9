"""A port: one link and the boards on it (several node ids on one CAN bus, or one board on a serial line).

It reads the link in one task and hands each message to its robot, sends for the robots,
and reopens the link when it is lost. ESTOP frames go out through ``send_urgent``, in the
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


class Port:
    """One link and the robots on it. Reads in one task; reopens the link when it is lost."""

    def __init__(self, link: Link, *, reconnect_interval_s: float = 0.5) -> None:
        self.link = link
        self.reconnect_interval_s = reconnect_interval_s
        self.robots: dict[int, Robot] = {}
        self._reader: asyncio.Task[None] | None = None
        self._closing = False
        self._urgent_tasks: set[asyncio.Task[bool]] = set()
        self.last_error: str = ""

    def attach(self, robot: Robot) -> None:
        if robot.node_id in self.robots:
            raise BoardIncompatibleError(
                f"robots {self.robots[robot.node_id].name!r} and {robot.name!r} share node {robot.node_id} "
                f"on {self.link.name}"
            )
        self.robots[robot.node_id] = robot

    async def start(self) -> None:
        """Open the link (trying again in the background if it fails) and start reading."""
        self._closing = False
        try:
            await self.link.open()
        except LinkError as err:
            self.last_error = str(err)
            log.warning("%s", err)
        self._reader = asyncio.get_running_loop().create_task(self._read(), name=f"port {self.link.name}")

    async def close(self) -> None:
        self._closing = True
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
            self._reader = None
        await self.link.close()

    async def send(self, message: Message, node_id: int) -> bool:
        """Send; False (and the robots told) when the link is down."""
        try:
            await self.link.send(message, node_id)
        except LinkError as err:
            self._link_down(str(err))
            return False
        return True

    def send_urgent(self, message: Message, node_id: int) -> None:
        """Send now if the link takes it at once (``Link.send_urgent``), or else as soon as the loop can."""
        if self.link.send_urgent(message, node_id):
            return
        task = asyncio.get_running_loop().create_task(self.send(message, node_id))
        self._urgent_tasks.add(task)
        task.add_done_callback(self._urgent_tasks.discard)

    async def _read(self) -> None:
        loop = asyncio.get_running_loop()
        while not self._closing:
            if not self.link.is_open:
                await asyncio.sleep(self.reconnect_interval_s)
                try:
                    await self.link.open()
                except LinkError as err:
                    self.last_error = str(err)
                    continue
                log.info("link %s is back", self.link.name)
                self.last_error = ""
                for robot in self.robots.values():
                    robot._link_up(loop.time())
                continue
            try:
                received = await self.link.receive()
            except LinkError as err:
                self._link_down(str(err))
                continue
            if received is None:
                continue
            target = self.robots.get(received.node_id)
            if target is not None:
                target._receive(received.message, loop.time())

    def _link_down(self, reason: str) -> None:
        if reason != self.last_error:
            log.warning("link %s: %s", self.link.name, reason)
        self.last_error = reason
        for robot in self.robots.values():
            robot._link_down(reason)

    def estop_all(self, reason: str = "ESTOP of every robot") -> None:
        """ESTOP to every board on this link at once: one broadcast frame, and each board's own."""
        self.send_urgent(Estop(0), BROADCAST_NODE)
        for robot in self.robots.values():
            robot.estop(reason)
