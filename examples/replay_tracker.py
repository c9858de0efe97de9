"""Replay a CSV file of positions as a tracker: piezod reads your own data as it would read a camera program.

    python3 examples/replay_tracker.py examples/positions.csv                 # on tcp:127.0.0.1:7010
    python3 examples/replay_tracker.py run-3.csv --absolute --speed 2 --loop --port 7011

and in the daemon's configuration, for the robot that is to hear it:

    [robot.tracker]
    source = "tcp:127.0.0.1:7010"

The file has a header and the columns t,x_um,y_um (other columns are ignored, so the trace CSV of
a job replays as it is). ``t`` is in seconds from the start of the replay (the first row may be
later than 0); with ``--absolute`` it is Unix seconds, as a tracker stamped them, and the replay
starts with the first row. ``t`` must increase from row to row. Each row is sent at its moment
(``--speed 2``: twice as fast) as one line of piezod's tracker format,

    {"t": 1765800000.123456, "x_um": 12.345, "y_um": -3.21}

with ``t`` the Unix time of that moment: the exposure time a tracker running now would give it.
The replay starts when the first client connects (nothing is lost while the daemon is still
connecting), every client gets the same lines, a client that falls 1 MB behind is dropped, and
without ``--loop`` the script ends after the last row. ``--port 0`` takes any free port; the
first line on stdout says which.

Python 3.8 or newer, standard library only: copy it anywhere.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import json
import math
import sys
import time
from typing import NamedTuple

#: a client that has not taken this much is dropped: a tracker does not wait for its readers
MAX_CLIENT_BACKLOG_BYTES = 1_000_000
#: a relative t this large is surely Unix seconds: replaying it as it stands would wait for decades
UNIX_SECONDS_FROM = 1e8


class Row(NamedTuple):
    t: float  # s from the start, or Unix s (--absolute)
    x_um: float
    y_um: float


class InputFileError(Exception):
    """The CSV file cannot be replayed; the message says where and why."""


def read_rows(path: str, absolute: bool) -> list[Row]:
    """The file's rows, checked: numbers, finite, ``t`` increasing.

    Raises:
        InputFileError: a column missing, a value that is not a number, ``t`` not increasing, no rows.
    """
    rows: list[Row] = []
    with open(path, newline="", encoding="utf-8") as file:
        reader = csv.DictReader(file)
        missing = {"t", "x_um", "y_um"} - set(reader.fieldnames or ())
        if missing:
            raise InputFileError(f"{path}: no column {', '.join(sorted(missing))} (the header is t,x_um,y_um)")
        for record in reader:
            where = f"{path}:{reader.line_num}"
            try:
                row = Row(float(record["t"]), float(record["x_um"]), float(record["y_um"]))
            except (TypeError, ValueError):
                raise InputFileError(f"{where}: t, x_um and y_um must be numbers") from None
            if not all(math.isfinite(value) for value in row):
                raise InputFileError(f"{where}: t, x_um and y_um must be finite")
            if rows and row.t <= rows[-1].t:
                raise InputFileError(f"{where}: t is {row.t:g}, not after the row before ({rows[-1].t:g})")
            rows.append(row)
    if not rows:
        raise InputFileError(f"{path}: no rows")
    if not absolute and rows[0].t >= UNIX_SECONDS_FROM:
        raise InputFileError(f"{path}: t starts at {rows[0].t:.0f}: Unix seconds? Then replay it with --absolute")
    return rows


def format_line(t: float, x_um: float, y_um: float, robot_id: str | None) -> bytes:
    """One line of piezod's tracker format (``piezod.tracking.lines``), newline included."""
    document: dict[str, object] = {"t": round(t, 6), "x_um": x_um, "y_um": y_um}
    if robot_id is not None:
        document["id"] = robot_id
    return json.dumps(document, separators=(",", ":")).encode() + b"\n"


class Replay:
    """The rows, sent to every connected client at their moments, stamped with the time of each."""

    def __init__(self, rows: list[Row], args: argparse.Namespace) -> None:
        self.rows = rows
        self.speed = args.speed
        self.loop = args.loop
        self.robot_id = args.id
        self.origin_s = rows[0].t if args.absolute else 0.0
        # one pass after another, the first row of the next one interval after the last of this one
        interval_s = (rows[-1].t - rows[0].t) / (len(rows) - 1) if len(rows) > 1 else 1.0
        self.period_s = rows[-1].t - self.origin_s + interval_s
        self.clients: set[asyncio.StreamWriter] = set()
        self.first_client = asyncio.Event()

    async def serve_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        print(f"replay_tracker: {peer[0]}:{peer[1]} connected", file=sys.stderr, flush=True)
        self.clients.add(writer)
        self.first_client.set()
        try:
            while await reader.read(65_536):  # until the client hangs up; what it sends is ignored
                pass
        except OSError:
            pass
        finally:
            self.clients.discard(writer)
            writer.close()

    def send(self, line: bytes) -> None:
        for writer in list(self.clients):
            if writer.transport.get_write_buffer_size() > MAX_CLIENT_BACKLOG_BYTES:
                print("replay_tracker: a client 1 MB behind dropped", file=sys.stderr, flush=True)
                self.clients.discard(writer)
                writer.transport.abort()  # close() would wait to send its backlog first
            else:
                writer.write(line)

    async def run(self) -> None:
        await self.first_client.wait()
        loop = asyncio.get_running_loop()
        # the schedule in the monotonic clock (the wall clock may be stepped); the stamps in Unix time
        start_s, start_unix_s = loop.time(), time.time()
        passes = 0
        while True:
            for t, x_um, y_um in self.rows:
                offset_s = (passes * self.period_s + t - self.origin_s) / self.speed
                wait_s = start_s + offset_s - loop.time()
                if wait_s > 0:
                    await asyncio.sleep(wait_s)
                self.send(format_line(start_unix_s + offset_s, x_um, y_um, self.robot_id))
            if not self.loop:
                return
            passes += 1

    async def close(self) -> None:
        """The clients' connections closed, once what they still hold is sent (a second at most)."""
        writers = list(self.clients)
        for writer in writers:
            writer.close()  # sends the rest of its buffer first
        if writers:
            closed = asyncio.gather(*(writer.wait_closed() for writer in writers), return_exceptions=True)
            await asyncio.wait({closed}, timeout=1.0)


async def serve(args: argparse.Namespace) -> int:
    try:
        rows = read_rows(args.csv, args.absolute)
    except (OSError, InputFileError) as err:
        print(f"replay_tracker: {err}", file=sys.stderr)
        return 2
    replay = Replay(rows, args)
    try:
        server = await asyncio.start_server(replay.serve_client, args.host, args.port)
    except OSError as err:
        print(f"replay_tracker: cannot listen on {args.host}:{args.port}: {err.strerror or err}", file=sys.stderr)
        return 2
    port = server.sockets[0].getsockname()[1]
    host = f"[{args.host}]" if ":" in args.host else args.host
    print(f"replay_tracker: {len(rows)} rows of {args.csv} on tcp:{host}:{port}", flush=True)
    async with server:
        await replay.run()
        await replay.close()
    return 0


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Replay a CSV of positions (t,x_um,y_um) as a tracker: piezod's tracker lines over TCP."
    )
    parser.add_argument("csv", help="the file: a header, then rows of t,x_um,y_um (other columns ignored)")
    parser.add_argument("--host", default="127.0.0.1", help="the address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=7010, help="the TCP port (default 7010; 0: any free one, printed)")
    parser.add_argument("--speed", type=float, default=1.0, help="replay this many times faster (default 1)")
    parser.add_argument(
        "--absolute", action="store_true", help="t is Unix seconds (a tracker's recording), not seconds from the start"
    )
    parser.add_argument("--loop", action="store_true", help="start again after the last row, until stopped")
    parser.add_argument("--id", help="the robot id each line carries (robots sharing one stream)")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.speed) and args.speed > 0):
        parser.error(f"--speed must be a number > 0, not {args.speed:g}")
    if not 0 <= args.port < 65536:
        parser.error(f"--port must be from 0 to 65535, not {args.port}")
    return args


def main() -> int:
    args = parse_args()
    try:
        return asyncio.run(serve(args))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
