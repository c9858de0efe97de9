"""Link throughput and latency: every transport, and the wire-time model under load.

Run: python bench/link_bench.py [--frames 5000]

1. Throughput: a burst of SEGMENTs host -> board, sent as fast as ``send`` returns, over each
   link kind (in-memory, python-can virtual, python-can slcan on the emulator's adapter pty,
   pyserial on a serial pty, and the wire-time model at 1 Mbit/s CAN and 921 600 Bd serial).
   For the wire models the rate should match the frames' own time on the wire.
2. Latency: SEGMENTs paced at one per millisecond; one-way time from ``send`` to the board's
   ``receive``, median and 99th percentile.
3. ESTOP under load: the 1 Mbit/s wire model saturated with SEGMENTs, then one ESTOP; the time it
   takes to arrive (it wins arbitration, so at most about one frame behind what is on the wire).
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import time
from collections.abc import Awaitable, Callable

from firmware_protocol import Estop, Segment
from piezod.emulator.slcan_adapter import SlcanAdapterLink
from piezod.links import WireModel, create_link
from piezod.links.base import Link
from piezod.links.loopback import LoopbackLink
from piezod.links.pty import PtySerialLink

NODE = 1
PairMaker = Callable[[], Awaitable[tuple[Link, Link]]]


async def loopback(wire: WireModel | None = None) -> tuple[Link, Link]:
    return LoopbackLink.pair("bench", host={"wire": wire})


async def virtual() -> tuple[Link, Link]:
    return create_link("virtual:bench", node_ids=[NODE]), create_link("virtual:bench", node_ids=[NODE], side="board")


async def slcan() -> tuple[Link, Link]:
    board = SlcanAdapterLink(node_ids=[NODE])
    await board.open()
    host = create_link(f"slcan:{board.path}", bitrate=1_000_000, node_ids=[NODE], bus_options={"sleep_after_open": 0})
    return host, board


async def serial_pty() -> tuple[Link, Link]:
    board = PtySerialLink()
    await board.open()
    return create_link(f"serial:{board.path}", baudrate=921_600), board


async def opened(make: PairMaker) -> tuple[Link, Link]:
    host, board = await make()
    await board.open()
    await host.open()
    await asyncio.sleep(0.1)  # the far end sees the adapter open / the RESYNC
    while board.receive_nowait() is not None:
        pass
    return host, board


def segment(seq: int) -> Segment:
    return Segment(seq % 8192, 1 + seq % 3, 40.0, 25_000, 1000)


async def drain(board: Link, count: int, timeout_s: float) -> list[float]:
    """Arrival times of ``count`` messages (fewer if the timeout passes)."""
    arrivals: list[float] = []
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while len(arrivals) < count and loop.time() < deadline:
        received = await board.receive(0.05)
        while received is not None:
            arrivals.append(received.at)
            received = board.receive_nowait()
    return arrivals


async def throughput(make: PairMaker, frames: int) -> tuple[float, int]:
    host, board = await opened(make)
    try:
        loop = asyncio.get_running_loop()
        receiving = loop.create_task(drain(board, frames, 60.0))
        started = loop.time()
        for seq in range(frames):
            await host.send(segment(seq), NODE)
            if seq % 64 == 63:
                await asyncio.sleep(0)  # as the daemon does: other tasks run between batches
        arrivals = await receiving
        elapsed = (arrivals[-1] if arrivals else loop.time()) - started
        return len(arrivals) / elapsed, frames - len(arrivals)
    finally:
        await host.close()
        await board.close()


async def latency(make: PairMaker, frames: int) -> tuple[float, float]:
    host, board = await opened(make)
    try:
        loop = asyncio.get_running_loop()
        delays = []
        for seq in range(frames):
            sent_at = loop.time()
            await host.send(segment(seq), NODE)
            received = await board.receive(1.0)
            if received is not None:
                delays.append(received.at - sent_at)
            await asyncio.sleep(0.001)
        delays.sort()
        return statistics.median(delays), delays[int(0.99 * (len(delays) - 1))]
    finally:
        await host.close()
        await board.close()


async def estop_under_load(rounds: int) -> tuple[float, float, float]:
    """(median, worst) ESTOP delivery time on a saturated 1 Mbit/s wire, and one SEGMENT's frame time."""
    wire = WireModel(bitrate=1_000_000)
    frame_s = wire.seconds(segment(0), NODE)
    host, board = LoopbackLink.pair("estop", host={"wire": wire})
    await board.open()
    await host.open()
    loop = asyncio.get_running_loop()
    delays = []
    try:
        for _ in range(rounds):
            stop = asyncio.Event()

            async def flood(stop: asyncio.Event = stop) -> None:
                seq = 0
                while not stop.is_set():
                    await host.send(segment(seq), NODE)
                    seq += 1

            flooding = loop.create_task(flood())
            await asyncio.sleep(0.02)  # the transmit buffer is full and the wire busy
            sent_at = loop.time()
            await host.send(Estop(0), NODE)
            while True:
                received = await board.receive(1.0)
                assert received is not None, "the ESTOP never arrived"
                if isinstance(received.message, Estop):
                    delays.append(received.at - sent_at)
                    break
            stop.set()
            await flooding
            await asyncio.sleep(0.01)
            while board.receive_nowait() is not None:
                pass
    finally:
        await host.close()
        await board.close()
    return statistics.median(delays), max(delays), frame_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=5000, help="SEGMENTs per throughput run (default 5000)")
    parser.add_argument("--latency-frames", type=int, default=500, help="paced SEGMENTs per latency run")
    args = parser.parse_args()

    kinds: list[tuple[str, PairMaker]] = [
        ("loopback (in memory)", loopback),
        ("python-can virtual", virtual),
        ("python-can slcan, emulator's pty", slcan),
        ("pyserial, serial pty", serial_pty),
        ("wire model CAN 1 Mbit/s", lambda: loopback(WireModel(bitrate=1_000_000))),
        ("wire model serial 921600 Bd", lambda: loopback(WireModel(baud=921_600))),
    ]
    print(f"{'link':<34} {'SEGMENT/s':>10} {'lost':>5} {'latency p50':>12} {'p99':>9}")
    for name, make in kinds:
        rate, lost = asyncio.run(throughput(make, args.frames))
        p50, p99 = asyncio.run(latency(make, args.latency_frames))
        print(f"{name:<34} {rate:>10,.0f} {lost:>5} {p50 * 1e3:>9.3f} ms {p99 * 1e3:>6.3f} ms")

    print("\nwhat the wire models should give: frames of exactly these SEGMENTs back to back")
    for name, wire in (("CAN 1 Mbit/s", WireModel(bitrate=1_000_000)), ("serial 921600 Bd", WireModel(baud=921_600))):
        busy_s = sum(wire.seconds(segment(seq), NODE) for seq in range(args.frames))
        print(f"  {name:<20} {args.frames / busy_s:>10,.0f} SEGMENT/s")

    started = time.perf_counter()
    p50, worst, frame_s = asyncio.run(estop_under_load(50))
    print(
        f"\nESTOP on a saturated 1 Mbit/s wire: median {p50 * 1e3:.3f} ms, worst {worst * 1e3:.3f} ms "
        f"(one SEGMENT frame is {frame_s * 1e3:.3f} ms; 50 rounds in {time.perf_counter() - started:.1f} s)"
    )


if __name__ == "__main__":
    main()
