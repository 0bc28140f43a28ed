"""Time robustness of a lasso run: how far its arrivals may move before a formula's verdict changes.

The verdict is that of the pointwise semantics (docs/mitl.md, "Time robustness") of a formula
``psi`` at a position ``i`` of a lasso run (``i = 0`` for the whole formula, other positions for
the activations of nested operators). Both measures are in seconds, with a ``left`` (earlier)
and a ``right`` (later) value, and are ``math.inf`` when no perturbation of their kind changes the
verdict.

Uniform shift
-------------
Every arrival after ``i`` moves by the same ``d``: ``tau'(j) = tau(j) + d`` for ``j > i``. A shift
is admissible while the leg ``i -> i+1`` stays positive, ``d > -(tau(i+1) - tau(i))``. ``right`` is
``inf{d > 0 : the verdict at i changes}``, ``left`` the same for admissible ``d < 0``, as a
positive number.

Why the computation is exact: the verdict at ``i`` reads the labels of positions ``k >= i`` and
the differences ``tau(k) - tau(m)`` for ``i <= m <= k``. The shift leaves those with ``m > i``
alone and adds ``d`` to ``tau(k) - tau(i)``, so the verdict is a step function of ``d`` that can
change only where ``tau(k) - tau(i) + d`` meets a finite interval end ``c`` of the formula: at
the *breakpoints* ``d = c - (tau(k) - tau(i))``. Between two breakpoints every comparison keeps
its outcome. :func:`uniform_robustness` asks the reference evaluator
(:func:`tubeplan.logic.evaluator.truth_at`) for the verdict on the shifted lasso at each breakpoint and
between consecutive ones, nearest to 0 first, and stops at the first change.

Per-leg delays
--------------
What a robot that runs late does: every leg from ``i`` on may take longer than planned, the
delays add up and are never made up. ``tau'(j) = tau(j) + e(j)`` for ``j >= i`` with ``e(i) = 0``
and ``e`` nondecreasing (``right``), or nonincreasing with every leg still positive (``left``);
the size of a perturbation is ``sup_j |e(j)|``, its total. The robustness is the infimum of the
totals that change the verdict. A uniform shift is the perturbation that puts its whole total on
the first leg, so per leg is at most uniform.

Why a search over whole ticks is exact. Every duration and bound is a whole number of ticks of the
time unit (:func:`tubeplan.logic.product.time_unit` of the legs and the bounds). Write each ``e(j)`` as
whole ticks ``a(j)``, rounded towards 0, plus a fraction ``f(j)`` of the same sign, ``|f(j)| < 1``:
every comparison the semantics makes is of a difference ``tau'(k) - tau'(m)`` with a whole number
of ticks, and its outcome depends only on ``a(k) - a(m)`` and on the order of ``f(k)`` and
``f(m)``. Scaling every ``f`` by one ``s in (0, 1]`` keeps both, keeps ``e`` monotone and every leg
positive, and takes the total towards ``sup_j |a(j)|`` as ``s -> 0``. So the infimum is a whole
number of ticks, and a perturbation is known by its whole ticks and the order of its fractions
(their *ranks*); conversely any whole ticks with any countable order of ranks are met by real
numbers (a countable order embeds in the rationals of ``(0, 1)``).

The search, over the product of the lasso with the timed Büchi automaton of the formula (or of
its negation), is :class:`tubeplan.logic.legsearch.LegSearch`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from typing import Callable, Optional, Union

from tubeplan.core.decimals import decimal_number
from tubeplan.core.errors import InputError
from tubeplan.logic.automaton import TimedBuchiAutomaton, formula_constants
from tubeplan.logic.evaluator import truth_at
from tubeplan.logic.legsearch import MAX_ROBUSTNESS_NODES, LegSearch, RobustnessLimitError
from tubeplan.logic.product import time_unit
from tubeplan.model.formats import where
from tubeplan.model.mitl import Formula, Not
from tubeplan.model.run import Run, RunStep

__all__ = [
    "TimeRobustness",
    "uniform_robustness",
    "per_leg_robustness",
    "per_leg_later",
    "per_leg_right_at_least",
    "MAX_ROBUSTNESS_TICKS",
]

#: a time in seconds: exact, or ``math.inf``
Seconds = Union[Fraction, float]


@dataclass(frozen=True)
class TimeRobustness:
    """How far (seconds) the arrivals may move earlier (``left``) or later (``right``) with the verdict kept.

    ``math.inf`` when no perturbation of the measure's kind changes the verdict. The value is an
    infimum: no smaller perturbation changes the verdict, and for every ``epsilon > 0`` one smaller
    than the value plus ``epsilon`` does (one of exactly the value may not: a closed window end).
    """

    left: Seconds
    right: Seconds

    def to_dict(self) -> dict:
        """``{"left": 19.3, "right": "inf"}``: exact decimal numbers, the string ``"inf"`` for infinity."""
        return {"left": _json_seconds(self.left), "right": _json_seconds(self.right)}


def _json_seconds(x: Seconds):
    return "inf" if x == math.inf else decimal_number(x)


def _checked(run: Run, position: int) -> int:
    """The position of the first repetition of the cycle equivalent to ``position`` (same suffix up to time)."""
    if not run.satisfiable or not run.cycle:
        raise InputError(f"{where(run, 'satisfiable')}: the run file holds no run (satisfiable: false): "
                         "no time robustness to compute")
    if position < 0:
        raise ValueError(f"positions start at 0, got {position}")
    P, L = len(run.prefix), len(run.cycle)
    return position if position < P else P + (position - P) % L


def _shifted(run: Run, i: int, d: Fraction) -> Run:
    """The run with every arrival after position ``i`` (``i < P + L``) ``d`` seconds later.

    The first repetition of the cycle is unrolled into the prefix, so that every position of the
    new cycle lies after ``i`` and moves; the period is kept.
    """
    P, L = len(run.prefix), len(run.cycle)
    steps = []
    for k in range(P + 2 * L):
        state, t, labels = run.position(k)
        steps.append(RunStep(state, t + d if k > i else t, labels))
    return Run(True, tuple(steps[:P + L]), tuple(steps[P + L:]), Fraction(run.period))


def _breakpoints(formula: Formula, run: Run, i: int) -> tuple:
    """The shifts at which the verdict at ``i`` may change: positive ones, and admissible negative ones."""
    constants = formula_constants(formula)
    t_i = run.time(i)
    leg = run.time(i + 1) - t_i
    reach = max(constants, default=Fraction(0)) + leg
    later, earlier = set(), set()
    k = i + 1
    while (delta := run.time(k) - t_i) < reach:
        for c in constants:
            b = c - delta
            if b > 0:
                later.add(b)
            elif -leg < b < 0:
                earlier.add(b)
        k += 1
    return sorted(later), sorted(earlier, reverse=True)


def _first_change(points: list, end: Fraction, changes: Callable[[Fraction], bool]) -> Seconds:
    """The least ``|d|`` over the shifts on the side of 0 that ``points`` (nearest first) lie on whose verdict changes.

    The verdict is constant between consecutive points; ``end`` is a shift beyond the last point
    (any, when that side is unbounded; the admissibility limit otherwise, excluded).
    """
    near = Fraction(0)
    for b in points:
        if changes((near + b) / 2):
            return abs(near)
        if changes(b):
            return abs(b)
        near = b
    if changes((near + end) / 2):
        return abs(near)
    return math.inf


def uniform_robustness(formula: Formula, run: Run, position: int = 0) -> TimeRobustness:
    """The uniform-shift time robustness of ``formula`` at ``position`` of ``run`` (module docstring).

    Parameters
    ----------
    formula : Formula
        The MITL formula.
    run : Run
        A satisfiable lasso run.
    position : int
        The position whose verdict is kept: 0 for the whole formula; a position in a later
        repetition of the cycle is the same as its counterpart in the first one.

    Returns
    -------
    TimeRobustness
        ``right``: the least delay of every arrival after ``position`` that changes the verdict
        there (an infimum), ``left``: the same for an advance that keeps the next leg positive.

    Examples
    --------
    >>> from fractions import Fraction
    >>> from tubeplan.model.mitl import parse
    >>> from tubeplan.model.run import Run, RunStep
    >>> run = Run(True, prefix=(RunStep("A", Fraction(0), frozenset()),),
    ...           cycle=(RunStep("B", Fraction(5), frozenset({"goal"})),), period=Fraction(10))
    >>> print(uniform_robustness(parse("F[4,8] goal"), run).to_dict())
    {'left': 1, 'right': 3}
    """
    i = _checked(run, position)
    return TimeRobustness(_uniform_side(formula, run, i, later=False), _uniform_side(formula, run, i, later=True))


def _uniform_side(formula: Formula, run: Run, i: int, later: bool) -> Seconds:
    """The uniform robustness at ``i`` on one side: ``right`` when ``later``, else ``left``."""
    kept = truth_at(formula, run, i)
    changes = lambda d: truth_at(formula, _shifted(run, i, d), i) != kept
    after, before = _breakpoints(formula, run, i)
    if later:
        return _first_change(after, (after[-1] if after else Fraction(0)) + 2, changes)
    return _first_change(before, -(run.time(i + 1) - run.time(i)), changes)


# -- per-leg delays -----------------------------------------------------------------------------


@lru_cache(maxsize=64)
def _automaton(formula: Formula, unit: Fraction) -> TimedBuchiAutomaton:
    """The automaton of ``formula`` in ticks of ``unit``, kept for the next query on the same formula.

    Every window activation of ``execute`` and every candidate plan of ``synth`` asks about the
    same few formulas; the automaton's locations and edges are built lazily and reused.
    """
    return TimedBuchiAutomaton(formula, unit, max_ticks=None)


#: Most ticks of the search's time unit in a leg or a bound: times whose common unit is finer (binary
#: floats written as fractions, say) would make a search of clock values that no memory holds.
MAX_ROBUSTNESS_TICKS = 10 ** 6


def _unit(formula: Formula, run: Run, i: int) -> Fraction:
    """The time unit of the search at ``i``: the gcd of the legs from ``i`` on and of the formula's bounds."""
    P, n = len(run.prefix), len(run.prefix) + len(run.cycle)
    legs = [run.time(k + 1) - run.time(k) for k in range(min(i, P), n)]
    values = legs + sorted(formula_constants(formula))
    unit = time_unit(values)
    longest = max(values, default=Fraction(0))
    if longest / unit > MAX_ROBUSTNESS_TICKS:
        raise RobustnessLimitError(f"the run's times and the formula's bounds have a common unit of "
                                   f"{float(unit):.3g} s, so {float(longest):g} s is more than "
                                   f"{MAX_ROBUSTNESS_TICKS} of its ticks: the per-leg search would not fit in "
                                   "memory; give times on a coarser grid")
    return unit


def _least_ticks(formula: Formula, run: Run, i: int, unit: Fraction, later: bool, legs: Optional[int],
                 bound: Union[int, float], max_nodes: int, prune: bool = True) -> Union[int, float]:
    """The least ticks of delay (``later``) or advance that change the verdict at ``i`` (``inf``: none;
    ``bound``: none below it). ``prune=False`` searches without leaving out hopeless or subsumed
    nodes (to check that they change nothing)."""
    if legs is not None and legs < 1:
        raise ValueError(f"legs must be at least 1, got {legs}")
    target = Not(formula) if truth_at(formula, run, i) else formula
    return LegSearch(_automaton(target, unit), run, unit, i, later, legs, max_nodes, prune).least_cost(bound)


def _ticks_of(x: Seconds, unit: Fraction) -> Union[int, float]:
    """Seconds as whole ticks of ``unit`` (every robustness is a whole number of ticks), ``inf`` kept."""
    return math.inf if x == math.inf else int(Fraction(x) / unit)


def per_leg_robustness(formula: Formula, run: Run, position: int = 0, *, max_nodes: int = MAX_ROBUSTNESS_NODES,
                       legs: Optional[int] = None) -> TimeRobustness:
    """The per-leg time robustness of ``formula`` at ``position`` of ``run`` (module docstring).

    Parameters
    ----------
    formula : Formula
        The MITL formula.
    run : Run
        A satisfiable lasso run.
    position : int
        The position whose verdict is kept (0 for the whole formula).
    max_nodes : int
        The most nodes the search may build; past them :class:`RobustnessLimitError`.
    legs : int, optional
        Change only the first ``legs`` legs after ``position`` (``legs=1`` is the uniform shift);
        by default every leg may change.

    Returns
    -------
    TimeRobustness
        ``right``: the least total of delays, added leg by leg and never made up, that changes
        the verdict at ``position`` (an infimum); ``left``: the same for legs that end early.
        Never more than :func:`uniform_robustness`.

    Examples
    --------
    >>> from fractions import Fraction
    >>> from tubeplan.model.mitl import parse
    >>> from tubeplan.model.run import Run, RunStep
    >>> run = Run(True, prefix=(RunStep("A", Fraction(0), frozenset()),),
    ...           cycle=(RunStep("B", Fraction(5), frozenset({"goal"})),), period=Fraction(1))
    >>> print(per_leg_robustness(parse("F[6,9] goal"), run).to_dict())
    {'left': 'inf', 'right': 3}
    >>> print(uniform_robustness(parse("F[6,9] goal"), run).to_dict())
    {'left': 'inf', 'right': 4}
    """
    i = _checked(run, position)
    unit = _unit(formula, run, i)
    # delays keep every leg at least a tick long, so that their search is finite; advances can
    # pack positions into an instant, and their search may go on until it meets the uniform
    # advance's value (a bound, as a uniform shift is a per-leg one) or its node limit
    bound = _ticks_of(_uniform_side(formula, run, i, later=False), unit)
    sides = [_least_ticks(formula, run, i, unit, False, legs, bound, max_nodes),
             _least_ticks(formula, run, i, unit, True, legs, math.inf, max_nodes)]
    return TimeRobustness(*(ticks if ticks == math.inf else ticks * unit for ticks in sides))


def per_leg_later(formula: Formula, run: Run, position: int = 0, *,
                  max_nodes: int = MAX_ROBUSTNESS_NODES) -> Seconds:
    """The right side of :func:`per_leg_robustness` alone (seconds, ``math.inf`` when no delay changes
    the verdict): the least total of delays, added leg by leg, that changes the verdict at ``position``.
    It skips the search of advances, which can reach the node limit where delays do not."""
    i = _checked(run, position)
    unit = _unit(formula, run, i)
    ticks = _least_ticks(formula, run, i, unit, True, None, math.inf, max_nodes)
    return ticks if ticks == math.inf else ticks * unit


def per_leg_right_at_least(formula: Formula, run: Run, margin, position: int = 0, *,
                           max_nodes: int = MAX_ROBUSTNESS_NODES) -> bool:
    """Whether every per-leg delay of total less than ``margin`` seconds keeps the verdict at ``position``.

    The same as ``per_leg_robustness(formula, run, position).right >= margin``, but the search
    stops once the delays reach ``margin`` (and the left side is not computed), so that a plan
    can be screened quickly. :class:`RobustnessLimitError` past ``max_nodes`` search nodes.
    """
    i = _checked(run, position)
    margin = Fraction(margin)
    if margin <= 0:
        return True
    unit = _unit(formula, run, i)
    bound = math.ceil(margin / unit)  # the robustness is whole ticks: at least margin iff at least this many
    return _least_ticks(formula, run, i, unit, True, None, bound, max_nodes) >= bound
