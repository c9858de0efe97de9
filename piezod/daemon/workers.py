"""CPU-bound work (planning, plot rendering) in child processes, off the daemon's event loop.

The planner is pure Python over numpy. In a thread of the daemon it holds the GIL in 5 ms
slices, and the event loop, which streams segments, answers HTTP and keeps the boards'
heartbeats, waits for each slice: with a 200-leg job planned after another in a thread, GET
p99 went to 120 ms and a 1 Mbit/s stream fell from 6,900 to 2,400 segments/s
(``bench/api_bench.py``). So each task runs in a child forked from a forkserver that has the
task's modules imported already (a fork, not an interpreter start), and a cancelled task's
child is killed at once: no cooperation from the planner needed. Children that answer quickly
are kept for the next task (``ChildPool``'s ``spares``).
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import os
import signal
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any, NoReturn, TypeVar

from piezod.errors import OffloadError, WorkTimeoutError
from piezod.threads import in_daemon_thread

T = TypeVar("T")

ProgressSink = Callable[[float], None]

#: children yield the CPU to the daemon's event loop (streaming, HTTP, ESTOP): eight planners at the daemon's own
#: priority, for the first 100 ms of a burst of dry runs, delayed an ESTOP by 60 ms on two cores
CHILD_NICENESS = 10

#: a child kept for more tasks ends after this many, so that what a task leaves in memory cannot grow for ever
MAX_TASKS_PER_CHILD = 200

_preloaded: set[str] = set()  # one forkserver for every pool: it imports what any pool asked for


@dataclass
class _Child:
    """A started child process of a pool: the process, where its tasks go, where their answers come back."""

    process: BaseProcess
    tasks: Connection
    answers: Connection
    served: int = 0  # tasks it has finished
    lowered: bool = False  # to the lowest CPU priority: it ends with its task

    def lower_priority(self) -> None:
        self.lowered = True
        if self.process.pid is not None:
            with contextlib.suppress(OSError):  # it may have finished meanwhile
                os.setpriority(os.PRIO_PROCESS, self.process.pid, 19)

    def discard(self) -> None:
        with contextlib.suppress(Exception):
            self.process.kill()
        self.tasks.close()
        self.answers.close()


class ChildPool:
    """Runs functions in child processes, at most ``processes`` at a time; awaitable and cancellable.

    A task that is cancelled, takes too long or was lowered in priority (``nice_after_s``) ends
    with its child, killed. With ``spares``, up to that many children wait for a task: started
    ahead, and kept after a task that finished quickly (for at most ``MAX_TASKS_PER_CHILD``
    tasks), so that a quick task costs its own work, not a process start (10 ms or more, and
    the CPU for it: a submission's checks take 1 ms). Tasks are pure functions, so a child's
    earlier task leaves nothing behind that matters to the next.
    """

    def __init__(
        self, processes: int, preload: Sequence[str] = (), *, nice: int = CHILD_NICENESS, spares: int = 0
    ) -> None:
        if processes < 1:
            raise ValueError("a pool needs at least one process")
        self.nice = nice  # the children's CPU priority from their first instant: below the daemon's
        self.spares = spares
        self._context = multiprocessing.get_context("forkserver")
        # this module as well: it has the children's main function (and imports asyncio, 40 ms); modules
        # asked for after the server started are imported by each child
        _preloaded.update([__name__, *preload])
        # "__main__" too, or each child runs the main script again before its task; Python < 3.13.8
        # ignores it (CPython gh-126631), so the `piezod` script's module, piezod.cli, imports little
        self._context.set_forkserver_preload(["__main__", *sorted(_preloaded)])
        self._limit = asyncio.Semaphore(processes)
        self.processes = processes
        self._waiting: deque[_Child] = deque()  # started spares, oldest first
        self._topping_up: asyncio.Task[None] | None = None
        self._reaping: set[asyncio.Task[None]] = set()
        self._starting: set[asyncio.Future[_Child]] = set()  # children being started, whoever still waits
        self._closed = False

    async def warm_up(self) -> None:
        """Start the forkserver now (it imports the preloaded modules, about a second), not at the first task;
        and the spares."""
        if self._closed:  # a daemon stopped while it was starting
            return
        await self.run(_nothing)
        self._top_up()
        await self.spares_started()

    async def spares_started(self) -> None:
        """Wait until the spares being started now have started (and wait in ``spare_pids``)."""
        while self._topping_up is not None:
            await asyncio.shield(self._topping_up)

    @property
    def spare_pids(self) -> list[int]:
        """The process ids of the spares waiting now."""
        return [child.process.pid for child in self._waiting if child.process.pid is not None]

    async def close(self, timeout_s: float = 1.0) -> None:
        """End the spares, and wait (about ``timeout_s`` at most) until every child that ended is gone.

        A running task's child ends with its task."""
        self._closed = True
        # a child being started is discarded once it has started: by then this loop may be gone (a test's)
        if self._starting:
            await asyncio.wait(set(self._starting), timeout=timeout_s)
        if self._topping_up is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(asyncio.shield(self._topping_up), timeout_s)
        while self._waiting:
            child = self._waiting.popleft()
            child.discard()
            self._reap(child)
        if self._reaping:
            await asyncio.wait(set(self._reaping), timeout=timeout_s)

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
            child = await self._child()
            receiving: asyncio.Future[Any] | None = None
            renice: asyncio.TimerHandle | None = None
            sent = reusable = False
            try:
                task = (function, args, kwargs, on_progress is not None)
                # a large task (a job of many waypoints) fills the pipe: sent from a thread, not the loop
                try:
                    await in_daemon_thread(lambda: child.tasks.send(task))
                except OSError:
                    await self._died(child, function)
                sent = True
                if nice_after_s is not None and child.process.pid is not None:
                    renice = asyncio.get_running_loop().call_later(nice_after_s, child.lower_priority)
                try:
                    async with asyncio.timeout(time_limit_s):
                        while True:
                            receiving = asyncio.ensure_future(in_daemon_thread(child.answers.recv))
                            try:
                                kind, value = await receiving
                            except EOFError:
                                await self._died(child, function)
                            if kind == "progress":
                                if on_progress is not None:
                                    on_progress(value)
                            else:
                                reusable = not child.lowered  # it answered: it may take another task
                                if kind == "result":
                                    result: T = value
                                    return result
                                raise value
                except TimeoutError:
                    raise WorkTimeoutError(
                        f"{function.__name__} took longer than {time_limit_s:g} s", limit_s=time_limit_s or 0.0
                    ) from None
            finally:
                if renice is not None:
                    renice.cancel()
                child.served += 1
                if reusable and self._keeps(child):
                    self._waiting.append(child)
                else:
                    if child.process.is_alive():
                        child.process.kill()
                    if receiving is not None and not receiving.done():
                        # the child is gone, so its end of the pipe: the reading thread sees EOF at once
                        with contextlib.suppress(BaseException):
                            async with asyncio.timeout(1.0):
                                await asyncio.shield(receiving)
                    if sent:  # else the sending thread may still be in it: the pipe closes once that thread lets go
                        child.tasks.close()
                    child.answers.close()
                    self._reap(child)
                    self._top_up()  # a spare in its place

    async def _child(self) -> _Child:
        """A spare if one is waiting, else a child started now."""
        while self._waiting:
            child = self._waiting.popleft()
            if child.process.is_alive():
                return child
            child.discard()  # died while it waited (the OOM killer, a person)
        return await self._start_child()

    async def _start_child(self) -> _Child:
        """A new child. The forkserver may be starting (a second of imports): in a thread that cannot hold
        the exit. A child whose caller stopped waiting (cancelled) is discarded once it has started."""
        starting = asyncio.ensure_future(in_daemon_thread(self._start))
        self._starting.add(starting)
        starting.add_done_callback(self._starting.discard)
        try:
            return await asyncio.shield(starting)
        except asyncio.CancelledError:
            starting.add_done_callback(self._discard_started)
            raise

    def _discard_started(self, starting: asyncio.Future[_Child]) -> None:
        if not starting.cancelled() and starting.exception() is None:
            child = starting.result()
            child.discard()
            self._reap(child)

    def _start(self) -> _Child:
        tasks_out, tasks_in = self._context.Pipe(duplex=False)
        answers_out, answers_in = self._context.Pipe(duplex=False)
        process = self._context.Process(target=_child_main, args=(tasks_out, answers_in, self.nice), daemon=True)
        try:
            process.start()
        except BaseException:
            tasks_in.close()
            answers_out.close()
            raise
        finally:
            tasks_out.close()  # the child's ends: it has its own copies now
            answers_in.close()
        return _Child(process, tasks_in, answers_out)

    def _keeps(self, child: _Child) -> bool:
        """Whether a child that answered waits for another task (else it ends)."""
        return not self._closed and len(self._waiting) < self.spares and child.served < MAX_TASKS_PER_CHILD

    def _top_up(self) -> None:
        """Start spares in the background until ``spares`` are waiting."""
        if self._closed or len(self._waiting) >= self.spares or self._topping_up is not None:
            return

        async def top_up() -> None:
            try:
                while not self._closed and len(self._waiting) < self.spares:
                    child = await self._start_child()
                    if self._closed or len(self._waiting) >= self.spares:  # closed, or a child came back meanwhile
                        child.discard()
                        self._reap(child)
                    else:
                        self._waiting.append(child)
            finally:
                self._topping_up = None

        self._topping_up = asyncio.ensure_future(top_up())

    async def _died(self, child: _Child, function: Callable[..., Any]) -> NoReturn:
        await asyncio.to_thread(child.process.join, 5.0)
        raise OffloadError(f"the worker process of {function.__name__} died (exit code {child.process.exitcode})")

    def _reap(self, child: _Child) -> None:
        """Wait for the child's exit in the background: the caller has its answer already."""
        reaping = asyncio.ensure_future(asyncio.to_thread(child.process.join, 5.0))
        self._reaping.add(reaping)
        reaping.add_done_callback(self._reaping.discard)


def _child_main(tasks: Connection, answers: Connection, nice: int) -> None:
    """Tasks one after another, until the pool ends this child or closes its end of ``tasks``."""
    # Ctrl-C in a terminal reaches the whole process group: the parent decides, and kills this child.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        os.nice(nice)

    def report(fraction: float) -> None:
        answers.send(("progress", fraction))

    while True:
        try:
            function, args, kwargs, progress = tasks.recv()
        except (EOFError, OSError):
            return  # a child the pool no longer needs (closed, or the daemon is gone)
        try:
            if progress:
                kwargs = {**kwargs, "on_progress": report}
            result = function(*args, **kwargs)
        except Exception as err:
            _send(answers, ("error", err))
        else:
            _send(answers, ("result", result))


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
