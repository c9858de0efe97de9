"""One contract, every link: what the streaming layer and the emulator rely on."""

from __future__ import annotations

import asyncio
import errno
import math

import can
import pytest

from firmware_protocol import MESSAGE_CLASSES, Ack, Direction, Estop, Heartbeat, Segment, Status
from piezod.errors import LinkClosedError, LinkLostError
from piezod.links import FaultConfig, WireModel
from piezod.links.base import Link

from .pairs import CAN_KINDS, KINDS, NODE, link_pair

KIND_PARAMS = [pytest.param(kind, marks=pytest.mark.vcan) if kind == "socketcan" else kind for kind in KINDS]


def sample(cls: type) -> object:
    """A message of ``cls`` with every field at 1, or at its one value (PAIR_SEGMENT's variant marker, 0)."""
    return cls(**{f.name: f.from_raw(min(max(f.raw_minimum, 1), f.raw_maximum)) for f in cls.LAYOUT})


async def collect(link: Link, count: int, timeout: float = 5.0) -> list:
    out = []
    deadline = asyncio.get_running_loop().time() + timeout
    while len(out) < count:
        left = deadline - asyncio.get_running_loop().time()
        if left <= 0:
            break
        item = await link.receive(left)
        if item is not None:
            out.append(item)
    return out


@pytest.mark.parametrize("kind", KIND_PARAMS)
async def test_messages_go_both_ways_in_order(kind: str) -> None:
    async with link_pair(kind) as (host, board):
        for seq in range(100):
            await host.send(Segment(seq, 1 + seq % 3, 40.0, 25_000, 100 + seq), NODE)
        got = await collect(board, 100)
        assert [r.message.seq for r in got] == list(range(100))
        assert all(r.node_id == NODE for r in got)
        for seq in range(50):
            await board.send(Ack(seq, 10, 0, 1), NODE)
        back = await collect(host, 50)
        assert [r.message.seq for r in back] == list(range(50))
        assert host.stats.frames_sent == 100 and board.stats.frames_received == 100


@pytest.mark.parametrize("kind", KIND_PARAMS)
async def test_every_message_type_passes(kind: str) -> None:
    async with link_pair(kind) as (host, board):
        to_board = [sample(c) for c in MESSAGE_CLASSES if c.DIRECTION is Direction.HOST_TO_BOARD]
        to_host = [sample(c) for c in MESSAGE_CLASSES if c.DIRECTION is Direction.BOARD_TO_HOST]
        for message in to_board:
            await host.send(message, NODE)
        for message in to_host:
            await board.send(message, NODE)
        assert [r.message for r in await collect(board, len(to_board))] == to_board
        assert [r.message for r in await collect(host, len(to_host))] == to_host


@pytest.mark.parametrize("kind", KIND_PARAMS)
async def test_timeouts_close_and_reopen(kind: str) -> None:
    async with link_pair(kind) as (host, board):
        assert await host.receive(0.05) is None
        assert host.receive_nowait() is None
        waiting = asyncio.ensure_future(host.receive())
        await asyncio.sleep(0.01)
        await host.close()
        with pytest.raises(LinkClosedError):
            await waiting  # a receiver waiting when the link closes is told
        with pytest.raises(LinkClosedError):
            await host.send(Heartbeat(1), NODE)
        with pytest.raises(LinkClosedError):
            await host.receive(0.01)
        await host.open()  # and it reconnects
        assert host.stats.reconnects == 1
        await asyncio.sleep(0.05)
        await host.send(Heartbeat(2), NODE)
        assert [r.message for r in await collect(board, 1)] == [Heartbeat(2)]


@pytest.mark.parametrize("kind", KIND_PARAMS)
async def test_injected_faults_are_seeded_and_counted(kind: str) -> None:
    faults = FaultConfig(drop=0.2, duplicate=0.1, corrupt=0.05, seed=7)
    async with link_pair(kind, faults=faults) as (host, board):
        n = 1000
        for seq in range(n):
            await host.send(Segment(seq % 8192, 1, 40.0, 25_000, 100), NODE)
            if seq % 25 == 0:
                await asyncio.sleep(0.005)  # let slow transports drain: nothing here may be lost but by a fault
        got = await collect(board, n, timeout=3.0)
        s = host.stats
        assert 150 < s.dropped_by_faults < 250 and 60 < s.duplicated_by_faults < 140 and s.corrupted_by_faults > 20
        sent_intact = n - s.dropped_by_faults + s.duplicated_by_faults - s.corrupted_by_faults
        assert all(r.message == Segment(r.message.seq, 1, 40.0, 25_000, 100) for r in got)  # nothing wrong arrives
        if kind in CAN_KINDS or kind == "loopback":
            assert len(got) == sent_intact  # the receiver's CAN controller discards a corrupted frame
        else:
            # a flipped bit in a serial frame's delimiter costs the next frame too
            assert sent_intact - s.corrupted_by_faults <= len(got) <= sent_intact
            assert board.stats.decode_errors >= s.corrupted_by_faults * 0.9  # caught by the serial decoder


@pytest.mark.parametrize("kind", ["loopback", "virtual", "serial-pty"])
async def test_delay_reorders_frames(kind: str) -> None:
    async with link_pair(kind, faults=FaultConfig(delay=0.3, delay_s=0.02, seed=3)) as (host, board):
        for seq in range(200):
            await host.send(Segment(seq, 1, 40.0, 25_000, 100), NODE)
        got = [r.message.seq for r in await collect(board, 200)]
        assert sorted(got) == list(range(200)) and got != list(range(200))
        assert host.stats.delayed_by_faults > 30


WIRES = [("loopback", {"bitrate": 125_000}), ("virtual", {"bitrate": 250_000}),
         ("serial-pty", {"baud": 115_200}), ("loopback", {"baud": 921_600})]  # fmt: skip


@pytest.mark.parametrize(("kind", "wire"), WIRES)
async def test_wire_model_takes_real_frame_time(kind: str, wire: dict[str, int]) -> None:
    model = WireModel(**wire)
    async with link_pair(kind, wire=model) as (host, board):
        messages = [Segment(seq, 1, 40.0, 25_000, 100) for seq in range(300)]
        expected = sum(model.seconds(m, NODE) for m in messages)
        loop = asyncio.get_running_loop()
        started = loop.time()
        for message in messages:
            await host.send(message, NODE)
        got = await collect(board, 300)
        elapsed = loop.time() - started
        assert len(got) == 300
        assert math.isclose(model.busy_s, expected)  # every frame's exact time was accounted
        # they cannot arrive before their time on the wire (the model runs at most half a ms ahead);
        # the upper bound only catches a model that sleeps far too long, not a busy machine
        assert elapsed >= expected - 0.001, (elapsed, expected)
        assert elapsed <= 5 * expected + 0.5, (elapsed, expected)


async def test_wire_model_lets_estop_win_arbitration() -> None:
    model = WireModel(bitrate=125_000)
    async with link_pair("loopback", wire=model) as (host, board):
        sends = [asyncio.ensure_future(host.send(Segment(seq, 1, 40.0, 25_000, 100), NODE)) for seq in range(40)]
        await asyncio.sleep(0.002)
        await host.send(Estop(1), NODE)  # waits only for the frame on the wire now
        await asyncio.gather(*sends)
        order = [type(r.message).__name__ for r in await collect(board, 41)]
        # frames already sent, and the one on the wire, cannot be overtaken; every waiting one is
        assert order.index("Estop") <= 5, order
        assert len(order) - order.index("Estop") - 1 >= 34, order


@pytest.mark.parametrize("suffix", [".asc", ".log", ".blf"])
@pytest.mark.parametrize("kind", ["loopback", "virtual", "serial-pty"])
async def test_traffic_is_recorded_for_standard_tools(tmp_path, kind: str, suffix: str) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / f"traffic{suffix}"
    async with link_pair(kind, record=path) as (host, board):
        await host.send(Segment(3, 2, 40.0, 25_000, 100), NODE)
        await board.send(Status(1, 0, 1, 2, 0xBEEF, 7), NODE)
        await collect(host, 1)
        await collect(board, 1)
    frames = [m for m in can.LogReader(str(path)) if not m.is_error_frame]
    sent = [(m.arbitration_id, bytes(m.data)) for m in frames if not m.is_rx]
    received = [(m.arbitration_id, bytes(m.data)) for m in frames if m.is_rx]
    assert (0x0C0 | NODE, bytes.fromhex("036020430d003200")) in sent or any(i == 0x0C0 | NODE for i, _ in sent)
    assert [i for i, _ in sent] == [0x0C0 | NODE]
    assert [i for i, _ in received] == [0x160 | NODE]
    from firmware_protocol import decode_can

    assert decode_can(*sent[0]) == (NODE, Segment(3, 2, 40.0, 25_000, 100))
    assert decode_can(*received[0]) == (NODE, Status(1, 0, 1, 2, 0xBEEF, 7))


async def test_a_vanished_serial_device_is_a_lost_link() -> None:
    async with link_pair("serial-pty") as (host, board):
        await board.close()  # the board side of the pty goes away: the device is unplugged
        with pytest.raises(LinkLostError):
            for _ in range(50):
                await host.receive(0.1)
        with pytest.raises(LinkLostError):
            await host.send(Heartbeat(1), NODE)


async def test_a_full_can_transmit_queue_makes_frames_wait_not_fail() -> None:
    """SocketCAN answers ENOBUFS while can0's queue is full: the frame waits, in order; only a queue that
    never drains (no node acknowledging, bus off) loses the link."""
    async with link_pair("virtual") as (host, board):
        bus = host._bus  # type: ignore[attr-defined]
        real_send = bus.send
        refusals = iter(range(3))

        def send(message: can.Message, timeout: float | None = None) -> None:
            if next(refusals, None) is not None:
                raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
            real_send(message, timeout)

        bus.send = send
        for seq in range(5):
            await host.send(Segment(seq, 1, 40.0, 25_000, 100), NODE)
        got = await collect(board, 5)
        assert [r.message.seq for r in got] == list(range(5))
        assert host.stats.transmit_busy == 3 and host.stats.frames_sent == 5

        def refuse(message: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)

        bus.send = refuse
        host.busy_timeout_s = 0.05
        with pytest.raises(LinkLostError, match="transmit buffer stayed full for 0.05 s"):
            await host.send(Heartbeat(1), NODE)
        with pytest.raises(LinkLostError):
            await host.receive(0.1)
