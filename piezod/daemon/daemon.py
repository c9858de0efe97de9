"""The daemon: robots from the configuration, their links and emulators, the job store and manager.

``Daemon(config)`` builds everything; ``await start()`` opens the store (recovering what a
previous run left), the links and the robots; ``await close()`` takes it all down in
order. Robots whose links have the same name share one ``Port``: several boards on one
CAN bus. An ``emulated`` robot gets an in-process emulator on the far side of its link.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from firmware_protocol import PROTOCOL_VERSION, BoardConfig
from piezod.daemon.config import PiezodConfig, RobotConfig
from piezod.daemon.workers import ChildPool
from piezod.emulator.board import Emulator, EmulatorConfig
from piezod.emulator.tracker import TrackerFeed, TrackerFeedConfig
from piezod.emulator.trial import motion_for
from piezod.errors import ConfigError, InputError
from piezod.jobs.manager import PLANNER_MODULES, JobManager, RobotSlot
from piezod.jobs.store import JobStore
from piezod.links import WireModel, create_link
from piezod.links.base import Link
from piezod.links.loopback import LoopbackLink
from piezod.segments import Calibration
from piezod.streaming import Port, Robot, StreamConfig
from piezod.tracking.lines import TrackerSample
from piezod.tracking.sources import SourceSpec, run_source
from piezod.tracking.tracker import Tracker

log = logging.getLogger(__name__)

DATABASE_NAME = "jobs.sqlite3"
#: children kept waiting for submissions' checks and dry runs: as many as are in flight at 200 requests/s
CHECKER_SPARES = 4


@dataclass
class Daemon:
    config: PiezodConfig
    stream_config: StreamConfig = field(default_factory=StreamConfig)
    state_dir: Path | None = None

    def __post_init__(self) -> None:
        self.state_dir = self.state_dir or self.config.state_dir()
        self.store = JobStore(self.state_dir / DATABASE_NAME)
        self.ports: dict[str, Port] = {}
        self.robots: dict[str, Robot] = {}
        self.emulators: dict[str, Emulator] = {}
        self.trackers: dict[str, Tracker] = {}
        self._emulator_tasks: list[asyncio.Task[None]] = []
        self._tracker_tasks: list[asyncio.Task[None]] = []
        self._warming: asyncio.Future[None] | None = None
        slots: dict[str, RobotSlot] = {}
        for robot_config in self.config.robots:
            calibration = _calibration(robot_config)
            port = self._port(robot_config)
            robot = Robot(robot_config.name, port, robot_config.node_id, calibration, self.stream_config)
            self.robots[robot.name] = robot
            measuring = robot_config.tracker_settings()
            tracker = Tracker(measuring) if measuring is not None else None
            if tracker is not None:
                self.trackers[robot.name] = tracker
            emulator = self.emulators.get(robot.name)
            before_job = None
            if emulator is not None and robot_config.emulator.place_at_start:
                before_job = _placer(emulator, tracker)
            slots[robot.name] = RobotSlot(
                robot, emulated=emulator is not None, before_job=before_job, tracker=tracker,
                start_tolerance_um=robot_config.start_tolerance_um, closed_loop=robot_config.closed_loop.options(),
            )  # fmt: skip
        settings = self.config.daemon
        # every pool before the forkserver starts, so that it imports what each of them needs once;
        # spares where a person waits for the answer (a submission's checks, a dry run, a plot)
        planners = ChildPool(settings.planner_processes or os.cpu_count() or 1, preload=PLANNER_MODULES)
        checkers = ChildPool(settings.max_concurrent_checks, preload=PLANNER_MODULES, spares=CHECKER_SPARES)
        self.plotters = ChildPool(1, preload=["piezod.plotting"], spares=1)  # matplotlib is CPU-bound Python too
        self._pools = (planners, checkers, self.plotters)
        self.manager = JobManager(
            self.store,
            slots,
            max_plan_legs=settings.max_plan_legs,
            planners=planners,
            checkers=checkers,
            request_timeout_s=settings.request_timeout_s,
            max_concurrent_checks=settings.max_concurrent_checks,
            max_checks_per_client=settings.max_checks_per_client,
        )

    def _port(self, robot: RobotConfig) -> Port:
        spec = robot.link_spec
        if spec.kind == "loopback":  # an emulated robot on a link of its own
            host_options, board_options = _wire(robot.emulator.wire)
            board_options["record"] = robot.emulator.record
            host, board = LoopbackLink.pair(f"emulator:{robot.name}", host=host_options, board=board_options)
            self._emulate(robot, board)
            port = Port(host)
            self.ports[f"loopback:{robot.name}"] = port
            return port
        key = str(spec)
        if robot.emulated:  # a board of its own on a shared (virtual) bus
            board_link = create_link(spec, node_ids=[robot.node_id], side="board", record=robot.emulator.record)
            self._emulate(robot, board_link)
        if key not in self.ports:
            options: dict[str, object] = {}
            if spec.kind == "can":
                options = {"bitrate": robot.bitrate, "bus_options": robot.interface_options}
                options["node_ids"] = [robot.node_id]
            elif spec.kind == "serial":
                options = {"baudrate": robot.baudrate}
            link: Link = create_link(spec, **options)
            self.ports[key] = Port(link)
        port = self.ports[key]
        if spec.kind == "can":
            _listen_to(port.link, robot.node_id)
        return port

    def _emulate(self, robot: RobotConfig, link: Link) -> None:
        c, e = robot.calibration, robot.emulator
        true_speeds = [e.speed_um_s] if isinstance(e.speed_um_s, float | int) else e.speed_um_s
        try:
            motion = motion_for(
                _calibration(robot),
                true_speeds_um_s=true_speeds,
                speed_scatter=e.speed_scatter,
                direction_scatter_deg=e.direction_scatter_deg,
                slip_um=e.slip_um,
                direction_offset_deg=tuple(e.direction_offset_deg),
                pair_interaction=tuple(e.pair_interaction)
                if isinstance(e.pair_interaction, list)
                else (e.pair_interaction,),
                pair_bias_deg=tuple(e.pair_bias_deg) if isinstance(e.pair_bias_deg, list) else (e.pair_bias_deg,),
                seed=e.seed,
            )
        except InputError as err:
            raise ConfigError(f"robot {robot.name!r}: emulator: {err}") from err
        board = BoardConfig(
            sectors=c.sectors, queue_capacity=e.queue_capacity, watchdog_ms=e.watchdog_ms, has_position=True,
            protocol=(PROTOCOL_VERSION[0], e.protocol_minor),
        )  # fmt: skip
        self.emulators[robot.name] = Emulator(
            link,
            EmulatorConfig(
                node_id=robot.node_id, board=board, motion=motion, execution_speed=e.execution_speed, log_path=e.log
            ),
        )

    async def start(self) -> None:
        """Store first (a database that cannot open stops the start), then emulators, links, robots, jobs."""
        self.store.open()
        # the workers' forkserver imports numpy, scipy and matplotlib once, now, without holding the start
        self._warming = asyncio.ensure_future(self._warm_up_pools())
        loop = asyncio.get_running_loop()
        for name, emulator in self.emulators.items():
            self._emulator_tasks.append(loop.create_task(emulator.run(), name=f"emulator {name}"))
            await emulator.started.wait()
        self._start_trackers(loop)
        for port in self.ports.values():
            await port.start()
        for robot in self.robots.values():
            robot.start()
        await self.manager.start()

    def _start_trackers(self, loop: asyncio.AbstractEventLoop) -> None:
        """Each tracker in the frame stored for it (a zeroed robot), fed by its source."""
        origins = self.store.origins()
        for name, tracker in self.trackers.items():
            if name in origins:
                tracker.set_frame(dataclasses.replace(tracker.frame, origin_um=origins[name][0]))
            spec = SourceSpec.parse(tracker.source)
            if spec.kind == "emulator":
                e = self._robot_config(name).emulator
                feed_config = TrackerFeedConfig(
                    e.tracker_rate_hz, e.tracker_noise_um, e.tracker_latency_ms, e.tracker_dropout, e.seed
                )
                feed = TrackerFeed(self.emulators[name], feed_config, tracker.receive)
                tracker.connected = True
                self._tracker_tasks.append(loop.create_task(feed.run(), name=f"camera of {name}"))
            elif spec.kind == "board":
                self.robots[name].on_position = _board_measurements(tracker)
            else:
                self._tracker_tasks.append(loop.create_task(run_source(spec, tracker), name=f"tracker of {name}"))

    def _robot_config(self, name: str) -> RobotConfig:
        return next(robot for robot in self.config.robots if robot.name == name)

    async def _warm_up_pools(self) -> None:
        for pool in self._pools:
            await pool.warm_up()

    async def close(self, timeout_s: float = 5.0) -> None:
        """Everything down in order, within about ``timeout_s``: jobs stopped and recorded, links, emulators, store."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s

        def left(share: float = 1.0) -> float:
            return max((deadline - loop.time()) * share, 0.05)

        if self._warming is not None:
            self._warming.cancel()
        for task in self._tracker_tasks:
            task.cancel()
        await self.manager.close(left(0.7))
        for robot in self.robots.values():
            await robot.close()
        closing = [asyncio.ensure_future(port.close()) for port in self.ports.values()]
        if closing:
            _, stuck = await asyncio.wait(closing, timeout=left())
            for task in stuck:  # a device that hangs is left behind: its threads do not keep the process
                task.cancel()
        for pool in self._pools:
            await pool.close()
        for emulator in self.emulators.values():
            emulator.stop()
        if self._emulator_tasks:
            _, stuck = await asyncio.wait(self._emulator_tasks, timeout=left())
            for task in stuck:
                task.cancel()
        self.store.close()


def _placer(emulator: Emulator, tracker: Tracker | None) -> Callable[[tuple[float, float]], None]:
    """Put the emulated robot down at a job's start (in its job frame: where its camera sees it so)."""

    def place(start_um: tuple[float, float]) -> None:
        emulator.place(tracker.frame.to_tracker(*start_um) if tracker is not None else start_um)

    return place


def _board_measurements(tracker: Tracker) -> Callable[[float, float], None]:
    """The board's POSITION messages as a tracker's measurements, exposed ``latency_s`` before they arrived."""

    def measured(x_um: float, y_um: float) -> None:
        tracker.connected = True
        tracker.receive(TrackerSample(time.time() - tracker.settings.latency_s, x_um, y_um))

    return measured


def _wire(setting: str | None) -> tuple[dict[str, object], dict[str, object]]:
    """Link options for the wire-time model: one model for a CAN bus (both ends share it), one per serial direction."""
    if setting is None:
        return {}, {}
    kind, rate = setting.split(":")
    if kind == "can":
        bus = WireModel(bitrate=int(rate))
        return {"wire": bus}, {"wire": bus}
    return {"wire": WireModel(baud=int(rate))}, {"wire": WireModel(baud=int(rate))}


def _calibration(robot: RobotConfig) -> Calibration:
    try:
        return robot.calibration.build()
    except InputError as err:
        raise ConfigError(f"robot {robot.name!r}: calibration: {err}") from err


def _listen_to(link: Link, node_id: int) -> None:
    """A shared CAN link hears the node ids of every robot on it."""
    node_ids = getattr(link, "node_ids", None)
    if node_ids is not None and node_id not in node_ids:
        link.node_ids = sorted({*node_ids, node_id})  # type: ignore[attr-defined]
