"""The tracker line format: what a camera program sends, and every way a line can be wrong."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from piezod.tracking.lines import MAX_LINE_BYTES, LineDecoder, TrackerSample, format_line, parse_line


def test_a_line_as_the_readme_shows_it() -> None:
    sample = parse_line(b'{"t": 1765800000.123456, "x_um": 12.345, "y_um": -3.21}')
    assert sample == TrackerSample(1765800000.123456, 12.345, -3.21)


def test_unknown_keys_are_ignored_and_ids_select_a_robot() -> None:
    line = b'{"t": 1, "x_um": 2, "y_um": 3, "id": "stage-a", "quality": 0.9}'
    assert parse_line(line) == TrackerSample(1.0, 2.0, 3.0)
    assert parse_line(line, "stage-a") == TrackerSample(1.0, 2.0, 3.0)
    assert parse_line(line, "stage-b") is None
    assert parse_line(b'{"t": 1, "x_um": 2, "y_um": 3}', "stage-b") == TrackerSample(1.0, 2.0, 3.0)


@pytest.mark.parametrize(
    ("line", "kind"),
    [
        (b"not json", "not_json"),
        (b"\xff\xfe", "not_json"),
        (b"[1, 2, 3]", "not_json"),
        (b'{"t": 1, "x_um": 2}', "missing"),
        (b'{"t": NaN, "x_um": 2, "y_um": 3}', "not_finite"),
        (b'{"t": 1, "x_um": Infinity, "y_um": 3}', "not_finite"),
        (b'{"t": 1, "x_um": "2", "y_um": 3}', "not_finite"),
        (b'{"t": true, "x_um": 2, "y_um": 3}', "not_finite"),
    ],
)
def test_bad_lines_are_counted_by_kind_and_skipped(line: bytes, kind: str) -> None:
    decoder = LineDecoder()
    good = b'{"t": 1, "x_um": 2, "y_um": 3}\n'
    assert decoder.feed(line + b"\n" + good) == [TrackerSample(1.0, 2.0, 3.0)]
    assert decoder.bad == {kind: 1}
    assert decoder.last_problem


def test_a_line_over_1_kib_is_skipped_to_its_newline_even_in_pieces() -> None:
    decoder = LineDecoder()
    for _ in range(5):  # 5 KiB without a newline: never buffered beyond the limit
        assert decoder.feed(b"x" * 1024) == []
        assert len(decoder._buffer) <= MAX_LINE_BYTES
    assert decoder.feed(b'y"}\n{"t": 1, "x_um": 2, "y_um": 3}\n') == [TrackerSample(1.0, 2.0, 3.0)]
    assert decoder.bad == {"too_long": 1}


def test_lines_split_anywhere_come_out_whole() -> None:
    lines = b"".join(format_line(TrackerSample(i, i / 3, -i)) for i in range(50))
    for cut in (1, 7, 64):
        decoder = LineDecoder()
        samples = []
        for start in range(0, len(lines), cut):
            samples += decoder.feed(lines[start : start + cut])
        assert [s.t for s in samples] == list(range(50))
        assert not decoder.bad


def test_datagrams_hold_whole_lines_the_last_newline_optional() -> None:
    decoder = LineDecoder()
    datagram = b'{"t": 1, "x_um": 2, "y_um": 3}\n{"t": 2, "x_um": 2, "y_um": 3}'
    assert [s.t for s in decoder.feed_datagram(datagram)] == [1.0, 2.0]


@given(
    st.floats(0, 2e9, allow_nan=False),
    st.floats(-1e6, 1e6, allow_nan=False),
    st.floats(-1e6, 1e6, allow_nan=False),
)
def test_format_and_parse_agree(t: float, x: float, y: float) -> None:
    line = format_line(TrackerSample(t, x, y), "r1")
    assert line.endswith(b"\n") and len(line) < MAX_LINE_BYTES
    back = parse_line(line.strip(), "r1")
    assert back is not None
    assert math.isclose(back.t, t, abs_tol=1e-6) and math.isclose(back.x_um, x, abs_tol=1e-5)
    assert json.loads(line)["id"] == "r1"


@given(st.binary(max_size=3000))
def test_any_bytes_never_raise(data: bytes) -> None:
    decoder = LineDecoder()
    decoder.feed(data)
    decoder.feed_datagram(data)
