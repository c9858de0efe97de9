"""Wire arithmetic, the capacity claims of PROTOCOL.md, artefacts that match the code, and purity."""

from __future__ import annotations

import ast
import random
import subprocess
import sys
from pathlib import Path

import pytest

import firmware_protocol as fp
from firmware_protocol import artefacts
from firmware_protocol.capacity import (
    _crc15,
    can_capacity,
    can_frame_bits,
    can_frame_bits_worst,
    can_replacement,
    format_capacity_table,
    format_replacement_table,
    replacement_table,
    serial_capacity,
    serial_frame_bytes,
    serial_replacement,
)

HERE = Path(fp.__file__).parent


def test_crc15_is_the_can_crc() -> None:
    bits = [(byte >> i) & 1 for byte in b"123456789" for i in range(7, -1, -1)]
    assert _crc15(bits) == 0x059E  # CRC-15/CAN check value


def test_worst_case_frame_lengths() -> None:
    assert can_frame_bits_worst(8) == 135
    assert can_frame_bits_worst(0) == 55
    assert [can_frame_bits_worst(n) for n in range(9)] == [55, 65, 75, 85, 95, 105, 115, 125, 135]


def test_exact_frame_bits_lie_between_the_best_and_worst_case() -> None:
    rng = random.Random(5)
    for _ in range(3000):
        dlc = rng.randint(0, 8)
        data = bytes(rng.choice((0, 0xFF, rng.randrange(256))) for _ in range(dlc))
        bits = can_frame_bits(rng.randrange(0x800), data)
        assert 34 + 8 * dlc + 13 <= bits <= can_frame_bits_worst(dlc)


def test_stuffing_of_a_frame_of_zeros() -> None:
    # identifier 0, DLC 1, data 0x00: SOF..DLC is 0 x 15 then 0001, data 00000000, CRC 0x0000... stuffed
    assert can_frame_bits(0, b"\x00") > 34 + 8 + 13
    assert can_frame_bits(0x555, b"\x55") - (34 + 8 + 13) <= 2  # alternating bits need little stuffing


def test_the_protocol_carries_7000_segments_per_second_at_1_mbit() -> None:
    assert can_capacity(1_000_000).segments_per_s >= 7000  # worst-case stuffing, ACKs and heartbeats included
    assert can_capacity(500_000).segments_per_s >= 3500
    assert serial_capacity(921_600, worst=False).segments_per_s > serial_capacity(921_600).segments_per_s
    # full duplex: host to board, a segment costs its own frame and nothing else
    assert serial_capacity(921_600, worst=False).segments_per_s == 921_600 / (14 * 10)
    assert serial_frame_bytes(8, worst=True) == 26 and serial_frame_bytes(8, worst=False) == 14


def test_a_replacement_takes_a_third_of_a_millisecond_on_the_wire_at_1_mbit() -> None:
    # TRUNCATE (DLC 3), then the STATUS (DLC 8) and ACK (DLC 5) that answer it, worst-case stuffing
    cost = can_replacement(1_000_000)
    assert (cost.request_bits, cost.reply_bits) == (85, 135 + 105)
    assert cost.round_trip_us == pytest.approx(325.0)
    assert can_replacement(125_000).round_trip_us == pytest.approx(2600.0)
    # serial, every byte stuffed: 7-byte frame -> 16 on the wire, STATUS 26, ACK 20
    serial = serial_replacement(921_600)
    assert (serial.request_bits, serial.reply_bits) == (160, 460)
    assert serial.round_trip_us == pytest.approx(620 / 921_600 * 1e6)
    assert len(replacement_table()) == 6


def test_protocol_md_holds_the_generated_tables() -> None:
    text = (HERE / "PROTOCOL.md").read_text(encoding="utf-8")
    assert artefacts.spec_with_generated_sections(text) == text, "run python -m firmware_protocol.artefacts"
    assert format_capacity_table() in text
    assert format_replacement_table() in text
    assert text.startswith(
        f"# piezod host ↔ driver board protocol, version {fp.PROTOCOL_VERSION[0]}.{fp.PROTOCOL_VERSION[1]}"
    )
    assert "| 0x11 | TRUNCATE | host→board | 0x220 + n | 3 | 1.1 |" in text  # the since column


def test_committed_artefacts_are_what_the_code_generates() -> None:
    assert (HERE / "vectors.json").read_text(encoding="utf-8") == artefacts.vectors_json()
    assert (HERE / "piezod.dbc").read_text(encoding="utf-8") == artefacts.dbc()
    result = subprocess.run(
        [sys.executable, "-m", "firmware_protocol.artefacts", "--check"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr


ALLOWED_IMPORTS = {
    "__future__", "binascii", "collections", "dataclasses", "enum", "math", "typing",
    "firmware_protocol", "argparse", "json", "random", "pathlib",
}  # fmt: skip
GENERATOR_ONLY = {"argparse", "json", "random", "pathlib"}  # the artefact generator's, run by hand


@pytest.mark.parametrize("path", sorted(HERE.glob("*.py")), ids=lambda p: p.name)
def test_the_package_is_pure_standard_library(path: Path) -> None:
    """No sockets, threads, asyncio, clocks, numpy or piezod: bytes in, messages out, time passed in."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
    assert imported <= ALLOWED_IMPORTS, imported - ALLOWED_IMPORTS
    if path.name != "artefacts.py":
        assert not imported & GENERATOR_ONLY, imported & GENERATOR_ONLY


def test_importable_without_piezod() -> None:
    code = (
        "import sys; sys.modules['piezod'] = None; import firmware_protocol; print(firmware_protocol.PROTOCOL_VERSION)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == str(fp.PROTOCOL_VERSION)
