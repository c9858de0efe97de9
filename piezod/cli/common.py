"""What several commands share: the curve flags (`piezod plan` and `piezod submit`), waypoint files, usage errors."""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from piezod.errors import InputError

if TYPE_CHECKING:
    from piezod.planning.curves import Curve


UNITS = {"um": "µm", "mm": "mm"}


class UsageError(InputError):
    """A command line that cannot be acted on."""


def add_curve_arguments(curve: argparse._ArgumentGroup) -> None:
    """The curve flags, shared by `piezod plan` and `piezod submit`."""
    curve.add_argument("--expr", metavar="F", help="y = F(x), e.g. 'sin(x)' or 'x**2'")
    curve.add_argument("--x-start", type=float, metavar="X", help="where the curve y = F(x) starts")
    curve.add_argument("--x-end", type=float, metavar="X", help="where it ends (the goal); may be below --x-start")
    curve.add_argument("--x-expr", metavar="X(t)", help="parametric curve: x as a function of t")
    curve.add_argument("--y-expr", metavar="Y(t)", help="parametric curve: y as a function of t")
    curve.add_argument("--t-start", type=float, metavar="T", help="parametric curve: first t")
    curve.add_argument("--t-end", type=float, metavar="T", help="parametric curve: last t (the goal)")
    curve.add_argument("--points", metavar="FILE.csv", help="waypoints, one 'x,y' per line, joined by a smooth spline")


def curve_from_args(args: argparse.Namespace) -> Curve:
    """The curve the flags describe, or a UsageError saying what is missing."""
    from piezod.planning.curves import FunctionCurve, ParametricCurve, PolylineCurve

    given = [name for name in ("expr", "x_expr", "points") if getattr(args, name) is not None]
    if args.y_expr is not None and "x_expr" not in given:
        given.append("x_expr")
    if len(given) != 1:
        raise UsageError("give exactly one curve: --expr, --x-expr with --y-expr, or --points")
    if args.expr is not None:
        require(args, ("x_start", "x_end"), "--expr")
        return FunctionCurve(args.expr, args.x_start, args.x_end)
    if given == ["x_expr"]:
        require(args, ("x_expr", "y_expr", "t_start", "t_end"), "a parametric curve")
        return ParametricCurve(args.x_expr, args.y_expr, args.t_start, args.t_end)
    return PolylineCurve(read_points(args.points))


def require(args: argparse.Namespace, names: Sequence[str], what: str) -> None:
    missing = ["--" + n.replace("_", "-") for n in names if getattr(args, n) is None]
    if missing:
        raise UsageError(f"{what} needs {', '.join(missing)}")


def read_points(path: str) -> list[list[float]]:
    """Waypoints from a CSV file: 'x,y' per line; a header line, blank lines and '#' comments are skipped."""
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except OSError as err:
        raise UsageError(f"cannot read waypoints from {path}: {err.strerror or err}", field="points") from err
    points: list[list[float]] = []
    first_row = True
    for number, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row if c.strip()]
        if not cells or cells[0].startswith("#"):
            continue
        is_header, first_row = first_row, False
        if len(cells) != 2:
            raise UsageError(f"{path}, line {number}: expected 'x,y', got {len(cells)} values", field="points")
        try:
            x, y = float(cells[0]), float(cells[1])
        except ValueError as err:
            if is_header:
                continue  # a header such as "x,y"
            raise UsageError(f"{path}, line {number}: not a number: {','.join(cells)!r}", field="points") from err
        if not (math.isfinite(x) and math.isfinite(y)):
            raise UsageError(f"{path}, line {number}: values must be finite", field="points")
        points.append([x, y])
    return points


def start_from_arg(text: str, *, here: bool = False) -> str | tuple[float, float]:
    """``--start``: lower, upper, curve, X,Y; and, with ``here``, here (where the daemon's robot is)."""
    if text in ("lower", "upper", "curve") or (here and text == "here"):
        return text
    parts = text.split(",")
    try:
        if len(parts) == 2:
            return float(parts[0]), float(parts[1])
    except ValueError:
        pass
    choices = "lower, upper, curve, here" if here else "lower, upper, curve"
    raise UsageError(f"--start must be {choices} or X,Y, not {text!r}", field="start")
