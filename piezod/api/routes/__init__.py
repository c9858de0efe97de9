"""The API's endpoints, one router per area: ``jobs``, ``robots``, ``events``, ``health``.

Each module's ``router(context)`` returns its routes; they talk to the daemon through the job
manager's methods (``view``, ``views``, ``robot_view``, ``submit``, …), never its internals.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fastapi import Request

from piezod.daemon.daemon import Daemon
from piezod.daemon.metrics import Metrics
from piezod.daemon.pacing import Pacer
from piezod.daemon.workers import ChildPool
from piezod.jobs.manager import JobManager


@dataclass(frozen=True)
class Context:
    """What the routers share: the daemon, its manager, the API key's dependency, metrics and the plot workers."""

    daemon: Daemon
    manager: JobManager
    changes: Sequence[Any]  # the dependencies of every endpoint that changes anything (the API key)
    metrics: Metrics
    plotters: ChildPool
    pacer: Pacer  # one step of heavy work on the loop at a time (the manager's)
    api_key_required: bool = False
    estop_needs_key: bool = False  # the key is required, and ESTOP is not open to everyone


def client_of(http: Request) -> str:
    """Who asks, for the per-client bound on checks: the peer's address."""
    return http.client.host if http.client is not None else "unknown"
