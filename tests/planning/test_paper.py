"""`piezod paper`: Table 1, Fig. 4 and Fig. 5 are planned afresh and drawn."""

from __future__ import annotations

import pytest

from piezod.planning.paper import (
    PUBLISHED_TABLE1,
    TABLE1_CASES,
    describe_trends,
    fig5_grid,
    format_fig5,
    format_table1,
    table1,
)
from piezod.planning.switching_leg import plan_switching_legs

from .checks import assert_valid_plan


def test_table1_matches_the_published_table() -> None:
    results = table1()
    for case, plan in results:
        assert_valid_plan(case.curve(), plan)
        assert plan.sector_sequence == PUBLISHED_TABLE1[case.label]
    text = format_table1(results)
    assert text.count("same as the paper") == 4
    assert "n = 36" in text and "n = 15" in text and "n = 38" in text and "n = 35" in text


def test_fig5_grid_is_what_the_planner_gives() -> None:
    grid = fig5_grid()
    assert len(grid) == 9
    case = TABLE1_CASES[0]
    for (alpha, epsilon), plan in grid.items():
        direct = plan_switching_legs(case.curve(), epsilon=epsilon, alpha_deg=alpha)
        assert plan.sector_sequence == direct.sector_sequence
        assert_valid_plan(case.curve(), plan)
    text = format_fig5(grid)
    assert "ε = 0.08" in text and "α =  90°" in text


def test_trend_wording_follows_the_numbers() -> None:
    grid = fig5_grid(alphas_deg=(90.0,), epsilons=(0.08, 0.1, 0.12))
    values = [grid[(90.0, e)].switching_points for e in (0.08, 0.1, 0.12)]
    line = describe_trends(grid)[0]
    if values[0] > values[1] > values[2]:
        assert "falls" in line
    else:
        assert "falls as" not in line


@pytest.mark.parametrize("figure", ["fig4", "fig5"])
def test_paper_figures_are_written(tmp_path, figure: str) -> None:  # type: ignore[no-untyped-def]
    from piezod.cli import main

    out = tmp_path / f"{figure}.png"
    assert main(["paper", figure, "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 20_000
