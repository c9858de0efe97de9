"""``piezod paper``: the paper's Table 1, Fig. 4 and Fig. 5, planned afresh."""

from __future__ import annotations

import argparse


def command_paper_table1(args: argparse.Namespace) -> int:
    from piezod.planning.paper import format_table1, table1

    print(format_table1(table1()))
    return 0


def command_paper_fig4(args: argparse.Namespace) -> int:
    from piezod.planning.paper import table1
    from piezod.plotting import panels_figure, save_figure

    panels = [(case.label, case.curve(), plan) for case, plan in table1()]
    path = save_figure(panels_figure(panels), args.out)
    for case, _, plan in panels:
        print(f"{case}: n = {plan.switching_points} ({plan.status})")
    print(f"Fig. 4 written to {path}")
    return 0


def command_paper_fig5(args: argparse.Namespace) -> int:
    from piezod.planning.paper import TABLE1_CASES, fig5_grid, format_fig5
    from piezod.plotting import grid_figure, save_figure

    grid = fig5_grid()
    print(format_fig5(grid))
    case = TABLE1_CASES[0]
    title = f"Switching points n, y = x², x from {case.x_start:g} to {case.x_end:g}, m = {case.sectors}"
    path = save_figure(grid_figure(grid, title), args.out)
    print(f"Fig. 5 written to {path}")
    return 0


def register(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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
