"""Time robustness (docs/mitl.md, "Time robustness"): known answers, and brute force over shifted runs.

The oracle moves the arrivals over a grid finer than every breakpoint and asks the reference
evaluator for the verdict on each perturbed lasso; the module under test decides from the
breakpoints (uniform shift) or from a search of the automaton (per-leg delays).
"""
from __future__ import annotations

import math
from fractions import Fraction

import pytest
from helpers import BOUNDS, DURATIONS, formula_strategy, interval_strategy
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeplan.errors import InputError
from tubeplan.evaluator import truth_at
from tubeplan.mitl import Always, And, Eventually, Interval, Next, Not, Prop, Until, format_formula, parse
from tubeplan.robustness import TimeRobustness, uniform_robustness
from tubeplan.run import Run, RunStep

F = Fraction
INF = math.inf
PAPER_SPEC = "G !obs & F[6,12] goal1 & F[20,30] goal2"


def make_run(prefix, cycle, period) -> Run:
    """``prefix``/``cycle``: lists of (state, time, labels) with decimal-string times."""
    steps = lambda items: tuple(RunStep(s, F(t), frozenset(labels)) for s, t, labels in items)
    return Run(True, steps(prefix), steps(cycle), F(period))


def paper_run() -> Run:
    """The plan ``synth`` finds for missions/paper-feasible.yaml: goal1 at 6.3 s, then R11 (goal2) every second."""
    return make_run([("R1", "0", []), ("R1", "1", []), ("R3", "3.9", []), ("R5", "6.3", ["goal1"])],
                    [("R11", "10.7", ["goal2"])], "1")


def seconds(value) -> TimeRobustness:
    return TimeRobustness(*(INF if v == "inf" else F(v) for v in value))


# ---------------------------------------------------------------------------------------------
# uniform shift: known answers


@pytest.mark.parametrize("formula, expected", [
    # the first goal2 arrival (10.7 s) may move to 30 s; no earlier shift leaves the window empty
    ("F[20,30] goal2", ("inf", "19.3")),
    # the only goal1 arrival (6.3 s) may move to 12 s, or back to 6 s
    ("F[6,12] goal1", ("0.3", "5.7")),
    (PAPER_SPEC, ("0.3", "5.7")),
    ("G !obs", ("inf", "inf")),
    ("F goal2", ("inf", "inf")),
    # violated: goal1 never arrives in [6, 6.2]; 0.1 s to 0.3 s earlier it does, later never
    ("F[6,6.2] goal1", ("0.1", "inf")),
])
def test_uniform_shift_on_the_papers_plan(formula, expected):
    assert uniform_robustness(parse(formula), paper_run()) == seconds(expected)


def test_to_dict_writes_exact_decimals_and_inf():
    assert uniform_robustness(parse("F[20,30] goal2"), paper_run()).to_dict() == {"left": "inf", "right": 19.3}
    assert TimeRobustness(F(0), F(3, 2)).to_dict() == {"left": 0, "right": 1.5}


def test_an_earlier_shift_must_keep_the_first_leg_positive():
    run = make_run([("A", "0", []), ("B", "1", ["goal"])], [("C", "5", [])], "1")
    # goal arrives 1 s after the start: 0.5 s earlier it is in [0, 0.5]
    assert uniform_robustness(parse("F[0,0.5] goal"), run) == seconds(("0.5", "inf"))
    # only a shift of -1 s (an arrival at the start's time, not admissible) would put it in [0, 0]
    assert uniform_robustness(parse("F[0,0] goal"), run) == seconds(("inf", "inf"))
    assert uniform_robustness(parse("X(0,1] goal"), run) == seconds(("inf", "0"))


def test_a_window_end_that_is_reached_exactly():
    run = make_run([("A", "0", [])], [("B", "5", ["goal"])], "10")
    # goal at exactly 5 s: any later shift leaves [0,5], any earlier one keeps it
    assert uniform_robustness(parse("F[0,5] goal"), run) == seconds(("inf", "0"))
    # an open end: goal at 5 s is outside [0,5), and any earlier shift brings it in
    assert uniform_robustness(parse("F[0,5) goal"), run) == seconds(("0", "inf"))


def test_a_nested_activation_shifts_only_what_follows_it():
    # requests at 2 s (served at 5 s: 3 s later) and every 10 s from 12 s on (served 4 s later)
    run = make_run([("home", "0", []), ("req", "2", ["req"]), ("srv", "5", ["srv"])],
                   [("req", "12", ["req"]), ("srv", "16", ["srv"]), ("park", "18", [])], "10")
    spec = parse("G (req -> F[0,4] srv)")
    assert uniform_robustness(spec, run) == seconds(("inf", "inf"))
    inner = parse("req -> F[0,4] srv")
    assert uniform_robustness(inner, run, 1) == seconds(("inf", "1"))
    assert uniform_robustness(inner, run, 3) == seconds(("inf", "0"))
    # position 6 is position 3 one period later
    assert uniform_robustness(inner, run, 6) == uniform_robustness(inner, run, 3)


def test_a_run_file_without_a_run_is_refused():
    with pytest.raises(InputError, match="holds no run"):
        uniform_robustness(parse("F p"), Run(False))


# ---------------------------------------------------------------------------------------------
# uniform shift against a grid of shifts

HALF = F(1, 2)  # every time and bound the strategies draw is a multiple of it, so is every breakpoint
GRID = HALF / 4


@st.composite
def runs(draw):
    n_prefix = draw(st.integers(0, 3))
    n_cycle = draw(st.integers(1, 3))
    labels = st.sampled_from([frozenset(), *map(frozenset, ["p", "q", "r", "p", "q", "pq", "pr", "qr", "pqr"])])
    time, steps = F(0), []
    for k in range(n_prefix + n_cycle):
        if k:
            time += draw(st.sampled_from(DURATIONS))
        steps.append(RunStep(f"s{k}", time, draw(labels)))
    period = steps[-1].time - steps[n_prefix].time + draw(st.sampled_from(DURATIONS))
    return Run(True, tuple(steps[:n_prefix]), tuple(steps[n_prefix:]), period)


# a timed operator with a bounded window on top most of the time: the formulas of the shared
# strategy are mostly untimed or unbounded, and keep their verdict under every shift
_bounded = st.builds(lambda lo, width, lo_closed, hi_closed: Interval(lo, lo + width, lo_closed, hi_closed),
                     st.sampled_from(BOUNDS), st.sampled_from([F(0), F(1, 2), F(1), F(2), F(3)]),
                     st.booleans(), st.booleans())
_windows = st.one_of(_bounded, _bounded, interval_strategy())
_props = st.sampled_from("pqr").map(Prop)
_args = st.one_of(_props, _props, _props.map(Not), formula_strategy(1))
_timed = st.one_of(
    st.builds(Eventually, _windows, _args),
    st.builds(Always, _windows, _args),
    st.builds(Until, _windows, _args, _args),
    st.builds(Next, _windows, _args),
)
formulas = st.one_of(_timed, _timed.map(Not), st.builds(And, _timed, _timed), formula_strategy(2))


def shifted_run(run: Run, i: int, shift: dict) -> Run:
    """``run`` with position ``k`` moved by ``shift(k)`` seconds, for a shift constant from position ``N`` on.

    The positions up to the first repetition of the cycle that starts after N are written out, so
    that the cycle of the new lasso moves as a whole.
    """
    P, L = len(run.prefix), len(run.cycle)
    last = max(shift, default=0)
    m = max(0, -(-(last + 1 - P) // L))
    n = P + m * L  # the new prefix's length: every position with its own shift is in it
    steps = []
    for k in range(n + L):
        state, t, labels = run.position(k)
        steps.append(RunStep(state, t + shift.get(min(k, last), F(0)), labels))
    return Run(True, tuple(steps[:n]), tuple(steps[n:]), run.period)


def grid_first_change(formula, run, i, direction: int, limit: Fraction):
    """The first shift on the grid, moving away from 0 in ``direction``, that changes the verdict at ``i``."""
    kept = truth_at(formula, run, i)
    d = GRID
    while d < limit:
        if truth_at(formula, shifted_run(run, i, {i + 1: direction * d}), i) != kept:
            return d
        d += GRID
    return None


def grid_value(first):
    """The robustness the grid shows: the change at ``first`` is at most a grid step past a breakpoint."""
    return INF if first is None else HALF * math.floor(first / HALF)


@settings(max_examples=200, deadline=None)
@given(runs(), formulas, st.integers(0, 5))
def test_uniform_shift_agrees_with_a_grid_of_shifts(run, formula, position):
    i = position % (len(run.prefix) + len(run.cycle))
    leg = run.time(i + 1) - run.time(i)
    found = uniform_robustness(formula, run, i)
    # past the largest bound (6 s) of the strategy no comparison changes any more
    assert found.right == grid_value(grid_first_change(formula, run, i, +1, F(7))), format_formula(formula)
    assert found.left == grid_value(grid_first_change(formula, run, i, -1, leg)), format_formula(formula)
