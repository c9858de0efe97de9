"""ChildPool: work in child processes, with results, errors, progress, cancellation and deaths."""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from piezod.daemon import workers
from piezod.daemon.workers import ChildPool
from piezod.errors import OffloadError, ParameterError

POOL = ChildPool(2)


def square_in_child(value: int) -> tuple[int, int]:
    return value * value, os.getpid()


def refuse(field: str) -> None:
    raise ParameterError("ε must be positive", field=field)


def report_then_sleep(pid_file: str, *, on_progress: Callable[[float], None]) -> None:
    Path(pid_file).write_text(str(os.getpid()))
    for fraction in (0.25, 0.5):
        on_progress(fraction)
    time.sleep(60)


def die() -> None:
    os._exit(3)


def unpicklable() -> object:
    return lambda: None


def hold(seconds: float) -> float:
    started = time.monotonic()
    time.sleep(seconds)
    return started


def test_the_result_comes_from_another_process() -> None:
    result, pid = asyncio.run(POOL.run(square_in_child, 12))
    assert result == 144 and pid != os.getpid()


def test_an_error_is_raised_here_with_its_field() -> None:
    with pytest.raises(ParameterError, match="ε must be positive") as caught:
        asyncio.run(POOL.run(refuse, "epsilon_um"))
    assert caught.value.field == "epsilon_um"


def test_progress_arrives_and_cancelling_kills_the_child(tmp_path: Path) -> None:
    pid_file = tmp_path / "pid"
    seen: list[float] = []

    async def scenario() -> None:
        task = asyncio.ensure_future(POOL.run(report_then_sleep, str(pid_file), on_progress=seen.append))
        while len(seen) < 2:
            await asyncio.sleep(0.01)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(scenario())
    assert seen == [0.25, 0.5]
    with pytest.raises(ProcessLookupError):
        os.kill(int(pid_file.read_text()), 0)  # gone, not left sleeping


def test_an_exception_from_the_progress_sink_ends_the_task(tmp_path: Path) -> None:
    def sink(fraction: float) -> None:
        raise KeyError("enough")

    with pytest.raises(KeyError):
        asyncio.run(POOL.run(report_then_sleep, str(tmp_path / "pid"), on_progress=sink))
    with pytest.raises(ProcessLookupError):
        os.kill(int((tmp_path / "pid").read_text()), 0)


def test_a_child_that_dies_is_an_offload_error() -> None:
    with pytest.raises(OffloadError, match=r"worker process of die died \(exit code 3\)"):
        asyncio.run(POOL.run(die))


def test_a_result_that_does_not_pickle_is_an_offload_error() -> None:
    with pytest.raises(OffloadError, match="result could not be sent back"):
        asyncio.run(POOL.run(unpicklable))


def test_at_most_processes_tasks_run_at_once() -> None:
    pool = ChildPool(1)

    async def scenario() -> list[float]:
        return list(await asyncio.gather(pool.run(hold, 0.3), pool.run(hold, 0.3)))

    first, second = sorted(asyncio.run(scenario()))
    assert second - first >= 0.3  # the second started only when the first had finished


def pid() -> int:
    return os.getpid()


async def spares_after(pool: ChildPool, before: list[int], timeout_s: float = 10.0) -> list[int]:
    """The pool's spares once they are not ``before`` any more (a replacement started)."""
    deadline = time.monotonic() + timeout_s
    while (pool.spare_pids == before or not pool.spare_pids) and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
    return pool.spare_pids


def test_a_spare_takes_the_next_task_and_waits_again_after_a_quick_one() -> None:
    pool = ChildPool(2, spares=1)

    async def scenario() -> tuple[list[int], list[int], list[int]]:
        await pool.warm_up()
        waiting = pool.spare_pids
        ran_in = [await pool.run(pid) for _ in range(3)]
        after = pool.spare_pids
        await pool.close()
        return waiting, ran_in, after

    waiting, ran_in, after = asyncio.run(scenario())
    assert len(waiting) == 1 and ran_in == waiting * 3  # started before it was asked for, and kept
    assert after == waiting
    with pytest.raises(ProcessLookupError):
        os.kill(waiting[0], 0)  # closed: ended and reaped


def test_a_child_lowered_in_priority_ends_with_its_task_and_another_waits() -> None:
    pool = ChildPool(1, spares=1)

    async def scenario() -> tuple[int, list[int]]:
        await pool.warm_up()
        spare = pool.spare_pids[0]
        await pool.run(hold, 0.3, nice_after_s=0.05)
        replaced = await spares_after(pool, [spare])
        await pool.close()
        return spare, replaced

    spare, replaced = asyncio.run(scenario())
    assert len(replaced) == 1 and replaced[0] != spare
    with pytest.raises(ProcessLookupError):
        os.kill(spare, 0)


def test_a_child_retires_after_its_share_of_tasks(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(workers, "MAX_TASKS_PER_CHILD", 2)
    pool = ChildPool(1, spares=1)

    async def scenario() -> tuple[int, int, list[int], int]:
        await pool.warm_up()  # the warm-up's task is the spare's first
        spare = pool.spare_pids[0]
        second = await pool.run(pid)
        replaced = await spares_after(pool, [spare])
        third = await pool.run(pid)
        await pool.close()
        return spare, second, replaced, third

    spare, second, replaced, third = asyncio.run(scenario())
    assert second == spare and replaced != [spare] and third == replaced[0]
    with pytest.raises(ProcessLookupError):
        os.kill(spare, 0)


def test_a_spare_runs_a_task_that_is_cancelled_and_is_killed_with_it(tmp_path: Path) -> None:
    pool = ChildPool(1, spares=1)
    pid_file = tmp_path / "pid"

    async def scenario() -> int:
        await pool.warm_up()
        spare = pool.spare_pids[0]
        task = asyncio.ensure_future(pool.run(report_then_sleep, str(pid_file), on_progress=lambda _: None))
        while not pid_file.exists() or not pid_file.read_text():
            await asyncio.sleep(0.01)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        await pool.close()
        return spare

    spare = asyncio.run(scenario())
    assert int(pid_file.read_text()) == spare
    with pytest.raises(ProcessLookupError):
        os.kill(spare, 0)
