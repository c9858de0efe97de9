"""Large JSON and CSV answers, written in chunks so that building them never holds the event loop for long.

A plan of 189 000 legs is 27 MB of JSON: built in one piece it held the loop for 2.5 s, long
enough for a board's watchdog to stop a running job. Here the head of a document (small) is
built at once and its big array in chunks of ``CHUNK`` rows, each a few milliseconds of work,
one chunk at a time through the daemon's ``Pacer``, so the robots' tasks run between every two
of them however many large requests come at once.
"""

from __future__ import annotations

import json
from collections.abc import AsyncIterator, Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from piezod.daemon.pacing import Pacer
from piezod.planning.plan import Plan

#: rows of a big array built in one step: about 3 ms of json.dumps for legs (2 000 took 11 ms)
CHUNK = 500


async def json_with_array(
    pacer: Pacer,
    head: dict[str, Any],
    key: str,
    count: int,
    rows: Callable[[int, int], Sequence[Any]],
    chunk: int = CHUNK,
) -> AsyncIterator[bytes]:
    """``head`` as JSON with one more member, ``key``: the array of ``rows(start, stop)`` for 0 ≤ start < count."""
    opening = json.dumps(head, ensure_ascii=False, allow_nan=False)[:-1]
    yield (opening + ("," if head else "") + json.dumps(key) + ":[").encode()
    for start in range(0, count, chunk):
        stop = min(start + chunk, count)

        def make(start: int = start, stop: int = stop) -> bytes:
            text = json.dumps(list(rows(start, stop)), ensure_ascii=False, allow_nan=False)[1:-1]
            return (("," if start else "") + text).encode()

        yield await pacer.step(make)
    yield b"]}"


def leg_rows(plan: Plan) -> Callable[[int, int], list[dict[str, Any]]]:
    """The plan's legs as the API's LegOut objects, from its arrays, a slice at a time."""
    lengths = plan.lengths

    def rows(start: int, stop: int) -> list[dict[str, Any]]:
        sectors = plan.sectors[start:stop].tolist()
        starts = plan.starts[start:stop].tolist()
        ends = plan.ends[start:stop].tolist()
        return [
            {"i": start + k + 1, "sector": sector, "start": a, "end": b, "length": length}
            for k, (sector, a, b, length) in enumerate(
                zip(sectors, starts, ends, lengths[start:stop].tolist(), strict=True)
            )
        ]

    return rows


def point_rows(points: NDArray[np.float64]) -> Callable[[int, int], list[list[float]]]:
    def rows(start: int, stop: int) -> list[list[float]]:
        return points[start:stop].tolist()  # type: ignore[no-any-return]

    return rows


async def csv_points(pacer: Pacer, points: NDArray[np.float64], header: str) -> AsyncIterator[bytes]:
    yield (header + "\n").encode()
    for start in range(0, len(points), CHUNK * 5):

        def make(part: NDArray[np.float64] = points[start : start + CHUNK * 5]) -> bytes:
            return "".join(f"{x!r},{y!r}\n" for x, y in part.tolist()).encode()

        yield await pacer.step(make)
