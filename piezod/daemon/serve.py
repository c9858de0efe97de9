"""``piezod serve``: the daemon with its REST API, as systemd runs it.

Order matters. The daemon starts first (store, robots; links open in the background, so an
adapter that is missing does not hold the start); uvicorn then binds the port; only once it
is bound does systemd hear READY=1 (uvicorn runs lifespan startup before it binds, so
readiness is signalled after ``server.started``). WATCHDOG=1 comes from a task on the event
loop, so a hung loop stops it and systemd restarts the service. SIGTERM and SIGINT are
honoured from the first moment, in every state, within about 2 s: uvicorn stops accepting
requests, systemd hears STOPPING=1, running jobs are stopped on their boards (STOP, never a
robot left moving) and recorded, and the process exits.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import ipaddress
import logging
import signal
import socket
import sys
from collections.abc import Coroutine, Iterator
from pathlib import Path
from typing import Any

import uvicorn

from piezod.api.app import create_app
from piezod.daemon.config import PiezodConfig
from piezod.daemon.daemon import Daemon
from piezod.daemon.stalls import StallReporter
from piezod.daemon.systemd import SystemdNotifier, watchdog_interval_s
from piezod.errors import ConfigError
from piezod.threads import start_executor_threads, start_spare_threads

log = logging.getLogger(__name__)

#: from SIGTERM, how long the robots' STOP, the links and the store may take to close
SHUTDOWN_S = 1.2
#: how long open HTTP requests may take to finish once a stop is asked
GRACEFUL_HTTP_S = 0.3
#: threads of asyncio.to_thread (store reads, the store's syncs), all started before serving
EXECUTOR_THREADS = 8


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


async def serve(
    config: PiezodConfig,
    *,
    host: str | None = None,
    port: int | None = None,
    state_dir: Path | None = None,
    api_key: str | None = None,
    debug: bool = False,
) -> None:
    """Run until SIGTERM/SIGINT, which are honoured in every state within ``SHUTDOWN_S`` (plus uvicorn's grace).

    Raises:
        ConfigError: listening beyond loopback without an API key, and other unusable settings.
        StoreError: the job database cannot be opened.
    """
    host = host or config.daemon.listen_host
    port = config.daemon.listen_port if port is None else port
    api_key = api_key or config.api_key()
    if api_key is None and not is_loopback(host):
        raise ConfigError(
            f"listening on {host} needs an API key: set api_key_file in [daemon] (or PIEZOD_API_KEY_FILE), "
            "or listen on 127.0.0.1"
        )
    notifier = SystemdNotifier.from_environment()
    loop = asyncio.get_running_loop()
    stop_requested = asyncio.Event()
    server: _Server | None = None
    daemon = Daemon(config, state_dir=state_dir)

    def stop() -> None:  # from the first moment: a stop while the daemon starts is a stop too
        stop_requested.set()
        daemon.manager.stopping.set()  # checks and dry runs in flight answer 503 now
        daemon.manager.bus.close()  # event streams end, so uvicorn need not wait for them
        _CutOff.stopping = True
        if server is not None:
            server.request_exit()

    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stop)
    logging.getLogger("uvicorn.error").addFilter(_CutOff())
    try:
        start_executor_threads(loop, EXECUTOR_THREADS)
        start_spare_threads(config.daemon.max_concurrent_checks + (config.daemon.planner_processes or 2) + 8)
        if not await _unless_stopped(daemon.start(), stop_requested):
            log.info("piezod: stopped while starting")
            return
        app = create_app(
            daemon, api_key=api_key, max_body_bytes=config.daemon.max_body_bytes,
            estop_needs_key=config.daemon.estop_needs_key,
        )  # fmt: skip
        await _warm_up(app)
        server = _Server(
            uvicorn.Config(
                app,
                host=host,
                port=port,
                log_config=None,
                lifespan="off",
                access_log=False,
                # open requests get this long once a stop is asked (typed int, used as asyncio.timeout's delay)
                timeout_graceful_shutdown=GRACEFUL_HTTP_S,  # type: ignore[arg-type]
            )
        )
        serving = asyncio.ensure_future(server.serve())
        while not server.started and not serving.done() and not stop_requested.is_set():
            await asyncio.sleep(0.01)
        if stop_requested.is_set():
            server.request_exit()
        if serving.done() and not server.started:  # it could not bind: say why, in one line
            serving.result()
            raise ConfigError(f"cannot listen on {host}:{port} (see the message above)")
        bound = _bound_port(server) or port
        # Everything imported and built by now lives as long as the process: out of the collector's
        # sight, a full collection no longer walks ~150 000 objects (50 ms of a stalled loop) each time.
        gc.freeze()
        # The loop's thread waits for the GIL after each SQLite call or socket read while worker threads
        # (checks of submitted jobs, the store's fsyncs) compute: hand it over after 1 ms, not 5.
        sys.setswitchinterval(0.001)
        robots = ", ".join(f"{n} on {r.port.link.name}" for n, r in daemon.robots.items())
        log.info("piezod %s: API on http://%s:%d (docs at /docs); robots: %s", "serving", host, bound, robots)
        if notifier is not None:
            notifier.ready(f"serving on {host}:{bound}; robots: {robots}")
        pinger = asyncio.ensure_future(_watchdog(notifier))
        threshold_s = config.daemon.stall_warning_ms / 1e3
        stalls = StallReporter(threshold_s, with_stack=debug) if threshold_s else None
        if stalls is not None:
            stalls.start()
        try:
            await serving
        finally:
            if stalls is not None:
                stalls.stop()
            pinger.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await pinger
    finally:
        if notifier is not None:
            notifier.stopping("stopping the robots")
        log.info("piezod: stopping the robots and closing")
        await daemon.close(SHUTDOWN_S)
        if notifier is not None:
            notifier.close()


async def _unless_stopped(starting: Coroutine[Any, Any, None], stop_requested: asyncio.Event) -> bool:
    """Run ``starting`` unless a stop comes first (then it is cancelled): True if it finished."""
    task = asyncio.ensure_future(starting)
    stopping = asyncio.ensure_future(stop_requested.wait())
    await asyncio.wait({task, stopping}, return_when=asyncio.FIRST_COMPLETED)
    stopping.cancel()
    if task.done():
        task.result()  # raise what the start raised
        return True
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError, Exception):
        await task
    return False


async def _warm_up(app: Any) -> None:
    """Answer a few requests in-process before serving: what the first ones import lazily (anyio's backend,
    the OpenAPI schema, built once) then happens now and not at a moment of load, when a 290 ms stall of the
    loop was seen to starve a running job's heartbeats."""
    import httpx

    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://piezod") as client:
        for path in ("/healthz", "/v1/robots", "/v1/jobs?limit=1", "/metrics", "/openapi.json", "/docs"):
            await client.get(path)


class _CutOff(logging.Filter):
    """Once a stop is asked, a request that uvicorn cancels (its graceful wait is over) is not an error:
    uvicorn's one line says how many it cut off; their tracebacks would only bury it."""

    stopping = False

    def filter(self, record: logging.LogRecord) -> bool:
        cancelled = isinstance(record.exc_info, tuple) and isinstance(record.exc_info[1], asyncio.CancelledError)
        return not (self.stopping and cancelled)


class _Server(uvicorn.Server):
    """uvicorn's server, without its own signal handling.

    uvicorn re-raises a captured SIGTERM once it has stopped serving, which would kill the
    process before the robots are stopped; piezod handles the signals itself instead.
    """

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield

    def request_exit(self) -> None:
        if self.should_exit:
            self.force_exit = True  # a second Ctrl-C: do not wait for open connections
        self.should_exit = True


async def _watchdog(notifier: SystemdNotifier | None) -> None:
    interval_s = watchdog_interval_s()
    if notifier is None or interval_s is None:
        return
    while True:  # from the event loop itself: a loop that hangs stops the pings
        notifier.watchdog()
        await asyncio.sleep(interval_s)


def _bound_port(server: uvicorn.Server) -> int | None:
    for s in getattr(server, "servers", []):
        for sock in getattr(s, "sockets", []):
            if sock.family in (socket.AF_INET, socket.AF_INET6):
                return int(sock.getsockname()[1])
    return None
