"""An in-memory pair of link ends, for unit tests and the daemon's built-in emulator."""

from __future__ import annotations

from typing import Any

from firmware_protocol import Message
from piezod.links.base import Frame, Link


class LoopbackLink(Link):
    """One end of an in-memory link; what one end sends, the other receives."""

    kind = "loopback"

    def __init__(self, name: str = "loopback", **options: Any) -> None:
        super().__init__(name, **options)
        self.peer: LoopbackLink | None = None

    @classmethod
    def pair(
        cls, name: str = "loopback", *, host: dict[str, Any] | None = None, board: dict[str, Any] | None = None
    ) -> tuple[LoopbackLink, LoopbackLink]:
        """(host end, board end); each end takes its own link options (faults, wire, record)."""
        a, b = cls(f"{name}:host", **(host or {})), cls(f"{name}:board", **(board or {}))
        a.peer, b.peer = b, a
        return a, b

    def _frame(self, message: Message, node_id: int) -> Frame:
        return (node_id, message)

    async def _open_transport(self) -> None:
        pass

    async def _close_transport(self) -> None:
        pass

    def _transmit(self, frame: Frame) -> None:
        node_id, message = frame
        if self.peer is not None and self.peer.is_open:
            self.peer._deliver(node_id, message)
