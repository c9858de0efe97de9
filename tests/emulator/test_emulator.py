"""The emulated board: motion, execution in real time, the protocol's states and faults, its log."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
from collections.abc import AsyncIterator

import pytest

from firmware_protocol import BoardConfig, BoardState, FaultCode, Hold, Resume, Stop
from firmware_protocol.session import BoardFaulted, BoardReset
from piezod.emulator.board import Emulator, EmulatorConfig
from piezod.emulator.motion import MotionConfig, MotionModel
from piezod.emulator.trial import emulate_plan, motion_for
from piezod.errors import InputError
from piezod.links.loopback import LoopbackLink
from piezod.planning.curves import FunctionCurve
from piezod.planning.switching_leg import plan_switching_legs
from piezod.planning.tube import check_path
from piezod.segments import Calibration, SegmentSpec

from .driver import HostDriver

NODE = 2


def specs(count: int, duration_us: int = 1000, sectors: int = 3) -> list[SegmentSpec]:
    return [SegmentSpec(1 + i % sectors, 40.0, 25_000, duration_us, i + 1) for i in range(count)]


@contextlib.asynccontextmanager
async def emulated(**overrides) -> AsyncIterator[tuple[Emulator, HostDriver]]:  # type: ignore[no-untyped-def]
    host_link, board_link = LoopbackLink.pair()
    config = EmulatorConfig(node_id=NODE, **overrides)
    emulator = Emulator(board_link, config)
    task = asyncio.ensure_future(emulator.run())
    await emulator.started.wait()
    await host_link.open()
    host = HostDriver(host_link, NODE)
    await host.connect()
    try:
        yield emulator, host
    finally:
        emulator.stop()
        await task
        await host_link.close()


# --- the motion model ------------------------------------------------------------------------------------


def test_speed_is_proportional_to_amplitude_above_a_threshold() -> None:
    model = MotionModel(MotionConfig(speed_um_s=(100.0,), threshold_v=5.0))
    assert model.speed_um_s(1, 40.0, 25_000) == pytest.approx(100.0)
    assert model.speed_um_s(1, 20.0, 25_000) == pytest.approx(50.0)
    assert model.speed_um_s(1, 4.9, 25_000) == 0.0


def test_off_resonance_moves_slower() -> None:
    model = MotionModel(MotionConfig(resonance_hz=25_000, quality_factor=8.0))
    at, below, above = (model.speed_um_s(1, 40.0, f) for f in (25_000, 22_000, 28_000))
    assert below < at and above < at
    assert model.speed_um_s(1, 40.0, 12_000) < 0.2 * at


def test_each_sector_moves_along_its_angle() -> None:
    model = MotionModel(MotionConfig(sectors=3, alpha_deg=30.0, speed_um_s=(100.0, 200.0, 300.0)))
    for sector, angle, speed in ((1, 30.0, 100.0), (2, 150.0, 200.0), (3, 270.0, 300.0)):
        (vx, vy), slip = model.segment_motion(sector, 40.0, 25_000)
        assert math.hypot(vx, vy) == pytest.approx(speed)
        assert math.degrees(math.atan2(vy, vx)) % 360 == pytest.approx(angle)
        assert slip == (0.0, 0.0)


def test_noise_is_seeded() -> None:
    noisy = MotionConfig(speed_scatter=0.1, direction_scatter_deg=2.0, slip_um=0.01, seed=4)
    a = [MotionModel(noisy).segment_motion(1, 40.0, 25_000) for _ in range(1)]
    b = [MotionModel(noisy).segment_motion(1, 40.0, 25_000) for _ in range(1)]
    assert a == b
    model = MotionModel(noisy)
    speeds = [math.hypot(*model.segment_motion(1, 40.0, 25_000)[0]) for _ in range(2000)]
    mean = sum(speeds) / len(speeds)
    spread = math.sqrt(sum((s - mean) ** 2 for s in speeds) / len(speeds))
    assert mean == pytest.approx(200.0, rel=0.02) and spread == pytest.approx(20.0, rel=0.15)


# --- the board in real time ------------------------------------------------------------------------------------


async def test_every_segment_runs_once_in_order_and_moves_the_robot() -> None:
    async with emulated() as (emulator, host):
        jobs = specs(60, duration_us=2000)
        assert await host.run_job(jobs) == 60
        done = [e for e in emulator.log if e.completed]
        assert [e.seq for e in done] == list(range(60))
        # back to back: each starts where the last ended, in time and in space
        for previous, entry in itertools.pairwise(done):
            assert entry.start_um == previous.end_um
            assert entry.started_at == pytest.approx(previous.started_at + 0.002, abs=1e-9)
        # the true position is what the motion model says: 200 µm/s for 2 ms along each sector
        x = sum(200.0 * 0.002 * math.cos(math.radians(120 * (s.sector - 1))) for s in jobs)
        y = sum(200.0 * 0.002 * math.sin(math.radians(120 * (s.sector - 1))) for s in jobs)
        assert emulator.position_um == pytest.approx((x, y), abs=1e-12)


async def test_execution_speed_runs_segments_faster() -> None:
    async with emulated(execution_speed=20.0) as (emulator, host):
        loop = asyncio.get_running_loop()
        started = loop.time()
        await host.run_job(specs(99, duration_us=10_000), stop=False)  # 0.99 s of motion
        assert loop.time() - started < 0.5
        assert emulator.executed == 99
        end = emulator.position_um
        assert math.hypot(*end) == pytest.approx(0.0, abs=1e-9)  # three sectors in turn come back


async def test_hold_keeps_the_rest_of_the_segment_for_resume() -> None:
    async with emulated() as (emulator, host):
        host.session.send_segment(1, 40.0, 25_000, 200_000, asyncio.get_running_loop().time())  # 0.2 s, 40 µm
        from firmware_protocol import Start

        await host.command(Start)
        await host.pump(0.05)
        await host.command(Hold)
        held = emulator.position_um
        assert 4.0 < held[0] < 30.0
        await host.pump(0.2)
        assert emulator.position_um == held  # nothing moves while held
        await host.command(Resume)
        assert await host.until(lambda: emulator.executed == 1, 2.0)
        assert emulator.position_um == pytest.approx((40.0, 0.0), abs=1e-9)  # the whole segment, no more


async def test_stop_cuts_the_segment_short_and_clears_the_queue() -> None:
    async with emulated() as (emulator, host):
        loop = asyncio.get_running_loop()
        for _ in range(3):
            host.session.send_segment(1, 40.0, 25_000, 100_000, loop.time())
        from firmware_protocol import Start

        await host.command(Start)
        await host.pump(0.03)
        await host.command(Stop)
        assert emulator.board.state is BoardState.IDLE and not emulator.board.queue
        cut = emulator.log[-1]
        assert not cut.completed and 0 < cut.end_um[0] < 20.0
        still = emulator.position_um
        await host.pump(0.1)
        assert emulator.position_um == still


async def test_estop_stops_the_excitation_at_once() -> None:
    async with emulated() as (emulator, host):
        await host.run_job(specs(200, duration_us=5000), stop=False, timeout=0.1)
        assert emulator.board.state is BoardState.RUNNING
        frame = host.session.estop(asyncio.get_running_loop().time())
        await host.link.send(frame, NODE)
        await asyncio.sleep(0.01)
        assert emulator.board.state is BoardState.ESTOP
        still = emulator.position_um
        await host.pump(0.1)
        assert emulator.position_um == still
        assert not emulator.log[-1].completed


async def test_watchdog_stops_a_board_whose_host_went_silent() -> None:
    async with emulated(board=BoardConfig(watchdog_ms=150, has_position=True)) as (emulator, host):
        await host.run_job(specs(50, duration_us=20_000), stop=False, timeout=0.05)
        host.alive = False
        await host.pump(0.3)
        assert emulator.board.state is BoardState.FAULT
        assert emulator.board.faults.WATCHDOG in emulator.board.faults
        still = emulator.position_um
        await asyncio.sleep(0.05)
        assert emulator.position_um == still


async def test_injected_overcurrent_and_open_sector() -> None:
    async with emulated(open_sectors=frozenset({3})) as (emulator, host):
        await host.run_job(specs(10, duration_us=5000, sectors=2), stop=False, timeout=0.02)
        emulator.inject_fault(FaultCode.OVERCURRENT)
        assert await host.until(lambda: any(isinstance(e, BoardFaulted) for e in host.events), 1.0)
        fault = next(e for e in host.events if isinstance(e, BoardFaulted)).fault
        assert fault.code is FaultCode.OVERCURRENT and emulator.board.state is BoardState.FAULT
        emulator.clear_fault_condition(FaultCode.OVERCURRENT)
        from firmware_protocol import ClearFault

        await host.command(ClearFault)
        host.events.clear()
        await host.until(lambda: host.session.window() > 0, 1.0)
        await host.run_job([SegmentSpec(3, 40.0, 25_000, 1000, 1)], stop=False, timeout=0.5)  # the broken sector
        assert await host.until(lambda: any(isinstance(e, BoardFaulted) for e in host.events), 1.0)
        assert next(e for e in host.events if isinstance(e, BoardFaulted)).fault.code is FaultCode.OPEN_SECTOR


async def test_spontaneous_reset_shows_a_new_boot_id() -> None:
    async with emulated() as (emulator, host):
        old = emulator.board.boot_id
        emulator.reset()
        assert emulator.board.boot_id != old
        assert await host.until(lambda: any(isinstance(e, BoardReset) for e in host.events), 2.0)
        assert emulator.resets == 1


async def test_status_reports_the_true_position() -> None:
    async with emulated() as (emulator, host):
        await host.run_job(specs(30, duration_us=3000, sectors=1))
        await host.pump(0.25)
        position = host.session.position
        assert position is not None
        assert (position.x_um, position.y_um) == pytest.approx(emulator.position_um, abs=0.006)
        assert position.x_um == pytest.approx(30 * 200.0 * 0.003, abs=0.01)


async def test_execution_log_is_written_as_csv(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import csv

    path = tmp_path / "log.csv"
    async with emulated(log_path=path) as (emulator, host):
        await host.run_job(specs(25, duration_us=1000))
    rows = list(csv.DictReader(path.open()))
    assert [int(r["seq"]) for r in rows if r["completed"] == "1"] == list(range(25))
    assert float(rows[-1]["end_x_um"]) == pytest.approx(emulator.log[-1].end_um[0], abs=1e-6)


# --- two sectors at once -------------------------------------------------------------------------------------


def test_a_pair_moves_by_the_sum_of_its_sectors_scaled_and_turned() -> None:
    ideal = MotionModel(MotionConfig(sectors=3, speed_um_s=(100.0, 200.0, 300.0)))
    (vx, vy), _ = ideal.segment_motion(1, 40.0, 25_000, next_amplitude_v=20.0)
    # sector 1 at 100 µm/s along 0°, sector 2 at half its 200 µm/s along 120°
    assert (vx, vy) == pytest.approx((100.0 + 100.0 * math.cos(math.radians(120)), 100.0 * math.sin(math.radians(120))))
    real = MotionModel(MotionConfig(sectors=3, pair_interaction=(0.8, 1.0, 1.0), pair_bias_deg=(5.0, 0.0, 0.0),
                                    direction_offset_deg=(0.0, 2.0, 0.0)))  # fmt: skip
    (rx, ry), _ = real.segment_motion(1, 40.0, 25_000, next_amplitude_v=40.0)
    sum_x = 200.0 + 200.0 * math.cos(math.radians(122.0))  # the true directions add, then interact
    sum_y = 200.0 * math.sin(math.radians(122.0))
    assert math.hypot(rx, ry) == pytest.approx(0.8 * math.hypot(sum_x, sum_y))
    assert math.degrees(math.atan2(ry, rx)) == pytest.approx(math.degrees(math.atan2(sum_y, sum_x)) + 5.0)
    # the last sector pairs with the first; one of the two below the threshold: no interaction
    (lx, ly), _ = real.segment_motion(3, 40.0, 25_000, next_amplitude_v=2.0)
    assert math.degrees(math.atan2(ly, lx)) % 360 == pytest.approx(240.0)


def test_pair_settings_are_checked() -> None:
    with pytest.raises(InputError, match="pair_interaction needs one value or one per pair"):
        MotionConfig(sectors=3, pair_interaction=(1.0, 0.9))
    with pytest.raises(InputError, match="pair_bias_deg"):
        MotionConfig(pair_bias_deg=(120.0,))


def test_a_steered_plan_runs_on_the_board_as_pair_segments_and_ends_where_planned() -> None:
    calibration = Calibration(speed_um_s=(200.0,), threshold_v=5.0, pair_gain=(0.85,) * 3, pair_bias_deg=(3.0,) * 3)
    plan = plan_switching_legs(FunctionCurve("sin(x)", -3.0, 3.0), epsilon=0.1, alpha_deg=0.0,
                               drives=calibration.drive_set("steered"))  # fmt: skip
    trial = emulate_plan(plan, calibration, motion=motion_for(calibration), execution_speed=100.0)
    pairs = [e for e in trial.executions if e.next_amplitude_v > 0]
    assert len(pairs) == int(plan.paired.sum()) and {e.frequency_hz for e in pairs} == {25_000}
    assert plan.end_point is not None
    assert math.dist(tuple(trial.path_um[-1]), plan.end_point) < 1e-3
    report = check_path(FunctionCurve("sin(x)", -3.0, 3.0), trial.path_um[:-1], trial.path_um[1:], 0.1)
    assert report.max_distance <= 0.1 + 1e-3  # ε, and whole µs of 200 µm/s
