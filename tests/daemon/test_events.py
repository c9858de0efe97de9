"""The event bus: fan-out without blocking, a slow subscriber loses its oldest, a reconnecting one catches up."""

from __future__ import annotations

from pathlib import Path

from piezod.daemon.events import EventBus
from piezod.jobs.store import JobStore


async def test_every_subscriber_gets_every_event_in_order() -> None:
    bus = EventBus()
    with bus.subscribe() as a, bus.subscribe() as b:
        for i in range(5):
            bus.publish("job", job=i)
        for queue in (a, b):
            assert [queue.get_nowait()["job"] for _ in range(5)] == list(range(5))
    assert bus.subscribers == 0


async def test_a_slow_subscriber_loses_its_oldest_events_and_is_told() -> None:
    bus = EventBus(max_queue=3)
    with bus.subscribe() as queue:
        for i in range(5):
            bus.publish("progress", n=i)
        got = [queue.get_nowait() for _ in range(3)]
    assert [e["n"] for e in got] == [2, 3, 4]
    assert got[-1].get("dropped_before") is True


async def test_a_reconnecting_subscriber_gets_what_it_missed() -> None:
    bus = EventBus()
    for i in range(10):
        bus.publish("job", job=i)
    with bus.subscribe(after_id=7) as queue:
        bus.publish("job", job=10)
        ids = [queue.get_nowait()["id"] for _ in range(4)]
    assert ids == [8, 9, 10, 11] and queue.empty()
    assert bus.last_id == 11


async def test_one_full_subscriber_does_not_mark_the_others_as_having_lost_events() -> None:
    bus = EventBus(max_queue=2)
    with bus.subscribe() as slow, bus.subscribe() as keeping_up:
        for i in range(3):
            bus.publish("progress", n=i)
            if i < 2:
                keeping_up.get_nowait()
        got = keeping_up.get_nowait()
        assert got["n"] == 2 and "dropped_before" not in got
        assert [e.get("dropped_before", False) for e in (slow.get_nowait(), slow.get_nowait())] == [False, True]


async def test_event_ids_come_from_reserved_blocks_and_go_on_rising_after_a_restart(tmp_path: Path) -> None:
    with JobStore(tmp_path / "jobs.sqlite3") as store:
        first = EventBus()
        first.number_from(lambda count: store.reserve("event ids", count))
        first.publish("job", job=1)
        first.publish("job", job=2)
        old_last = first.last_id
        again = EventBus()  # the daemon restarted
        again.number_from(lambda count: store.reserve("event ids", count))
        assert again.last_id > old_last and not again.can_replay(old_last)  # a client of the old run: a snapshot
        again.publish("job", job=3)
        assert again.last_id > old_last + 1


async def test_only_ids_the_backlog_still_covers_can_be_replayed() -> None:
    bus = EventBus(backlog=3)
    assert bus.can_replay(bus.last_id)  # nothing happened since: nothing missed
    for i in range(5):
        bus.publish("job", job=i)
    assert bus.can_replay(bus.last_id) and bus.can_replay(bus.last_id - 3)
    assert not bus.can_replay(bus.last_id - 4)  # older than the backlog
    assert not bus.can_replay(bus.last_id + 1)  # an id never given out


async def test_a_block_that_runs_out_is_followed_by_the_next_one() -> None:
    blocks = iter([1, 5_000_001])
    bus = EventBus()
    bus.number_from(lambda count: next(blocks))
    bus._next_id = bus._reserved_to = 1_000_000  # type: ignore[assignment]  # the block's last id next
    bus.publish("job", job=1)
    bus.publish("job", job=2)
    assert [e["id"] for e in bus._backlog] == [1_000_000, 5_000_001]
