"""The ``piezod`` command: plan curves, reproduce the paper, and (later) run the daemon.

I/O lives here: flags and files in, tables, JSON and plots out. Errors a user can
fix are printed as one line and exit with status 2; nothing else is caught.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from piezod import __version__
from piezod.errors import InputError, PiezodError

if TYPE_CHECKING:
    from piezod.planning.curves import Curve
    from piezod.planning.plan import Plan

UNITS = {"um": "µm", "mm": "mm"}
# the planner's range, repeated here so that `piezod estop` and friends start without numpy and scipy
MIN_SECTORS, MAX_SECTORS = 2, 12


class UsageError(InputError):
    """A command line that cannot be acted on."""


# --- piezod plan ------------------------------------------------------------------------------------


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


def _add_plan_arguments(parser: argparse.ArgumentParser) -> None:
    curve = parser.add_argument_group("curve (give exactly one of --expr, --x-expr/--y-expr, --points)")
    add_curve_arguments(curve)
    method = parser.add_argument_group("method")
    method.add_argument("--epsilon", type=float, default=0.1, help="tube half-width ε (default 0.1)")
    method.add_argument(
        "--alpha", type=float, default=0.0, help="angle α of sector 1 to the x axis, degrees (default 0)"
    )
    method.add_argument(
        "--sectors", type=int, default=3, help=f"electrode sectors m, {MIN_SECTORS} to {MAX_SECTORS} (default 3)"
    )
    method.add_argument(
        "--start",
        default="lower",
        metavar="lower|upper|curve|X,Y",
        help="start on g** (lower, the default), on g* (upper), on the curve, or at a point in the tube",
    )
    method.add_argument("--step", type=float, help="look-ahead step s ≥ ε of eq. (10) (default ε)")
    output = parser.add_argument_group("output")
    output.add_argument("--unit", choices=sorted(UNITS), default="um", help="unit of all coordinates (default um)")
    output.add_argument("--json", action="store_true", help="print the plan as JSON")
    output.add_argument("--summary", action="store_true", help="print the summary without the table of legs")
    output.add_argument("--plot", metavar="FILE", help="draw the plan to FILE (.png, .svg or .pdf)")
    robot = parser.add_argument_group("emulation (--emulate: run the plan's segments on the built-in emulator)")
    robot.add_argument(
        "--emulate", action="store_true", help="drive a noise-free emulated robot and report its true path"
    )
    robot.add_argument("--speed", type=float, default=200.0, help="robot speed at 40 V, 25 kHz, µm/s (default 200)")
    robot.add_argument("--amplitude", type=float, default=40.0, help="excitation amplitude, V (default 40)")
    robot.add_argument("--frequency", type=int, default=25_000, help="excitation frequency, Hz (default 25000)")


def curve_from_args(args: argparse.Namespace) -> Curve:
    """The curve the flags describe, or a UsageError saying what is missing."""
    from piezod.planning.curves import FunctionCurve, ParametricCurve, PolylineCurve

    given = [name for name in ("expr", "x_expr", "points") if getattr(args, name) is not None]
    if args.y_expr is not None and "x_expr" not in given:
        given.append("x_expr")
    if len(given) != 1:
        raise UsageError("give exactly one curve: --expr, --x-expr with --y-expr, or --points")
    if args.expr is not None:
        _require(args, ("x_start", "x_end"), "--expr")
        return FunctionCurve(args.expr, args.x_start, args.x_end)
    if given == ["x_expr"]:
        _require(args, ("x_expr", "y_expr", "t_start", "t_end"), "a parametric curve")
        return ParametricCurve(args.x_expr, args.y_expr, args.t_start, args.t_end)
    return PolylineCurve(read_points(args.points))


def _require(args: argparse.Namespace, names: Sequence[str], what: str) -> None:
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


def start_from_arg(text: str) -> str | tuple[float, float]:
    if text in ("lower", "upper", "curve"):
        return text
    parts = text.split(",")
    try:
        if len(parts) == 2:
            return float(parts[0]), float(parts[1])
    except ValueError:
        pass
    raise UsageError(f"--start must be lower, upper, curve or X,Y, not {text!r}", field="start")


def format_plan(plan: Plan, unit: str, *, legs: bool = True) -> str:
    u = UNITS[unit]
    s = plan.settings
    angles = ", ".join(f"{a:g}°" for a in s.sector_angles_deg())
    lines = [
        plan.curve,
        f"ε = {s.epsilon:g} {u}, α = {s.alpha_deg:g}°, m = {s.sectors} (γ = {angles}), "
        f"s = {s.step:g}, start: {s.start}",
        f"status: {plan.status}: {plan.reason}",
        f"switching points n = {plan.switching_points}, path length {plan.total_length:.6g} {u}",
    ]
    lines.extend(f"warning: {w}" for w in plan.warnings)
    if legs and plan.switching_points:
        lines.append("")
        lines.append(
            f"{'i':>6} {'sector':>6} {'start x':>12} {'start y':>12} {'end x':>12} {'end y':>12} {'length':>11}  rule"
        )
        for leg in plan.iter_legs():
            lines.append(
                f"{leg.index:>6} {leg.sector:>6} {leg.start[0]:>12.6g} {leg.start[1]:>12.6g} "
                f"{leg.end[0]:>12.6g} {leg.end[1]:>12.6g} {leg.length:>11.5g}  {leg.rule}"
            )
    return "\n".join(lines)


class _Progress:
    """A one-line progress display on stderr, shown only for a terminal."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.active = sys.stderr.isatty()
        self.shown = False

    def __call__(self, fraction: float) -> None:
        if self.active:
            sys.stderr.write(f"\r{self.label} {100 * fraction:5.1f}%")
            sys.stderr.flush()
            self.shown = True

    def done(self) -> None:
        if self.shown:
            sys.stderr.write("\r" + " " * (len(self.label) + 8) + "\r")
            sys.stderr.flush()


def command_plan(args: argparse.Namespace) -> int:
    curve = curve_from_args(args)
    progress = _Progress("planning")
    try:
        from piezod.planning.switching_leg import plan_switching_legs

        plan = plan_switching_legs(
            curve,
            epsilon=args.epsilon,
            alpha_deg=args.alpha,
            sectors=args.sectors,
            start=start_from_arg(args.start),
            step=args.step,
            on_progress=progress,
        )
    finally:
        progress.done()
    emulated = emulate(plan, curve, args) if args.emulate else None
    if args.json:
        document: dict[str, Any] = plan.to_dict()
        document["unit"] = args.unit
        if emulated is not None:
            document["emulated"] = emulated[1]
        print(json.dumps(document, indent=1))
    else:
        print(format_plan(plan, args.unit, legs=not args.summary))
        if emulated is not None:
            e = emulated[1]
            u = UNITS[args.unit]
            verdict = "inside the tube" if e["inside"] else "OUTSIDE the tube"
            print(
                f"emulated: {e['segments']} segments, {e['duration_s']:.3f} s of motion; the true path strays at most "
                f"{e['max_distance']:.6g} {u} from the curve (ε = {plan.settings.epsilon:g}, plus "
                f"{e['rounding']:.2g} {u} for durations in whole µs): {verdict}; it ends "
                f"{e['end_error']:.3g} {u} from the plan's end"
            )
            if e["short_legs"]:
                print(f"warning: {e['short_legs']} legs were shorter than the shortest segment")
    if args.plot:
        from piezod.plotting import plan_figure, save_figure

        executed = emulated[0] if emulated is not None else None
        figure = plan_figure(
            curve, plan, unit=UNITS[args.unit], executed=executed, executed_label="emulated (true path)"
        )
        path = save_figure(figure, args.plot)
        if not args.json:
            print(f"plot written to {path}")
    return 0


def emulate(plan: Plan, curve: Curve, args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """The plan's segments on a noise-free emulated robot: its true path (in the plan's unit) and a summary."""
    import dataclasses

    import numpy as np

    from piezod.emulator.trial import emulate_plan
    from piezod.planning.tube import check_path
    from piezod.segments import Calibration

    scale = 1000.0 if args.unit == "mm" else 1.0  # the calibration's speeds are in µm/s
    in_um = dataclasses.replace(
        plan,
        starts=plan.starts * scale,
        ends=plan.ends * scale,
        settings=dataclasses.replace(plan.settings, epsilon=plan.settings.epsilon * scale),
    )
    calibration = Calibration(
        sectors=plan.settings.sectors,
        alpha_deg=plan.settings.alpha_deg,
        speed_um_s=(args.speed,),
        amplitude_v=args.amplitude,
        frequency_hz=args.frequency,
    )
    trial = emulate_plan(in_um, calibration)
    path = trial.path_um / scale
    report = check_path(curve, path[:-1], path[1:], plan.settings.epsilon)
    # each sector's rounding to whole µs is carried, never summed: half a µs of motion per sector at most
    rounding = calibration.sectors * 0.5e-6 * max(calibration.speed(j) for j in range(1, calibration.sectors + 1))
    rounding /= scale
    summary = {
        "segments": trial.segments,
        "duration_s": sum(e.duration_us for e in trial.executions) / 1e6,
        "max_distance": report.max_distance,
        "rounding": rounding,
        "inside": bool(report.max_distance <= plan.settings.epsilon + rounding),
        "end": [float(path[-1, 0]), float(path[-1, 1])],
        "end_error": float(np.hypot(*(path[-1] - plan.ends[-1]))),
        "short_legs": len(trial.short_legs),
    }
    return path, summary


# --- piezod paper ----------------------------------------------------------------------------------


def command_paper_table1(args: argparse.Namespace) -> int:
    from piezod.paper import format_table1, table1

    print(format_table1(table1()))
    return 0


def command_paper_fig4(args: argparse.Namespace) -> int:
    from piezod.paper import table1
    from piezod.plotting import panels_figure, save_figure

    panels = [(case.label, case.curve(), plan) for case, plan in table1()]
    path = save_figure(panels_figure(panels), args.out)
    for case, _, plan in panels:
        print(f"{case}: n = {plan.switching_points} ({plan.status})")
    print(f"Fig. 4 written to {path}")
    return 0


def command_paper_fig5(args: argparse.Namespace) -> int:
    from piezod.paper import TABLE1_CASES, fig5_grid, format_fig5
    from piezod.plotting import grid_figure, save_figure

    grid = fig5_grid()
    print(format_fig5(grid))
    case = TABLE1_CASES[0]
    title = f"Switching points n, y = x², x from {case.x_start:g} to {case.x_end:g}, m = {case.sectors}"
    path = save_figure(grid_figure(grid, title), args.out)
    print(f"Fig. 5 written to {path}")
    return 0


def command_emulate(args: argparse.Namespace) -> int:
    from piezod.emulate_cli import command_emulate as run

    return run(args)


def command_serve(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from piezod.config import find_config, load_config
    from piezod.serve import serve

    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    config = load_config(find_config(args.config))
    asyncio.run(serve(config, host=args.host, port=args.port, state_dir=args.state_dir))
    return 0


# --- the parser ------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="piezod",
        description="Plan and drive a mobile piezorobot along a curve by the switching leg method.",
    )
    parser.add_argument("--version", action="version", version=f"piezod {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    plan = commands.add_parser(
        "plan",
        help="plan one curve and print its legs",
        description="Plan legs that follow a curve within ε by the switching leg method. "
        "Coordinates are in micrometres unless --unit mm.",
        epilog="example: piezod plan --expr 'sin(x)' --x-start -3.14159 --x-end 3.14159 "
        "--epsilon 0.1 --alpha 45 --plot sin.png",
    )
    _add_plan_arguments(plan)
    plan.set_defaults(handler=command_plan)

    emulate = commands.add_parser(
        "emulate",
        help="run a fake driver board (a pty speaking slcan by default)",
        description="A fake driver board: the protocol's board side moving a simulated robot. By default it "
        "creates a pty speaking slcan (LAWICEL), as a USB-CAN adapter with the board behind it, and prints "
        "the pty's path. Stops cleanly on Ctrl-C or SIGTERM.",
    )
    from piezod.emulate_cli import add_arguments as add_emulate_arguments

    add_emulate_arguments(emulate)
    emulate.set_defaults(handler=command_emulate)

    serve = commands.add_parser(
        "serve",
        aliases=["daemon"],
        help="run the daemon and its REST API",
        description="Run piezod's daemon: connect to the configured robots, recover the jobs a previous run "
        "left, run queued jobs one at a time per robot, and serve the REST API (docs at /docs). "
        "Configuration: --config, else $PIEZOD_CONFIG, else /etc/piezod/piezod.toml, else one emulated robot. "
        "Stops cleanly on Ctrl-C or SIGTERM, stopping the robots first.",
    )
    serve.add_argument("--config", type=Path, help="configuration file (TOML)")
    serve.add_argument("--host", help="address to listen on (default 127.0.0.1; anything else needs an API key)")
    serve.add_argument("--port", type=int, help="port to listen on (default 8780)")
    serve.add_argument("--state-dir", type=Path, help="where the job database lives (overrides the config)")
    serve.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    serve.set_defaults(handler=command_serve)

    # the REST API's client: submit, jobs, job, status, estop, cancel, pause, resume, clear-fault
    from piezod.client_cli import add_client_commands

    add_client_commands(commands)

    paper = commands.add_parser("paper", help="reproduce the paper's Table 1, Fig. 4 and Fig. 5")
    figures = paper.add_subparsers(dest="figure", metavar="WHAT", required=True)
    table = figures.add_parser("table1", help="print Table 1, planned afresh", description="Print Table 1.")
    table.set_defaults(handler=command_paper_table1)
    fig4 = figures.add_parser(
        "fig4", help="draw the four Table 1 trajectories in one PNG", description="Draw Fig. 4 (four panels)."
    )
    fig4.add_argument("--out", default="fig4.png", help="output file (default fig4.png)")
    fig4.set_defaults(handler=command_paper_fig4)
    fig5 = figures.add_parser(
        "fig5", help="n over α and ε for y = x², printed and plotted", description="Compute and draw Fig. 5."
    )
    fig5.add_argument("--out", default="fig5.png", help="output file (default fig5.png)")
    fig5.set_defaults(handler=command_paper_fig5)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except PiezodError as err:
        print(f"piezod: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("piezod: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader (e.g. `| head`) went away: not an error of ours
        sys.stdout = None  # type: ignore[assignment]
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
