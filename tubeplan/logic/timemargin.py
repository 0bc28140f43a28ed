"""Plans with a time margin: formulas tightened so that every run satisfying them tolerates delays.

A robot that runs late arrives at position ``j`` at ``tau(j) + e(j)``, with ``e`` nondecreasing
from ``e(0) = 0`` (a late leg delays every later arrival) and at most the margin ``S``: every time
difference ``tau(j) - tau(i)``, ``i <= j``, grows by some amount in ``[0, S]``. This is the per-leg
right time robustness of :mod:`tubeplan.logic.robustness` (docs/mitl.md).

:func:`tightened` rewrites a formula into one whose truth on the planned run implies the formula's
truth on *every* such delayed run (the *strong* form), by moving each window's ends:

* an existential window (``F_I``, ``U_I``, ``X_I``: a witness must lie in it) loses ``S`` at its
  end, ``[a, b] -> [a, b - S]``: a witness there is still inside after any delay;
* a universal window (``G_I``, and the dual of ``U`` and ``X``, reached through negation) gains
  ``S`` before its start, ``[a, b] -> [max(0, a - S), b]``: every arrival a delay could bring into
  it must already satisfy the argument.

Under negation the roles swap (the *weak* form, implied by the formula's truth on *some* delayed
run, moves the ends the other way). An existential window that the margin empties is ``false``, a
universal one ``true``. The rewrite is sound for every formula, and exact for the common ones
(conjunctions of windows over propositions, bounded response): a run satisfies the tightened
formula exactly when its per-leg right time robustness is at least ``S``, up to delays of exactly
``S`` at a window's open end. Where it is not exact, :mod:`tubeplan.stages.synth` still decides each
shorter candidate plan with the exact robustness.
"""
from __future__ import annotations

from fractions import Fraction
from typing import Optional

from tubeplan.model import mitl
from tubeplan.model.mitl import (
    Always,
    And,
    Const,
    Eventually,
    Formula,
    Iff,
    Implies,
    Interval,
    Next,
    Not,
    Or,
    Prop,
    Until,
)

__all__ = ["tightened", "has_upper_bounded_window"]


def _later_end(interval: Interval, margin: Fraction) -> Optional[Interval]:
    """``[a, b - S]`` (same closedness), or None when that is empty."""
    if interval.hi is None:
        return interval
    hi = interval.hi - margin
    if hi < interval.lo:
        return None
    out = Interval(interval.lo, hi, interval.lo_closed, interval.hi_closed)
    return None if out.empty else out


def _earlier_start(interval: Interval, margin: Fraction) -> Interval:
    """``[max(0, a - S), b]``: the start moved ``S`` earlier, never before 0."""
    lo = interval.lo - margin
    if lo <= 0:
        return Interval(Fraction(0), interval.hi, True, interval.hi_closed)
    return Interval(lo, interval.hi, interval.lo_closed, interval.hi_closed)


def tightened(f: Formula, margin: Fraction, strong: bool = True) -> Formula:
    """The formula whose truth implies ``f`` on every run delayed by at most ``margin`` (``strong``),
    or that is implied by ``f`` on some such run (``strong=False``); see the module's docstring."""
    margin = Fraction(margin)
    if margin == 0 or isinstance(f, (Const, Prop)):
        return f
    same = lambda g: tightened(g, margin, strong)  # noqa: E731
    other = lambda g: tightened(g, margin, not strong)  # noqa: E731
    if isinstance(f, Not):
        return Not(other(f.arg))
    if isinstance(f, And):
        return And(same(f.left), same(f.right))
    if isinstance(f, Or):
        return Or(same(f.left), same(f.right))
    if isinstance(f, Implies):
        return Implies(other(f.left), same(f.right))
    if isinstance(f, Iff):
        if strong:
            return And(Implies(other(f.left), same(f.right)), Implies(other(f.right), same(f.left)))
        return Or(And(same(f.left), same(f.right)), And(Not(other(f.left)), Not(other(f.right))))
    if isinstance(f, (Eventually, Until, Next)):
        # a witness must lie in the window: strong shrinks it at its end, weak widens it at its start
        window = _later_end(f.interval, margin) if strong else _earlier_start(f.interval, margin)
        if window is None:
            return Const(False)
        if isinstance(f, Eventually):
            return Eventually(window, same(f.arg))
        if isinstance(f, Next):
            return Next(window, same(f.arg))
        return Until(window, same(f.left), same(f.right))
    if isinstance(f, Always):
        window = _earlier_start(f.interval, margin) if strong else _later_end(f.interval, margin)
        if window is None:
            return Const(True)
        return Always(window, same(f.arg))
    raise TypeError(f"not a formula: {f!r}")


def has_upper_bounded_window(f: Formula) -> bool:
    """Whether some timed operator of ``f`` has a finite upper bound: a deadline a delay can miss."""
    if isinstance(f, (Eventually, Always, Until, Next)) and f.interval.hi is not None:
        return True
    return any(has_upper_bounded_window(g) for g in mitl.children(f))
