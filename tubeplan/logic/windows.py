"""The windows of a formula's timed operators on a run: where each is opened, met or failed, and its slack.

Every timed operator (``X F G U``, at any depth) of a formula is opened at the positions of a lasso
run whose truth of it matters; each opening starts a window in time, which the run meets, or fails,
at a position of its own. This is what ``execute`` reports as ``margins.windows`` and what the
timeline figure draws; it is logic on a formula and a run alone, with no dynamics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Optional

from tubeplan.core.decimals import rounded
from tubeplan.logic.evaluator import _evaluator_for
from tubeplan.logic.timing import robustness_dict, time_robustness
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
    children,
    conjuncts,
    format_formula,
)
from tubeplan.model.run import Run

__all__ = ["timed_operators", "Activation", "WindowOccurrence", "window_activations", "unopened_windows",
           "window_slacks"]


def timed_operators(f: Formula, path: tuple = ()) -> list:
    """``(path, node)`` of every timed operator (``X F G U``) of ``f``, in reading order."""
    out = [(path, f)] if isinstance(f, (Next, Eventually, Always, Until)) else []
    for k, child in enumerate(children(f)):
        out += timed_operators(child, path + (k,))
    return out


_OPERATOR_NAMES = {Next: "X", Eventually: "F", Always: "G", Until: "U"}


@dataclass(frozen=True)
class Activation:
    """One opening of a timed operator: at position ``position`` (time ``opened_at``) its window
    ``[opened_at + lo, opened_at + hi]`` starts to count.

    For ``F``, ``U`` and ``X`` ``met_at`` is the time of the first position in the window that
    meets it (None: not met); for ``G`` ``violated_at`` is the first position in the window where
    its argument fails, for ``U`` the position where its left side fails before it is met.
    ``slack`` is defined in :func:`window_slacks`.
    """

    position: int
    opened_at: float
    window: tuple  # absolute [start, end]; end None when unbounded
    satisfied: bool
    met_at: Optional[float] = None
    violated_at: Optional[float] = None
    slack_after_start: Optional[float] = None
    slack_before_end: Optional[float] = None
    slack: Optional[float] = None


@dataclass(frozen=True)
class WindowOccurrence:
    """A timed operator of the formula (``path`` locates it in the AST) and its activations."""

    path: tuple
    node: Formula
    conjunct: Formula
    depth: int  # number of timed operators above it
    activations: tuple

    @property
    def operator(self) -> str:
        return _OPERATOR_NAMES[type(self.node)]

    @property
    def text(self) -> str:
        return format_formula(self.node)

    def tightest(self) -> Optional[Activation]:
        """The activation nearest to failing: the first that fails, else the least slack."""
        if not self.activations:
            return None
        failed = [a for a in self.activations if not a.satisfied]
        if failed:
            return failed[0]
        return min(self.activations, key=lambda a: (math.inf if a.slack is None else a.slack, a.opened_at))


def window_activations(formula: Formula, run: Run) -> list:
    """Every timed operator of ``formula`` with its activations on ``run`` (see :func:`window_slacks`)."""
    ev = _evaluator_for(run)
    lasso = ev.lasso

    def t(k: int) -> Fraction:
        return lasso.time(k)

    def at(g: Formula, k: int) -> bool:
        return ev.at(g, k)

    def canon(k: int) -> int:
        return lasso.canon(k)

    def in_window(i: int, iv) -> list:
        """Positions ``j >= i`` with ``tau(j) - tau(i)`` in ``iv``, each distinct one once (canonical)."""
        out, seen = [], set()
        j = max(i, lasso.at_or_after(t(i) + iv.lo, strict=not iv.lo_closed))
        while iv.contains(t(j) - t(i)):
            c = canon(j)
            if c in seen and j >= lasso.P + lasso.L:  # a whole turn of the cycle seen: the rest repeats
                break
            seen.add(c)
            out.append(c)
            j += 1
        return out

    found: dict = {}

    def record(path, node, conjunct, depth, act):
        found.setdefault(path, (node, conjunct, depth, {}))[3].setdefault(act.position, act)

    def margins_of(i: int, iv, k: Optional[int]) -> tuple:
        lo = t(i) + iv.lo
        hi = None if iv.hi is None else t(i) + iv.hi
        if k is None:
            return None, None, None
        after = float(t(k) - lo)
        before = None if hi is None else float(hi - t(k))
        return after, before, min(after, math.inf if before is None else before)

    def visit(g: Formula, positions: list, path: tuple, conjunct: Formula, depth: int) -> None:
        positions = sorted(set(canon(k) for k in positions))
        if isinstance(g, (Prop, Const)) or not positions:
            return
        if isinstance(g, Not):
            visit(g.arg, positions, path + (0,), conjunct, depth)
            return
        if isinstance(g, (And, Iff)):
            visit(g.left, positions, path + (0,), conjunct, depth)
            visit(g.right, positions, path + (1,), conjunct, depth)
            return
        if isinstance(g, Or):  # one side matters where the other is false
            visit(g.left, [k for k in positions if not at(g.right, k)], path + (0,), conjunct, depth)
            visit(g.right, [k for k in positions if not at(g.left, k)], path + (1,), conjunct, depth)
            return
        if isinstance(g, Implies):  # the premise where the conclusion is false, the conclusion where it holds
            visit(g.left, [k for k in positions if not at(g.right, k)], path + (0,), conjunct, depth)
            visit(g.right, [k for k in positions if at(g.left, k)], path + (1,), conjunct, depth)
            return
        assert isinstance(g, (Next, Eventually, Always, Until))  # the boolean connectives returned above
        iv = g.interval
        below: dict = {}  # child index -> positions where it is opened
        for i in positions:
            start = t(i) + iv.lo
            window = (float(start), None if iv.hi is None else float(t(i) + iv.hi))
            if isinstance(g, Next):
                ok = iv.contains(t(i + 1) - t(i)) and at(g.arg, i + 1)
                k = i + 1 if iv.contains(t(i + 1) - t(i)) else None
                after, before, slack = margins_of(i, iv, k)
                act = Activation(i, float(t(i)), window, ok, met_at=float(t(i + 1)) if ok else None,
                                 slack_after_start=after if ok else None, slack_before_end=before if ok else None,
                                 slack=slack if ok else None)
                if k is not None:
                    below.setdefault(0, []).append(i + 1)
            elif isinstance(g, (Eventually, Until)):
                if isinstance(g, Eventually):
                    goal, stop = g.arg, None
                else:
                    goal, stop = g.right, lasso.first(i, UNBOUNDED, ev.holding(g.left, False))
                k = lasso.first(i, iv, ev.holding(goal), stop=stop)
                after, before, slack = margins_of(i, iv, k)
                # an until that fails because its left side fails first: where it failed
                broke = k is None and stop is not None and (iv.hi is None or t(stop) - t(i) <= iv.hi)
                act = Activation(i, float(t(i)), window, k is not None, met_at=None if k is None else float(t(k)),
                                 violated_at=float(t(stop)) if broke and stop is not None else None,
                                 slack_after_start=after, slack_before_end=before, slack=slack)
                if isinstance(g, Eventually):
                    if k is not None:
                        below.setdefault(0, []).append(k)
                else:
                    last = k if k is not None else stop
                    if last is None:
                        last = i + lasso.L + max(0, lasso.P - i)
                    below.setdefault(0, []).extend(range(i, last if k is not None else last + 1))
                    if k is not None:
                        below.setdefault(1, []).append(k)
            else:  # Always
                k = lasso.first(i, iv, ev.holding(g.arg, False))
                slack = None
                if k is None:
                    fails = ev.holding(g.arg, False)
                    sides = []
                    before_window = [j for j in range(i, lasso.at_or_after(start, strict=not iv.lo_closed))
                                     if not at(g.arg, j)]
                    if before_window:
                        sides.append(float(start - t(before_window[-1])))
                    if iv.hi is not None:
                        later = lasso.first(i, Interval(iv.hi, None, not iv.hi_closed), fails)
                        if later is not None:
                            sides.append(float(t(later) - (t(i) + iv.hi)))
                    slack = min(sides) if sides else None
                act = Activation(i, float(t(i)), window, k is None, violated_at=None if k is None else float(t(k)),
                                 slack=slack)
                below.setdefault(0, []).extend(in_window(i, iv))
            record(path, g, conjunct, depth, act)
        kids = children(g)
        for index, child in enumerate(kids):
            visit(child, below.get(index, []), path + (index,), conjunct, depth + 1)

    tops = conjuncts(formula)
    offset = 0
    for c in tops:
        visit(c, [0], ("conjunct", offset), c, 0)
        offset += 1
    out = []
    for c_index, c in enumerate(tops):
        for path, node in timed_operators(c, ("conjunct", c_index)):
            node_, conjunct, depth, acts = found.get(path, (node, c, None, {}))
            if depth is None:
                depth = sum(1 for k in range(2, len(path))
                            if isinstance(_at_path(c, path[2:k]), (Next, Eventually, Always, Until)))
            out.append(WindowOccurrence(path, node, c, depth, tuple(acts[k] for k in sorted(acts))))
    return out


def _at_path(f: Formula, path: tuple) -> Formula:
    for k in path:
        f = children(f)[k]
    return f



def unopened_windows(formula: Formula) -> list:
    """Every timed operator of ``formula`` where no run is known (a replay that stopped): the top-level
    ones opened at 0 with no verdict, the nested ones with no opening (where they open is not known)."""
    out = []
    for k, c in enumerate(conjuncts(formula)):
        for path, node in timed_operators(c, ("conjunct", k)):
            top = path == ("conjunct", k)
            acts: tuple[Activation, ...] = ()
            if top:
                iv = node.interval
                acts = (Activation(0, 0.0, (float(iv.lo), None if iv.hi is None else float(iv.hi)), False),)
            out.append(WindowOccurrence(path, node, c, 0 if top else 1, acts))
    return out


def window_slacks(formula: Formula, run: Run, *, robustness: bool = True) -> list:
    """Every timed operator of ``formula`` (``X F G U``, at any depth) with its tightest activation on
    ``run`` (docs/formats.md, ``margins.windows``).

    An operator is *opened* (activated) at each position whose truth of it matters: a top-level one at
    position 0; under ``G_I`` at every position of that window, under ``F_I`` at the position that
    met it, under ``U_I`` (right side) at the position that met it and (left side) at every position
    before; under ``X`` at the next position; under ``a -> .`` where ``a`` holds, and under ``a | .``
    where ``a`` fails. Opened at time ``s``, its window is ``[s + lo, s + hi]``. For ``F``, ``U``
    and ``X``: ``met_at`` is the first position in the window that meets it, ``slack_after_start`` and
    ``slack_before_end`` its distances to the window's ends, ``slack`` the smaller (how far the
    arrival could move in time and still be in the window). For ``G``: ``violated_at`` is the first
    position in the window where its argument fails (for ``U``: where its left side fails before it
    is met, if it does), and ``slack`` (when it holds) how far either end
    of the window could move outwards before a failing position falls in it (None: never). Each
    operator is reported with its tightest activation: the first that fails, else the least slack.
    ``time_robustness`` and ``time_robustness_per_leg`` are the operator's least over all its
    activations (:func:`tubeplan.logic.timing.time_robustness`), as ``{"left", "right"}`` (``"inf"``: no shift changes
    the verdict; None: not computed, or not asked for: ``robustness`` false).
    """
    out = []
    for occ in window_activations(formula, run):
        iv = occ.node.interval
        a = occ.tightest()
        entry = {
            "conjunct": format_formula(occ.conjunct), "operator": occ.operator, "text": occ.text,
            "nested": occ.depth > 0,
            "window": [float(iv.lo), None if iv.hi is None else float(iv.hi)],
            "activations": len(occ.activations),
            "failed_activations": sum(not x.satisfied for x in occ.activations),
            "opened_at": None, "window_at": None, "deadline": None, "satisfied": None,
            "met_at": None, "violated_at": None,
            "slack_after_start": None, "slack_before_end": None, "slack": None,
        }
        if a is not None:
            entry.update({
                "opened_at": rounded(a.opened_at, 6), "window_at": [rounded(a.window[0], 6), rounded(a.window[1], 6)],
                "deadline": rounded(a.window[1], 6), "satisfied": a.satisfied,
                "met_at": rounded(a.met_at, 6), "violated_at": rounded(a.violated_at, 6),
                "slack_after_start": rounded(a.slack_after_start, 6),
                "slack_before_end": rounded(a.slack_before_end, 6),
                "slack": rounded(a.slack, 6),
            })
        uniform, per_leg = time_robustness(occ.node, run, [x.position for x in occ.activations] if robustness else [])
        entry["time_robustness"] = robustness_dict(uniform)
        entry["time_robustness_per_leg"] = robustness_dict(per_leg)
        out.append(entry)
    return out
