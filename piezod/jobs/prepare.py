"""A job's curve checks and its plan: pure functions of the request and the calibration.

They run in worker processes (``piezod.daemon.workers``) as well as in the daemon, so they take and
return plain, picklable data and touch nothing else.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from piezod.errors import CurveError, ExpressionError, ParameterError, PlanningError
from piezod.geometry import Window, curve_geometry
from piezod.jobs.model import JobRequest, ParametricCurveSpec
from piezod.planning.curves import Curve, CurveSamples, sample_curve
from piezod.planning.drives import DriveMode
from piezod.planning.expressions import parse
from piezod.planning.plan import Plan, PlanStatus
from piezod.planning.switching_leg import plan_switching_legs
from piezod.planning.tube import certain_excursion
from piezod.segments import Calibration, ShortLeg, check_plan_fits, plan_segments, summarise
from piezod.tracking.quality import Quality, assess

_SHORT_LEGS_LISTED = 100  # the first ones, with their count: enough to see where, small enough to store


def check_curve(request: JobRequest, max_plan_legs: int, here_um: tuple[float, float] | None = None) -> Curve:
    """The request's curve, sampled over its whole range: what can be known about it before planning.

    ``here_um`` is where the robot is, for a request that starts ``"here"``.

    Raises:
        ExpressionError, CurveError: the curve cannot be parsed, is undefined or is not smooth
            somewhere in its range (``field`` names the part of the body).
        ParameterError: the curve is far too long for ε, or the start point is outside the tube.
    """
    curve, samples = _sampled(request)
    # Legs of this method average 2-3 ε along the curve: a quarter of length / ε legs is a floor.
    estimate = samples.length / (4 * request.epsilon_um)
    if estimate > max_plan_legs:
        raise ParameterError(
            f"the curve is {samples.length:.6g} µm long: at ε = {request.epsilon_um:g} µm its plan would need "
            f"about {estimate:.3g} legs or more, over the limit of {max_plan_legs} (max_plan_legs); "
            "use a larger ε or plan it in pieces",
            field="epsilon_um",
        )
    start = start_of(request, here_um)
    if isinstance(start, tuple):
        gap = float(np.min(np.hypot(samples.x - start[0], samples.y - start[1])))
        if gap > request.epsilon_um * 1.01 + _max_spacing(samples):
            what = "the robot is at" if request.start == "here" else "the start point"
            raise ParameterError(
                f"{what} ({start[0]:g}, {start[1]:g}), outside the tube: about {gap:.6g} µm from the curve, "
                f"more than ε = {request.epsilon_um:g}",
                field="start",
            )
    return curve


def _sampled(request: JobRequest) -> tuple[Curve, CurveSamples]:
    """The request's curve and its samples; its errors name the field of the body they are about."""
    try:
        curve = request.build_curve()
        return curve, sample_curve(curve, request.epsilon_um)  # domain errors, jumps, cusps: the submitter's, now
    except ExpressionError as err:
        err.field = err.field or _expression_field(request)
        raise
    except CurveError as err:
        err.field = f"curve.{err.field}" if err.field else "curve"
        raise
    except PlanningError as err:  # sampling's own limit: more samples at this ε than it takes
        raise ParameterError(str(err), field="epsilon_um") from err


def request_geometry(request: JobRequest | str, window: Window | None, max_points: int, *, accepted: bool) -> bytes:
    """A request's curve and tube for a picture (``piezod.geometry``) as JSON: the members of its object, without
    the braces. For a worker process: the request may come as the JSON it was stored as (a polyline's may be
    megabytes: parsed here, not on the daemon's loop), and what the picture needs goes back encoded.
    An ``accepted`` job's curve was checked when it was submitted; any other gets those checks first."""
    if isinstance(request, str):
        request = JobRequest.model_validate_json(request)
    curve = request.build_curve() if accepted else _sampled(request)[0]
    drawn = curve_geometry(curve, request.epsilon_um, window, max_points)
    return json.dumps(drawn, ensure_ascii=False, allow_nan=False)[1:-1].encode()


def start_of(request: JobRequest, here_um: tuple[float, float] | None) -> str | tuple[float, float]:
    """The planner's start: the request's, with ``"here"`` made the robot's position."""
    if request.start != "here":
        return request.start_spec()
    if here_um is None:
        raise ParameterError("start 'here' needs the robot's position, and it has none", field="start")
    return (float(here_um[0]), float(here_um[1]))


def check_request(
    request: JobRequest, max_plan_legs: int, here_um: tuple[float, float] | None = None
) -> tuple[float, float]:
    """``check_curve`` for a worker process (the curve itself does not pickle): the point the job starts at."""
    curve = check_curve(request, max_plan_legs, here_um)
    return start_point(curve, request.epsilon_um, start_of(request, here_um))


def start_point(curve: Curve, epsilon: float, start: str | tuple[float, float]) -> tuple[float, float]:
    """Where a plan from ``start`` begins, as ``plan_switching_legs`` places it: on the curve, on g* or g** at
    the curve's start, or the point given."""
    if isinstance(start, tuple):
        return start
    x, y, dx, dy = curve.point_at(curve.q_start)
    if start == "curve":
        return (x, y)
    side = curve.upper_side * (1 if start == "upper" else -1)  # +1: left of the direction of travel
    norm = math.hypot(dx, dy)
    return (x - side * epsilon * dy / norm, y + side * epsilon * dx / norm)


def plan_job(
    request: JobRequest,
    calibration: Calibration,
    max_plan_legs: int,
    *,
    check: bool = False,
    here_um: tuple[float, float] | None = None,
    on_progress: Callable[[float], None] | None = None,
    single_only: str | None = None,
) -> tuple[Plan, dict[str, Any]]:
    """The plan of a request for a robot of this calibration, and its summary (segments, duration, end).

    With ``check``, the curve is checked first (see ``check_curve``); ``here_um`` is where the
    robot is, for a request that starts ``"here"`` (then always checked). The planner stops one leg past
    ``max_plan_legs``, so that a plan over the limit costs no more than the limit. ``single_only``: why
    the robot can take only single drives now (its board's protocol), whatever the request asks for;
    the plan then says so in its warnings.

    Raises:
        InputError: see ``check_curve``; BoardLimitError: a leg the board cannot take.
    """
    curve = check_curve(request, max_plan_legs, here_um) if check or here_um is not None else request.build_curve()
    mode, notes = DriveMode(request.drives), []
    if mode is not DriveMode.SINGLE and single_only is not None:
        notes.append(f"{mode} drives were asked for, but {single_only}: planned with single drives")
        mode = DriveMode.SINGLE
    elif mode is not DriveMode.SINGLE and not calibration.pairs_calibrated:
        notes.append(
            "the robot's pair drives are not calibrated: their directions assume that two sectors' velocities "
            "add up (piezod calibrate measures them)"
        )
    plan = plan_switching_legs(
        curve,
        epsilon=request.epsilon_um,
        alpha_deg=calibration.alpha_deg,
        sectors=calibration.sectors,
        start=start_of(request, here_um),
        step=request.step_um,
        max_legs=max_plan_legs + 1,
        on_progress=on_progress,
        directions_deg=calibration.direction_deg,
        drives=None if mode is DriveMode.SINGLE else calibration.drive_set(mode),
    )
    if notes:
        plan = dataclasses.replace(plan, warnings=(*plan.warnings, *notes))
    check_plan_fits(plan, calibration)
    if plan.status is PlanStatus.REACHED:
        check_plan_in_tube(curve, plan)
    return plan, summarise_plan(plan, calibration)


def check_plan_in_tube(curve: Curve, plan: Plan) -> None:
    """An independent tube check on every plan a robot is to drive (the quick one: the exact ``check_path``
    costs a minute for 10⁵ legs): a planner's defect must not become a robot's excursion.

    Raises:
        PlanningError: a leg strays further than ε from the curve (with where and how far).
    """
    found = certain_excursion(curve, plan.starts, plan.ends, plan.settings.epsilon)
    if found is not None:
        raise PlanningError(
            f"the plan leaves the tube: leg {found.leg} strays at least {found.distance_at_least:.6g} µm from the "
            f"curve, more than ε = {plan.settings.epsilon:g} µm (a defect of the planner for these sector "
            "directions); nothing was sent"
        )


def judge_job(
    request: JobRequest,
    samples: NDArray[np.float64],
    *,
    noise_um: float,
    source: str,
    plan_end_um: tuple[float, float] | None = None,
) -> Quality:
    """The verdict on a job's measured samples (n, 4: t, x_um, y_um, segment) against its curve and ε."""
    quality, _ = assess(
        request.build_curve(), request.epsilon_um, samples, noise_um=noise_um, source=source, plan_end_um=plan_end_um
    )
    return quality


def summarise_plan(plan: Plan, calibration: Calibration) -> dict[str, Any]:
    """What the store and the API say about a plan: status, legs, length, and its segments if it reached the goal."""
    summary: dict[str, Any] = {
        "status": str(plan.status),
        "reason": plan.reason,
        "switching_points": plan.switching_points,
        "length_um": plan.total_length,
        "start_um": list(plan.start_point) if plan.start_point else None,
        "end_um": list(plan.end_point) if plan.end_point else None,
        "amplitude_v": calibration.amplitude_v,
        "frequency_hz": calibration.frequency_hz,
        "drives": plan.settings.drives,
        "pair_legs": int(plan.paired.sum()),
    }
    if plan.status is PlanStatus.REACHED and plan.start_point is not None:
        short: list[ShortLeg] = []  # filled as the segments are made
        segments = summarise(plan_segments(plan, calibration, short), calibration, plan.start_point)
        summary.update(
            segments=segments.count,
            duration_s=segments.duration_s,
            expected_end_um=list(segments.end_um),
            short_leg_count=len(short),
            short_legs=[
                {"leg": leg.leg, "length_um": leg.length_um, "duration_us": leg.duration_us}
                for leg in short[:_SHORT_LEGS_LISTED]
            ],
        )
    return summary


def _max_spacing(samples: CurveSamples) -> float:
    return float(np.max(np.hypot(np.diff(samples.x), np.diff(samples.y)))) if len(samples.x) > 1 else 0.0


def _expression_field(request: JobRequest) -> str:
    """Which of the request's expressions an ExpressionError is about."""
    curve = request.curve
    if isinstance(curve, ParametricCurveSpec):
        try:
            parse(curve.x, "t")
        except ExpressionError:
            return "curve.x"
        return "curve.y"
    return "curve.expr"
