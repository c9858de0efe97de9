"""``piezod emulate``: a fake driver board in its own process, on a real or pretend transport.

By default it is a USB-CAN adapter: it creates a pty speaking slcan with the board behind it
and prints the pty's path, for python-can's ``slcan`` interface. ``--serial-pty`` does the
same with the serial framing; ``--link`` puts the board on an existing bus or port.

For trying what a lab meets: ``--pty-link PATH`` names the pty as udev's /dev/serial/by-id
links do; SIGUSR1 unplugs the pretend adapter (its pty and that name go away, the board behind
it carries on until its watchdog stops it) and SIGUSR2 plugs it in again (a new pty, the same
name); ``--garble RATE`` is a bad cable. Every change of the board's state is printed with the
wall-clock time, so that another program can tell when an ESTOP arrived. ``--tracker tcp:HOST:PORT``
is a camera over the robot (``piezod.emulator.tracker``), with the robot's systematic errors
(``--direction-offset-deg``, true ``--speed``) for a calibration to find.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import time
from pathlib import Path

from firmware_protocol import PROTOCOL_VERSION, BoardConfig
from piezod.emulator.board import Emulator, EmulatorConfig
from piezod.emulator.motion import MotionConfig
from piezod.emulator.tracker import TrackerFeed, TrackerFeedConfig, TrackerServer
from piezod.errors import InputError
from piezod.links import FaultConfig, LinkSpec, create_link
from piezod.links.base import Link
from piezod.tracking.sources import SourceSpec


def add_arguments(parser: argparse.ArgumentParser) -> None:
    where = parser.add_argument_group("transport (default: a pty speaking slcan, like a CANable)")
    where.add_argument("--link", metavar="SPEC", help="socketcan:vcan0, virtual:bus, slcan:/dev/ttyACM0, serial:URL …")
    where.add_argument("--serial-pty", action="store_true", help="a pty speaking the serial framing")
    where.add_argument(
        "--pty-link",
        type=Path,
        metavar="PATH",
        help="also name the pty PATH (a symlink, like /dev/serial/by-id/...); gone while unplugged (SIGUSR1), "
        "back when plugged in again (SIGUSR2)",
    )
    where.add_argument("--bitrate", type=int, help="CAN bit rate for --link (e.g. 500000)")
    where.add_argument("--baud", type=int, default=115_200, help="baud rate for --link serial:URL (default 115200)")
    board = parser.add_argument_group("board")
    board.add_argument("--node", type=int, default=1, help="node id, 0-30 (default 1)")
    board.add_argument("--sectors", type=int, default=3, help="electrode sectors m (default 3)")
    board.add_argument("--queue", type=int, default=64, help="queue capacity (default 64)")
    board.add_argument("--watchdog-ms", type=int, default=500, help="watchdog time T (default 500 ms)")
    board.add_argument("--max-amplitude", type=float, default=60.0, help="largest amplitude accepted, V (default 60)")
    board.add_argument(
        "--protocol-minor", type=int, default=PROTOCOL_VERSION[1], choices=range(PROTOCOL_VERSION[1] + 1),
        help=f"the protocol minor version it speaks (default {PROTOCOL_VERSION[1]}; 0: a board without TRUNCATE, "
        "1: without two-sector segments)",
    )  # fmt: skip
    robot = parser.add_argument_group("robot")
    robot.add_argument("--alpha", type=float, default=0.0, help="angle of sector 1, degrees (default 0)")
    robot.add_argument("--speed", type=float, nargs="+", default=[200.0],
                       help="µm/s at 40 V, 25 kHz: one value or one per sector (default 200)")  # fmt: skip
    robot.add_argument("--start", type=float, nargs=2, default=[0.0, 0.0], metavar=("X", "Y"), help="start, µm")
    robot.add_argument("--speed-scatter", type=float, default=0.0, help="relative σ of each segment's speed")
    robot.add_argument("--direction-scatter", type=float, default=0.0, help="σ of each segment's direction, degrees")
    robot.add_argument("--slip", type=float, default=0.0, help="σ of a random slip per segment, µm")
    robot.add_argument(
        "--direction-offset-deg", type=float, nargs="+", metavar="D",
        help="each sector's true direction minus its nominal one, degrees (one per sector): what calibration finds",
    )  # fmt: skip
    robot.add_argument(
        "--pair-interaction", type=float, nargs="+", default=[1.0], metavar="K",
        help="two neighbouring sectors together move the robot by the sum of their velocities times K (one value, "
        "or one per pair j, j+1; default 1: superposition): what calibrating the pair drives finds",
    )  # fmt: skip
    robot.add_argument(
        "--pair-bias-deg", type=float, nargs="+", default=[0.0], metavar="B",
        help="... turned by B degrees counter-clockwise (one value, or one per pair; default 0)",
    )  # fmt: skip
    robot.add_argument("--seed", type=int, default=0, help="seed of the noise")
    camera = parser.add_argument_group("tracker (a camera over the robot, serving its true position)")
    camera.add_argument(
        "--tracker", metavar="tcp:HOST:PORT",
        help="serve the robot's measured position as tracker lines on this TCP port (port 0: any free one, printed)",
    )  # fmt: skip
    camera.add_argument("--tracker-rate-hz", type=float, default=100.0, help="measurements per second (default 100)")
    camera.add_argument("--tracker-noise-um", type=float, default=0.02, help="1-σ noise per axis (default 0.02 µm)")
    camera.add_argument("--tracker-latency-ms", type=float, default=10.0, help="exposure to sending (default 10 ms)")
    camera.add_argument("--tracker-dropout", type=float, default=0.0, help="fraction of measurements lost (default 0)")
    camera.add_argument("--tracker-id", help="the id each line carries (robots sharing one stream)")
    run = parser.add_argument_group("running")
    run.add_argument("--execution-speed", type=float, default=1.0, help="run segments this many times faster")
    run.add_argument("--log", type=Path, help="write every executed segment to this CSV file")
    run.add_argument(
        "--record", type=Path, help="record every frame, timestamped, to this file (.log candump, .asc, .blf, .csv)"
    )
    run.add_argument("--drop", type=float, default=0.0, help="drop this fraction of the frames it sends")
    run.add_argument(
        "--garble", type=float, default=0.0, metavar="RATE",
        help="slcan: this fraction of the lines to the host get a byte that is not ASCII (a bad cable)",
    )  # fmt: skip
    run.add_argument("--quiet", action="store_true", help="no status line each second")


def build(args: argparse.Namespace) -> tuple[Emulator, Link, str]:
    if not 0 <= args.node <= 30:
        raise InputError(f"--node must be from 0 to 30, not {args.node}")
    config = EmulatorConfig(
        node_id=args.node,
        board=BoardConfig(
            sectors=args.sectors,
            queue_capacity=args.queue,
            watchdog_ms=args.watchdog_ms,
            max_amplitude_v=args.max_amplitude,
            has_position=True,
            protocol=(PROTOCOL_VERSION[0], args.protocol_minor),
        ),
        motion=MotionConfig(
            sectors=args.sectors,
            alpha_deg=args.alpha,
            speed_um_s=tuple(args.speed),
            speed_scatter=args.speed_scatter,
            direction_scatter_deg=args.direction_scatter,
            slip_um=args.slip,
            direction_offset_deg=tuple(args.direction_offset_deg or ()),
            pair_interaction=tuple(args.pair_interaction),
            pair_bias_deg=tuple(args.pair_bias_deg),
            seed=args.seed,
        ),
        execution_speed=args.execution_speed,
        start_um=(args.start[0], args.start[1]),
        log_path=args.log,
    )
    faults = FaultConfig(drop=args.drop, seed=args.seed)
    link: Link
    if args.link:
        spec = LinkSpec.parse(args.link)
        if spec.kind == "serial":
            link = create_link(spec, side="board", baudrate=args.baud, faults=faults, record=args.record)
        else:
            link = create_link(
                spec, side="board", bitrate=args.bitrate, node_ids=[args.node], faults=faults, record=args.record
            )
        description = f"on {spec}"
    elif args.serial_pty:
        from piezod.links.pty import PtySerialLink

        link = PtySerialLink(faults=faults, record=args.record, alias=args.pty_link)
        description = "serial framing on {path} (pyserial: serial:{path})"
    else:
        from piezod.emulator.slcan_adapter import SlcanAdapterLink

        link = SlcanAdapterLink(
            node_ids=[args.node], faults=faults, record=args.record, alias=args.pty_link, garble=args.garble,
            garble_seed=args.seed,
        )  # fmt: skip
        description = "slcan adapter on {path} (python-can: interface='slcan', channel='{path}')"
    if args.pty_link is not None:
        description += f", also named {args.pty_link}"
    return Emulator(link, config), link, description


def _told(text: str) -> None:
    print(f"piezod emulator: {text} at {time.time():.6f}", flush=True)


async def serve(args: argparse.Namespace) -> int:
    emulator, link, description = build(args)
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, emulator.stop)
    emulator.on_state_change = lambda old, new, why: _told(f"board {old.name} -> {new.name} ({why})")
    unplug, plug = getattr(link, "unplug", None), getattr(link, "plug", None)
    if unplug is not None and plug is not None and args.pty_link is not None:

        def pulled() -> None:
            unplug()
            _told("adapter unplugged")

        def returned() -> None:
            _told(f"adapter plugged in again on {plug()}")

        loop.add_signal_handler(signal.SIGUSR1, pulled)
        loop.add_signal_handler(signal.SIGUSR2, returned)
    server, feeding = await _serve_tracker(args, emulator)
    task = loop.create_task(emulator.run())
    started = loop.create_task(emulator.started.wait())
    await asyncio.wait({task, started}, return_when=asyncio.FIRST_COMPLETED)
    if task.done():
        task.result()  # opening the link failed: raise its error
        return 1
    path = getattr(link, "path", None)
    print(f"piezod emulator: board {args.node}, " + description.format(path=path), flush=True)
    while not task.done():
        await asyncio.wait({task}, timeout=1.0)
        if not args.quiet and not task.done():
            print(emulator.status_line(), flush=True)
    if feeding is not None and server is not None:
        feeding.cancel()
        await server.close()
    task.result()
    print(f"piezod emulator: stopped after {emulator.executed} segments", flush=True)
    return 0


async def _serve_tracker(
    args: argparse.Namespace, emulator: Emulator
) -> tuple[TrackerServer | None, asyncio.Task[None] | None]:
    """``--tracker``: the robot's true position, measured as a camera would, to every client of a TCP port."""
    if args.tracker is None:
        return None, None
    spec = SourceSpec.parse(args.tracker, any_port=True)
    if spec.kind != "tcp":
        raise InputError(f"--tracker serves TCP only: tcp:HOST:PORT, not {args.tracker!r}")
    feed_config = TrackerFeedConfig(
        args.tracker_rate_hz, args.tracker_noise_um, args.tracker_latency_ms, args.tracker_dropout, args.seed
    )
    server = TrackerServer(spec.host, spec.port, args.tracker_id)
    try:
        await server.start()
    except OSError as err:
        raise InputError(f"--tracker: cannot listen on {spec.host}:{spec.port}: {err.strerror or err}") from err
    print(f"piezod emulator: tracker on tcp:{spec.host}:{server.port}", flush=True)
    feed = TrackerFeed(emulator, feed_config, server.send)
    return server, asyncio.get_running_loop().create_task(feed.run(), name="tracker")


def command_emulate(args: argparse.Namespace) -> int:
    return asyncio.run(serve(args))


def register(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    emulate = commands.add_parser(
        "emulate",
        help="run a fake driver board (a pty speaking slcan by default)",
        description="A fake driver board: the protocol's board side moving a simulated robot. By default it "
        "creates a pty speaking slcan (LAWICEL), as a USB-CAN adapter with the board behind it, and prints "
        "the pty's path. Stops cleanly on Ctrl-C or SIGTERM.",
    )
    add_arguments(emulate)
    emulate.set_defaults(handler=command_emulate)
