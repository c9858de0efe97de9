"""Pictures of plans: the curve, its ε-tube (g* and g**), the legs coloured by sector.

Uses matplotlib's object API with the Agg canvas (no pyplot, no global state, no
display), so it runs in the daemon and on machines without a screen.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from piezod.errors import InputError
from piezod.planning.curves import Curve
from piezod.planning.plan import Plan

PLOT_FORMATS = (".png", ".svg", ".pdf")
_SECTOR_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
                   "#e377c2", "#17becf", "#bcbd22", "#7f7f7f", "#393b79", "#637939")  # fmt: skip


def tube_lines(curve: Curve, epsilon: float, count: int = 2000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The curve, g* and g** as (count, 2) polylines (g* = C + εN on the curve's upper side)."""
    centre, left, right, _ = _sides(curve, epsilon, count)
    return (centre, left, right) if curve.upper_side > 0 else (centre, right, left)


def tube_outline(curve: Curve, epsilon: float, count: int = 2000) -> np.ndarray:
    """The whole tube as a closed polygon: both offset curves and the half circles at the ends."""
    centre, left, right, (normal, tangent) = _sides(curve, epsilon, count)
    phi = np.linspace(0.0, np.pi, 60)[:, None]
    end_cap = centre[-1] + epsilon * (np.cos(phi) * normal[-1] + np.sin(phi) * tangent[-1])
    start_cap = centre[0] - epsilon * (np.cos(phi) * normal[0] + np.sin(phi) * tangent[0])
    return np.vstack((left, end_cap, right[::-1], start_cap))


def _sides(
    curve: Curve, epsilon: float, count: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    q = np.linspace(curve.q_start, curve.q_end, count)
    x, y, dx, dy, _, _ = curve.evaluate(q)
    w = np.hypot(dx, dy)
    tangent = np.column_stack((dx / w, dy / w))
    normal = np.column_stack((-dy / w, dx / w))  # left of the direction of travel
    centre = np.column_stack((x, y))
    return centre, centre + epsilon * normal, centre - epsilon * normal, (normal, tangent)


def draw_plan(
    ax: Axes,
    curve: Curve,
    plan: Plan,
    *,
    title: str | None = None,
    unit: str = "",
    executed: np.ndarray | None = None,
    executed_label: str = "executed",
) -> None:
    """Draw one plan on ``ax``: curve, tube, legs by sector, start and goal, and the path executed if given."""
    epsilon = plan.settings.epsilon
    centre, upper, lower = tube_lines(curve, epsilon)
    outline = tube_outline(curve, epsilon)
    ax.fill(outline[:, 0], outline[:, 1], color="#dddddd", alpha=0.5, linewidth=0, label="ε-tube")
    ax.plot(centre[:, 0], centre[:, 1], color="black", linewidth=1.0, label="curve")
    ax.plot(upper[:, 0], upper[:, 1], color="0.45", linewidth=0.7, linestyle="--", label="g* = C + εN")
    ax.plot(lower[:, 0], lower[:, 1], color="0.45", linewidth=0.7, linestyle=":", label="g** = C − εN")
    angles = plan.settings.sector_angles_deg()
    for j in range(1, plan.settings.sectors + 1):
        mask = plan.sectors == j
        if not mask.any():
            continue
        segments = np.stack((plan.starts[mask], plan.ends[mask]), axis=1)
        colour = _SECTOR_COLOURS[(j - 1) % len(_SECTOR_COLOURS)]
        xs = np.column_stack((segments[:, :, 0], np.full(len(segments), np.nan))).ravel()
        ys = np.column_stack((segments[:, :, 1], np.full(len(segments), np.nan))).ravel()
        ax.plot(xs, ys, color=colour, linewidth=1.4, label=f"sector {j} (γ = {angles[j - 1]:g}°)")
    if executed is not None and len(executed):
        # dashed over the legs, so that where the two agree both stay visible
        ax.plot(executed[:, 0], executed[:, 1], color="#4b0082", linewidth=0.8, linestyle=(0, (2, 2)),
                marker=".", markersize=2.5, label=executed_label)  # fmt: skip
    if plan.start_point is not None:
        ax.plot(*plan.start_point, marker="o", color="#2ca02c", markersize=6, linestyle="none", label="start")
    goal = centre[-1]
    ax.plot(goal[0], goal[1], marker="*", color="#d62728", markersize=10, linestyle="none", label="goal")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.3)
    suffix = f" [{unit}]" if unit else ""
    ax.set_xlabel(f"x{suffix}")
    ax.set_ylabel(f"y{suffix}")
    heading = title or plan.curve
    ax.set_title(f"{heading}\nn = {plan.switching_points}, {plan.status}, ε = {epsilon:g}", fontsize=9)
    ax.legend(fontsize=6, loc="best")


def _figure(width_in: float, height_in: float) -> Figure:
    figure = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def save_figure(figure: Figure, path: str | Path) -> Path:
    target = Path(path)
    if target.suffix.lower() not in PLOT_FORMATS:
        raise InputError(f"plot file must end in one of {', '.join(PLOT_FORMATS)}, not {target.name!r}", field="plot")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(target, dpi=150)
    except OSError as err:
        raise InputError(f"cannot write the plot to {target}: {err.strerror or err}", field="plot") from err
    return target


def plan_figure(
    curve: Curve, plan: Plan, *, unit: str = "", executed: np.ndarray | None = None, executed_label: str = "executed"
) -> Figure:
    figure = _figure(8, 6)
    draw_plan(figure.add_subplot(), curve, plan, unit=unit, executed=executed, executed_label=executed_label)
    return figure


def plan_png(
    build_curve: Callable[[], Curve],
    plan: Plan,
    *,
    title: str,
    unit: str = "",
    executed: np.ndarray | None = None,
    dpi: int = 110,
) -> bytes:
    """A plan's picture as PNG bytes, with ``title`` above the plan's own.

    It takes the curve's factory (``JobRequest.build_curve``), not the curve, because it runs in
    worker processes (``piezod.daemon.workers``) and a parsed expression does not pickle.
    """
    figure = plan_figure(build_curve(), plan, unit=unit, executed=executed)
    axes = figure.axes[0]
    axes.set_title(f"{title}\n{axes.get_title()}", fontsize=9)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()


def panels_figure(panels: Sequence[tuple[str, Curve, Plan]], columns: int = 2) -> Figure:
    """Several plans side by side, as the paper's Fig. 4."""
    rows = (len(panels) + columns - 1) // columns
    figure = _figure(6 * columns, 4.8 * rows)
    for index, (title, curve, plan) in enumerate(panels):
        draw_plan(figure.add_subplot(rows, columns, index + 1), curve, plan, title=title)
    return figure


def grid_figure(grid: dict[tuple[float, float], Plan], title: str) -> Figure:
    """n over ε, one line per α: the paper's Fig. 5."""
    figure = _figure(7, 4.5)
    ax = figure.add_subplot()
    alphas = sorted({a for a, _ in grid})
    epsilons = sorted({e for _, e in grid})
    for index, alpha in enumerate(alphas):
        values = [grid[(alpha, e)].switching_points for e in epsilons]
        ax.plot(
            epsilons, values, marker="o", color=_SECTOR_COLOURS[index % len(_SECTOR_COLOURS)], label=f"α = {alpha:g}°"
        )
        for e, n in zip(epsilons, values, strict=True):
            ax.annotate(str(n), (e, n), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("ε")
    ax.set_ylabel("switching points n")
    ax.set_xticks(epsilons)
    ax.grid(True, linewidth=0.3)
    ax.legend()
    ax.set_title(title, fontsize=10)
    return figure
