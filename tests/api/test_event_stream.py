"""GET /v1/events as clients meet it: odd Last-Event-IDs, clients that hang up, a daemon that restarts.

`piezod serve` with its built-in emulated robot, in a process of its own, read with plain httpx.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.processes import Server

pytestmark = pytest.mark.timeout(120)


Event = tuple[str | None, dict[str, Any]]


def first_events(url: str, count: int, headers: dict[str, Any] | None = None) -> list[Event]:
    """The first ``count`` events of a new stream, as (id, data); then the client hangs up."""
    events: list[Event] = []
    event_id: str | None = None
    data: dict[str, Any] | None = None
    with httpx.stream("GET", url + "/v1/events", headers=headers, timeout=10) as response:
        assert response.status_code == 200, response.read()
        for line in response.iter_lines():
            if line.startswith("id:"):
                event_id = line[3:].strip()
            elif line.startswith("data:"):
                data = json.loads(line[5:])
            elif not line and data is not None:  # an event is dispatched at its blank line
                events.append((event_id, data))
                event_id, data = None, None
                if len(events) == count:
                    break
    return events


def test_odd_ids_get_a_snapshot_every_event_has_an_id_and_hanging_up_leaves_no_error(tmp_path: Path) -> None:
    server = Server(None, tmp_path / "state")
    try:
        for header in (b"\xb2", b"9" * 5000, b"-3", b"12abc", b""):
            events = first_events(server.url, 1, {"Last-Event-ID": header})
            event_id, data = events[0]
            assert data["type"] == "robot" and data["robot"] == "emulated"  # the snapshot
            assert event_id is not None and event_id == str(data["id"])
        for _ in range(5):  # clients that read a little and hang up
            first_events(server.url, 1)
        assert server.http.get("/healthz").status_code == 200
    finally:
        assert server.stop() == 0
    log = server.text
    for trouble in ("Task was destroyed", "Traceback", "Exception in ASGI", "was never retrieved"):
        assert trouble not in log, log


def test_event_ids_keep_rising_across_a_restart_and_an_old_id_gets_a_snapshot(tmp_path: Path) -> None:
    state = tmp_path / "state"
    server = Server(None, state)
    try:
        server.http.post("/v1/robots/emulated/queue/hold")  # an event: the robot's queue changed
        ids = [int(i) for i, _ in first_events(server.url, 1) if i is not None]
    finally:
        assert server.stop(signal.SIGTERM) == 0
    old_last = max(ids)
    again = Server(None, state)
    try:
        events = first_events(again.url, 1, {"Last-Event-ID": str(old_last)})
        event_id, data = events[0]
        assert data["type"] == "robot"  # not silence: a snapshot, since this run cannot replay the last one
        assert event_id is not None and int(event_id) > old_last
        assert data["queue"] == "held"  # the held queue outlived the restart
    finally:
        assert again.stop() == 0
