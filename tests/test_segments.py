"""Legs to timed segments: the calibration's law, rounding carried per sector, long legs split, short legs reported."""

from __future__ import annotations

import math

import pytest

from firmware_protocol import MAX_SEGMENT_DURATION_US
from piezod.errors import ParameterError
from piezod.planning.curves import FunctionCurve
from piezod.planning.switching_leg import plan_switching_legs
from piezod.segments import Calibration, ShortLeg, leg_segments, plan_segments, summarise


def test_speed_scales_with_amplitude_and_falls_off_resonance() -> None:
    reference = Calibration(speed_um_s=(100.0, 200.0, 300.0))
    assert [reference.speed(j) for j in (1, 2, 3)] == pytest.approx([100.0, 200.0, 300.0])
    assert Calibration(speed_um_s=(100.0,), amplitude_v=20.0).speed(1) == pytest.approx(50.0)
    detuned = Calibration(speed_um_s=(100.0,), frequency_hz=23_000)
    assert 0 < detuned.speed(1) < 100.0
    assert Calibration(sectors=4, alpha_deg=10.0).directions_deg[2] == pytest.approx(190.0)
    assert Calibration(sectors=4, alpha_deg=10.0).law.direction_deg(3) == pytest.approx(190.0)


def test_one_segment_per_leg_with_rounding_carried_per_sector() -> None:
    calibration = Calibration(speed_um_s=(10.0,))  # 10 µm/s: a leg of L µm takes L·1e5 µs
    lengths = [1.000004, 2.0, 1.000004, 1.000004]  # 0.4 µs left over on sector 1 each time
    specs = list(leg_segments([1, 2, 1, 1], lengths, calibration))
    assert [s.leg for s in specs] == [1, 2, 3, 4]
    assert [s.sector for s in specs] == [1, 2, 1, 1]
    assert [s.duration_us for s in specs] == [100_000, 200_000, 100_001, 100_000]
    # the rounding never accumulates: each sector's total time is its exact time to within half a µs
    assert abs(sum(s.duration_us for s in specs if s.sector == 1) - 300_001.2) <= 0.5
    assert all(s.amplitude_v == 40.0 and s.frequency_hz == 25_000 for s in specs)


def test_a_long_leg_is_split_into_equal_segments_the_protocol_can_carry() -> None:
    calibration = Calibration(speed_um_s=(1.0,))
    length_um = 2.5 * MAX_SEGMENT_DURATION_US / 1e6
    specs = list(leg_segments([2], [length_um], calibration))
    assert len(specs) == 3
    assert all(s.leg == 1 and s.sector == 2 and s.duration_us <= MAX_SEGMENT_DURATION_US for s in specs)
    assert max(s.duration_us for s in specs) - min(s.duration_us for s in specs) <= 1
    assert sum(s.duration_us for s in specs) == round(length_um * 1e6)


def test_short_legs_are_reported_and_their_time_made_up_later() -> None:
    calibration = Calibration(speed_um_s=(1000.0,), min_duration_us=10)  # 1 µm = 1000 µs; 0.005 µm = 5 µs
    short: list[ShortLeg] = []
    specs = list(leg_segments([1, 2, 1], [0.005, 1.0, 1.0], calibration, short))
    assert short == [ShortLeg(1, 0.005, pytest.approx(5.0))]
    assert [(s.leg, s.sector, s.duration_us) for s in specs] == [(2, 2, 1000), (3, 1, 1005)]


def test_summary_follows_the_segments() -> None:
    calibration = Calibration(sectors=4, speed_um_s=(100.0,), dead_time_us=50)
    specs = leg_segments([1, 2, 3], [10.0, 20.0, 5.0], calibration)
    summary = summarise(specs, calibration, (1.0, 1.0))
    assert summary.count == 3
    assert summary.duration_s == pytest.approx(0.35 + 3 * 50e-6)
    assert summary.end_um == pytest.approx((1.0 + 10.0 - 5.0, 1.0 + 20.0))


def test_plan_segments_checks_the_plan_was_made_for_this_robot() -> None:
    plan = plan_switching_legs(FunctionCurve("sin(x)", 0.0, math.pi), epsilon=0.1, alpha_deg=45.0)
    specs = list(plan_segments(plan, Calibration(alpha_deg=45.0)))
    assert {s.leg for s in specs} == set(range(1, plan.switching_points + 1))
    with pytest.raises(ParameterError, match="α = 45"):
        plan_segments(plan, Calibration(alpha_deg=0.0))
    with pytest.raises(ParameterError, match="3 sectors but the robot has 4"):
        plan_segments(plan, Calibration(sectors=4, alpha_deg=45.0))


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"sectors": 1}, "sectors must be from 2 to 12"),
        ({"speed_um_s": (1.0, 2.0)}, "one per sector"),
        ({"speed_um_s": (0.0,)}, "speed > 0"),
        ({"speed_um_s": (math.nan,)}, "speed_um_s"),
        ({"amplitude_v": 0.0}, "amplitude_v must be > 0"),
        ({"amplitude_v": 40.05}, "multiple of 0.1 V"),
        ({"frequency_hz": 25_000.5}, "whole number of Hz"),
        ({"quality_factor": -1.0}, "quality_factor must be > 0"),
        ({"min_duration_us": 0}, "min_duration_us"),
        ({"dead_time_us": -1}, "dead_time_us"),
        ({"direction_deg": (0.0, 10.0, 20.0)}, "one half-plane"),
        ({"direction_deg": (0.0, 120.0)}, "2 directions given for 3 sectors"),
        ({"direction_deg": (0.0, math.nan, 240.0)}, "sector 2's direction must be finite"),
        ({"pair_gain": (1.0, 0.9)}, "pair_gain needs one value per pair of sectors"),
        ({"pair_gain": (1.0, 0.0, 1.0)}, "each above 0 and below 10"),
        ({"pair_bias_deg": (0.0, 95.0, 0.0)}, "pair_bias_deg needs one value per pair"),
        ({"pair_ratio_range": (2.0, 4.0)}, "0 < low ≤ 1 ≤ high"),
    ],
)
def test_bad_calibrations_are_named(options: dict[str, object], message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        Calibration(**options)  # type: ignore[arg-type]


CALIBRATED = (0.0, 123.6, 237.2)


def test_a_calibration_with_directions_moves_along_them() -> None:
    calibration = Calibration(direction_deg=[0.0, 123.6, -122.8], speed_um_s=(100.0,))  # a list, as TOML gives it
    assert calibration.direction_deg == (0.0, 123.6, -122.8)
    assert calibration.law.directions_deg == (0.0, 123.6, -122.8)
    assert calibration.directions_deg == pytest.approx(CALIBRATED)
    assert [calibration.law.direction_deg(j) for j in (1, 2, 3)] == pytest.approx(CALIBRATED)
    assert Calibration().direction_deg is None and Calibration().directions_deg == (0.0, 120.0, 240.0)
    # dead reckoning follows the calibrated direction: 10 µm on sector 2
    summary = summarise(leg_segments([2], [10.0], calibration), calibration, (0.0, 0.0))
    angle = math.radians(123.6)
    assert summary.end_um == pytest.approx((10 * math.cos(angle), 10 * math.sin(angle)))


def test_plan_fits_only_the_directions_it_was_made_for() -> None:
    curve = FunctionCurve("sin(x)", 0.0, math.pi)
    robot = Calibration(direction_deg=CALIBRATED)
    made_for_robot = plan_switching_legs(curve, epsilon=0.1, alpha_deg=0.0, directions_deg=robot.direction_deg)
    assert {s.leg for s in plan_segments(made_for_robot, robot)} == set(range(1, made_for_robot.switching_points + 1))
    # the same directions a turn further on, or from α when they are the even spread, are the same robot
    plan_segments(made_for_robot, Calibration(direction_deg=(360.0, 123.6 - 360.0, 237.2)))
    even = plan_switching_legs(curve, epsilon=0.1, alpha_deg=0.0)
    plan_segments(even, Calibration(direction_deg=(0.0, 120.0, 240.0)))
    message = "made for sector 2 at 120° but the robot's sector 2 points at 123.6°"
    with pytest.raises(ParameterError, match=message) as e:
        plan_segments(even, robot)
    assert "(its calibration): plan it again" in str(e.value)
    assert e.value.field == "directions_deg"
    with pytest.raises(ParameterError, match=r"sector 2 at 123\.6° but the robot's sector 2 points at 120° \(from α"):
        plan_segments(made_for_robot, Calibration())
    with pytest.raises(ParameterError, match="sector 3 at 237.2° but the robot's sector 3 points at 237.3°"):
        plan_segments(made_for_robot, Calibration(direction_deg=(0.0, 123.6, 237.3)))
    with pytest.raises(ParameterError, match="3 sectors but the robot has 4"):
        plan_segments(made_for_robot, Calibration(sectors=4, direction_deg=(0.0, 90.0, 180.0, 270.0)))


# --- pair and steered drives ---------------------------------------------------------------------------------


def test_pair_legs_become_pair_segments_at_their_drives_speed() -> None:
    calibration = Calibration(speed_um_s=(100.0,), pair_gain=(0.5, 1.0, 1.0), pair_bias_deg=(0.0, 0.0, 0.0))
    # sector 1 with sector 2 at equal amplitudes: |u_1 + u_2| = 1 at 120°, times κ = 0.5: 50 µm/s
    assert calibration.speed(1, 40.0, 40.0) == pytest.approx(50.0)
    assert calibration.speed(2, 40.0, 40.0) == pytest.approx(100.0)
    specs = list(leg_segments([1, 1, 2], [1.0, 1.0, 1.0], calibration, amplitudes_v=[(40.0, 0.0), (40.0, 40.0),
                                                                                      (20.0, 40.0)]))  # fmt: skip
    assert [(s.sector, s.amplitude_v, s.next_amplitude_v) for s in specs] == [
        (1, 40.0, 0.0), (1, 40.0, 40.0), (2, 20.0, 40.0),
    ]  # fmt: skip
    assert [s.paired for s in specs] == [False, True, True]
    assert specs[0].duration_us == 10_000 and specs[1].duration_us == 20_000
    assert specs[2].duration_us == round(1e6 / calibration.speed(2, 20.0, 40.0))


def test_a_steered_plan_dead_reckons_to_its_end() -> None:
    calibration = Calibration(speed_um_s=(200.0,), threshold_v=5.0, pair_gain=(0.85,) * 3, pair_bias_deg=(3.0,) * 3)
    plan = plan_switching_legs(FunctionCurve("sin(x)", -3.0, 3.0), epsilon=0.1, alpha_deg=0.0,
                               drives=calibration.drive_set("steered"))  # fmt: skip
    assert plan.paired.any() and plan.start_point is not None and plan.end_point is not None
    summary = summarise(plan_segments(plan, calibration), calibration, plan.start_point)
    # each drive's rounding to whole µs is carried: the end is off by less than half a µs of motion per drive
    drives = {(int(j), *map(float, a)) for j, a in zip(plan.sectors, plan.amplitudes_v, strict=True)}  # type: ignore[arg-type]
    assert math.dist(summary.end_um, plan.end_point) <= 0.5e-6 * 200.0 * len(drives)
