"""The pictures people look at: a job's plot says the job's state, and shows how far it strayed along the curve."""

from __future__ import annotations

import numpy as np

from piezod.planning.curves import FunctionCurve
from piezod.planning.switching_leg import plan_switching_legs
from piezod.plotting import deviation_profile, job_figure, plan_png


def test_the_deviation_of_a_plan_is_measured_along_the_curve() -> None:
    curve = FunctionCurve("sin(x)", -3.14159, 3.14159)
    plan = plan_switching_legs(curve, epsilon=0.1, alpha_deg=45.0)
    planned = deviation_profile(curve, plan.path(), 0.1)
    assert 0.099 < planned.worst_um <= 0.1 * (1 + 1e-6)  # the legs touch the tube's sides, never more
    assert planned.arc_um.min() >= 0 and abs(planned.arc_um.max() - planned.curve_length_um) < 0.2
    off = plan.path() + np.array([0.0, 0.25])  # a path shifted by 0.25 µm strays by about that much
    assert 0.25 < deviation_profile(curve, off, 0.1).worst_um < 0.4


def test_a_job_plot_names_the_job_and_its_state_not_the_plan_status_and_has_a_deviation_panel() -> None:
    curve = FunctionCurve("sin(x)", -1000.0, 1000.0)  # long and flat: drawn to scale it would be a bar
    plan = plan_switching_legs(curve, epsilon=0.1, alpha_deg=45.0)
    executed = plan.path()[: len(plan.path()) // 3]
    figure = job_figure(curve, plan, title="job 7 (stage): estopped", unit="µm", executed=executed)
    top, bottom = figure.axes[:2]
    assert top.get_title().startswith("job 7 (stage): estopped\n")
    assert "reached" not in top.get_title() and "planned: " in top.get_title()
    assert "not to scale" in top.get_ylabel()
    assert bottom.get_xlabel() == "along the curve [µm]" and "deviation from the curve: worst" in bottom.get_title()
    assert len(top.child_axes) == 1  # the inset of the worst stretch
    png = plan_png(lambda: FunctionCurve("sin(x)", -3.0, 3.0), plan_switching_legs(FunctionCurve("sin(x)", -3.0, 3.0),
                   epsilon=0.1, alpha_deg=45.0), title="job 1 (stage): completed", unit="µm")  # fmt: skip
    assert png.startswith(b"\x89PNG")
