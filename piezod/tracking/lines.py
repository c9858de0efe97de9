"""The trackers' wire format: one measurement per line, newline-delimited JSON. Sans-I/O.

    {"t": 1765800000.123456, "x_um": 12.345, "y_um": -3.21}

``t`` is the exposure time (Unix seconds), ``x_um``/``y_um`` the position in the tracker's own
frame; an optional ``"id"`` names one robot of several on one stream, and other keys are
ignored (a camera program may send what it likes beside them). A line that is not one of these
is counted by what was wrong with it and skipped: a tracker's bad line is never fatal.
Bytes in, samples out; standard library only.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass

#: a longer line is not a measurement (and a stream that never sends a newline cannot fill memory)
MAX_LINE_BYTES = 1024


@dataclass(frozen=True)
class TrackerSample:
    """One measurement: when it was exposed (Unix s) and where the robot was, in some frame (µm)."""

    t: float
    x_um: float
    y_um: float


class BadLineError(Exception):
    """A line that is not a measurement; ``kind`` says why (a label of piezod_tracker_bad_lines)."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(detail)
        self.kind = kind


def parse_line(line: bytes, robot_id: str | None = None) -> TrackerSample | None:
    """The measurement on ``line``; None for a measurement of another robot (``id`` not ``robot_id``).

    Raises:
        BadLineError: not JSON, not an object, a key missing, a value not a finite number, or too long.
    """
    if len(line) > MAX_LINE_BYTES:
        raise BadLineError("too_long", f"a line of {len(line)} bytes (at most {MAX_LINE_BYTES})")
    try:
        document = json.loads(line)
    except (UnicodeDecodeError, ValueError) as err:
        raise BadLineError("not_json", f"not JSON: {err}") from None
    if not isinstance(document, dict):
        raise BadLineError("not_json", "not a JSON object")
    if robot_id is not None and "id" in document and str(document["id"]) != robot_id:
        return None
    values = []
    for key in ("t", "x_um", "y_um"):
        if key not in document:
            raise BadLineError("missing", f"no {key!r}")
        value = document[key]
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise BadLineError("not_finite", f"{key!r} is {value!r}, not a finite number")
        values.append(float(value))
    return TrackerSample(*values)


def format_line(sample: TrackerSample, robot_id: str | None = None) -> bytes:
    """``sample`` as a line of the format, newline included (what the emulator's tracker sends)."""
    document: dict[str, object] = {
        "t": round(sample.t, 6), "x_um": round(sample.x_um, 5), "y_um": round(sample.y_um, 5)
    }  # fmt: skip
    if robot_id is not None:
        document["id"] = robot_id
    return json.dumps(document, separators=(",", ":")).encode() + b"\n"


class LineDecoder:
    """Bytes of a stream in any pieces → the samples on its complete lines; bad lines counted in ``bad``."""

    def __init__(self, robot_id: str | None = None) -> None:
        self.robot_id = robot_id
        self.bad: Counter[str] = Counter()
        self.last_problem = ""  # what was wrong with the last bad line
        self._buffer = bytearray()
        self._discarding = False  # inside a line that is already too long: skipped to its newline

    def reset(self) -> None:
        """A new connection: what was left of the last one's line is not the start of this one's."""
        self._buffer.clear()
        self._discarding = False

    def feed(self, data: bytes) -> list[TrackerSample]:
        samples: list[TrackerSample] = []
        self._buffer += data
        while True:
            end = self._buffer.find(b"\n")
            if end < 0:
                if len(self._buffer) > MAX_LINE_BYTES:
                    if not self._discarding:
                        self._count(BadLineError("too_long", f"a line longer than {MAX_LINE_BYTES} bytes"))
                    self._discarding = True
                    self._buffer.clear()
                return samples
            line = bytes(self._buffer[:end]).strip()
            del self._buffer[: end + 1]
            if self._discarding:
                self._discarding = False
                continue
            if line:
                self._take(line, samples)

    def feed_datagram(self, datagram: bytes) -> list[TrackerSample]:
        """A UDP datagram: one or more whole lines, the last newline optional."""
        samples: list[TrackerSample] = []
        for line in datagram.split(b"\n"):
            if line.strip():
                self._take(line.strip(), samples)
        return samples

    def _take(self, line: bytes, samples: list[TrackerSample]) -> None:
        try:
            sample = parse_line(line, self.robot_id)
        except BadLineError as err:
            self._count(err)
            return
        if sample is not None:
            samples.append(sample)

    def _count(self, err: BadLineError) -> None:
        self.bad[err.kind] += 1
        self.last_problem = str(err)
