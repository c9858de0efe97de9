"""The closed loop's numbers, chosen from ε, the tracker and the robot's speed: the rule, in one place.

A measurement is ``latency_s`` old when it arrives and the next comes ``1/rate_hz`` later; a
correction takes effect at the board ``lead_s`` after it is decided (the segments kept in the
board's queue while the new ones are sent). Over that feedback delay the robot travels

    D = v · (latency + 1/rate + lead)

uncorrected, and a robot whose direction is off by δ strays D·sin δ from where it was sent. δ
(``robot_error_deg``, 14° by default: sin δ ≈ 0.24) stands for what the loop cannot foresee of the robot:
the scatter of each segment's direction and speed, its slips, and what remains of its systematic errors
while the loop is learning them (``closed_loop.SectorVelocities``). The tracker's noise σ makes a
measured deviation uncertain by 3σ. So:

* **threshold** h = max(4σ, ε/10): a deviation of the predicted switching point from the planned
  one beyond h re-plans (4σ: noise alone re-plans about once in 15 000 measurements);
* **margin** = h + 3σ + D·sin δ: how far a closed-loop robot can be off its plan before the next
  correction lands; the legs are planned in the tube of **ε_plan = ε − margin**;
* the margin may take at most half of ε. When it would take more, the robot is slowed (its speed
  is proportional to the amplitude above the threshold) until it fits, to

      v_max = (ε/2 − h − 3σ) / ((latency + 1/rate + lead) · sin δ),

  and a job that no amplitude above the threshold can slow enough is refused with these numbers.

Pure arithmetic: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from piezod.errors import ClosedLoopError

#: the share of ε the margin may take: what is left is the planning tube
MAX_MARGIN_FRACTION = 0.5
#: the threshold in σ of the tracker's noise, and as a fraction of ε
THRESHOLD_SIGMAS = 4.0
THRESHOLD_EPSILON_FRACTION = 0.1
#: the measured deviation's uncertainty, in σ
NOISE_SIGMAS = 3.0


@dataclass(frozen=True)
class CorrectionRule:
    """What the rule chose for one job."""

    epsilon_um: float
    threshold_um: float
    margin_um: float
    epsilon_plan_um: float
    speed_um_s: float  # the fastest sector's speed at the amplitude chosen
    feedback_delay_s: float  # latency + 1/rate + lead
    slowed_from_um_s: float | None = None  # the speed at the job's own amplitude, when it had to be lowered

    def as_dict(self) -> dict[str, float | None]:
        return {
            "threshold_um": self.threshold_um,
            "margin_um": self.margin_um,
            "epsilon_plan_um": self.epsilon_plan_um,
            "speed_um_s": self.speed_um_s,
            "feedback_delay_s": self.feedback_delay_s,
            "slowed_from_um_s": self.slowed_from_um_s,
        }


def correction_rule(
    *,
    epsilon_um: float,
    noise_um: float,
    latency_s: float,
    rate_hz: float,
    lead_s: float,
    speed_um_s: float,
    robot_error_deg: float,
) -> CorrectionRule:
    """The threshold and margin for a robot at ``speed_um_s``, however large the margin comes out."""
    threshold = max(THRESHOLD_SIGMAS * noise_um, THRESHOLD_EPSILON_FRACTION * epsilon_um)
    delay = latency_s + 1.0 / rate_hz + lead_s
    margin = threshold + NOISE_SIGMAS * noise_um + speed_um_s * delay * math.sin(math.radians(robot_error_deg))
    return CorrectionRule(epsilon_um, threshold, margin, epsilon_um - margin, speed_um_s, delay)


def max_speed_um_s(
    *, epsilon_um: float, noise_um: float, latency_s: float, rate_hz: float, lead_s: float, robot_error_deg: float
) -> float:
    """The fastest a robot may go for the margin to stay within half of ε (0: noise alone takes that much)."""
    threshold = max(THRESHOLD_SIGMAS * noise_um, THRESHOLD_EPSILON_FRACTION * epsilon_um)
    room = MAX_MARGIN_FRACTION * epsilon_um - threshold - NOISE_SIGMAS * noise_um
    if room <= 0:
        return 0.0
    delay = latency_s + 1.0 / rate_hz + lead_s
    error = math.sin(math.radians(robot_error_deg))
    return math.inf if error <= 0 else room / (delay * error)


def choose_amplitude(
    *,
    amplitude_v: float,
    threshold_v: float,
    speed_at_v: float,
    epsilon_um: float,
    noise_um: float,
    latency_s: float,
    rate_hz: float,
    lead_s: float,
    robot_error_deg: float,
) -> tuple[float, CorrectionRule]:
    """The amplitude the job runs at (its own, or lower so that the tracker can keep up) and the rule.

    ``speed_at_v`` is the fastest sector's speed at ``amplitude_v``; speed is proportional to the
    amplitude above ``threshold_v`` (below it the robot does not move).

    Raises:
        ClosedLoopError: no amplitude works, with the numbers that say why.
    """
    common = {"epsilon_um": epsilon_um, "noise_um": noise_um, "latency_s": latency_s, "rate_hz": rate_hz,
              "lead_s": lead_s, "robot_error_deg": robot_error_deg}  # fmt: skip
    v_max = max_speed_um_s(**common)
    if speed_at_v <= v_max:
        return amplitude_v, correction_rule(speed_um_s=speed_at_v, **common)
    if v_max <= 0:
        threshold = max(THRESHOLD_SIGMAS * noise_um, THRESHOLD_EPSILON_FRACTION * epsilon_um)
        raise ClosedLoopError(
            f"closed loop cannot hold ε = {epsilon_um:g} µm with this tracker: its noise (σ = {noise_um:g} µm) "
            f"alone needs a margin of {threshold + NOISE_SIGMAS * noise_um:.3g} µm, more than half of ε",
            "use a larger ε, a better tracker, or tracking 'open'",
            field="epsilon_um",
        )
    # 0.1 V steps, rounded down: never faster than v_max
    amplitude = math.floor(amplitude_v * v_max / speed_at_v * 10.0 + 1e-9) / 10.0
    if amplitude < max(threshold_v, 0.1):
        slowest = speed_at_v * max(threshold_v, 0.1) / amplitude_v
        delay_s = latency_s + 1.0 / rate_hz + lead_s
        raise ClosedLoopError(
            f"closed loop cannot hold ε = {epsilon_um:g} µm with this tracker ({1000 * latency_s:g} ms latency, "
            f"{rate_hz:g} Hz): the robot may go at most {v_max:.3g} µm/s (it travels {v_max * delay_s:.3g} µm "
            f"between a measurement and its correction), but at the lowest amplitude that moves it "
            f"({max(threshold_v, 0.1):g} V) it goes {slowest:.3g} µm/s",
            "use a larger ε, a faster tracker, or tracking 'open'",
            field="epsilon_um",
        )
    speed = speed_at_v * amplitude / amplitude_v
    rule = correction_rule(speed_um_s=speed, **common)
    return amplitude, CorrectionRule(
        rule.epsilon_um, rule.threshold_um, rule.margin_um, rule.epsilon_plan_um, speed, rule.feedback_delay_s,
        speed_at_v,
    )  # fmt: skip
