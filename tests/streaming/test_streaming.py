"""Streaming a job to an emulated board: exactly once, in order, and every way a job can end."""

from __future__ import annotations

import asyncio
import itertools
import math

import pytest

from firmware_protocol import PROTOCOL_VERSION, BoardConfig, BoardState, FaultCode
from piezod.errors import BoardIncompatibleError, BoardLimitError, BoardUnavailableError
from piezod.links import FaultConfig
from piezod.links.pty import PtySerialLink
from piezod.links.serial_link import SerialLink
from piezod.segments import Calibration, SegmentSpec, plan_segments
from piezod.streaming import Outcome, StreamConfig

from .harness import CALIBRATION, EPSILON, SIN, Rig, rig, sine_plan, steady


async def board_reports(rig_: Rig, count: int) -> None:
    """Wait until the board has sent ``count`` more STATUS reports (with their POSITION): its own clock, not ours."""
    sent = rig_.emulator.link.stats.frames_sent
    await rig_.until(lambda: rig_.emulator.link.stats.frames_sent >= sent + 2 * count, 5.0)


def assert_exactly_once_in_order(rig_: Rig, count: int) -> None:
    done = rig_.completed()
    assert [e.seq for e in done] == list(range(count)), "every segment executed once, in order"
    for previous, entry in itertools.pairwise(done):
        assert entry.start_um == previous.end_um


async def test_a_job_runs_to_the_goal_exactly_once_in_order() -> None:
    plan = sine_plan()
    specs = list(plan_segments(plan, CALIBRATION))
    assert plan.start_point is not None
    async with rig(start_um=plan.start_point) as r:
        result = await r.robot.stream(specs, start_um=plan.start_point, on_progress=r.record)
        assert result.outcome is Outcome.COMPLETED, result.reason
        assert result.segments_sent == result.segments_done == len(specs)
        assert result.leg == plan.switching_points
        assert_exactly_once_in_order(r, len(specs))
        goal = (SIN.x_end, math.sin(SIN.x_end))
        rounding_um = 3 * 0.5e-6 * 200.0
        assert math.dist(r.emulator.position_um, goal) <= EPSILON + rounding_um
        # the robot's own estimate (dead reckoning) agrees with where the emulator put it
        assert math.dist(result.position_um, r.emulator.position_um) <= rounding_um
        # progress was reported while it ran, with the trace of positions reached
        assert r.progress and r.progress[-1].segments_done == len(specs)
        trace = [p for report in r.progress for p in report.trace_um]
        assert len(trace) == len(specs) and trace[-1] == result.position_um
        assert r.robot.board_state is BoardState.IDLE  # ended by STOP: ready for the next job


@pytest.mark.parametrize("side", ["host", "board", "both"])
async def test_five_percent_lost_one_percent_corrupted_still_exactly_once(side: str) -> None:
    faults = {"drop": 0.05, "corrupt": 0.01}
    host = {"faults": FaultConfig(**faults, seed=1)} if side in ("host", "both") else {}
    board = {"faults": FaultConfig(**faults, seed=2)} if side in ("board", "both") else {}
    async with rig(host_options=host, board_options=board, execution_speed=50.0) as r:
        result = await r.robot.stream(steady(600, 1000))
        assert result.outcome is Outcome.COMPLETED, result.reason
        assert_exactly_once_in_order(r, 600)
        if side != "board":
            assert r.robot.session.stats.retransmissions > 0


async def test_a_corrupting_serial_line_still_delivers_exactly_once() -> None:
    board = PtySerialLink(faults=FaultConfig(corrupt=0.01, drop=0.02, seed=5))
    await board.open()
    host = SerialLink(board.path or "", baudrate=921_600, faults=FaultConfig(corrupt=0.01, drop=0.05, seed=6))
    async with rig(links=(host, board), execution_speed=50.0) as r:
        result = await r.robot.stream(steady(400, 1000))
        assert result.outcome is Outcome.COMPLETED, result.reason
        assert_exactly_once_in_order(r, 400)
        assert board.stats.decode_errors > 0  # the corruption was real, and caught by the CRC


async def test_streaming_is_lazy_and_within_the_boards_credit() -> None:
    taken = 0

    def endless() -> itertools.count[int]:
        return itertools.count()

    def specs():  # type: ignore[no-untyped-def]
        nonlocal taken
        for i in endless():
            if i == 2000:
                return
            taken += 1
            yield SegmentSpec(1 + i % 3, 40.0, 25_000, 500, i + 1)

    ahead = []
    async with rig(execution_speed=20.0) as r:

        def watch(progress) -> None:  # type: ignore[no-untyped-def]
            ahead.append(taken - progress.segments_done)

        result = await r.robot.stream(specs(), on_progress=watch)
    assert result.outcome is Outcome.COMPLETED
    # never more taken from the iterator than the board's queue (64) can hold beyond what it executed
    assert ahead and max(ahead) <= 64 + 1


async def test_estop_overtakes_everything_and_stays_latched() -> None:
    async with rig(execution_speed=1.0) as r:
        job = asyncio.ensure_future(r.robot.stream(steady(400, 20_000)))
        await r.until(lambda: len(r.completed()) >= 3)
        heard = r.emulator.link.stats.frames_received
        r.robot.estop("test")
        assert r.emulator.link.stats.frames_received == heard + 1  # it left in this very step of the loop
        result = await job
        assert result.outcome is Outcome.ESTOPPED and result.reason == "test"
        await r.until(lambda: r.emulator.board.state is BoardState.ESTOP, 1.0)
        cut = r.emulator.log[-1]
        assert not cut.completed and cut.duration_us == 20_000  # the segment in progress was cut short
        assert r.emulator.board.current_segment() is None and not r.emulator.board.queue
        executed = len(r.emulator.log)
        await board_reports(r, 3)
        assert len(r.emulator.log) == executed  # nothing more ran
        with pytest.raises(BoardUnavailableError, match="estopped"):
            await r.robot.stream(steady(3))
        await r.robot.clear_fault()
        again = await r.robot.stream(steady(3, 1000))
        assert again.outcome is Outcome.COMPLETED


async def test_hold_and_resume_lose_nothing() -> None:
    async with rig(execution_speed=2.0) as r:
        job = asyncio.ensure_future(r.robot.stream(steady(100, 10_000)))
        await r.until(lambda: len(r.completed()) >= 10)
        await r.robot.hold()
        held = len(r.completed())
        await board_reports(r, 3)
        assert len(r.completed()) == held  # excitation off while held
        assert r.emulator.board.state is BoardState.HOLD
        await r.robot.resume()
        result = await job
        assert result.outcome is Outcome.COMPLETED
        assert_exactly_once_in_order(r, 100)


async def test_stop_cancels_gracefully() -> None:
    async with rig(execution_speed=1.0) as r:
        job = asyncio.ensure_future(r.robot.stream(steady(400, 10_000)))
        await r.until(lambda: len(r.completed()) >= 3)
        await r.robot.stop("enough")
        result = await job
        assert result.outcome is Outcome.CANCELLED and result.reason == "enough"
        assert r.emulator.board.state is BoardState.IDLE and not r.emulator.board.queue
        assert result.segments_done < 400


async def test_a_board_reset_interrupts_and_nothing_is_resent_into_the_new_boot() -> None:
    async with rig(execution_speed=1.0) as r:
        job = asyncio.ensure_future(r.robot.stream(steady(400, 10_000)))
        await r.until(lambda: len(r.completed()) >= 3)
        old_boot = r.emulator.board.boot_id
        r.emulator.reset()
        result = await job
        assert result.outcome is Outcome.INTERRUPTED
        assert "reset" in result.reason and "nothing was resent" in result.reason
        await r.until(lambda: r.robot.session.boot_id == r.emulator.board.boot_id, 2.0)  # the host knows the new boot
        new_boot = r.emulator.board.boot_id
        assert new_boot != old_boot
        assert r.emulator.board.stats.segments_accepted == 0  # the new boot never got one of the old job's
        assert all(e.boot_id == old_boot for e in r.emulator.log)
        await r.until(lambda: r.robot.connected, 2.0)
        again = await r.robot.stream(steady(5, 1000))  # the robot works on with the new boot
        assert again.outcome is Outcome.COMPLETED
        assert [e.seq for e in r.completed() if e.boot_id == new_boot] == [0, 1, 2, 3, 4]


async def test_an_unplugged_link_interrupts_and_the_watchdog_stops_the_board() -> None:
    config = StreamConfig(connect_timeout_s=3.0)
    async with rig(execution_speed=1.0, config=config) as r:
        host, board = r.port.link, r.emulator.link
        job = asyncio.ensure_future(r.robot.stream(steady(400, 10_000)))
        await r.until(lambda: len(r.completed()) >= 3)
        host.peer, board.peer = None, None  # type: ignore[attr-defined]  # the cable is pulled
        result = await job
        assert result.outcome is Outcome.INTERRUPTED and "link lost" in result.reason
        # the board, hearing nothing, stopped itself within its watchdog time
        assert r.emulator.board.state is BoardState.FAULT
        assert r.emulator.log[-1].completed is False
        host.peer, board.peer = board, host  # type: ignore[attr-defined]  # plugged back in
        await r.until(lambda: r.robot.connected, 3.0)
        again = await r.robot.stream(steady(5, 1000))  # the watchdog fault a lost host left is cleared
        assert again.outcome is Outcome.COMPLETED, again.reason


async def test_a_vanished_device_interrupts_at_once() -> None:
    board = PtySerialLink()
    await board.open()
    host = SerialLink(board.path or "", baudrate=921_600)
    async with rig(links=(host, board), execution_speed=1.0) as r:
        job = asyncio.ensure_future(r.robot.stream(steady(400, 10_000)))
        await r.until(lambda: len(r.completed()) >= 3)
        r.emulator.stop()  # the board and its port go away, as an unplugged USB adapter does
        result = await asyncio.wait_for(job, 0.9)  # before any silence timeout (1 s)
        assert result.outcome is Outcome.INTERRUPTED and "link lost" in result.reason


async def test_a_board_fault_fails_the_job() -> None:
    async with rig(execution_speed=1.0) as r:
        job = asyncio.ensure_future(r.robot.stream(steady(400, 10_000)))
        await r.until(lambda: len(r.completed()) >= 3)
        r.emulator.inject_fault(FaultCode.OVERCURRENT)
        result = await job
        assert result.outcome is Outcome.FAILED and "OVERCURRENT" in result.reason
        with pytest.raises(BoardUnavailableError, match="FAULT"):
            await r.robot.stream(steady(3))


async def test_boards_that_do_not_fit_are_refused_before_anything_is_sent() -> None:
    async with rig(board=BoardConfig(protocol=(PROTOCOL_VERSION[0] + 1, 0))) as r:
        with pytest.raises(BoardIncompatibleError, match="protocol"):
            await r.robot.stream(steady(3))
    async with rig(board=BoardConfig(sectors=4)) as r:
        with pytest.raises(BoardIncompatibleError, match="4 sectors"):
            await r.robot.stream(steady(3))
    loud = Calibration(alpha_deg=45.0, amplitude_v=60.0)
    async with rig(board=BoardConfig(max_amplitude_v=50.0), calibration=loud) as r:
        with pytest.raises(BoardLimitError, match="60 V exceeds the board's 50 V"):
            await r.robot.stream(steady(3))
        assert r.emulator.board.stats.segments_accepted == 0


async def test_no_board_is_a_clear_error() -> None:
    async with rig(node_id=1, config=StreamConfig(connect_timeout_s=0.3)) as r:
        r.emulator.stop()
        await r.until(lambda: not r.emulator.link.is_open, 2.0)
        r.robot.session.connect(asyncio.get_running_loop().time())
        r.robot._connected.clear()
        with pytest.raises(BoardUnavailableError, match="no board at node 1"):
            await r.robot.stream(steady(3))
