"""Protocol codec speed and link capacity.

Run: python bench/protocol_bench.py [--seconds 1.0]

Prints encode+decode messages per second through the Python CAN codec and the serial
framing (with the stream decoder), for SEGMENTs and for a mix of all message types,
then the capacity table of PROTOCOL.md: segments per second each link can carry.
"""

from __future__ import annotations

import argparse
import random
import time

from firmware_protocol import MESSAGE_CLASSES, Message, Segment, SerialDecoder, decode_can, encode_can, encode_serial
from firmware_protocol.capacity import capacity_table


def sample_messages(count: int, only_segments: bool) -> list[Message]:
    rng = random.Random(1)
    classes = [c for c in MESSAGE_CLASSES if c is Segment] if only_segments else list(MESSAGE_CLASSES)
    out = []
    for _ in range(count):
        cls = rng.choice(classes)
        fields = {}
        for spec in cls.LAYOUT:
            if spec.kind is not None:
                members = [int(m) for m in spec.kind]  # type: ignore[attr-defined]
                fields[spec.name] = spec.from_raw(rng.choice(members))
            else:
                fields[spec.name] = spec.from_raw(rng.randint(spec.raw_minimum, spec.raw_maximum))
        out.append(cls(**fields))
    return out


def rate(seconds: float, work) -> float:  # type: ignore[no-untyped-def]
    done, started = 0, time.perf_counter()
    while time.perf_counter() - started < seconds:
        done += work()
    return done / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    args = parser.parse_args()
    print(f"{'messages':<10} {'CAN encode+decode /s':>22} {'serial encode+decode /s':>25}")
    for label, only_segments in (("SEGMENT", True), ("all types", False)):
        batch = sample_messages(1000, only_segments)

        def can_round_trip(batch: list[Message] = batch) -> int:
            for message in batch:
                decode_can(*encode_can(message, 3))
            return len(batch)

        def serial_round_trip(batch: list[Message] = batch) -> int:
            decoder = SerialDecoder()
            stream = b"".join(encode_serial(message, 3) for message in batch)
            return len(decoder.feed(stream))

        print(
            f"{label:<10} {rate(args.seconds, can_round_trip):>22,.0f} {rate(args.seconds, serial_round_trip):>25,.0f}"
        )
    print()
    print("Capacity: segments/s a link carries (ACK every 32 segments, 10 STATUS + 10 POSITION per second)")
    print(f"{'link':<22} {'bits/segment (worst)':>21} {'worst case':>11} {'best case':>10}")
    for worst, best in capacity_table():
        print(
            f"{worst.link:<22} {worst.segment_bits:>21.2f} {worst.segments_per_s:>11,.0f} {best.segments_per_s:>10,.0f}"
        )


if __name__ == "__main__":
    main()
