"""Enclosures over a box by uniform subdivision: of an expression and its gradient, and of the Jacobian of the dynamics.

:func:`enclose` evaluates the expression (:func:`tubeplan.control.autodiff.evaluate`) first on
sub-boxes along every name it uses, then once more for every gradient entry along only the
names that entry uses, with the whole budget, and keeps the intersection of the two
enclosures (both contain every true value, so their intersection does). The subdivision covers
the box exactly: adjacent pieces share their end points, and the outermost ends are the box's
own.

:func:`jacobian_enclosure` applies this to each ``f_i`` of a mission's :class:`Dynamics`; a row
whose ``f_i`` may be undefined somewhere on the domain is unbounded in every entry, since no
tube can be certified for it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, NamedTuple, Optional, Union

import numpy as np

from tubeplan.control.autodiff import evaluate
from tubeplan.control.interval import Interval
from tubeplan.model.expr import CONSTANTS, Expr, free_names, parse_expr

__all__ = [
    "ExpressionEnclosure",
    "enclose",
    "Enclosure",
    "UnboundedEntry",
    "jacobian_enclosure",
    "entry_name",
    "column_names",
]


def _pieces(budget: int, d: int) -> int:
    """The largest ``m >= 1`` with ``m ** d <= budget``."""
    if d == 0:
        return 1
    m = max(1, int(round(budget ** (1.0 / d))))
    while m > 1 and m ** d > budget:
        m -= 1
    while (m + 1) ** d <= budget:
        m += 1
    return m


def _edges(lo: float, hi: float, m: int) -> np.ndarray:
    """``m + 1`` nondecreasing points from exactly ``lo`` to exactly ``hi``."""
    edges = np.linspace(lo, hi, m + 1)
    edges[0], edges[-1] = lo, hi
    return np.maximum.accumulate(edges)


def _splittable(box: Mapping[str, tuple], name: str) -> bool:
    lo, hi = box[name]
    return math.isfinite(lo) and math.isfinite(hi) and hi > lo


def _subdivided(box: Mapping[str, tuple], split, budget: int):
    """The sub-boxes of ``box`` cutting each name of ``split`` into equal pieces: ``(env, count)``.

    Names not split are bound to their whole range (0-d). Adjacent pieces share their ends, so
    the sub-boxes cover the box exactly.
    """
    split = [n for n in split if _splittable(box, n)]
    m = _pieces(budget, len(split))
    env = {name: Interval(*box[name]) for name in box}
    if not split:
        return env, 1
    index = np.indices((m,) * len(split)).reshape(len(split), -1)
    for k, name in enumerate(split):
        edges = _edges(float(box[name][0]), float(box[name][1]), m)
        env[name] = Interval(edges[index[k]], edges[index[k] + 1])
    return env, m ** len(split)


def _count(x: Interval) -> str:
    bad = int(np.count_nonzero(~x.finite))
    total = int(x.lo.size)
    return f"(not finite on {bad} of {total} sub-boxes)" if total > 1 else ""


def _with_count(reason: str, x: Interval) -> str:
    count = _count(x)
    return f"{reason} {count}" if count else reason


@dataclass(frozen=True)
class ExpressionEnclosure:
    """The enclosure of one expression and its gradient over a box.

    ``value`` and each ``gradient[name]`` are ``(lo, hi)`` floats; a name the expression does not
    use has no entry (its derivative is exactly 0). ``undefined`` says the expression may be
    undefined somewhere on the box; then every gradient entry is ``(-inf, inf)``. ``reasons`` gives
    a short reason for the value (key None) and each entry that is not finite. ``boxes`` counts
    the sub-boxes evaluated over all passes.
    """

    value: tuple
    gradient: Mapping[str, tuple]
    undefined: bool
    boxes: int
    reasons: Mapping = field(default_factory=dict)

    @property
    def finite(self) -> bool:
        ends = list(self.value) + [e for pair in self.gradient.values() for e in pair]
        return all(math.isfinite(e) for e in ends)


def _check_box(box: Mapping[str, tuple]) -> dict:
    checked = {}
    for name, pair in box.items():
        lo, hi = (float(e) for e in pair)
        if math.isnan(lo) or math.isnan(hi) or lo > hi:
            raise ValueError(f"the range of {name!r} must have lower <= upper, got [{lo}, {hi}]")
        checked[name] = (lo, hi)
    return checked


def enclose(expression: Union[str, Expr], box: Mapping[str, tuple],
            budget: int = 4096) -> ExpressionEnclosure:
    """Enclose ``expression`` and its gradient over ``box`` (name -> ``(lower, upper)``).

    The names the expression uses are subdivided uniformly into ``m`` pieces each with
    ``m ** (number of names) <= budget``; then each gradient entry is enclosed again with the
    whole budget spent on the names it depends on, and the two enclosures are intersected.
    """
    if not isinstance(budget, (int, np.integer)) or isinstance(budget, bool) or budget < 1:
        raise ValueError(f"budget must be a positive integer, got {budget!r}")
    tree = parse_expr(expression) if isinstance(expression, str) else expression
    box = _check_box(box)
    used = list(free_names(tree))
    missing = [n for n in used if n not in box]
    if missing:
        raise ValueError(f"no range given for {', '.join(map(repr, missing))}")
    with np.errstate(all="ignore"):
        env, boxes = _subdivided(box, used, budget)
        main = evaluate(tree, env)
        value = main.value.hull()
        reasons: dict[Optional[str], str] = {}
        if not value.all_finite:
            reasons[None] = _with_count(main.why or "unbounded", main.value)
        undefined = bool(np.any(main.value.undefined))
        if undefined:
            cause = reasons[None]
            gradient = {n: (-math.inf, math.inf) for n in main.grad}
            reasons.update({n: f"the expression may be undefined: {cause}" for n in main.grad})
            return ExpressionEnclosure((-math.inf, math.inf), gradient, True, boxes, reasons)
        hulls = {n: g.hull() for n, g in main.grad.items()}
        whys = {n: _with_count(main.grad_why.get(n) or "unbounded", g)
                for n, g in main.grad.items() if not hulls[n].all_finite}
        full = frozenset(n for n in used if _splittable(box, n))
        passes: dict[frozenset[str], list[str]] = {}
        for name, deps in main.gdeps.items():
            deps = frozenset(d for d in deps if d in full)
            if deps and deps != full:
                passes.setdefault(deps, []).append(name)
        for deps, names in passes.items():
            sub_env, count = _subdivided(box, sorted(deps), budget)
            boxes += count
            sub = evaluate(tree, sub_env)
            for name in names:  # both enclose every value of the entry: so does their intersection
                g = sub.grad[name]
                h, old = g.hull(), hulls[name]
                hulls[name] = Interval(max(float(h.lo), float(old.lo)), min(float(h.hi), float(old.hi)))
                if hulls[name].all_finite:
                    whys.pop(name, None)
                elif not h.all_finite:
                    whys[name] = _with_count(sub.grad_why.get(name) or "unbounded", g)
        reasons.update(whys)
    gradient = {n: (float(h.lo), float(h.hi)) for n, h in hulls.items()}
    return ExpressionEnclosure((float(value.lo), float(value.hi)), gradient, False, boxes, reasons)


# ------------------------------------------------------------------------------------------------
# The Jacobian of the dynamics


class UnboundedEntry(NamedTuple):
    """A Jacobian entry ``(i, j)`` that is not finite, and why in a few words."""

    i: int
    j: int
    reason: str


@dataclass(frozen=True)
class Enclosure:
    """A box ``lo <= J <= hi`` containing the Jacobian ``J = df/d(chi, v, u)`` on the domain.

    ``lower``/``upper`` is the domain (3n numbers each, order chi, v, u); ``lo``/``hi`` are n rows
    of 3n floats, columns chi (n), v (n), u (n). An entry that is exactly constant on the domain
    (one ``f_i`` does not use, or uses linearly, such as 0 and 1) is the point ``[c, c]``.
    ``values`` are the ``(lo, hi)`` enclosures of the ``f_i``; ``boxes`` the sub-boxes evaluated;
    ``reasons`` ``((i, j), text)`` pairs for entries that are not finite.
    """

    lower: tuple
    upper: tuple
    lo: tuple
    hi: tuple
    boxes: int
    values: tuple = ()
    reasons: tuple = ()

    @property
    def finite(self) -> bool:
        """Whether every entry is finite (then the LMIs at the vertices can certify a tube)."""
        return bool(np.all(np.isfinite(np.array(self.lo))) and np.all(np.isfinite(np.array(self.hi))))

    @property
    def widths(self) -> tuple:
        """``hi - lo`` per entry, as n rows of 3n floats."""
        return tuple(tuple(h - l for l, h in zip(lo_row, hi_row))
                     for lo_row, hi_row in zip(self.lo, self.hi))

    def contains(self, J, atol: float = 0.0) -> bool:
        """Whether the n x 3n matrix ``J`` lies in the box (each entry within ``atol``)."""
        J = np.asarray(J, dtype=float)
        lo, hi = np.array(self.lo, dtype=float), np.array(self.hi, dtype=float)
        if J.shape != lo.shape:
            raise ValueError(f"J must have shape {lo.shape}, got {J.shape}")
        return bool(np.all((lo - atol <= J) & (J <= hi + atol)))

    def unbounded_entries(self) -> tuple:
        """The entries that are not finite, each as ``UnboundedEntry(i, j, reason)``."""
        reasons = dict(self.reasons)
        found = []
        for i, (lo_row, hi_row) in enumerate(zip(self.lo, self.hi)):
            for j, (lo, hi) in enumerate(zip(lo_row, hi_row)):
                if not (math.isfinite(lo) and math.isfinite(hi)):
                    found.append(UnboundedEntry(i, j, reasons.get((i, j), "unbounded")))
        return tuple(found)


def column_names(dynamics) -> tuple:
    """The names of the Jacobian's columns: position, velocity, input."""
    return tuple(dynamics.position) + tuple(dynamics.velocity) + tuple(dynamics.input)


def entry_name(dynamics, i: int, j: int) -> str:
    """Entry ``(i, j)`` for humans, ``d(v2')/d(y)``: ``f_i`` is the derivative of velocity ``i``."""
    return f"d({dynamics.velocity[i]}')/d({column_names(dynamics)[j]})"


def jacobian_enclosure(dynamics, lower, upper, budget: int = 4096) -> Enclosure:
    """Enclose ``df/d(chi, v, u)`` over the box ``lower <= (chi, v, u) <= upper``.

    Each ``f_i`` is enclosed by :func:`enclose` with ``budget`` sub-boxes per pass over the
    variables it uses. A row whose ``f_i`` may be undefined somewhere is unbounded throughout.
    """
    names = column_names(dynamics)
    n = len(dynamics.position)
    if not (len(dynamics.velocity) == len(dynamics.input) == len(dynamics.f_text) == n):
        raise ValueError("position, velocity, input and f must have the same length")
    if len(set(names)) != len(names):
        raise ValueError(f"the coordinate names must be distinct, got {names}")
    lower = tuple(float(e) for e in lower)
    upper = tuple(float(e) for e in upper)
    if len(lower) != 3 * n or len(upper) != 3 * n:
        raise ValueError(f"lower and upper need {3 * n} numbers (chi, v, u), got {len(lower)} and "
                         f"{len(upper)}")
    box = dict(zip(names, zip(lower, upper)))
    lo_rows, hi_rows, values, reasons = [], [], [], []
    boxes = 0
    for i, text in enumerate(dynamics.f_text):
        tree = parse_expr(text)
        unknown = [name for name in free_names(tree) if name not in box and name not in CONSTANTS]
        if unknown:
            raise ValueError(f"f[{i}] = {text!r} uses {', '.join(map(repr, unknown))}, which is not "
                             "a position, velocity or input")
        result = enclose(tree, box, budget)
        boxes += result.boxes
        values.append(result.value)
        lo_row, hi_row = [], []
        for j, name in enumerate(names):
            lo, hi = result.gradient.get(name, (0.0, 0.0))
            if result.undefined:
                lo, hi = -math.inf, math.inf
            lo_row.append(lo)
            hi_row.append(hi)
            if not (math.isfinite(lo) and math.isfinite(hi)):
                why = result.reasons.get(name) or result.reasons.get(None) or "unbounded"
                if result.undefined and name not in result.gradient:
                    why = f"the expression may be undefined: {result.reasons.get(None)}"
                reasons.append(((i, j), f"{dynamics.velocity[i]}' = {text}: {why}"))
        lo_rows.append(tuple(lo_row))
        hi_rows.append(tuple(hi_row))
    return Enclosure(lower, upper, tuple(lo_rows), tuple(hi_rows), boxes, tuple(values),
                     tuple(reasons))
