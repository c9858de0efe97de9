"""Streaming throughput, ESTOP latency and memory, with the emulator on the far side of the link.

Run: python bench/stream_bench.py [--seconds 5] [--estops 100] [--memory-segments 1000000]

1. Sustained SEGMENT/s over the wire-time model (CAN 1 Mbit/s and 500 kbit/s: one model for
   the bus, shared by both ends; serial 921 600 Bd: one per direction), the emulator executing in
   real time (time factor 1) segments of 20 µs, so that the link is the bottleneck; as a
   percentage of PROTOCOL.md's capacity table (worst case: maximal bit stuffing; best case:
   none), with the process's CPU use (host and emulator share this process).
2. ESTOP latency on CAN 1 Mbit/s while streaming at full rate: from ``Robot.estop()`` to the
   moment the ESTOP frame's last bit leaves the wire model, p50 and p99.
3. Resident memory while a job of 10⁶ segments streams (built lazily, never as a list).
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import os
import resource
import statistics
import time
from collections.abc import Iterator
from dataclasses import dataclass

from firmware_protocol import BoardConfig, Estop
from firmware_protocol.capacity import can_capacity, serial_capacity
from piezod.emulator.board import Emulator, EmulatorConfig
from piezod.emulator.trial import motion_for
from piezod.links import WireModel
from piezod.links.loopback import LoopbackLink
from piezod.segments import Calibration, SegmentSpec, leg_segments
from piezod.streaming import Port, Robot, StreamConfig

NODE = 1
CALIBRATION = Calibration(alpha_deg=0.0, speed_um_s=(200.0,))


def short_segments(duration_us: int = 20) -> Iterator[SegmentSpec]:
    for i in itertools.count():
        yield SegmentSpec(1 + i % 3, 40.0, 25_000, duration_us, i + 1)


class EstopClock(LoopbackLink):
    """The board's end of the link, noting when each ESTOP frame arrives (its last bit on the wire)."""

    arrivals: list[float]

    def _deliver(self, node_id: int, message: object) -> None:  # type: ignore[override]
        if isinstance(message, Estop):
            self.arrivals.append(asyncio.get_running_loop().time())
        super()._deliver(node_id, message)  # type: ignore[arg-type]


@dataclass
class Setup:
    robot: Robot
    emulator: Emulator
    port: Port
    board_link: EstopClock
    serving: asyncio.Task[None]

    async def close(self) -> None:
        await self.robot.close()
        await self.port.close()
        self.emulator.stop()
        await self.serving


async def setup(wire: str | None, *, queue: int = 64, execution_speed: float = 1.0, keep_log: bool = False) -> Setup:
    host_options: dict[str, object] = {}
    board_options: dict[str, object] = {}
    if wire is not None:
        kind, rate = wire.split(":")
        if kind == "can":
            bus = WireModel(bitrate=int(rate))  # one medium: both ends arbitrate for it
            host_options["wire"] = board_options["wire"] = bus
        else:
            host_options["wire"] = WireModel(baud=int(rate))
            board_options["wire"] = WireModel(baud=int(rate))
    host = LoopbackLink("bench:host", **host_options)  # type: ignore[arg-type]
    board = EstopClock("bench:board", **board_options)  # type: ignore[arg-type]
    board.arrivals = []
    host.peer, board.peer = board, host
    emulator = Emulator(
        board,
        EmulatorConfig(
            node_id=NODE,
            board=BoardConfig(queue_capacity=queue, has_position=True),
            motion=motion_for(CALIBRATION),
            execution_speed=execution_speed,
            keep_log=keep_log,
        ),
    )
    serving = asyncio.get_running_loop().create_task(emulator.run())
    await emulator.started.wait()
    port = Port(host)
    robot = Robot("bench", port, NODE, CALIBRATION, StreamConfig(progress_interval_s=0.1))
    await port.start()
    robot.start()
    await robot.wait_connected()
    return Setup(robot, emulator, port, board, serving)


async def throughput(wire: str, seconds: float, queue: int = 64) -> tuple[float, float]:
    """(executed SEGMENT/s in steady state, CPU fraction of one core)."""
    s = await setup(wire, queue=queue)
    samples: list[tuple[float, int, float]] = []

    def progress(p) -> None:  # type: ignore[no-untyped-def]
        samples.append((time.perf_counter(), p.segments_done, time.process_time()))

    job = asyncio.ensure_future(s.robot.stream(short_segments(), on_progress=progress))
    await asyncio.sleep(seconds + 1.0)
    s.robot.estop("end of the measurement")
    await job
    await s.close()
    steady = [x for x in samples if x[0] >= samples[0][0] + 1.0]  # the first second warms up
    (t0, n0, c0), (t1, n1, c1) = steady[0], steady[-1]
    return (n1 - n0) / (t1 - t0), (c1 - c0) / (t1 - t0)


async def estop_latency(rounds: int) -> list[float]:
    s = await setup("can:1000000")
    latencies = []
    loop = asyncio.get_running_loop()
    for _ in range(rounds):
        job = asyncio.ensure_future(s.robot.stream(short_segments()))
        await asyncio.sleep(0.15)  # streaming at full rate
        before = len(s.board_link.arrivals)
        called = loop.time()
        s.robot.estop("latency round")
        await job
        while len(s.board_link.arrivals) == before:
            await asyncio.sleep(0)
        latencies.append(s.board_link.arrivals[before] - called)
        await s.robot.clear_fault()
    await s.close()
    return latencies


def rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/statm") as file:
        return int(file.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


async def memory(segments: int) -> tuple[float, float, float, float]:
    """(RSS before, peak RSS while streaming, MB; segments per second; seconds)."""
    s = await setup(None, execution_speed=1000.0)
    before = rss_mb()
    peak = before
    lengths = (0.01 * (1 + i % 7) for i in range(segments))  # 10⁶ legs, lazily: never a list
    sectors = (1 + i % 3 for i in range(segments))

    def progress(p) -> None:  # type: ignore[no-untyped-def]
        nonlocal peak
        peak = max(peak, rss_mb())

    started = time.perf_counter()
    result = await s.robot.stream(leg_segments(sectors, lengths, CALIBRATION), on_progress=progress)
    elapsed = time.perf_counter() - started
    assert result.segments_done == segments, result
    await s.close()
    return before, peak, segments / elapsed, elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=5.0, help="steady-state seconds per link (default 5)")
    parser.add_argument("--estops", type=int, default=100, help="ESTOP rounds (default 100)")
    parser.add_argument("--memory-segments", type=int, default=1_000_000, help="segments of the memory job")
    args = parser.parse_args()

    print(f"{'link':<22} {'queue':>5} {'SEGMENT/s':>10} {'of worst case':>14} {'of best case':>13} {'CPU':>6}")
    for wire, capacity, queue in (
        ("can:1000000", can_capacity, 64),
        ("can:1000000", can_capacity, 128),
        ("can:500000", can_capacity, 64),
        ("serial:921600", serial_capacity, 64),
    ):
        rate = int(wire.split(":")[1])
        worst, best = capacity(rate).segments_per_s, capacity(rate, worst=False).segments_per_s
        got, cpu = asyncio.run(throughput(wire, args.seconds, queue))
        name = f"CAN {rate // 1000} kbit/s" if wire.startswith("can") else f"serial {rate} Bd"
        print(f"{name:<22} {queue:>5} {got:>10,.0f} {got / worst:>13.1%} {got / best:>13.1%} {cpu:>6.0%}")

    latencies = sorted(asyncio.run(estop_latency(args.estops)))
    p99 = latencies[min(len(latencies) - 1, int(0.99 * len(latencies)))]
    print(
        f"\nESTOP on CAN 1 Mbit/s while streaming: p50 {statistics.median(latencies) * 1e3:.3f} ms, "
        f"p99 {p99 * 1e3:.3f} ms, max {latencies[-1] * 1e3:.3f} ms ({len(latencies)} rounds)"
    )

    before, peak, per_s, elapsed = asyncio.run(memory(args.memory_segments))
    max_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"\nmemory while streaming {args.memory_segments:,} segments (built lazily): RSS {before:.0f} MB before, "
        f"{peak:.0f} MB at most; the process's peak RSS {max_rss_mb:.0f} MB; {per_s:,.0f} segments/s, {elapsed:.0f} s"
    )


if __name__ == "__main__":
    main()
