"""A tracker's frame to the robot's job frame, zeroing, staleness, and what a tracker refuses."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from piezod.tracking.frame import TrackerFrame
from piezod.tracking.lines import TrackerSample
from piezod.tracking.tracker import Measurement, Tracker, TrackerSettings


def test_rotation_scale_offset_in_that_order() -> None:
    frame = TrackerFrame(rotation_deg=90.0, scale=2.0, offset_um=(10.0, 0.0))
    x, y = frame.to_job(1.0, 0.0)  # rotated to (0, 1), scaled to (0, 2), shifted
    assert (x, y) == pytest.approx((10.0, 2.0))


@given(
    st.floats(-360, 360),
    st.floats(0.01, 100),
    st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
    st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
    st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
)
def test_to_tracker_undoes_to_job(
    rotation: float, scale: float, offset: tuple[float, float], origin: tuple[float, float], p: tuple[float, float]
) -> None:
    frame = TrackerFrame(rotation, scale, offset, origin)
    back = frame.to_tracker(*frame.to_job(*p))
    assert back == pytest.approx(p, abs=1e-6 * (1 + max(abs(v) for v in (*p, *offset, *origin)) / scale))


def test_a_frame_refuses_a_scale_that_is_not_positive() -> None:
    with pytest.raises(ValueError):
        TrackerFrame(scale=0.0)
    with pytest.raises(ValueError):
        TrackerFrame(offset_um=(math.nan, 0.0))


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_measurements_in_the_job_frame_stale_after_the_timeout() -> None:
    clock = Clock()
    tracker = Tracker(TrackerSettings("tcp:h:1", TrackerFrame(offset_um=(1.0, 1.0)), timeout_s=0.5), clock)
    assert tracker.current() is None and tracker.stale and tracker.age_s() is None
    heard: list[Measurement] = []
    stop = tracker.listen(heard.append)
    tracker.receive(TrackerSample(999.9, 2.0, 3.0))
    assert tracker.current() == Measurement(999.9, 3.0, 4.0)
    assert tracker.age_s() == pytest.approx(0.1)
    clock.now = 1000.5
    assert tracker.stale and tracker.current() is None
    assert tracker.latest == Measurement(999.9, 3.0, 4.0)  # still known, shown as stale
    stop()
    tracker.receive(TrackerSample(1000.4, 0.0, 0.0))
    assert heard == [Measurement(999.9, 3.0, 4.0)]


def test_a_measurement_older_than_the_latest_is_counted_and_dropped() -> None:
    tracker = Tracker(TrackerSettings("udp:h:1"), Clock())
    tracker.receive(TrackerSample(999.0, 1.0, 1.0))
    tracker.receive(TrackerSample(998.0, 5.0, 5.0))
    tracker.feed(b"garbage\n")
    assert tracker.latest is not None and tracker.latest.x_um == 1.0
    assert tracker.bad_lines == {"out_of_order": 1, "not_json": 1}


def test_zeroing_makes_here_the_origin_and_moves_the_latest_with_it() -> None:
    tracker = Tracker(TrackerSettings("board", TrackerFrame(rotation_deg=30.0)), Clock())
    with pytest.raises(LookupError):
        tracker.zero_here()
    tracker.receive(TrackerSample(999.9, 5.0, -2.0))
    frame = tracker.zero_here()
    assert tracker.latest is not None
    assert (tracker.latest.x_um, tracker.latest.y_um) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert frame.to_job(5.0, -2.0) == pytest.approx((0.0, 0.0), abs=1e-12)
    tracker.receive(TrackerSample(999.95, 5.0 + math.cos(math.radians(-30.0)), -2.0 + math.sin(math.radians(-30.0))))
    assert (tracker.latest.x_um, tracker.latest.y_um) == pytest.approx((1.0, 0.0), abs=1e-12)
