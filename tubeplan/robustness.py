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
(:func:`tubeplan.evaluator.truth_at`) for the verdict on the shifted lasso at each breakpoint and
between consecutive ones, nearest to 0 first, and stops at the first change.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Callable, Union

from tubeplan.automaton import formula_constants
from tubeplan.decimals import decimal_number
from tubeplan.errors import InputError
from tubeplan.evaluator import truth_at
from tubeplan.formats import where
from tubeplan.mitl import Formula
from tubeplan.run import Run, RunStep

__all__ = ["TimeRobustness", "uniform_robustness"]

#: a time in seconds: exact, or ``math.inf``
Seconds = Union[Fraction, float]


@dataclass(frozen=True)
class TimeRobustness:
    """How far (seconds) the arrivals may move earlier (``left``) or later (``right``) with the verdict kept.

    ``math.inf`` when no perturbation of the measure's kind changes the verdict. The value is an
    infimum: a perturbation of exactly that size may still keep the verdict (a window end that is
    closed), any larger one of the worst kind changes it.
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
    >>> from tubeplan.mitl import parse
    >>> from tubeplan.run import Run, RunStep
    >>> run = Run(True, prefix=(RunStep("A", Fraction(0), frozenset()),),
    ...           cycle=(RunStep("B", Fraction(5), frozenset({"goal"})),), period=Fraction(10))
    >>> print(uniform_robustness(parse("F[4,8] goal"), run).to_dict())
    {'left': 1, 'right': 3}
    """
    i = _checked(run, position)
    kept = truth_at(formula, run, i)
    changes = lambda d: truth_at(formula, _shifted(run, i, d), i) != kept
    later, earlier = _breakpoints(formula, run, i)
    right = _first_change(later, (later[-1] if later else Fraction(0)) + 2, changes)
    left = _first_change(earlier, -(run.time(i + 1) - run.time(i)), changes)
    return TimeRobustness(left, right)
