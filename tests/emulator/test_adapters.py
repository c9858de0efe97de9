"""The emulator's pretend hardware: an slcan (LAWICEL) USB-CAN adapter and a serial board, on ptys."""

from __future__ import annotations

import asyncio
import time

import can
import serial

from firmware_protocol import GetInfo, Info, SerialDecoder, decode_can, encode_can, encode_serial
from piezod.emulator.board import Emulator, EmulatorConfig
from piezod.emulator.slcan_adapter import SlcanAdapterLink
from piezod.links.pty import PtySerialLink


async def exchange(port: serial.Serial, command: bytes, wait: float = 0.05) -> bytes:
    """Send a command; what came back within ``wait``, and until it ends a line (a busy machine is slow)."""
    port.write(command)
    await asyncio.sleep(wait)
    reply = port.read(port.in_waiting or 1)
    deadline = time.monotonic() + 2.0
    while not reply.endswith((b"\r", b"\a")) and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
        reply += port.read(port.in_waiting or 1)
    return reply


async def test_lawicel_conversation_byte_by_byte() -> None:
    adapter = SlcanAdapterLink(node_ids=[4])
    emulator = Emulator(adapter, EmulatorConfig(node_id=4, boot_id=0x1234))
    task = asyncio.ensure_future(emulator.run())
    await emulator.started.wait()
    port = serial.Serial(adapter.path, timeout=0.2)
    try:
        assert await exchange(port, b"V\r") == b"V1013\r"
        assert await exchange(port, b"N\r") == b"NPZ01\r"
        assert await exchange(port, b"F\r") == b"F00\r"
        assert await exchange(port, b"S6\r") == b"\r" and adapter.bitrate == 500_000
        assert await exchange(port, b"S9x\r") == b"\a"  # not a bit rate
        assert await exchange(port, b"?\r") == b"\a"
        # closed: frames are refused
        identifier, data = encode_can(GetInfo(1, 1, 0), 4)
        frame = f"t{identifier:03X}{len(data)}{data.hex().upper()}\r".encode()
        assert await exchange(port, frame) == b"\a"
        assert await exchange(port, b"O\r") == b"\r"
        reply = [line for line in (await exchange(port, frame, wait=0.2)).split(b"\r") if line]
        assert b"z" in reply  # sent (STATUS heartbeats may come first)
        lines = [line for line in reply if line.startswith(b"t")]
        assert len(lines) == len(reply) - 1
        decoded = [decode_can(int(line[1:4], 16), bytes.fromhex(line[5:].decode())) for line in lines]
        infos = [m for _, m in decoded if isinstance(m, Info)]
        assert infos and infos[0].boot_id == 0x1234 and infos[0].sectors == 3
        # extended: not ours, but acknowledged ("Z"), perhaps after the board's own STATUS heartbeats ("t...")
        lines = (await exchange(port, b"T1234567880011223344556677\r")).split(b"\r")
        assert b"Z" in lines and all(line == b"Z" or line.startswith(b"t") for line in lines if line)
        assert await exchange(port, b"C\r") == b"\r"
    finally:
        port.close()
        emulator.stop()
        await task


async def test_python_can_sees_a_real_adapter() -> None:
    adapter = SlcanAdapterLink(node_ids=[1])
    emulator = Emulator(adapter, EmulatorConfig(node_id=1))
    task = asyncio.ensure_future(emulator.run())
    await emulator.started.wait()
    loop = asyncio.get_running_loop()

    def use_bus() -> tuple:
        bus = can.Bus(interface="slcan", channel=adapter.path, bitrate=250_000, sleep_after_open=0)
        try:
            version = bus.get_version(1.0)
            number = bus.get_serial_number(1.0)
            identifier, data = encode_can(GetInfo(7, 1, 0), 1)
            bus.send(can.Message(arbitration_id=identifier, data=data, is_extended_id=False))
            replies = [bus.recv(1.0) for _ in range(3)]
        finally:
            bus.shutdown()
        return version, number, replies

    version, number, replies = await loop.run_in_executor(None, use_bus)
    emulator.stop()
    await task
    assert version == (10, 13) and number == "PZ01"
    assert adapter.bitrate == 250_000
    messages = [decode_can(r.arbitration_id, bytes(r.data))[1] for r in replies if r is not None]
    assert any(isinstance(m, Info) for m in messages)


async def test_serial_pty_board() -> None:
    link = PtySerialLink()
    emulator = Emulator(link, EmulatorConfig(node_id=2, boot_id=0x4242))
    task = asyncio.ensure_future(emulator.run())
    await emulator.started.wait()
    port = serial.Serial(link.path, timeout=0.2)
    try:
        port.write(encode_serial(GetInfo(1, 1, 0), 2))
        await asyncio.sleep(0.2)
        found = SerialDecoder().feed(port.read(port.in_waiting or 1))
        infos = [m for _, m in found if isinstance(m, Info)]
        assert infos and infos[0].boot_id == 0x4242
    finally:
        port.close()
        emulator.stop()
        await task
