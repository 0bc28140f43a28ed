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
from hypothesis import given, reject, settings
from hypothesis import strategies as st

from tubeplan.core.errors import InputError
from tubeplan.logic.evaluator import truth_at
from tubeplan.logic.legsearch import RobustnessLimitError
from tubeplan.logic.robustness import (
    TimeRobustness,
    _least_ticks,
    _ticks_of,
    _unit,
    per_leg_right_at_least,
    per_leg_robustness,
    uniform_robustness,
)
from tubeplan.model.mitl import (
    Always,
    And,
    Const,
    Eventually,
    Iff,
    Implies,
    Interval,
    Next,
    Not,
    Or,
    Prop,
    Until,
    format_formula,
    parse,
)
from tubeplan.model.run import Run, RunStep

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
# bounded response, whose robustness per leg is often below the uniform one
_response = st.builds(lambda a, window, b: Always(Interval(), Implies(a, Eventually(window, b))), _props, _bounded, _props)
formulas = st.one_of(_timed, _timed.map(Not), st.builds(And, _timed, _timed), _response, formula_strategy(2))
# shapes of two timed operators over literals, every interval kind
_literals = st.one_of(_props, _props.map(Not))
_nested = st.one_of(
    st.builds(Until, _windows, _literals, _literals),
    st.builds(lambda w, a, b: Not(Until(w, a, b)), _windows, _literals, _literals),
    st.builds(lambda w, v, a, b: Eventually(w, And(a, Next(v, b))), _windows, _windows, _literals, _literals),
    st.builds(lambda w, v, a, b: Until(w, a, Always(v, b)), _windows, _windows, _literals, _literals),
    st.builds(lambda w, v, a, b: Always(w, Or(a, Eventually(v, b))), _windows, _windows, _literals, _literals),
)


@st.composite
def biased_runs(draw):
    """The lassos of ``runs`` with each proposition held everywhere, nowhere or as drawn: a literal
    that no later position meets leaves obligations that nothing discharges."""
    run = draw(runs())
    always = draw(st.frozensets(st.sampled_from("pqr")))
    never = draw(st.frozensets(st.sampled_from("pqr"))) - always
    biased = lambda labels: frozenset((labels | always) - never)
    steps = lambda items: tuple(RunStep(x.state, x.time, biased(x.labels)) for x in items)
    return Run(True, steps(run.prefix), steps(run.cycle), run.period)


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


# ---------------------------------------------------------------------------------------------
# per-leg delays: known answers


@pytest.mark.parametrize("formula, expected", [
    # the 1-s stay in R11 that ends at 20.7 s, stretched past 30 s, leaves [20, 30] without an
    # arrival (pointwise: the robot is in R11 all along, but no position falls in the window)
    ("F[20,30] goal2", ("inf", "9.3")),
    ("F[6,12] goal1", ("0.3", "5.7")),
    (PAPER_SPEC, ("0.3", "5.7")),
    ("G !obs", ("inf", "inf")),
    ("F goal2", ("inf", "inf")),
    ("F[6,6.2] goal1", ("0.1", "inf")),
])
def test_per_leg_delays_on_the_papers_plan(formula, expected):
    assert per_leg_robustness(parse(formula), paper_run()) == seconds(expected)


def request_run() -> Run:
    """Requests at 2 s (served at 5 s) and from 9 s every 6 s (served 2.5 s later)."""
    return make_run([("home", "0", []), ("req", "2", ["req"]), ("srv", "5", ["srv"])],
                    [("park", "7", []), ("req", "9", ["req"]), ("srv", "11.5", ["srv"])], "6")


def test_bounded_response_breaks_at_its_tightest_request_per_leg_only():
    spec, run = parse("G (req -> F[0,4] srv)"), request_run()
    # moving every later arrival together keeps each request's delay to its service
    assert uniform_robustness(spec, run) == seconds(("inf", "inf"))
    # the first service (3 s after its request, of 4) is late once its leg takes 1 s more;
    # nothing earlier breaks it
    assert per_leg_robustness(spec, run) == seconds(("inf", "1"))
    inner = parse("req -> F[0,4] srv")
    assert per_leg_robustness(inner, run, 1) == uniform_robustness(inner, run, 1) == seconds(("inf", "1"))
    assert per_leg_robustness(inner, run, 4) == seconds(("inf", "1.5"))


def test_per_leg_can_be_finite_where_no_uniform_shift_changes_anything():
    # p first arrives 10 s after the start, and the first leg is 1 s: no admissible uniform
    # advance brings it into [0, 2], but shortening the legs after the first one does
    run = make_run([("a", "0", []), ("b", "1", []), ("c", "6", [])], [("d", "10", ["p"])], "1")
    spec = parse("F[0,2] p")
    assert uniform_robustness(spec, run) == seconds(("inf", "inf"))
    assert per_leg_robustness(spec, run) == seconds(("8", "inf"))


def test_a_release_whose_right_side_never_holds_again_is_still_decided_by_its_left_side():
    # q holds everywhere, so p U[1,inf) q holds iff p holds at every position before the first
    # one at least 1 s after the start: s2 (1.5 s). Cutting the leg s1 -> s2 by more than 0.5 s
    # makes s3 that position, and s2 lacks p; the negation, !p R[1,inf) !q, whose right side
    # holds at no later position, is met through its left side
    run = make_run([("s0", "0", ["p", "q"]), ("s1", "0.5", ["p", "q"]), ("s2", "1.5", ["q"])],
                   [("s3", "2.5", ["q"])], "1")
    spec = parse("!(p U[1,inf) q)")
    assert not truth_at(spec, run, 0)
    assert uniform_robustness(spec, run) == seconds(("inf", "inf"))
    assert per_leg_robustness(spec, run) == seconds(("0.5", "inf"))


def test_the_right_side_as_a_bounded_question():
    run = paper_run()
    spec = parse("F[20,30] goal2")
    assert per_leg_right_at_least(spec, run, F("9.3"))
    assert not per_leg_right_at_least(spec, run, F("9.31"))
    assert per_leg_right_at_least(spec, run, 0)
    assert per_leg_right_at_least(parse("G !obs"), run, 1000)
    assert per_leg_right_at_least(parse("F[6,6.2] goal1"), run, 50)


def test_positions_packed_into_an_instant_end_the_search_for_advances():
    # every position at least 1 s after position 1 needs another within (0.5, 1] s: the legs of
    # 1.5 s that recur every period would all have to be cut, which no bounded total does. Cut
    # to instants, the positions spawn copies of F(0.5,1] true without end; a node with more
    # copies than one already reached at no higher cost is left out, and the search ends
    run = make_run([], [("s0", "0", ["p"]), ("s1", "1.5", ["q"]), ("s2", "2", ["r"])], "3.5")
    spec = parse("G(1,inf) F(0.5,1] true")
    assert not truth_at(spec, run, 1)
    assert per_leg_robustness(spec, run, 1, max_nodes=3000) == seconds(("inf", "inf"))


def test_a_search_for_advances_may_need_more_nodes_than_allowed():
    # each request (p) keeps an obligation of F[3,3.5] q for 3.5 s; advances can pack them in
    # ever new orders of their fractions, and the search runs into its limit
    run = make_run([("s0", "0", ["q"]), ("s1", "0.5", ["p"])], [("s2", "2", ["r", "p"]), ("s3", "4.5", ["q"])], "3")
    spec = parse("G (p -> F[3,3.5] q)")
    with pytest.raises(RobustnessLimitError, match="more than 2000 search nodes"):
        per_leg_robustness(spec, run, 1, max_nodes=2000)
    # delays keep every leg at least a tick long, and their search ends: no delay helps here
    assert per_leg_right_at_least(spec, run, 1000, 1, max_nodes=2000)


def test_the_search_limit_is_not_an_input_error():
    with pytest.raises(RobustnessLimitError, match="more than 10 search nodes") as err:
        per_leg_robustness(parse("F[20,30] goal2"), paper_run(), max_nodes=10)
    assert isinstance(err.value, RuntimeError) and not isinstance(err.value, InputError)
    with pytest.raises(RobustnessLimitError):
        per_leg_right_at_least(parse("F[20,30] goal2"), paper_run(), 5, max_nodes=10)


# ---------------------------------------------------------------------------------------------
# per-leg delays against a grid of delays on the first legs


def grid_totals(formula, run, i, legs: int, direction: int, bound: Fraction):
    """The totals of the grid perturbations of the first ``legs`` legs after ``i`` (each leg a
    multiple of GRID longer, or shorter and still positive) up to ``bound`` that change the verdict at ``i``."""
    kept = truth_at(formula, run, i)
    durations = [run.time(i + j + 1) - run.time(i + j) for j in range(legs)]
    out = []

    def visit(j, shift, spent):
        if j == legs:
            if spent and truth_at(formula, shifted_run(run, i, shift), i) != kept:
                out.append(spent)
            return
        d = F(0)
        while spent + d <= bound and (direction > 0 or d < durations[j]):
            visit(j + 1, {**shift, i + j + 1: direction * (spent + d)}, spent + d)
            d += GRID
    visit(0, {}, F(0))
    return out


GRID_BOUND = F(3)  # the totals the grid tries (4 s on the slow run)


def horizon(f):
    """How far after a position a bounded formula looks (None when it has an unbounded interval)."""
    if isinstance(f, (Prop, Const)):
        return F(0)
    if isinstance(f, Not):
        return horizon(f.arg)
    if isinstance(f, (And, Or, Implies, Iff)):
        a, b = horizon(f.left), horizon(f.right)
        return None if a is None or b is None else max(a, b)
    args = [horizon(g) for g in ((f.left, f.right) if isinstance(f, Until) else (f.arg,))]
    if f.interval.hi is None or None in args:
        return None
    return f.interval.hi + max(args)


def legs_within(run, i, reach) -> int:
    """The legs after ``i`` that end at most ``reach`` seconds after it."""
    k = i
    while run.time(k + 1) - run.time(i) <= reach:
        k += 1
    return k - i


def check_against_the_grid(run, formula, position, legs, limit):
    """The engine against the grid of ``legs`` legs (``limit`` s at most in all).

    For a bounded formula whose horizon H the delays can only push arrivals out of, the legs
    that end within H are all that matter to a delay; for advances, those that end within H
    plus the total. When there are at most ``legs`` of them, the grid checks the whole per-leg
    robustness; otherwise that of the first ``legs`` legs (``legs=...``), which bounds it.
    """
    i = position % (len(run.prefix) + len(run.cycle))
    text = format_formula(formula)
    try:
        full = per_leg_robustness(formula, run, i, max_nodes=20_000)
    except RobustnessLimitError:
        # advances may pack positions into one instant without end: the search may not finish
        reject()
    uniform = uniform_robustness(formula, run, i)
    assert per_leg_robustness(formula, run, i, legs=1) == uniform, text
    reach = horizon(formula)
    for side, direction in (("right", 1), ("left", -1)):
        least_full = getattr(full, side)
        assert least_full <= getattr(uniform, side), text
        # the ranks of the legs' ends are met by multiples of GRID below a tick: a total of at
        # most legs * GRID above the infimum
        slack = legs * GRID
        relevant = None if reach is None else legs_within(run, i, reach + (0 if direction > 0 else limit))
        if relevant is not None and relevant <= legs:
            count, least = relevant, least_full
        else:
            count, least = legs, getattr(per_leg_robustness(formula, run, i, legs=legs), side)
            assert least_full <= least, text
        totals = grid_totals(formula, run, i, count, direction, min(limit, least + slack))
        assert all(t >= least for t in totals), (text, side, min(totals), least)
        if least + count * GRID <= limit:
            assert totals and min(totals) <= least + count * GRID, (text, side, least)
    right = full.right
    for margin in ([right - GRID, right, right + GRID] if right != INF else [F(100)]):
        assert per_leg_right_at_least(formula, run, margin, i) == (right >= margin), (text, margin)


@settings(max_examples=60, deadline=None)
@given(runs(), formulas, st.integers(0, 5))
def test_per_leg_delays_agree_with_a_grid_on_two_legs(run, formula, position):
    check_against_the_grid(run, formula, position, 2, GRID_BOUND)


@settings(max_examples=40, deadline=None)
@given(biased_runs(), _nested, st.integers(0, 5))
def test_per_leg_delays_of_nested_operators_agree_with_a_grid(run, formula, position):
    check_against_the_grid(run, formula, position, 2, GRID_BOUND)


@settings(max_examples=60, deadline=None)
@given(biased_runs(), st.one_of(_nested, formulas), st.integers(0, 5), st.booleans())
def test_the_search_finds_the_same_without_leaving_nodes_out(run, formula, position, later):
    # the hopeless and subsumed nodes the search leaves out never hold a cheaper change
    i = position % (len(run.prefix) + len(run.cycle))
    unit = _unit(formula, run, i)
    bound = INF if later else _ticks_of(uniform_robustness(formula, run, i).left, unit)
    try:
        plain = _least_ticks(formula, run, i, unit, later, None, bound, 5_000, prune=False)
    except RobustnessLimitError:
        reject()
    assert _least_ticks(formula, run, i, unit, later, None, bound, 20_000) == plain, format_formula(formula)


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(runs(), formulas, st.integers(0, 5))
def test_per_leg_delays_agree_with_a_grid_on_three_legs(run, formula, position):
    check_against_the_grid(run, formula, position, 3, F(4))


def test_the_later_side_alone_is_the_per_leg_right_value():
    from tubeplan.logic.robustness import per_leg_later

    run = paper_run()
    for text in (PAPER_SPEC, "F[20,30] goal2", "F[6,12] goal1", "G !obs"):
        formula = parse(text)
        assert per_leg_later(formula, run) == per_leg_robustness(formula, run).right


def test_times_on_no_coarse_grid_are_refused_not_searched():
    """Binary floats written as fractions (2.9 is 3265469150109261/1125899906842624) have a common
    unit far too fine to search in: the limit error says so at once, before any memory is used."""
    from tubeplan.logic.robustness import per_leg_later

    run = Run(True, (RunStep("a", Fraction(0), frozenset()),), (RunStep("b", Fraction(2.9), frozenset({"g"})),),
              Fraction(1.3))
    with pytest.raises(RobustnessLimitError, match="coarser grid"):
        per_leg_later(parse("F[0,5] g"), run)
    with pytest.raises(RobustnessLimitError, match="coarser grid"):
        per_leg_robustness(parse("F[0,5] g"), run)
