"""The closed loop's rule: threshold, margin and speed from ε, the tracker and the robot."""

from __future__ import annotations

import math

import pytest

from piezod.control.rule import choose_amplitude, correction_rule, max_speed_um_s
from piezod.errors import ParameterError

LAB = {"noise_um": 0.2, "latency_s": 0.010, "rate_hz": 100.0, "lead_s": 0.008, "robot_error_deg": 6.0}


def test_the_lab_case_plans_in_epsilon_less_the_margin() -> None:
    rule = correction_rule(epsilon_um=10.0, speed_um_s=200.0, **LAB)
    assert rule.threshold_um == pytest.approx(1.0)  # ε/10 beats 4σ = 0.8
    stray = 200.0 * (0.010 + 0.010 + 0.008) * math.sin(math.radians(6.0))
    assert rule.margin_um == pytest.approx(1.0 + 0.6 + stray)
    assert rule.epsilon_plan_um == pytest.approx(10.0 - rule.margin_um)
    assert rule.feedback_delay_s == pytest.approx(0.028)


def test_a_noisy_tracker_sets_the_threshold() -> None:
    rule = correction_rule(epsilon_um=10.0, speed_um_s=200.0, **{**LAB, "noise_um": 0.5})
    assert rule.threshold_um == pytest.approx(2.0)  # 4σ


def test_a_fast_robot_is_slowed_until_the_margin_fits_in_half_of_epsilon() -> None:
    amplitude, rule = choose_amplitude(
        amplitude_v=40.0, threshold_v=5.0, speed_at_v=400.0, epsilon_um=2.0, **{**LAB, "noise_um": 0.02}
    )
    v_max = max_speed_um_s(epsilon_um=2.0, **{**LAB, "noise_um": 0.02})
    assert amplitude < 40.0 and round(amplitude * 10) == amplitude * 10  # the protocol's 0.1 V steps
    assert rule.speed_um_s == pytest.approx(400.0 * amplitude / 40.0) and rule.speed_um_s <= v_max
    assert rule.speed_um_s > v_max - 400.0 * 0.1 / 40.0  # the fastest 0.1 V step that fits
    assert rule.margin_um <= 1.0 + 1e-9 and rule.slowed_from_um_s == 400.0


def test_a_robot_slow_enough_keeps_its_amplitude() -> None:
    amplitude, rule = choose_amplitude(amplitude_v=40.0, threshold_v=5.0, speed_at_v=200.0, epsilon_um=10.0, **LAB)
    assert amplitude == 40.0 and rule.slowed_from_um_s is None and rule.speed_um_s == 200.0


def test_no_amplitude_above_the_threshold_is_slow_enough_refused_with_the_numbers() -> None:
    with pytest.raises(ParameterError) as caught:
        choose_amplitude(amplitude_v=40.0, threshold_v=30.0, speed_at_v=200.0, epsilon_um=1.0,
                         **{**LAB, "noise_um": 0.01})  # fmt: skip
    message = str(caught.value)
    assert caught.value.field == "epsilon_um"
    assert "at most" in message and "µm/s" in message and "30 V" in message and "tracking 'open'" in message


def test_a_tracker_too_noisy_for_epsilon_is_refused_whatever_the_speed() -> None:
    with pytest.raises(ParameterError, match="noise") as caught:
        choose_amplitude(amplitude_v=40.0, threshold_v=5.0, speed_at_v=1.0, epsilon_um=1.0, **LAB)
    assert "σ = 0.2 µm" in str(caught.value)
