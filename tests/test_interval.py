"""Tests of :mod:`tubeplan.control.interval`, :mod:`~tubeplan.control.autodiff` and
:mod:`~tubeplan.control.enclosure`: rigorous interval enclosures of the Jacobians of f.

Oracles, none of them the code under test:

- exact rational arithmetic (:class:`fractions.Fraction`) for the rounding of ``+ - * /``, integer
  powers and ``sqrt``;
- closed-form ranges (``x^2``, ``tanh``, ``sin`` over its extrema, the paper's Jacobian);
- a point evaluator written here over the expression tree with Python's ``math``, which also
  says where an expression is undefined (a domain error with finite arguments);
- CasADi's Jacobian of ``Dynamics.f_function()`` at sampled points.
"""
from __future__ import annotations

import math
from fractions import Fraction

import casadi
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tubeplan.control import interval as iv
from tubeplan.control.enclosure import column_names, enclose, entry_name, jacobian_enclosure
from tubeplan.control.interval import Interval
from tubeplan.model.expr import Call, Name, Neg, Num, parse_expr
from tubeplan.model.mission import Dynamics

INF = math.inf

PAPER = Dynamics(
    position=("x", "y"), velocity=("v1", "v2"), input=("u1", "u2"),
    f_text=("0.25*x^2 + u1", "(0.1 - 0.1*exp(-x))/(1 + exp(-x)) + 0.25*y^2 + u2 + 0.1*u2^3"),
    disturbance_text=("0", "0"), disturbance_bound=0.25)
PAPER_LOWER = (-5.0, -5.0, -5.0, -5.0, -2.125, -2.125)
PAPER_UPPER = (5.0, 5.0, 5.0, 5.0, 2.125, 2.125)


def one_dimensional(text: str) -> Dynamics:
    """``v' = text`` for a robot with one position x, velocity v and input u."""
    return Dynamics(position=("x",), velocity=("v",), input=("u",), f_text=(text,),
                    disturbance_text=("0",), disturbance_bound=0.0)


def value_of(text: str, **box) -> tuple:
    return enclose(text, box, budget=1).value


def assert_encloses(result: tuple, lo: float, hi: float, tol: float = 1e-12) -> None:
    """``result`` contains ``[lo, hi]`` and exceeds it by at most ``tol`` (relative) each side."""
    scale = tol * (1.0 + max(abs(lo), abs(hi)))
    assert result[0] <= lo and result[1] >= hi, (result, lo, hi)
    assert result[0] >= lo - scale and result[1] <= hi + scale, (result, lo, hi)


# -- CasADi oracle -------------------------------------------------------------------------------


def casadi_jacobians(dynamics: Dynamics, points: np.ndarray) -> np.ndarray:
    """The Jacobians ``df/d(chi, v, u)`` at each row of ``points`` (N x 3n): an N x n x 3n array."""
    n = dynamics.n
    w = casadi.SX.sym("w", 3 * n)
    f = dynamics.f_function()(w[:n], w[n:2 * n], w[2 * n:])
    jac = casadi.Function("J", [w], [casadi.jacobian(f, w)])
    count = len(points)
    stacked = np.array(jac.map(count)(points.T))  # n x (3n * count), one block per point
    return stacked.reshape(n, count, 3 * n).transpose(1, 0, 2)


def sample_points(lower, upper, count: int, seed: int = 0) -> np.ndarray:
    """``count`` uniform points of the box, plus all its corners and its centre."""
    lower, upper = np.array(lower, dtype=float), np.array(upper, dtype=float)
    rng = np.random.default_rng(seed)
    uniform = lower + (upper - lower) * rng.random((count, len(lower)))
    bits = np.array(np.meshgrid(*[[0, 1]] * len(lower), indexing="ij")).reshape(len(lower), -1).T
    corners = np.where(bits == 1, upper, lower)
    return np.vstack([uniform, corners, (lower + upper) / 2])


# -- a point evaluator over the tree, with Python's math --------------------------------------


class Undefined(Exception):
    """The expression is not defined at the point (a domain error with finite arguments)."""


class NoClaim(Exception):
    """An intermediate overflowed or is not a number: the point says nothing."""


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise NoClaim
    return value


def point_value(node, env) -> float:
    """The value of the tree at a point, by the real-number definitions of each operation."""
    try:
        return _finite(_point(node, env))
    except OverflowError:
        raise NoClaim from None


def _point(node, env) -> float:
    if isinstance(node, Num):
        return _finite(node.value)
    if isinstance(node, Name):
        return env[node.id] if node.id in env else math.pi
    if isinstance(node, Neg):
        return -_point(node.operand, env)
    if isinstance(node, Call):
        args = [_point(a, env) for a in node.args]
        name, x = node.function, args[0]
        if name == "log" and x <= 0 or name == "sqrt" and x < 0:
            raise Undefined
        if name == "tan" and math.cos(x) == 0:
            raise Undefined
        function = {"exp": math.exp, "log": math.log, "sqrt": math.sqrt, "sin": math.sin,
                    "cos": math.cos, "tan": math.tan, "tanh": math.tanh, "abs": abs, "min": min,
                    "max": max, "atan2": math.atan2}[name]
        return _finite(function(*args))
    a, b = _point(node.left, env), _point(node.right, env)
    if node.op == "+":
        return _finite(a + b)
    if node.op == "-":
        return _finite(a - b)
    if node.op == "*":
        return _finite(a * b)
    if node.op == "/":
        if b == 0:
            raise Undefined
        return _finite(a / b)
    if a < 0 and b != math.floor(b) or a == 0 and b < 0:
        raise Undefined
    return _finite(math.pow(a, b))


# ------------------------------------------------------------------------------------------------
# Rounding: every operation encloses the exact result (Fraction oracle)

FINITE = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
SMALL = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False, allow_infinity=False)


@st.composite
def intervals_with_point(draw, elements=FINITE):
    a, b = sorted((draw(elements), draw(elements)))
    t = draw(st.sampled_from([0.0, 1.0, 0.5]) | st.floats(0.0, 1.0))
    p = min(max(a + (b - a) * t, a), b)
    return Interval(a, b), p


def inside_exactly(result: Interval, exact: Fraction) -> bool:
    """``lo <= exact <= hi`` in exact arithmetic (an infinite end bounds everything on its side)."""
    lo, hi = float(result.lo), float(result.hi)
    return (lo == -INF or Fraction(lo) <= exact) and (hi == INF or exact <= Fraction(hi))


@settings(max_examples=300, deadline=None)
@given(intervals_with_point(), intervals_with_point(), st.sampled_from(["+", "-", "*", "/"]))
def test_arithmetic_encloses_the_exact_result(xa, yb, op):
    (x, a), (y, b) = xa, yb
    fa, fb = Fraction(a), Fraction(b)
    if op == "+":
        result, exact = x + y, fa + fb
    elif op == "-":
        result, exact = x - y, fa - fb
    elif op == "*":
        result, exact = x * y, fa * fb
    else:
        result = x / y
        if y.lo <= 0 <= y.hi:
            assert bool(result.undefined) and result.lo == -INF and result.hi == INF
            return
        exact = fa / fb
    assert inside_exactly(result, exact)


@settings(max_examples=200, deadline=None)
@given(intervals_with_point(SMALL), st.integers(-6, 9))
def test_integer_powers_enclose_the_exact_result(xa, k):
    x, a = xa
    result = x ** k
    if k < 0 and x.lo <= 0 <= x.hi:
        assert bool(result.undefined)
        return
    assert inside_exactly(result, Fraction(a) ** k)
    if k % 2 == 0:
        assert result.lo >= 0


@settings(max_examples=200, deadline=None)
@given(intervals_with_point(st.floats(0.0, 1e6)))
def test_sqrt_encloses_the_exact_result(xa):
    x, a = xa
    result = iv.sqrt(x)
    assert result.lo >= 0
    assert Fraction(float(result.lo)) ** 2 <= Fraction(a) <= Fraction(float(result.hi)) ** 2


def test_exact_constants_stay_exact():
    third = Interval.point(1.0) / Interval.point(3.0)
    assert Fraction(float(third.lo)) < Fraction(1, 3) < Fraction(float(third.hi))
    assert math.nextafter(float(third.lo), INF) == float(third.hi)
    two = Interval.point(0.5) * 4
    assert float(two.lo) == float(two.hi) == 2.0
    eight = Interval.point(2.0) ** 3
    assert float(eight.lo) == float(eight.hi) == 8.0


# ------------------------------------------------------------------------------------------------
# Known enclosures


def test_square_on_an_interval_containing_zero():
    assert_encloses(value_of("x^2", x=(-1.0, 2.0)), 0.0, 4.0)
    assert value_of("x^2", x=(-1.0, 2.0))[0] == 0.0
    # the product x*x does not know its factors are equal: the classical overestimate
    assert_encloses(value_of("x*x", x=(-1.0, 2.0)), -2.0, 4.0)
    assert_encloses(value_of("x^3", x=(-1.0, 2.0)), -1.0, 8.0)
    assert_encloses(value_of("x^-2", x=(1.0, 2.0)), 0.25, 1.0)


@pytest.mark.parametrize("text, lo, hi", [
    ("tanh(x)", math.tanh(-1.0), math.tanh(2.0)),
    ("exp(x)", math.exp(-1.0), math.exp(2.0)),
    ("log(x + 2)", 0.0, math.log(4.0)),
    ("sqrt(x + 1)", 0.0, math.sqrt(3.0)),
    ("atan2(x + 2, 1)", math.atan2(1.0, 1.0), math.atan2(4.0, 1.0)),
    ("tan(x/2)", math.tan(-0.5), math.tan(1.0)),
    ("(x + 1)^1.5", 0.0, 3.0 ** 1.5),
    ("2^x", 0.5, 4.0),
])
def test_monotone_functions_are_tight(text, lo, hi):
    assert_encloses(value_of(text, x=(-1.0, 2.0)), lo, hi)


def test_products_and_quotients():
    assert_encloses(value_of("x*y", x=(-1.0, 2.0), y=(-3.0, 4.0)), -6.0, 8.0)
    assert_encloses(value_of("x/y", x=(1.0, 2.0), y=(4.0, 8.0)), 0.125, 0.5)
    assert_encloses(value_of("x/y", x=(-1.0, 2.0), y=(-8.0, -4.0)), -0.5, 0.25)


@pytest.mark.parametrize("text, a, b, lo, hi", [
    ("sin(x)", 0.0, 3.0, 0.0, 1.0),  # contains pi/2
    ("sin(x)", 4.0, 5.0, -1.0, math.sin(4.0)),  # contains 3pi/2
    ("sin(x)", -0.5, 0.5, math.sin(-0.5), math.sin(0.5)),
    ("sin(x)", 1.0, 8.0, -1.0, 1.0),  # longer than a period
    ("cos(x)", -1.0, 4.0, -1.0, 1.0),  # contains 0 and pi
    ("cos(x)", 1.0, 2.0, math.cos(2.0), math.cos(1.0)),
    ("cos(x)", 3.0, 3.5, -1.0, math.cos(3.5)),
    ("cos(x)", 100.0, 100.5, math.cos(100.0), math.cos(100.5)),  # far from 0: 100 ~ 15.9 periods
])
def test_sin_and_cos_find_their_extrema(text, a, b, lo, hi):
    assert_encloses(value_of(text, x=(a, b)), lo, hi)


def test_abs_min_max():
    assert value_of("abs(x)", x=(-3.0, 2.0)) == (0.0, 3.0)
    assert value_of("abs(x)", x=(-3.0, -2.0)) == (2.0, 3.0)
    assert value_of("min(x, y)", x=(-1.0, 2.0), y=(0.0, 1.0)) == (-1.0, 1.0)
    assert value_of("max(x, y)", x=(-1.0, 2.0), y=(0.0, 1.0)) == (0.0, 2.0)


def test_derivatives_of_known_functions():
    grad = enclose("x^2", {"x": (-1.0, 2.0)}, budget=1).gradient
    assert_encloses(grad["x"], -2.0, 4.0)
    grad = enclose("sin(x)", {"x": (0.0, 1.0)}, budget=1).gradient
    assert_encloses(grad["x"], math.cos(1.0), 1.0)
    grad = enclose("x*y", {"x": (1.0, 2.0), "y": (3.0, 5.0)}, budget=1).gradient
    assert grad["x"] == (3.0, 5.0) and grad["y"] == (1.0, 2.0)
    grad = enclose("tanh(x)", {"x": (0.0, 1.0)}, budget=1).gradient
    assert_encloses(grad["x"], 1.0 - math.tanh(1.0) ** 2, 1.0)
    grad = enclose("atan2(y, x)", {"x": (1.0, 2.0), "y": (1.0, 2.0)}).gradient
    assert_encloses(grad["x"], -0.5, -0.2, tol=0.01)  # -y / (x^2 + y^2) on [1, 2]^2


def test_clarke_gradients_of_abs_min_max():
    assert enclose("abs(x)", {"x": (-1.0, 2.0)}).gradient["x"] == (-1.0, 1.0)
    assert enclose("abs(x)", {"x": (-1.0, 2.0)}, budget=1).gradient["x"] == (-1.0, 1.0)
    assert enclose("abs(x - v)", {"x": (0.0, 1.0), "v": (0.0, 1.0)}, budget=1).gradient == {
        "x": (-1.0, 1.0), "v": (-1.0, 1.0)}
    assert enclose("abs(x)", {"x": (1.0, 2.0)}, budget=1).gradient["x"] == (1.0, 1.0)
    assert enclose("abs(x)", {"x": (-2.0, -1.0)}, budget=1).gradient["x"] == (-1.0, -1.0)
    tie = enclose("min(x, y)", {"x": (0.0, 1.0), "y": (0.5, 2.0)}, budget=1).gradient
    assert tie == {"x": (0.0, 1.0), "y": (0.0, 1.0)}
    apart = enclose("max(x, y)", {"x": (0.0, 1.0), "y": (1.5, 2.0)}, budget=1).gradient
    assert apart == {"x": (0.0, 0.0), "y": (1.0, 1.0)}


def test_subdivision_tightens_and_stays_sound():
    box = {"x": (-3.0, 3.0)}
    coarse = enclose("x*x - 2*x", box, budget=1).value
    fine = enclose("x*x - 2*x", box, budget=4096).value
    assert_encloses(fine, -1.0, 15.0, tol=0.01)  # (x - 1)^2 - 1 on [-3, 3]
    assert coarse[0] <= fine[0] and fine[1] <= coarse[1]


# ------------------------------------------------------------------------------------------------
# Undefined cases come out unbounded


def test_log_of_an_interval_reaching_zero_is_unbounded():
    assert not iv.log(Interval(0.0, 1.0)).all_finite
    result = enclose("log(x)", {"x": (0.0, 1.0)})
    assert result.undefined and result.value == (-INF, INF) and result.gradient["x"] == (-INF, INF)
    assert "log" in result.reasons[None]
    # defined on [0.5, 1]: then finite
    assert enclose("log(x)", {"x": (0.5, 1.0)}).finite
    # undefined parts are never made finite again
    assert value_of("exp(log(x))", x=(0.0, 1.0)) == (-INF, INF)
    assert value_of("sin(log(x))", x=(-1.0, 1.0)) == (-INF, INF)
    assert value_of("tanh(1/x)", x=(-1.0, 1.0)) == (-INF, INF)


def test_division_by_an_interval_containing_zero_is_unbounded():
    result = Interval(1.0, 2.0) / Interval(-1.0, 1.0)
    assert result.lo == -INF and result.hi == INF
    assert value_of("1/x", x=(0.0, 1.0)) == (-INF, INF)
    assert value_of("x^-1", x=(-1.0, 1.0)) == (-INF, INF)
    assert value_of("(x - 1)^0.5", x=(0.0, 2.0)) == (-INF, INF)
    assert value_of("x^-0.5", x=(0.0, 1.0)) == (-INF, INF)  # 0^-0.5 is not a real number
    assert value_of("x^y", x=(0.0, 1.0), y=(-1.0, 1.0)) == (-INF, INF)
    assert_encloses(value_of("x^y", x=(0.0, 1.0), y=(1.0, 2.0)), 0.0, 1.0)
    assert value_of("tan(x)", x=(1.0, 2.0)) == (-INF, INF)


def test_sqrt_is_finite_at_zero_but_its_derivative_is_not():
    result = enclose("sqrt(x)", {"x": (0.0, 1.0)})
    assert_encloses(result.value, 0.0, 1.0)
    assert result.gradient["x"][1] == INF
    assert "sqrt" in result.reasons["x"]
    assert enclose("sqrt(x)", {"x": (0.25, 1.0)}, budget=1).finite


def test_atan2_across_its_branch_cut_has_unbounded_derivatives():
    result = enclose("atan2(y, x)", {"x": (-2.0, -1.0), "y": (-1.0, 1.0)})
    assert result.value[0] <= -math.pi and result.value[1] >= math.pi
    assert result.gradient["x"] == (-INF, INF) and result.gradient["y"] == (-INF, INF)
    assert "branch cut" in result.reasons["x"]
    # in the upper half plane it is smooth
    assert enclose("atan2(y, x)", {"x": (-2.0, -1.0), "y": (0.5, 1.0)}).finite


def test_unbounded_jacobian_entries_are_listed_with_a_reason():
    dynamics = Dynamics(position=("x", "y"), velocity=("v1", "v2"), input=("u1", "u2"),
                        f_text=("sqrt(x) + u1", "u2 + 1"), disturbance_text=("0", "0"),
                        disturbance_bound=0.0)
    enclosure = jacobian_enclosure(dynamics, (0, 0, 0, 0, 0, 0), (1, 1, 1, 1, 1, 1))
    assert not enclosure.finite
    entries = enclosure.unbounded_entries()
    assert [(e.i, e.j) for e in entries] == [(0, 0)]
    assert "sqrt" in entries[0].reason and "v1'" in entries[0].reason
    assert enclosure.lo[0][4] == enclosure.hi[0][4] == 1.0


def test_a_row_undefined_somewhere_is_unbounded_throughout():
    enclosure = jacobian_enclosure(one_dimensional("u + log(x)"), (-1, 0, 0), (1, 1, 1))
    assert enclosure.lo == ((-INF, -INF, -INF),) and enclosure.hi == ((INF, INF, INF),)
    assert all("log" in e.reason for e in enclosure.unbounded_entries())
    assert enclosure.values == ((-INF, INF),)


# ------------------------------------------------------------------------------------------------
# Constant entries are exact points


def test_constant_entries_are_exact_points():
    enclosure = jacobian_enclosure(one_dimensional("2*x - u/4 + 3"), (-1, -1, -1), (1, 1, 1))
    assert enclosure.lo == ((2.0, 0.0, -0.25),) and enclosure.hi == enclosure.lo
    enclosure = jacobian_enclosure(one_dimensional("-(u + v) + sin(x)"), (-1, -1, -1), (1, 1, 1))
    assert enclosure.lo[0][1:] == (-1.0, -1.0) and enclosure.hi[0][1:] == (-1.0, -1.0)
    assert enclosure.lo[0][0] < enclosure.hi[0][0]


# ------------------------------------------------------------------------------------------------
# The paper's dynamics

SECH2 = 1.0 / math.cosh(2.5) ** 2


def test_paper_enclosure_is_sound_and_tight():
    enclosure = jacobian_enclosure(PAPER, PAPER_LOWER, PAPER_UPPER)
    assert enclosure.lower == PAPER_LOWER and enclosure.upper == PAPER_UPPER
    assert enclosure.finite and enclosure.unbounded_entries() == ()
    assert enclosure.boxes >= 2 * 4096
    lo, hi = np.array(enclosure.lo), np.array(enclosure.hi)
    true = {(0, 0): (-2.5, 2.5), (1, 0): (0.05 * SECH2, 0.05), (1, 1): (-2.5, 2.5),
            (1, 5): (1.0, 1.0 + 0.3 * 2.125 ** 2)}
    for (i, j), (a, b) in true.items():
        assert lo[i, j] <= a and hi[i, j] >= b, (i, j, lo[i, j], hi[i, j])
        slack = 0.02 * (b - a)  # within 2% of the true range on either side
        assert lo[i, j] >= a - slack and hi[i, j] <= b + slack, (i, j, lo[i, j], hi[i, j])
    assert lo[1, 0] >= 0.0 and hi[1, 0] <= 0.0505
    constant = np.zeros((2, 6))
    constant[0, 4] = 1.0
    for i in range(2):
        for j in range(6):
            if (i, j) not in true:
                assert lo[i, j] == hi[i, j] == constant[i, j], (i, j)


def test_paper_enclosure_contains_sampled_jacobians():
    enclosure = jacobian_enclosure(PAPER, PAPER_LOWER, PAPER_UPPER)
    points = sample_points(PAPER_LOWER, PAPER_UPPER, 5000)
    jacobians = casadi_jacobians(PAPER, points)
    lo, hi = np.array(enclosure.lo), np.array(enclosure.hi)
    assert np.all(lo <= jacobians) and np.all(jacobians <= hi)
    assert all(enclosure.contains(J) for J in jacobians[:200])
    # and it is attained: the sampled extremes come close to the enclosure's ends
    assert np.max(jacobians[:, 1, 5]) > hi[1, 5] - 1e-9


def test_enclosure_helpers():
    enclosure = jacobian_enclosure(PAPER, PAPER_LOWER, PAPER_UPPER, budget=64)
    assert entry_name(PAPER, 1, 1) == "d(v2')/d(y)"
    assert entry_name(PAPER, 0, 4) == "d(v1')/d(u1)"
    assert column_names(PAPER) == ("x", "y", "v1", "v2", "u1", "u2")
    widths = enclosure.widths
    assert len(widths) == 2 and len(widths[0]) == 6 and widths[0][4] == 0.0
    assert not enclosure.contains(np.full((2, 6), 10.0))
    assert enclosure.contains(np.array(enclosure.lo))
    with pytest.raises(ValueError):
        enclosure.contains(np.zeros((6, 2)))
    with pytest.raises(ValueError):
        jacobian_enclosure(PAPER, PAPER_UPPER, PAPER_LOWER)
    with pytest.raises(ValueError):
        jacobian_enclosure(PAPER, PAPER_LOWER[:4], PAPER_UPPER[:4])
    with pytest.raises(ValueError):
        jacobian_enclosure(PAPER, PAPER_LOWER, PAPER_UPPER, budget=0)


# ------------------------------------------------------------------------------------------------
# Random expressions: every sampled value and Jacobian lies inside the enclosure

NUMBERS = st.floats(0.1, 3.0).map(lambda c: repr(round(c, 2)))
LEAVES = st.sampled_from(["x", "v", "u", "x", "v", "u", "pi"]) | NUMBERS
UNARY = ["exp", "log", "sqrt", "sin", "cos", "tan", "tanh", "abs", "-"]
EXPONENTS = ["2", "3", "4", "-1", "-2", "0", "1", "0.5", "1.5", "(1/3)", "-0.5"]


def _grow(children):
    unary = st.tuples(st.sampled_from(UNARY), children).map(
        lambda t: f"-({t[1]})" if t[0] == "-" else f"{t[0]}({t[1]})")
    binary = st.tuples(st.sampled_from(["+", "-", "*", "/"]), children, children).map(
        lambda t: f"({t[1]}) {t[0]} ({t[2]})")
    calls = st.tuples(st.sampled_from(["min", "max", "atan2"]), children, children).map(
        lambda t: f"{t[0]}({t[1]}, {t[2]})")
    powers = st.tuples(children, st.sampled_from(EXPONENTS)).map(lambda t: f"({t[0]})^{t[1]}")
    general = st.tuples(children, children).map(lambda t: f"({t[0]})^({t[1]})")
    return unary | binary | binary | calls | powers | general


EXPRESSIONS = st.recursive(LEAVES, _grow, max_leaves=6)


@st.composite
def boxes(draw):
    lower, upper = [], []
    for _ in range(3):
        lo = draw(st.floats(-3.0, 3.0))
        width = draw(st.sampled_from([0.0, 0.5]) | st.floats(0.0, 3.0))
        lower.append(lo)
        upper.append(lo + width)
    return tuple(lower), tuple(upper)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(EXPRESSIONS, boxes(), st.sampled_from([1, 8, 64]))
def test_random_expressions_are_enclosed(text, box, budget):
    lower, upper = box
    dynamics = one_dimensional(text)
    enclosure = jacobian_enclosure(dynamics, lower, upper, budget=budget)
    points = sample_points(lower, upper, 150, seed=len(text))
    tree = parse_expr(text)
    (value_lo, value_hi), = enclosure.values
    undefined_somewhere = False
    for point in points:
        env = dict(zip(("x", "v", "u"), map(float, point)))
        try:
            value = point_value(tree, env)
        except Undefined:
            undefined_somewhere = True
            continue
        except NoClaim:
            continue
        tol = 1e-12 * (1.0 + abs(value))
        assert value_lo - tol <= value <= value_hi + tol, (text, env, value, enclosure.values)
    if undefined_somewhere:
        assert enclosure.values == ((-INF, INF),), (text, enclosure.values)
        assert len(enclosure.unbounded_entries()) == 3
    lo, hi = np.array(enclosure.lo)[0], np.array(enclosure.hi)[0]
    jacobians = casadi_jacobians(dynamics, points)[:, 0, :]
    finite = np.isfinite(jacobians)
    tol = 1e-9 * (1.0 + np.abs(np.where(finite, jacobians, 0.0)))
    inside = (lo - tol <= jacobians) & (jacobians <= hi + tol)
    bad = finite & ~inside
    assert not bad.any(), (text, points[bad.any(axis=1)][:3], jacobians[bad.any(axis=1)][:3], lo, hi)


@settings(max_examples=60, deadline=None)
@given(st.floats(-20.0, 20.0), st.floats(0.0, 8.0), st.sampled_from(["sin", "cos", "tanh", "atan2"]))
def test_library_functions_enclose_dense_samples(a, width, name):
    b = a + width
    grid = np.linspace(a, b, 2001)
    if name == "atan2":
        result = iv.atan2(Interval(a, b), Interval(1.0, 2.0))
        values = np.concatenate([np.arctan2(grid, 1.0), np.arctan2(grid, 2.0)])
    else:
        result = getattr(iv, name)(Interval(a, b))
        values = getattr(np, name)(grid)
    assert np.all((result.lo <= values) & (values <= result.hi))
    # tight: within the sampling error of the true range
    step = width / 2000
    assert result.lo >= values.min() - step - 1e-12 and result.hi <= values.max() + step + 1e-12


def test_vectorised_intervals_broadcast_constants():
    x = Interval(np.array([-1.0, 0.0, 1.0]), np.array([0.0, 1.0, 2.0]))
    y = 2 * x + 1
    assert y.shape == (3,)
    assert np.all(y.lo <= np.array([-1.0, 1.0, 3.0])) and np.all(y.hi >= np.array([1.0, 3.0, 5.0]))
    z = iv.log(x)
    assert list(z.undefined) == [True, True, False]
    with pytest.raises(ValueError):
        Interval(1.0, 0.0)
