"""Where a tracker's measurements come from: TCP, UDP, a serial port; the I/O edge of ``piezod.tracking``.

``tcp:HOST:PORT``: the daemon connects to the tracker's program and reads its lines; a refused or
lost connection, or one silent for long, is tried again with capped backoff (0.2 s to 5 s).
``udp:HOST:PORT``: the daemon listens, one or more lines per datagram. ``serial:URL``: a port
pyserial opens (``/dev/ttyUSB1``, ``socket://…``), read in a thread of its own, reopened when lost.
``board`` and ``emulator`` have no I/O of their own: the daemon wires them (the board's POSITION
messages, the in-process emulator's true position). Every source feeds a ``Tracker``; none ever
raises out of its task: what goes wrong is the tracker's ``problem``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import re
import socket
import threading
from dataclasses import dataclass
from typing import Any

from piezod.errors import InputError
from piezod.tracking.tracker import Tracker

log = logging.getLogger(__name__)

RETRY_FIRST_S, RETRY_MAX_S = 0.2, 5.0
#: bytes taken from a stream per step of the event loop: a flood of lines cannot hold it (about 1 ms each)
READ_CHUNK_BYTES = 16_384
#: a serial read waits this long for a first byte: how soon a reader thread sees that it is to stop
SERIAL_WAIT_S = 0.1
#: a connected tracker silent for this many timeouts (and at least SILENT_MIN_S) is reconnected
SILENT_TIMEOUTS, SILENT_MIN_S = 4, 2.0

KINDS = ("tcp", "udp", "serial", "board", "emulator")


@dataclass(frozen=True)
class SourceSpec:
    kind: str
    host: str = ""
    port: int = 0
    url: str = ""

    @classmethod
    def parse(cls, text: str, *, any_port: bool = False) -> SourceSpec:
        """``tcp:HOST:PORT``, ``udp:HOST:PORT``, ``serial:URL``, ``board`` or ``emulator``; with ``any_port``,
        port 0 too (a server's: any free port).

        Raises:
            InputError: anything else, with what is expected.
        """
        kind, _, rest = text.partition(":")
        if kind in ("board", "emulator") and not rest:
            return cls(kind)
        if kind in ("tcp", "udp"):
            match = re.fullmatch(r"\[?([^\[\]]+?)\]?:(\d{1,5})", rest)
            lowest = 0 if any_port else 1
            if match and lowest <= int(match.group(2)) < 65536:
                return cls(kind, host=match.group(1), port=int(match.group(2)))
            raise InputError(f"tracker source {text!r}: expected {kind}:HOST:PORT, with a port from {lowest} to 65535")
        if kind == "serial" and rest:
            return cls(kind, url=rest)
        raise InputError(
            f"tracker source {text!r}: expected tcp:HOST:PORT, udp:HOST:PORT, serial:URL, board or emulator"
        )

    def __str__(self) -> str:
        if self.kind in ("tcp", "udp"):
            host = f"[{self.host}]" if ":" in self.host else self.host
            return f"{self.kind}:{host}:{self.port}"
        return f"serial:{self.url}" if self.kind == "serial" else self.kind


class _Backoff:
    def __init__(self) -> None:
        self.wait_s = RETRY_FIRST_S

    def next(self) -> float:
        wait, self.wait_s = self.wait_s, min(self.wait_s * 2, RETRY_MAX_S)
        return wait

    def reset(self) -> None:
        self.wait_s = RETRY_FIRST_S


async def run_source(spec: SourceSpec, tracker: Tracker) -> None:
    """Feed ``tracker`` from ``spec`` until cancelled (``board`` and ``emulator`` are fed by the daemon)."""
    if spec.kind == "tcp":
        await _run_tcp(spec, tracker)
    elif spec.kind == "udp":
        await _run_udp(spec, tracker)
    elif spec.kind == "serial":
        await _run_serial(spec, tracker)
    else:
        raise ValueError(f"the {spec.kind} source has no I/O of its own")


def _why(err: OSError) -> str:
    """The system's words for ``err``: asyncio's connect puts "Connect call failed (address)" where
    ``strerror`` would say "Connection refused"; a timeout has no words of its own."""
    if err.errno is None or isinstance(err, socket.gaierror):  # a resolver's codes are not errnos
        return err.strerror or str(err) or "timed out"
    return os.strerror(err.errno)


def _down(tracker: Tracker, problem: str) -> None:
    if tracker.connected or problem != tracker.problem:
        log.warning("tracker %s: %s", tracker.source, problem)
    tracker.connected = False
    tracker.problem = problem


async def _run_tcp(spec: SourceSpec, tracker: Tracker) -> None:
    backoff = _Backoff()
    silent_s = max(SILENT_MIN_S, SILENT_TIMEOUTS * tracker.settings.timeout_s)
    while True:
        try:
            async with asyncio.timeout(5.0):
                reader, writer = await asyncio.open_connection(spec.host, spec.port, limit=READ_CHUNK_BYTES)
        except OSError as err:  # TimeoutError included
            _down(tracker, f"cannot connect to {spec.host}:{spec.port}: {_why(err)}")
            await asyncio.sleep(backoff.next())
            continue
        tracker.connected, tracker.problem = True, ""
        tracker.decoder.reset()
        problem = ""
        try:
            while True:
                try:
                    async with asyncio.timeout(silent_s):
                        data = await reader.read(READ_CHUNK_BYTES)
                except TimeoutError:
                    problem = f"nothing from {spec.host}:{spec.port} for {silent_s:g} s: reconnecting"
                    break
                if not data:
                    problem = f"{spec.host}:{spec.port} closed the connection"
                    break
                received = tracker.received
                tracker.feed(data)
                if tracker.received > received:
                    backoff.reset()
                # read() returns without yielding while the stream's buffer holds data, and the
                # transport fills it 256 KiB at a time: without this a flood is parsed in one step
                await asyncio.sleep(0)
        except OSError as err:
            problem = f"{spec.host}:{spec.port}: {_why(err)}"
        finally:
            writer.close()
        tracker.reconnects += 1
        _down(tracker, problem)
        await asyncio.sleep(backoff.next())


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, tracker: Tracker) -> None:
        self.tracker = tracker

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.tracker.feed_datagram(data)

    def error_received(self, exc: Exception) -> None:
        self.tracker.problem = f"receiving: {exc}"


async def _run_udp(spec: SourceSpec, tracker: Tracker) -> None:
    backoff = _Backoff()
    loop = asyncio.get_running_loop()
    while True:
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(tracker), local_addr=(spec.host, spec.port)
            )
        except OSError as err:
            _down(tracker, f"cannot listen on {spec.host}:{spec.port}: {_why(err)}")
            await asyncio.sleep(backoff.next())
            continue
        tracker.connected, tracker.problem = True, ""
        try:
            await asyncio.Event().wait()  # until cancelled: datagrams arrive through the protocol
        finally:
            transport.close()


def _read_available(port: Any) -> bytes:
    """What a pyserial port has: at least one byte, or nothing after ``SERIAL_WAIT_S``.

    ``read(n)`` waits for all n bytes or the timeout, which would hold every line back up to
    ``SERIAL_WAIT_S``; so one byte is waited for and the rest taken without waiting. (``in_waiting``
    would do for a tty, but a ``socket://`` port says 0 or 1 whatever it holds.)
    """
    first: bytes = port.read(1)
    if not first:
        return first
    port.timeout = 0
    try:
        rest: bytes = port.read(READ_CHUNK_BYTES - 1)
    finally:
        port.timeout = SERIAL_WAIT_S
    return first + rest


def _settle(future: asyncio.Future[str], value: str) -> None:
    if not future.done():
        future.set_result(value)


async def _run_serial(spec: SourceSpec, tracker: Tracker) -> None:
    """pyserial in a daemon thread (blocking reads with a short timeout); bytes handed to the loop."""
    import serial  # the daemon imports pyserial for its serial links anyway; here only when used

    loop = asyncio.get_running_loop()
    backoff = _Backoff()
    stopping = threading.Event()

    def read_until_lost(port: Any, lost: asyncio.Future[str]) -> None:
        problem = "stopped"
        try:
            while not stopping.is_set():
                data = _read_available(port)
                if data:
                    loop.call_soon_threadsafe(tracker.feed, data)
        except (OSError, serial.SerialException) as err:
            problem = f"{spec.url}: {err}"
        finally:
            with contextlib.suppress(Exception):
                port.close()
            with contextlib.suppress(RuntimeError):  # the loop is closed: the daemon is exiting
                loop.call_soon_threadsafe(_settle, lost, problem)

    try:
        while True:
            try:
                port = await asyncio.to_thread(serial.serial_for_url, spec.url, timeout=SERIAL_WAIT_S)
            except (OSError, ValueError, serial.SerialException) as err:
                _down(tracker, f"cannot open {spec.url}: {err}")
                await asyncio.sleep(backoff.next())
                continue
            tracker.connected, tracker.problem = True, ""
            tracker.decoder.reset()
            backoff.reset()
            lost: asyncio.Future[str] = loop.create_future()
            threading.Thread(target=read_until_lost, args=(port, lost), daemon=True, name="tracker serial").start()
            problem = await lost
            tracker.reconnects += 1
            _down(tracker, problem)
            await asyncio.sleep(backoff.next())
    finally:
        stopping.set()
