"""CPU-bound work (planning, plot rendering) in child processes, off the daemon's event loop.

The planner is pure Python over numpy. In a thread of the daemon it holds the GIL in 5 ms
slices, and the event loop, which streams segments, answers HTTP and keeps the boards'
heartbeats, waits for each slice: with a 200-leg job planned after another in a thread, GET
p99 went to 120 ms and a 1 Mbit/s stream fell from 6,900 to 2,400 segments/s
(``bench/api_bench.py``). So each task runs in a child forked from a forkserver that has the
task's modules imported already (a fork, not an interpreter start), and a cancelled task's
child is killed at once: no cooperation from the planner needed.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import os
import signal
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any, TypeVar

from piezod.errors import OffloadError, WorkTimeoutError
from piezod.threads import in_daemon_thread

T = TypeVar("T")

ProgressSink = Callable[[float], None]

#: children yield the CPU to the daemon's event loop (streaming, HTTP, ESTOP): eight planners at the daemon's own
#: priority, for the first 100 ms of a burst of dry runs, delayed an ESTOP by 60 ms on two cores
CHILD_NICENESS = 10

_preloaded: set[str] = set()  # one forkserver for every pool: it imports what any pool asked for


class ChildPool:
    """Runs functions in child processes, at most ``processes`` at a time; awaitable and cancellable."""

    def __init__(self, processes: int, preload: Sequence[str] = (), *, nice: int = CHILD_NICENESS) -> None:
        if processes < 1:
            raise ValueError("a pool needs at least one process")
        self.nice = nice  # the children's CPU priority from their first instant: below the daemon's
        self._context = multiprocessing.get_context("forkserver")
        _preloaded.update(preload)  # modules asked for after the server started are imported by each child
        self._context.set_forkserver_preload(sorted(_preloaded))
        self._limit = asyncio.Semaphore(processes)
        self.processes = processes

    async def warm_up(self) -> None:
        """Start the forkserver now (it imports the preloaded modules, about a second), not at the first task."""
        await self.run(_nothing)

    async def run(
        self,
        function: Callable[..., T],
        *args: Any,
        on_progress: ProgressSink | None = None,
        time_limit_s: float | None = None,
        nice_after_s: float | None = None,
        **kwargs: Any,
    ) -> T:
        """``function(*args, **kwargs)`` in a child (with ``on_progress=`` a sink that reaches ``on_progress`` here).

        The function and its arguments must pickle (module-level function, plain data). What it raises
        is raised here; an exception raised by ``on_progress`` ends the task, as does cancelling the
        awaiting task: the child is killed either way. A child still working after ``time_limit_s``
        is killed too. After ``nice_after_s`` a child runs at the lowest CPU priority, so that
        whatever takes long (a request that asks too much) gives way to what is quick (everything else).

        Raises:
            WorkTimeoutError: ``time_limit_s`` passed.
            OffloadError: the child died (killed from outside, out of memory) or its result did not pickle.
        """
        async with self._limit:
            receiver, sender = self._context.Pipe(duplex=False)
            child = self._context.Process(
                target=_child_main, args=(sender, function, args, kwargs, on_progress is not None, self.nice),
                daemon=True,
            )  # fmt: skip
            # the forkserver may be starting (a second of imports): in a thread that cannot hold the exit
            starting = asyncio.ensure_future(in_daemon_thread(child.start))
            receiving: asyncio.Future[Any] | None = None
            renice: asyncio.TimerHandle | None = None
            try:
                try:
                    await asyncio.shield(starting)
                finally:
                    with contextlib.suppress(Exception):
                        await starting  # even when cancelled: a started child is one that can be killed
                    sender.close()
                if nice_after_s is not None and child.pid is not None:
                    renice = asyncio.get_running_loop().call_later(nice_after_s, _lowest_priority, child.pid)
                try:
                    async with asyncio.timeout(time_limit_s):
                        while True:
                            receiving = asyncio.ensure_future(in_daemon_thread(receiver.recv))
                            try:
                                kind, value = await receiving
                            except EOFError:
                                await asyncio.to_thread(child.join)
                                raise OffloadError(
                                    f"the worker process of {function.__name__} died (exit code {child.exitcode})"
                                ) from None
                            if kind == "progress":
                                if on_progress is not None:
                                    on_progress(value)
                            elif kind == "result":
                                result: T = value
                                return result
                            else:
                                raise value
                except TimeoutError:
                    raise WorkTimeoutError(
                        f"{function.__name__} took longer than {time_limit_s:g} s", limit_s=time_limit_s or 0.0
                    ) from None
            finally:
                if renice is not None:
                    renice.cancel()
                if child.pid is not None:
                    if child.is_alive():
                        child.kill()
                    await asyncio.to_thread(child.join, 5.0)
                if receiving is not None and not receiving.done():
                    # the child is gone, so its end of the pipe: the reading thread sees EOF at once
                    with contextlib.suppress(BaseException):
                        async with asyncio.timeout(1.0):
                            await asyncio.shield(receiving)
                receiver.close()


def _lowest_priority(pid: int) -> None:
    with contextlib.suppress(OSError):  # it may have finished meanwhile
        os.setpriority(os.PRIO_PROCESS, pid, 19)


def _child_main(
    sender: Connection,
    function: Callable[..., Any],
    args: tuple[Any, ...],
    kwargs: dict[str, Any],
    progress: bool,
    nice: int,
) -> None:
    # Ctrl-C in a terminal reaches the whole process group: the parent decides, and kills this child.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        os.nice(nice)

    def report(fraction: float) -> None:
        sender.send(("progress", fraction))

    try:
        if progress:
            kwargs = {**kwargs, "on_progress": report}
        result = function(*args, **kwargs)
    except Exception as err:
        _send(sender, ("error", err))
    else:
        _send(sender, ("result", result))
    finally:
        with contextlib.suppress(OSError):
            sender.close()


def _send(sender: Connection, message: tuple[str, Any]) -> None:
    try:
        sender.send(message)
    except OSError:
        return  # the parent stopped waiting (cancelled, or the daemon stops): nobody to tell
    except Exception as err:  # what does not pickle: say so instead of dying silently
        with contextlib.suppress(OSError):
            sender.send(("error", OffloadError(f"the worker's {message[0]} could not be sent back: {err!r}")))


def _nothing() -> None:
    return None
