"""The reference evaluator: truth of an MITL formula on a lasso timed run, exactly.

It is written straight from the pointwise, non-strict semantics of docs/mitl.md and shares no
code with the automaton translation, so that the two can check each other.

Why a finite computation is exact on the infinite run
-----------------------------------------------------
The run is ``prefix`` (P positions) followed by ``cycle`` (L positions) repeated, repetition m
shifted in time by ``m * period``. Position ``P + m L + j`` is "cycle index j of repetition m".

1. *Truth on the cycle does not depend on the repetition.* The semantics of every operator at
   position i reads only the labels of positions ``k >= i`` and the differences ``tau(k) -
   tau(i)``. The suffix of the run that starts at ``P + m L + j`` has the same labels and the
   same time differences for every m (each repetition is the previous one shifted by the
   period). So every subformula has one truth value per prefix position and one per cycle
   index: a table of ``P + L`` booleans, computed bottom-up.
2. *Quantifiers over the infinite future are lookups.* ``F_I g`` at i asks for a position
   ``k >= i`` with ``tau(k) - tau(i)`` in I where g holds. Times increase strictly, so the
   candidates start at the first position whose time reaches ``tau(i) + lo`` -- found by
   bisection in the prefix, or in the cycle shifted by a whole number of periods -- and the
   earliest candidate where g holds decides: it is the next position where g's table is true
   (cyclically, on the cycle), and if it lies beyond the upper end of I every later one does too.
   ``G_I g`` is "no position in I where g fails". Each lookup costs O(log P) time, so a table
   costs O((P + L) log P).
3. *Until stops at the first failure.* ``f U_I g`` at i needs a witness j in I with g at j and f
   on ``[i, j)``; so j can be no later than the first position ``>= i`` where f fails (found as
   in 2., with the interval ``[0, inf)``), and if f never fails it is ``F_I g``.

All times are :class:`fractions.Fraction`, so interval ends are decided exactly.
"""
from __future__ import annotations

from bisect import bisect_left, bisect_right
from dataclasses import dataclass
from fractions import Fraction
from math import floor
from typing import Optional, Union

from tubeplan.core.errors import InputError, SpecSyntaxError
from tubeplan.core.limits import MAX_FORMULA_SIZE
from tubeplan.model.formats import where
from tubeplan.model.mitl import (
    UNBOUNDED,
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
    conjuncts,
    format_formula,
    format_interval,
    format_number,
    parse,
)
from tubeplan.model.run import Run

__all__ = ["Verdict", "holds", "evaluate", "truth_at", "evaluate_run"]


@dataclass(frozen=True)
class Verdict:
    """The outcome of checking a formula on a run.

    When violated, ``failing`` is the first top-level conjunct that fails at position 0,
    ``explanation`` says why in a few words, and ``position``/``time``/``state`` locate the
    position that shows it when there is one (the first violating position of an ``G``, the
    first failure of the left side of an ``U``, ...).
    """

    satisfied: bool
    failing: Optional[Formula] = None
    explanation: str = ""
    position: Optional[int] = None
    time: Optional[Fraction] = None
    state: Optional[str] = None

    def __str__(self) -> str:
        if self.satisfied:
            return "satisfied"
        failing = format_formula(self.failing) if self.failing is not None else "the formula"
        return f"violated: {failing}: {self.explanation}"


class _Series:
    """A truth table with "next true position" lookups over the infinite run."""

    def __init__(self, table: tuple, P: int, L: int):
        self.table, self.P, self.L = table, P, L
        nxt: list[Optional[int]] = [None] * (P + 1)
        for n in range(P - 1, -1, -1):
            nxt[n] = n if table[n] else nxt[n + 1]
        self.next_in_prefix = nxt
        # distance from each cycle index to the next index (cyclically, itself included) that is true
        dist: list[Optional[int]] = [None] * L
        for _ in range(2):
            for j in range(L - 1, -1, -1):
                ahead = dist[(j + 1) % L]
                if table[P + j]:
                    dist[j] = 0
                elif ahead is not None:
                    dist[j] = ahead + 1
        self.distance = dist

    def next_true(self, a: int) -> Optional[int]:
        """The first absolute position ``k >= a`` where the table is true, or None."""
        if a < self.P:
            if self.next_in_prefix[a] is not None:
                return self.next_in_prefix[a]
            a = self.P
        d = self.distance[(a - self.P) % self.L]
        return None if d is None else a + d


class _Lasso:
    """Positions of the infinite run: canonical index, time and labels of any position."""

    def __init__(self, run: Run):
        if not run.satisfiable or not run.cycle:
            raise InputError(f"{where(run, 'satisfiable')}: the run file holds no run (satisfiable: false): "
                             "nothing to evaluate")
        self.run = run
        self.P = len(run.prefix)
        self.L = len(run.cycle)
        self.period = Fraction(run.period)
        self.steps = tuple(run.prefix) + tuple(run.cycle)
        self.prefix_times = [Fraction(s.time) for s in run.prefix]
        self.cycle_times = [Fraction(s.time) for s in run.cycle]

    @property
    def size(self) -> int:
        """Number of distinct table entries: prefix positions plus cycle indices."""
        return self.P + self.L

    def canon(self, k: int) -> int:
        """The table index of absolute position ``k``."""
        return k if k < self.P else self.P + (k - self.P) % self.L

    def time(self, k: int) -> Fraction:
        return self.run.time(k)

    def state(self, k: int) -> str:
        return self.steps[self.canon(k)].state

    def labels(self, k: int) -> frozenset:
        return self.steps[self.canon(k)].labels

    def at_or_after(self, t: Fraction, strict: bool) -> int:
        """The first absolute position whose time is ``>= t`` (``> t`` when ``strict``)."""
        side = bisect_right if strict else bisect_left
        k = side(self.prefix_times, t)
        if k < self.P:
            return k
        m = max(0, floor((t - self.cycle_times[0]) / self.period))  # the repetition t falls in
        j = side(self.cycle_times, t - m * self.period)
        return self.P + m * self.L + j  # j == L is index 0 of the next repetition

    def first(self, i: int, interval: Interval, series: _Series, stop: Optional[int] = None) -> Optional[int]:
        """The first position ``k >= i`` (and ``<= stop``) with ``tau(k) - tau(i)`` in ``interval``
        where ``series`` is true, or None (argument 2. of the module docstring)."""
        t_i = self.time(i)
        a = max(i, self.at_or_after(t_i + interval.lo, strict=not interval.lo_closed))
        k = series.next_true(a)
        # later candidates only lie further away in time, so the first one decides
        if k is None or (stop is not None and k > stop) or not interval.contains(self.time(k) - t_i):
            return None
        return k


class _Evaluator:
    """Truth tables (one boolean per prefix position and cycle index) of every subformula."""

    def __init__(self, run: Run):
        self.lasso = _Lasso(run)
        self.tables: dict = {}
        self.series: dict = {}

    def table(self, f: Formula) -> tuple:
        if f not in self.tables:
            self.tables[f] = self._compute(f)
        return self.tables[f]

    def holding(self, f: Formula, value: bool = True) -> _Series:
        """The positions where ``f`` has truth ``value``, for next-position lookups."""
        if (f, value) not in self.series:
            table = self.table(f) if value else tuple(not v for v in self.table(f))
            self.series[f, value] = _Series(table, self.lasso.P, self.lasso.L)
        return self.series[f, value]

    def at(self, f: Formula, k: int) -> bool:
        return self.table(f)[self.lasso.canon(k)]

    def _compute(self, f: Formula) -> tuple:
        lasso, n = self.lasso, range(self.lasso.size)
        if isinstance(f, Const):
            return tuple(f.value for _ in n)
        if isinstance(f, Prop):
            return tuple(f.name in lasso.labels(i) for i in n)
        if isinstance(f, Not):
            return tuple(not v for v in self.table(f.arg))
        if isinstance(f, (And, Or, Implies, Iff)):
            a, b = self.table(f.left), self.table(f.right)
            op = {
                And: lambda x, y: x and y,
                Or: lambda x, y: x or y,
                Implies: lambda x, y: (not x) or y,
                Iff: lambda x, y: x == y,
            }[type(f)]
            return tuple(op(x, y) for x, y in zip(a, b))
        if isinstance(f, Next):
            return tuple(
                f.interval.contains(lasso.time(i + 1) - lasso.time(i)) and self.at(f.arg, i + 1) for i in n
            )
        if isinstance(f, Eventually):
            holds_ = self.holding(f.arg)
            return tuple(lasso.first(i, f.interval, holds_) is not None for i in n)
        if isinstance(f, Always):
            fails = self.holding(f.arg, False)
            return tuple(lasso.first(i, f.interval, fails) is None for i in n)
        if isinstance(f, Until):
            left_fails, right = self.holding(f.left, False), self.holding(f.right)
            return tuple(
                lasso.first(i, f.interval, right, stop=lasso.first(i, UNBOUNDED, left_fails)) is not None
                for i in n
            )
        raise TypeError(f"not an MITL formula: {f!r}")


def _evaluator_for(run: Run) -> _Evaluator:
    """One evaluator per run object, so that repeated queries on a run share their tables.

    It lives in the run's own memo (a run can hold thousands of positions; keying a shared cache
    by the run's content would cost more than the query), so it goes when the run goes.
    """
    ev = run.memo.get("evaluator")
    if ev is None:
        ev = run.memo["evaluator"] = _Evaluator(run)
    return ev


def truth_at(formula: Formula, run: Run, i: int) -> bool:
    """Whether position ``i`` (any ``i >= 0`` of the infinite run) satisfies ``formula``."""
    if i < 0:
        raise ValueError(f"positions start at 0, got {i}")
    return _evaluator_for(run).at(formula, i)


def holds(formula: Formula, run: Run) -> bool:
    """Whether the run satisfies ``formula`` (position 0 does)."""
    return truth_at(formula, run, 0)


def _time_text(t: Fraction) -> str:
    try:
        return format_number(t)
    except ValueError:
        return f"{float(t):g}"


def _window(interval: Interval) -> str:
    return format_interval(interval) or "[0,inf)"


def _explain(ev: _Evaluator, c: Formula) -> Verdict:
    """Why conjunct ``c`` fails at position 0, and the position that shows it."""
    lasso = ev.lasso

    def where(k: Optional[int]) -> str:
        if k is None:  # callers ask only where a failing position exists
            return "no position"
        return f"position {k} ({lasso.state(k)}, t = {_time_text(lasso.time(k))} s)"

    def located(text: str, k: Optional[int]) -> Verdict:
        if k is None:
            return Verdict(False, c, text)
        return Verdict(False, c, text, k, lasso.time(k), lasso.state(k))

    def property_text(g: Formula) -> str:
        return f"carries {g.name}" if isinstance(g, Prop) else f"satisfies {format_formula(g)}"

    if isinstance(c, Prop):
        return located(f"{where(0)} does not carry {c.name}", 0)
    if isinstance(c, Not) and isinstance(c.arg, Prop):
        return located(f"{where(0)} carries {c.arg.name}", 0)
    if isinstance(c, Const):
        return located("false holds nowhere", None)
    if isinstance(c, Eventually):
        text = f"no position within {_window(c.interval)} s {property_text(c.arg)}"
        k = lasso.first(0, UNBOUNDED, ev.holding(c.arg))
        what = format_formula(c.arg)
        text += f"; {what} never holds" if k is None else f"; {what} first holds at {where(k)}"
        return located(text, None)
    if isinstance(c, Always):
        g = c.arg
        k = lasso.first(0, c.interval, ev.holding(g, False))
        if isinstance(g, Not) and isinstance(g.arg, Prop):
            text = f"{where(k)} carries {g.arg.name}"
        elif isinstance(g, Prop):
            text = f"{where(k)} does not carry {g.name}"
        else:
            text = f"{format_formula(g)} fails at {where(k)}"
        return located(text, k)
    if isinstance(c, Until):
        stop = lasso.first(0, UNBOUNDED, ev.holding(c.left, False))
        text = (f"no position within {_window(c.interval)} s {property_text(c.right)} with "
                f"{format_formula(c.left)} holding before it")
        if stop is not None:
            text += f"; {format_formula(c.left)} first fails at {where(stop)}"
        return located(text, stop)
    if isinstance(c, Next):
        delay = lasso.time(1) - lasso.time(0)
        if not c.interval.contains(delay):
            return located(f"the first step takes {_time_text(delay)} s, outside {_window(c.interval)}", 1)
        return located(f"{where(1)} does not satisfy {format_formula(c.arg)}", 1)
    return located(f"fails at {where(0)}", 0)


def evaluate(formula: Formula, run: Run) -> Verdict:
    """Check ``formula`` on ``run`` under the pointwise semantics (docs/mitl.md).

    Parameters
    ----------
    formula : Formula
        The MITL formula (:func:`tubeplan.model.mitl.parse` reads one from text).
    run : Run
        A satisfiable lasso run (:func:`tubeplan.synthesize`, or a run file).

    Returns
    -------
    Verdict
        ``satisfied``, and for a violated formula the first failing top-level conjunct, the
        position where it fails and an explanation in words.

    Examples
    --------
    >>> from fractions import Fraction
    >>> from tubeplan.model.mitl import parse
    >>> from tubeplan.model.run import Run, RunStep
    >>> run = Run(True, prefix=(RunStep("R1", Fraction(0), frozenset()),),
    ...           cycle=(RunStep("R3", Fraction(5), frozenset({"goal"})),), period=Fraction(1))
    >>> evaluate(parse("F[0,6] goal"), run).satisfied
    True
    >>> print(evaluate(parse("F[0,4] goal"), run).explanation)
    no position within [0,4] s carries goal; goal first holds at position 1 (R3, t = 5 s)
    """
    ev = _evaluator_for(run)
    for c in conjuncts(formula):
        if not ev.at(c, 0):
            return _explain(ev, c)
    return Verdict(True)


def evaluate_run(run: Run, formula: Union[Formula, str, None] = None, *,
                 max_formula_size: int = MAX_FORMULA_SIZE) -> Verdict:
    """What ``tubeplan evaluate`` does: check ``formula``, or the run's own, on the run.

    Raises :class:`~tubeplan.core.errors.InputError` (exit status 2) when there is no formula or the
    file holds no run, and :class:`~tubeplan.core.errors.SpecSyntaxError` for a malformed formula or
    one of more than ``max_formula_size`` operators and propositions.
    """
    if not run.satisfiable:
        why = f"; reason: {run.reason}" if run.reason else ""
        raise InputError(f"{where(run, 'satisfiable')}: the run file holds no run (satisfiable: false{why}): "
                         "nothing to evaluate")
    from_run = formula is None
    if formula is None:
        formula = run.formula
    if formula is None:
        raise InputError(f"{where(run, 'formula')}: no formula to evaluate: give `formula` or a run file with a "
                         "'formula' field")
    if isinstance(formula, str):
        try:
            formula = parse(formula, max_size=max_formula_size)
        except SpecSyntaxError as exc:
            if not from_run:
                raise
            raise InputError(f"{where(run, 'formula')}: {exc}") from None
    return evaluate(formula, run)
