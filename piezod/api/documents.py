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
from piezod.geometry import DrawnLegs
from piezod.planning.plan import Plan

#: rows of a big array built in one step: about 3 ms of json.dumps for legs (2 000 took 11 ms)
CHUNK = 500
#: a picture's points encoded in one step (about 1 ms)
CHUNK_POINTS = 2000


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


async def geometry_document(
    pacer: Pacer, head: dict[str, Any], curve_members: bytes, legs: DrawnLegs | None
) -> AsyncIterator[bytes]:
    """GeometryOut as JSON: ``head``, the curve's members as a worker encoded them, and the legs, written
    ``CHUNK_POINTS`` points at a time (20 000 of them, through the response model, held the loop 118 ms)."""
    opening = json.dumps(head, ensure_ascii=False, allow_nan=False)[:-1]
    yield (opening + ",").encode() + curve_members + b',"legs":['
    for k, run in enumerate(legs.runs if legs is not None else []):
        yield f'{"," if k else ""}{{"first_leg":{run.first_leg},"points_um":['.encode()
        for part in (run.points_um, run.sectors):
            for start in range(0, len(part), CHUNK_POINTS):

                def make(rows: NDArray[Any] = part[start : start + CHUNK_POINTS], first: bool = start == 0) -> bytes:
                    return (("" if first else ",") + json.dumps(rows.tolist(), allow_nan=False)[1:-1]).encode()

                yield await pacer.step(make)
            yield b'],"sectors":[' if part is run.points_um else b"]}"
    yield b"]}"


def leg_rows(plan: Plan) -> Callable[[int, int], list[dict[str, Any]]]:
    """The plan's legs as the API's LegOut objects, from its arrays, a slice at a time."""
    lengths = plan.lengths

    def rows(start: int, stop: int) -> list[dict[str, Any]]:
        sectors = plan.sectors[start:stop].tolist()
        starts = plan.starts[start:stop].tolist()
        ends = plan.ends[start:stop].tolist()
        out = [
            {"i": start + k + 1, "sector": sector, "start": a, "end": b, "length": length}
            for k, (sector, a, b, length) in enumerate(
                zip(sectors, starts, ends, lengths[start:stop].tolist(), strict=True)
            )
        ]
        if plan.amplitudes_v is not None:  # pair and steered drives: each leg's two amplitudes
            for row, (first, second) in zip(out, plan.amplitudes_v[start:stop].tolist(), strict=True):
                row["amplitude_v"], row["next_amplitude_v"] = first, second
        return out

    return rows


def sample_rows(samples: NDArray[np.float64]) -> Callable[[int, int], list[list[float | None]]]:
    """Rows of t, x, y, segment; JSON has no NaN: an unknown time (an estimate's) is null, a segment an integer."""

    def rows(start: int, stop: int) -> list[list[float | None]]:
        return [
            [None if t != t else t, x, y, int(segment)]  # t != t: NaN
            for t, x, y, segment in samples[start:stop].tolist()
        ]

    return rows


async def csv_samples(pacer: Pacer, samples: NDArray[np.float64]) -> AsyncIterator[bytes]:
    """t,x_um,y_um,segment per line; an unknown time (an estimate's) is empty."""
    yield b"t,x_um,y_um,segment\n"
    for start in range(0, len(samples), CHUNK * 5):

        def make(part: NDArray[np.float64] = samples[start : start + CHUNK * 5]) -> bytes:
            return "".join(
                f"{'' if t != t else repr(t)},{x!r},{y!r},{int(segment)}\n" for t, x, y, segment in part.tolist()
            ).encode()

        yield await pacer.step(make)
