"""How long frames take on the wire, how many segments per second a link can carry (a PAIR_SEGMENT
is a SEGMENT frame: the numbers hold for both), and what a state command costs: replacing queued
segments (TRUNCATE), setting the pair frequency (PAIR_FREQUENCY).

CAN: a classic data frame with an 11-bit identifier is SOF, identifier, RTR, IDE,
r0, DLC, data and CRC-15 (all bit-stuffed: after five equal bits the transmitter
inserts the opposite one), then CRC delimiter, ACK slot, ACK delimiter, 7 bits of
EOF and 3 of intermission, never stuffed. Serial: bytes of 10 bits (8N1).
Pure standard library; the link layer's wire-time model uses the exact counts.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_protocol.messages import Ack, Message, PairFrequency, Position, Segment, Status, Truncate
from firmware_protocol.serial_framing import CRC_BYTES, DELIMITER, HEADER_BYTES

CAN_TAIL_BITS = 1 + 1 + 1 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter, EOF, intermission
SERIAL_BITS_PER_BYTE = 10  # start bit, 8 data bits, stop bit

#: the board acknowledges at least every this many segments (PROTOCOL.md, reliability rules)
ACK_EVERY_SEGMENTS = 32
#: the board's periodic STATUS (and POSITION, where it has one) while the host is connected
STATUS_PER_SECOND = 10


def can_frame_bits_worst(dlc: int) -> int:
    """Bits of a standard data frame with ``dlc`` data bytes and the most stuff bits possible.

    34 + 8·dlc bits are stuffed; the worst case inserts one stuff bit per 4 bits after the
    first (each stuff bit starts the next run of five): ⌊(34 + 8·dlc - 1)/4⌋.
    """
    stuffed = 34 + 8 * dlc
    return stuffed + (stuffed - 1) // 4 + CAN_TAIL_BITS


def can_frame_bits(arbitration_id: int, data: bytes) -> int:
    """The exact bits of this standard data frame on the wire, its real stuff bits included."""
    bits = [0]  # SOF
    bits += [(arbitration_id >> i) & 1 for i in range(10, -1, -1)]
    bits += [0, 0, 0]  # RTR (data frame), IDE (standard), r0
    bits += [(len(data) >> i) & 1 for i in range(3, -1, -1)]
    for byte in data:
        bits += [(byte >> i) & 1 for i in range(7, -1, -1)]
    crc = _crc15(bits)
    bits += [(crc >> i) & 1 for i in range(14, -1, -1)]
    return len(bits) + _stuff_bits(bits) + CAN_TAIL_BITS


def _crc15(bits: list[int]) -> int:
    crc = 0
    for bit in bits:
        feedback = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= 0x4599
    return crc


def _stuff_bits(bits: list[int]) -> int:
    inserted, run, last = 0, 0, -1
    for bit in bits:
        if bit == last:
            run += 1
        else:
            last, run = bit, 1
        if run == 5:
            inserted += 1
            last, run = 1 - bit, 1  # the stuff bit is the opposite level and starts a new run
    return inserted


def serial_frame_bytes(data_bytes: int, *, worst: bool) -> int:
    """Bytes of a serial frame on the wire: stuffed header, data and CRC, then END END.

    At worst every byte is END or ESC and is sent as two; typically none is.
    """
    raw = HEADER_BYTES + data_bytes + CRC_BYTES
    return (2 * raw if worst else raw) + len(DELIMITER)


@dataclass(frozen=True)
class Capacity:
    """Segments per second on one link; a PAIR_SEGMENT is a SEGMENT frame, so they hold for any mix of both."""

    link: str
    rate: int  # bit/s or baud
    segment_bits: float  # per segment: its frame and its share of ACKs
    overhead_bits_per_s: float  # STATUS and POSITION heartbeats
    segments_per_s: float


def can_capacity(bitrate: int, *, worst: bool = True) -> Capacity:
    if worst:
        segment = can_frame_bits_worst(Segment.size())
        ack = can_frame_bits_worst(Ack.size())
        heartbeat = can_frame_bits_worst(Status.size()) + can_frame_bits_worst(Position.size())
    else:  # no stuff bits at all: the best case
        segment = 34 + 8 * Segment.size() + CAN_TAIL_BITS
        ack = 34 + 8 * Ack.size() + CAN_TAIL_BITS
        heartbeat = 2 * (34 + 8 * Status.size() + CAN_TAIL_BITS)
    per_segment = segment + ack / ACK_EVERY_SEGMENTS
    overhead = heartbeat * STATUS_PER_SECOND
    return Capacity(f"CAN {bitrate // 1000} kbit/s", bitrate, per_segment, overhead, (bitrate - overhead) / per_segment)


def serial_capacity(baud: int, *, worst: bool = True) -> Capacity:
    """A UART is full duplex: ACK, STATUS and POSITION come back on the other wire, so host to
    board a segment costs its own frame only (and the host sends no heartbeat while segments flow)."""
    per_segment = serial_frame_bytes(Segment.size(), worst=worst) * SERIAL_BITS_PER_BYTE
    return Capacity(f"serial {baud} baud", baud, per_segment, 0.0, baud / per_segment)


CAN_BITRATES = (125_000, 250_000, 500_000, 1_000_000)
SERIAL_BAUDS = (115_200, 921_600)


def capacity_table() -> list[tuple[Capacity, Capacity]]:
    """(worst case, best case) for every link of PROTOCOL.md's capacity table."""
    rows = [(can_capacity(rate), can_capacity(rate, worst=False)) for rate in CAN_BITRATES]
    rows += [(serial_capacity(baud), serial_capacity(baud, worst=False)) for baud in SERIAL_BAUDS]
    return rows


def format_capacity_table() -> str:
    """The capacity table as the Markdown PROTOCOL.md contains (a test keeps the two equal)."""
    lines = [
        "| link | bits per segment, worst case | segments/s, worst case | segments/s, best case |",
        "|---|---|---|---|",
    ]
    for worst, best in capacity_table():
        lines.append(
            f"| {worst.link} | {worst.segment_bits:.2f} | {worst.segments_per_s:,.0f} | {best.segments_per_s:,.0f} |"
        )
    return "\n".join(lines)


# --- state commands: replacing queued segments, setting the pair frequency ------------------------------

#: how often closed-loop tracking might replan, for the share of the link a replacement takes
REPLAN_INTERVAL_S = 0.01


@dataclass(frozen=True)
class CommandCost:
    """One state command on the wire, worst case: its frame, then the STATUS and ACK that answer it."""

    link: str
    rate: int  # bit/s or baud
    request_bits: int
    reply_bits: int

    @property
    def total_bits(self) -> int:
        return self.request_bits + self.reply_bits

    @property
    def round_trip_us(self) -> float:
        """From the command's first bit to the last bit of its answer, the board's processing not included.

        The answer follows the request on either link, full duplex or not, so the two add up.
        """
        return self.total_bits / self.rate * 1e6


#: the cost of replacing queued segments: one TRUNCATE
ReplacementCost = CommandCost


def can_command_cost(bitrate: int, command: type[Message]) -> CommandCost:
    reply = can_frame_bits_worst(Status.size()) + can_frame_bits_worst(Ack.size())
    return CommandCost(f"CAN {bitrate // 1000} kbit/s", bitrate, can_frame_bits_worst(command.size()), reply)


def serial_command_cost(baud: int, command: type[Message]) -> CommandCost:
    def bits(data_bytes: int) -> int:
        return serial_frame_bytes(data_bytes, worst=True) * SERIAL_BITS_PER_BYTE

    return CommandCost(f"serial {baud} baud", baud, bits(command.size()), bits(Status.size()) + bits(Ack.size()))


def command_cost_table(command: type[Message]) -> list[CommandCost]:
    """The cost of one ``command`` on every link of PROTOCOL.md's capacity table."""
    return [can_command_cost(rate, command) for rate in CAN_BITRATES] + [
        serial_command_cost(baud, command) for baud in SERIAL_BAUDS
    ]


def can_replacement(bitrate: int) -> CommandCost:
    return can_command_cost(bitrate, Truncate)


def serial_replacement(baud: int) -> CommandCost:
    return serial_command_cost(baud, Truncate)


def replacement_table() -> list[CommandCost]:
    """The cost of one replacement on every link of PROTOCOL.md's capacity table."""
    return command_cost_table(Truncate)


def _format_command_costs(command: type[Message]) -> list[str]:
    lines = [
        f"| link | {command.NAME}, bits | STATUS + ACK, bits | round trip on the wire, µs |",
        "|---|---|---|---|",
    ]
    for cost in command_cost_table(command):
        lines.append(f"| {cost.link} | {cost.request_bits} | {cost.reply_bits} | {cost.round_trip_us:,.0f} |")
    return lines


def format_replacement_table() -> str:
    """The replacement table and what it means, as the Markdown PROTOCOL.md contains."""
    lines = _format_command_costs(Truncate)
    fastest = can_replacement(CAN_BITRATES[-1])
    wire_us = fastest.round_trip_us
    segments = fastest.total_bits / can_capacity(CAN_BITRATES[-1]).segment_bits
    share = wire_us / 1e6 / REPLAN_INTERVAL_S
    lines += [
        "",
        f"At {CAN_BITRATES[-1] // 1000} kbit/s a replacement's round trip on the wire is {wire_us:.0f} µs "
        f"({wire_us / 1000:.1f} ms), the bus time of {segments:.1f} segments: replanning every "
        f"{REPLAN_INTERVAL_S * 1000:.0f} ms takes {share:.1%} of the bus.",
    ]
    return "\n".join(lines)


def format_pair_frequency_table() -> str:
    """What setting the pair frequency costs, once per job (and per change), as PROTOCOL.md contains it."""
    lines = _format_command_costs(PairFrequency)
    fastest = can_command_cost(CAN_BITRATES[-1], PairFrequency)
    segments = fastest.total_bits / can_capacity(CAN_BITRATES[-1]).segment_bits
    lines += [
        "",
        f"At {CAN_BITRATES[-1] // 1000} kbit/s setting the pair frequency takes {fastest.round_trip_us:.0f} µs on "
        f"the wire, the bus time of {segments:.1f} segments: once per job, before its first PAIR_SEGMENT, and once "
        "per change of the pair frequency.",
    ]
    return "\n".join(lines)
