"""Time robustness as tubeplan reports it: the least over a formula's activations, in JSON and in words.

:mod:`tubeplan.logic.robustness` computes how far the arrivals after one position of a lasso run may
move before the verdict of a formula there changes. The report of ``execute`` needs it for every
timed operator over all the positions that opened it, and for the whole formula at position 0;
the report holds it as ``{"left", "right"}`` (``"inf"`` for infinity, null when not computed),
and the summary, the HTML page, the timeline figure and ``tubeplan evaluate --robustness`` say
it in words (docs/formats.md, "Time robustness").
"""
from __future__ import annotations

import math
from fractions import Fraction
from typing import Optional, Union

from tubeplan.core.limits import MAX_FORMULA_SIZE
from tubeplan.logic.evaluator import Verdict, evaluate_run
from tubeplan.logic.legsearch import RobustnessLimitError
from tubeplan.logic.robustness import TimeRobustness, per_leg_robustness, uniform_robustness
from tubeplan.model.mitl import Formula, parse
from tubeplan.model.run import Run

__all__ = ["time_robustness", "robustness_dict", "robustness_text", "evaluate_robustness"]


def time_robustness(formula: Formula, run: Run, positions=(0,)) -> tuple:
    """The least time robustness of ``formula`` over ``positions`` of ``run``: ``(uniform, per_leg)``.

    Each a :class:`~tubeplan.logic.robustness.TimeRobustness` whose ``left`` and ``right`` are the least
    over the positions (:func:`~tubeplan.logic.robustness.uniform_robustness`,
    :func:`~tubeplan.logic.robustness.per_leg_robustness`): how far the arrivals after any of them may
    move earlier or later before the verdict of ``formula`` there changes. ``per_leg`` is None
    when its search went past its limit; both are None without positions. Positions whose
    suffixes are the same timed word up to a shift (the repetitions of the cycle, also those a
    realised run unrolls into its prefix) have the same robustness, and are computed once.
    """
    if not positions:
        return None, None
    short, canon = _folded(run)
    positions = sorted({canon(k) for k in positions})
    uniform = [uniform_robustness(formula, short, k) for k in positions]
    try:
        legs: Optional[list] = [per_leg_robustness(formula, short, k) for k in positions]
    except RobustnessLimitError:
        legs = None

    def least(found: list) -> TimeRobustness:
        return TimeRobustness(left=min(r.left for r in found), right=min(r.right for r in found))

    return least(uniform), None if legs is None else least(legs)


def _folded(run: Run) -> tuple:
    """``run`` as the shortest lasso of the same infinite timed run, and the map of positions to it.

    A realised run unrolls the replayed repetitions of the cycle into its prefix; while the prefix
    ends with the cycle's last entry one period earlier, that entry starts the cycle instead.
    """
    if "folded" not in run.memo:
        prefix, cycle, period = list(run.prefix), list(run.cycle), Fraction(run.period)
        while prefix and (prefix[-1].state, prefix[-1].labels, prefix[-1].time) == \
                (cycle[-1].state, cycle[-1].labels, cycle[-1].time - period):
            cycle = [prefix.pop()] + cycle[:-1]
        short = run if len(prefix) == len(run.prefix) else Run(True, tuple(prefix), tuple(cycle), period)
        run.memo["folded"] = short
    short = run.memo["folded"]
    P, L = len(short.prefix), len(short.cycle)
    return short, lambda k: k if k < P else P + (k - P) % L


def robustness_dict(rb: Optional[TimeRobustness]) -> Optional[dict]:
    """A time robustness as the report holds it: ``{"left", "right"}`` in seconds (to 6 decimals),
    ``"inf"`` for infinity; None (null) when not computed."""
    if rb is None:
        return None

    def value(x) -> Union[float, str]:
        return "inf" if math.isinf(x) else round(float(x), 6)

    return {"left": value(rb.left), "right": value(rb.right)}


def _seconds(x) -> str:
    """A time robustness in seconds, to a tenth of a second (two digits below that, so that it never reads 0.0 s)."""
    x = float(x)
    return f"{x:.2g} s" if 0 < x < 0.05 else f"{x:.1f} s"


def robustness_text(satisfied: bool, uniform: Optional[dict], per_leg: Optional[dict] = None, *,
                    same_per_leg: bool = True) -> str:
    """How far the arrivals may move before a verdict changes, in words.

    ``uniform`` and ``per_leg`` are time robustnesses as a report holds them (``{"left", "right"}``
    in seconds, ``"inf"`` when no amount changes the verdict; None when not computed). For a
    satisfied verdict, e.g. "the arrivals may be 19.3 s later or 1.0 s earlier (per leg: 9.3 s
    later)"; for a violated one, how far they would have to move to change it. The per-leg
    amounts are named where they are smaller, and said to be the same otherwise (unless
    ``same_per_leg`` is false).

    Examples
    --------
    >>> robustness_text(True, {"left": 1, "right": 19.3}, {"left": 1, "right": 9.3})
    'the arrivals may be 19.3 s later or 1.0 s earlier (per leg: 9.3 s later)'
    >>> robustness_text(True, {"left": "inf", "right": "inf"}, {"left": "inf", "right": "inf"})
    'no delay or advance of the arrivals changes the verdict'
    >>> robustness_text(False, {"left": "inf", "right": 1}, None)
    'it takes the arrivals 1.0 s later to change the verdict; no advance does (per leg: n/a)'
    """
    if uniform is None:
        return "not computed"

    def seconds(rb: dict, side: str):
        return math.inf if rb[side] == "inf" else rb[side]

    later, earlier = seconds(uniform, "right"), seconds(uniform, "left")
    moves = " or ".join(f"{_seconds(x)} {word}" for x, word in ((later, "later"), (earlier, "earlier"))
                        if not math.isinf(x))
    if math.isinf(later) and math.isinf(earlier):
        text = "no delay or advance of the arrivals changes the verdict"
    elif satisfied:
        text = f"the arrivals may be {moves}"
        if math.isinf(later) or math.isinf(earlier):
            text += "; no delay changes the verdict" if math.isinf(later) else "; no advance changes the verdict"
    else:
        text = f"it takes the arrivals {moves} to change the verdict"
        if math.isinf(later) or math.isinf(earlier):
            text += "; no delay does" if math.isinf(later) else "; no advance does"
    if per_leg is None:
        return text + " (per leg: n/a)"
    sides = ((seconds(per_leg, "right"), later, "later"), (seconds(per_leg, "left"), earlier, "earlier"))
    legs = [f"{_seconds(x)} {word}" for x, whole, word in sides if x != whole]
    if not legs:
        everything = math.isinf(later) and math.isinf(earlier)
        return text if everything or not same_per_leg else text + " (the same per leg)"
    return text + f" (per leg: {', '.join(legs)})"


def evaluate_robustness(run: Run, formula: Union[Formula, str, None] = None, *,
                        max_formula_size: int = MAX_FORMULA_SIZE) -> tuple:
    """What ``tubeplan evaluate --robustness`` prints: ``(verdict, line)``.

    ``verdict`` is :func:`~tubeplan.logic.evaluator.evaluate_run`'s (which refuses what it refuses);
    ``line`` the formula's time robustness at position 0, uniform and per leg, in words:
    ``"time robustness: the arrivals may be 5.7 s later or 0.3 s earlier (the same per leg)"``.
    """
    verdict: Verdict = evaluate_run(run, formula, max_formula_size=max_formula_size)
    given = run.formula if formula is None else formula  # evaluate_run refused a run with neither
    f = given if isinstance(given, Formula) else parse(str(given), max_size=max_formula_size)
    uniform, per_leg = time_robustness(f, run)
    return verdict, "time robustness: " + robustness_text(verdict.satisfied, robustness_dict(uniform),
                                                          robustness_dict(per_leg))
