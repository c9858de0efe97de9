"""The event bus: fan-out without blocking, a slow subscriber loses its oldest, a reconnecting one catches up."""

from __future__ import annotations

from piezod.daemon.events import EventBus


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
