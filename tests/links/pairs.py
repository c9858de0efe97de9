"""Every kind of link as a (host end, board end) pair, for the contract suite and the tests that build on it."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
from collections.abc import AsyncIterator, Callable
from typing import Any

from piezod.emulator.slcan_adapter import SlcanAdapterLink
from piezod.links import Link, create_link
from piezod.links.loopback import LoopbackLink
from piezod.links.pty import PtySerialLink

NODE = 5
_channels = itertools.count()


def vcan_available(name: str = "vcan0") -> bool:
    return os.path.exists(f"/sys/class/net/{name}")


@contextlib.asynccontextmanager
async def opened(host: Link, board: Link, board_first: bool = True) -> AsyncIterator[tuple[Link, Link]]:
    first, second = (board, host) if board_first else (host, board)
    await first.open()
    await second.open()
    try:
        yield host, board
    finally:
        await host.close()
        await board.close()


def loopback(**options: Any) -> tuple[Link, Link]:
    return LoopbackLink.pair(host=options, board={})


def virtual(**options: Any) -> tuple[Link, Link]:
    channel = f"contract{next(_channels)}"
    host = create_link(f"virtual:{channel}", node_ids=[NODE], **options)
    board = create_link(f"virtual:{channel}", node_ids=[NODE], side="board")
    return host, board


def socketcan(**options: Any) -> tuple[Link, Link]:
    return (
        create_link("socketcan:vcan0", node_ids=[NODE], **options),
        create_link("socketcan:vcan0", node_ids=[NODE], side="board"),
    )


class SlcanPair:
    """The board's slcan adapter on a pty, and the host's python-can slcan bus on its path."""

    def __init__(self, **options: Any) -> None:
        self.board = SlcanAdapterLink(node_ids=[NODE])
        self.options = options

    async def make(self) -> tuple[Link, Link]:
        await self.board.open()
        host = create_link(
            f"slcan:{self.board.path}", bitrate=1_000_000, node_ids=[NODE], bus_options={"sleep_after_open": 0},
            **self.options,
        )  # fmt: skip
        return host, self.board


class SerialPtyPair:
    def __init__(self, **options: Any) -> None:
        self.board = PtySerialLink()
        self.options = options

    async def make(self) -> tuple[Link, Link]:
        await self.board.open()
        return create_link(f"serial:{self.board.path}", baudrate=921_600, **self.options), self.board


class SocketPair:
    """Two pyserial socket:// ends joined by a TCP null-modem on 127.0.0.1.

    The first connection is the board's; each later one is the host's (reopening the
    host's end reconnects it to the same board, as a serial cable would).
    """

    def __init__(self, **options: Any) -> None:
        self.options = options
        self.server: asyncio.AbstractServer | None = None
        self.board_writer: asyncio.StreamWriter | None = None
        self.host_writer: asyncio.StreamWriter | None = None

    async def make(self) -> tuple[Link, Link]:
        async def forward(reader: asyncio.StreamReader, to_host: bool) -> None:
            with contextlib.suppress(ConnectionError, asyncio.CancelledError):
                while data := await reader.read(65536):
                    target = self.host_writer if to_host else self.board_writer
                    if target is not None:
                        target.write(data)

        async def accept(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            if self.board_writer is None:
                self.board_writer = writer
                await forward(reader, to_host=True)
            else:
                self.host_writer = writer
                await forward(reader, to_host=False)
                if self.host_writer is writer:
                    self.host_writer = None
            writer.close()

        self.server = await asyncio.start_server(accept, "127.0.0.1", 0)
        port = self.server.sockets[0].getsockname()[1]
        board = create_link(f"serial:socket://127.0.0.1:{port}", side="board")
        await board.open()
        await asyncio.sleep(0.02)  # the board's connection is the first
        host = create_link(f"serial:socket://127.0.0.1:{port}", **self.options)
        return host, board

    def close(self) -> None:
        if self.server is not None:
            self.server.close()


KINDS: dict[str, Callable[..., Any]] = {
    "loopback": loopback,
    "virtual": virtual,
    "slcan-pty": SlcanPair,
    "serial-pty": SerialPtyPair,
    "serial-socket": SocketPair,
    "socketcan": socketcan,
}
CAN_KINDS = {"virtual", "slcan-pty", "socketcan"}


@contextlib.asynccontextmanager
async def link_pair(kind: str, **options: Any) -> AsyncIterator[tuple[Link, Link]]:
    """An opened (host, board) pair of ``kind``; ``options`` go to the host end (faults, wire, record)."""
    factory = KINDS[kind]
    if isinstance(factory, type):
        maker = factory(**options)
        host, board = await maker.make()
        try:
            await host.open()
            await asyncio.sleep(0.05)  # let the far end see the RESYNC / the adapter open
            yield host, board
        finally:
            await host.close()
            await board.close()
            if hasattr(maker, "close"):
                maker.close()
    else:
        host, board = factory(**options)
        async with opened(host, board) as pair:
            yield pair
