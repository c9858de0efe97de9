"""A minimal host for tests: a HostSession driven over a link, until a job's segments are executed."""

from __future__ import annotations

import asyncio
from collections.abc import Iterable

from firmware_protocol import HostSession, Start, Stop
from firmware_protocol.session import Event
from piezod.links.base import Link
from piezod.segments import SegmentSpec


class HostDriver:
    def __init__(self, link: Link, node: int) -> None:
        self.link = link
        self.node = node
        self.session = HostSession(node)
        self.events: list[Event] = []
        self.alive = True

    async def pump(self, seconds: float = 0.0) -> None:
        """Exchange messages and run timers for ``seconds`` (at least once)."""
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        while True:
            await self.step()
            if loop.time() >= end:
                return

    async def step(self, wait: float = 0.002) -> None:
        loop = asyncio.get_running_loop()
        for message in self.session.outgoing():
            if self.alive:
                await self.link.send(message, self.node)
        received = await self.link.receive(wait)
        while received is not None:
            if self.alive:
                self.events += self.session.receive(received.message, loop.time())
            received = self.link.receive_nowait()
        if self.alive:
            self.events += self.session.tick(loop.time())

    async def connect(self, timeout: float = 5.0) -> None:
        self.session.connect(asyncio.get_running_loop().time())
        await self.until(lambda: self.session.ready, timeout)

    async def until(self, condition, timeout: float = 10.0) -> bool:  # type: ignore[no-untyped-def]
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while not condition():
            if loop.time() > end:
                return False
            await self.step()
        return True

    async def command(self, kind: type, timeout: float = 5.0) -> None:
        from firmware_protocol.session import CommandConfirmed

        before = sum(isinstance(e, CommandConfirmed) for e in self.events)
        self.session.command(kind, asyncio.get_running_loop().time())
        assert await self.until(lambda: sum(isinstance(e, CommandConfirmed) for e in self.events) > before, timeout)

    async def run_job(self, specs: Iterable[SegmentSpec], *, timeout: float = 60.0, stop: bool = True) -> int:
        """Stream ``specs``, START once the first are queued, wait until all are executed; returns the count."""
        loop = asyncio.get_running_loop()
        pending = iter(specs)
        sent, last, started, exhausted = 0, None, False, False
        end = loop.time() + timeout
        while loop.time() < end:
            while not exhausted and self.session.window() > 0:
                spec = next(pending, None)
                if spec is None:
                    exhausted = True
                    break
                last = self.session.send_segment(
                    spec.sector, spec.amplitude_v, spec.frequency_hz, spec.duration_us, loop.time()
                )
                sent += 1
            if not started and sent:
                self.session.command(Start, loop.time())
                started = True
            if exhausted and (last is None or self.session.done_seq == last):
                break
            await self.step()
        if stop and started:
            await self.command(Stop)
        return sent
