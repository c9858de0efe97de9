"""Safe expressions: the grammar, what is refused and why, exact derivatives, both evaluators."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from piezod.errors import CurveError, ExpressionError
from piezod.planning import expressions as ex
from piezod.planning.curves import FunctionCurve


@pytest.mark.parametrize(
    ("text", "x", "expected"),
    [
        ("x**2", 3.0, 9.0),
        ("-x**2", 3.0, -9.0),  # unary minus binds looser than **
        ("2**-1", 0.0, 0.5),
        ("(1 + x) * (1 - x)", 0.5, 0.75),
        ("pi * e", 0.0, math.pi * math.e),
        ("1.5e-3 * x", 2.0, 3e-3),
        ("+x", 4.0, 4.0),
        ("sin(x)**3", 1.0, math.sin(1.0) ** 3),
        ("sqrt(abs(x)) + exp(log(2)) - atan(tan(0.5))", -4.0, 2.0 + 2.0 - 0.5),
        ("sinh(x) + cosh(x) - tanh(x) + asin(0.5) + acos(0.5)", 0.3, math.exp(0.3) - math.tanh(0.3) + math.pi / 2),
        ("x / 4 / 2", 8.0, 1.0),
        ("2**3**2", 0.0, 512.0),  # right-associative like Python
    ],
)
def test_grammar_evaluates_like_math(text: str, x: float, expected: float) -> None:
    tree = ex.parse(text)
    assert ex.compile_scalar(tree)(x) == pytest.approx(expected, rel=1e-14, abs=1e-15)
    assert ex.compile_array(tree)(np.array([x]))[0] == pytest.approx(expected, rel=1e-14, abs=1e-15)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("   ", "empty"),
        ("x +* 2", "syntax error"),
        ("(x", "syntax error"),
        ("x^2", "'\\^' is not a power"),
        ("y + 1", "unknown name 'y'"),
        ("sinx", "did you mean 'sin'"),
        ("__import__('os')", "unknown function"),
        ("x.real", "not allowed"),
        ("[x][0]", "not allowed"),
        ("x if x else 1", "not allowed"),
        ("lambda: 1", "not allowed"),
        ("x < 1", "not allowed"),
        ("x % 2", "not allowed"),
        ("x // 2", "not allowed"),
        ("~x", "not allowed"),
        ("not x", "not allowed"),
        ("sin(x, 1)", "exactly one argument"),
        ("sin()", "exactly one argument"),
        ("sin(x=1)", "exactly one argument"),
        ("sin(*x)", "exactly one argument"),
        ("sin", "sin is a function"),
        ("'x'", "is not a number"),
        ("True", "is not a number"),
        ("1j", "is not a number"),
        ("1e999", "too large"),
        ("1/0", "division by zero"),
        ("x/0", "division by zero in x / 0"),
        ("(-2)**x", "base ≤ 0 to a variable power"),
        ("log(-1)", "undefined"),
        ("sqrt(-1)", "undefined"),
        ("x" + " + x" * 200, "too long"),
        ("sin(" * 70 + "x" + ")" * 70, "nested too deeply"),
        ("x\x00", "cannot parse|syntax error"),
        ("open('/etc/passwd')", "unknown function"),
        ("exec('1')", "unknown function"),
        ("globals()", "unknown function"),
    ],
)
def test_bad_expressions_name_the_problem(text: str, message: str) -> None:
    with pytest.raises(ExpressionError, match=message):
        ex.derivative(ex.parse(text))  # what a curve does with its text


def test_an_expression_bomb_is_refused_before_anything_evaluates_it() -> None:
    """251 characters, sin( fifty deep: legal grammar, but its second derivative has 49 345 nodes, each evaluated
    at every sample (a check of x from 0 to 100 took 12 s of CPU)."""
    bomb = "sin(" * 50 + "x" + ")" * 50
    tree = ex.parse(bomb)
    first = ex.derivative(tree)  # 1 374 nodes: still fine
    with pytest.raises(ExpressionError, match=r"too complex: its derivative would have 49345 terms, more than 5000"):
        ex.derivative(first)
    with pytest.raises(ExpressionError, match="too complex"):
        FunctionCurve(bomb, 0.0, 100.0)
    ex.derivative(ex.derivative(ex.parse("sin(" * 12 + "x" + ")" * 12)))  # deep, but not a bomb


def test_the_variable_is_chosen_per_curve() -> None:
    assert ex.compile_scalar(ex.parse("t**2", "t"), "t")(3.0) == 9.0
    with pytest.raises(ExpressionError, match="unknown name 'x'.*the variable is 't'"):
        ex.parse("x + t", "t")


def test_non_string_is_refused() -> None:
    with pytest.raises(ExpressionError, match="must be a string"):
        ex.parse(42)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("text", "derivative"),
    [
        ("x**2", "2 * x"),
        ("sin(x)", "cos(x)"),
        ("sin(x)**3", "3 * sin(x)**2 * cos(x)"),
        ("exp(2*x)", "2 * exp(2 * x)"),
        ("abs(x)", "sign(x)"),
        ("5", "0"),
    ],
)
def test_symbolic_derivatives(text: str, derivative: str) -> None:
    assert ex.to_text(ex.derivative(ex.parse(text))) == derivative


def test_text_round_trip() -> None:
    for text in ("-x**2 + 3 * x / (1 + x)", "(x - 1)**(-2)", "sin(-x)", "2**x**0.5", "-(x + 1) * 2"):
        tree = ex.parse(text)
        assert ex.parse(ex.to_text(tree)) == tree


def test_scalar_evaluation_names_domain_errors() -> None:
    fn = ex.compile_scalar(ex.parse("sqrt(x - 1)"))
    with pytest.raises(CurveError, match="undefined at x = 0.5"):
        fn(0.5)
    with pytest.raises(CurveError, match="undefined at x = 0"):
        ex.compile_scalar(ex.parse("1/x"))(0.0)


def test_explain_undefined_points_at_the_innermost_culprit() -> None:
    grid = np.linspace(-1.0, 1.0, 5)
    assert ex.explain_undefined(ex.parse("x + 1"), grid) is None
    assert "sqrt(x - 0.5) is undefined at x = -1: its argument -1.5 is negative" in (
        ex.explain_undefined(ex.parse("2 * sqrt(x - 0.5)"), grid) or ""
    )
    assert "division by zero" in (ex.explain_undefined(ex.parse("1 / x"), grid) or "")
    assert "not positive" in (ex.explain_undefined(ex.parse("log(x)"), grid) or "")
    assert "outside [-1, 1]" in (ex.explain_undefined(ex.parse("asin(2*x)"), grid) or "")
    assert "negative base" in (ex.explain_undefined(ex.parse("x**0.5"), grid) or "")
    assert "overflows" in (ex.explain_undefined(ex.parse("exp(1000*x)"), grid) or "")


# --- property tests ------------------------------------------------------------------------------

_FUNCTIONS = ("sin", "cos", "atan", "exp", "tanh", "sinh", "sqrt", "log", "abs")


def _expressions() -> st.SearchStrategy[str]:
    leaves = st.one_of(
        st.just("x"),
        st.integers(-5, 5).map(str),
        st.floats(0.1, 3.0).map(lambda v: f"{v:.3g}"),
        st.just("pi"),
    )

    def extend(inner: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
        return st.one_of(
            st.tuples(inner, st.sampled_from(["+", "-", "*", "/"]), inner).map(lambda t: f"({t[0]} {t[1]} {t[2]})"),
            st.tuples(inner, st.integers(2, 3)).map(lambda t: f"({t[0]})**{t[1]}"),
            st.tuples(st.sampled_from(_FUNCTIONS), inner).map(lambda t: f"{t[0]}({t[1]})"),
            inner.map(lambda s: f"-{s}"),
        )

    return st.recursive(leaves, extend, max_leaves=8)


@settings(max_examples=300, deadline=None)
@given(text=_expressions(), x=st.floats(-3.0, 3.0))
@example(text="(x * abs(x))", x=7.967405959800142e-293)  # f'' jumps at 0: no finite difference there
def test_derivatives_match_finite_differences(text: str, x: float) -> None:
    try:
        tree = ex.parse(text)
    except ExpressionError:
        assume(False)  # a constant sub-expression was undefined, e.g. log(-2)
        return
    first = ex.derivative(tree)
    second = ex.derivative(first)
    f, d1, d2 = (ex.compile_array(n) for n in (tree, first, second))
    h = 1e-5 * max(1.0, abs(x))
    grid = np.array([x - 2 * h, x - h, x, x + h, x + 2 * h])
    with np.errstate(all="ignore"):
        values, slopes, curvature = f(grid), d1(grid), d2(grid)
    assume(np.all(np.isfinite(values)) and np.all(np.isfinite(slopes)) and np.all(np.isfinite(curvature)))
    assume(np.max(np.abs(values)) < 1e6 and np.max(np.abs(curvature)) < 1e6)
    # smooth across the stencil: no abs/sign kink inside it
    assume(np.ptp(np.sign(slopes)) == 0 or np.max(np.abs(slopes)) > 1e-3)
    central = (values[3] - values[1]) / (2 * h)
    tolerance = 1e-5 * (1 + abs(central)) + h * h * 10 * (1 + np.max(np.abs(curvature)))
    assume(abs(slopes[3] - slopes[1]) < 1e-2 * (1 + abs(slopes[2])))  # no kink between
    assert slopes[2] == pytest.approx(central, abs=tolerance)
    assume(abs(curvature[3] - curvature[1]) < 1e-2 * (1 + abs(curvature[2])))  # no kink of f'' either
    central2 = (slopes[3] - slopes[1]) / (2 * h)
    assert curvature[2] == pytest.approx(central2, abs=1e-4 * (1 + abs(central2)) + 1e-3)


@settings(max_examples=200, deadline=None)
@given(text=_expressions(), x=st.floats(-3.0, 3.0))
def test_scalar_and_array_evaluators_agree(text: str, x: float) -> None:
    try:
        tree = ex.parse(text)
    except ExpressionError:
        assume(False)
        return
    with np.errstate(all="ignore"):
        array_value = float(ex.compile_array(tree)(np.array([x]))[0])
    assume(math.isfinite(array_value))
    try:
        scalar_value = ex.compile_scalar(tree)(x)
    except CurveError:
        # math refuses what numpy lets through as an overflowing intermediate
        assume(False)
        return
    assert scalar_value == pytest.approx(array_value, rel=1e-12, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(text=st.text(max_size=60))
def test_arbitrary_text_raises_only_expression_errors(text: str) -> None:
    try:
        tree = ex.parse(text)
    except ExpressionError:
        return
    ex.derivative(tree)
