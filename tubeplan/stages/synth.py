"""Synthesis: a least-duration accepting lasso run of a WTS for an MITL formula (``tubeplan synth``).

The formula is translated to a timed Büchi automaton (:mod:`tubeplan.logic.automaton`), whose product
with the WTS is searched on the fly (:mod:`tubeplan.logic.product`) in the coarsest exact time unit; the
product's least lasso then bounds an exact search for a shorter WTS lasso (:mod:`tubeplan.logic.lassos`),
so that the plan is the least ``prefix duration + period`` among the WTS's lassos.
The result is a :class:`tubeplan.model.formats.Run`; when there is none, its ``reason`` names the
smallest top-level conjunct that no run of the WTS satisfies on its own, if there is one.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, Optional, Union

from tubeplan.core.errors import FormatError, InputError
from tubeplan.core.limits import (
    MAX_CLOCK_TICKS,
    MAX_EXPORT_EDGES,
    MAX_FORMULA_SIZE,
    MAX_LASSO_SEARCH,
    MAX_PRODUCT_NODES,
)
from tubeplan.core.outputs import write_text_atomic
from tubeplan.logic.automaton import ClockRangeError, TimedBuchiAutomaton, formula_constants
from tubeplan.logic.lassos import least_lasso
from tubeplan.logic.product import Lasso, Product, ProductLimitError, time_unit
from tubeplan.logic.timemargin import tightened
from tubeplan.model import mitl
from tubeplan.model.formats import (
    WTS,
    Run,
    RunStep,
    decimal_number,
    dumps,
    load_wts,
    run_to_dict,
    where,
)
from tubeplan.model.provenance import decision_record
from tubeplan.model.wts import earliest_arrival

__all__ = ["SynthResult", "synthesize", "synth_file", "write_exports", "query_path"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SynthResult:
    """A run (satisfiable, or saying why there is none) with the automaton and product it came from."""

    run: Run
    automaton: TimedBuchiAutomaton
    product: Product
    unit: Fraction
    lasso: Optional[Lasso]

    def to_dict(self) -> dict:
        """The run file's content (docs/formats.md)."""
        return run_to_dict(self.run)


def _size(f: mitl.Formula) -> int:
    return 1 + sum(map(_size, mitl.children(f)))


@dataclass(frozen=True)
class _Limits:
    product_nodes: Optional[int] = MAX_PRODUCT_NODES
    clock_ticks: Optional[int] = MAX_CLOCK_TICKS


@dataclass(frozen=True)
class _Search:
    """The automaton, the product and its least lasso (None: the product has no accepting run)."""

    tba: TimedBuchiAutomaton
    product: Product
    unit: Fraction
    lasso: Optional[Lasso]


#: Most ticks of the time unit a transition may last: the search adds durations exactly as integers,
#: and compares them with float bounds (at most 2^1023).
MAX_DURATION_TICKS = 2 ** 62


def _refuse_fine_unit(wts: WTS, unit: Fraction) -> None:
    """Refuse durations so fine-grained that one transition lasts more than MAX_DURATION_TICKS ticks."""
    if not wts.transitions:
        return
    longest = max(range(len(wts.transitions)), key=lambda i: wts.transitions[i].duration)
    ticks = Fraction(wts.transitions[longest].duration) / unit
    if ticks <= MAX_DURATION_TICKS:
        return
    finest = max(range(len(wts.transitions)), key=lambda i: Fraction(wts.transitions[i].duration).denominator)
    fine, long = wts.transitions[finest].duration, wts.transitions[longest].duration
    raise FormatError(f"{where(wts, f'transitions[{finest}].duration')}: a duration of {decimal_number(fine)} s "
                      f"makes synth's time unit (the greatest common divisor of every duration and time bound) "
                      f"{decimal_number(unit)} s, so transitions[{longest}] ({decimal_number(long)} s) lasts about "
                      f"10^{len(str(int(ticks))) - 1} ticks, more than the 2^62 synth counts in; durations and "
                      "bounds must lie on a coarser common grid, such as the sampling time's")


def _search(wts: WTS, formula: mitl.Formula, limits: _Limits = _Limits()) -> _Search:
    unit = time_unit(list(formula_constants(formula)) + [t.duration for t in wts.transitions])
    _refuse_fine_unit(wts, unit)
    tba = TimedBuchiAutomaton(formula, unit, max_ticks=limits.clock_ticks)
    product = Product(wts, tba, unit, max_nodes=limits.product_nodes)
    return _Search(tba, product, unit, product.search().lasso)


def _window_words(interval: mitl.Interval) -> str:
    """`` between 6 s and 12 s``, `` at or after 5 s``, `` within (1,2] s`` or nothing for [0,inf)."""
    if interval.is_default:
        return ""
    lo = mitl.format_number(interval.lo)
    if interval.hi is None:
        return f" {'at or after' if interval.lo_closed else 'after'} {lo} s"
    if interval.lo_closed and interval.hi_closed:
        hi = mitl.format_number(interval.hi)
        return f" at {lo} s" if interval.lo == interval.hi else f" between {lo} s and {hi} s"
    return f" within {mitl.format_interval(interval)} s"


def _a(name: str) -> str:
    return f"{'an' if name[:1] in 'aeiou' else 'a'} {name}"


def _explain(f: mitl.Formula, wts: Optional[WTS] = None) -> str:
    """A plain-words reason why no run satisfies the conjunct ``f``."""
    if isinstance(f, mitl.Eventually) and isinstance(f.arg, mitl.Prop):
        ever = " ever" if f.interval.is_default else ""
        reason = f"no run{ever} reaches {_a(f.arg.name)} state{_window_words(f.interval)}"
        if wts is not None and not f.interval.is_default:
            first = earliest_arrival(wts, f.arg.name)
            if first is None:
                reason += ": no run reaches one at all"
            elif f.interval.hi is not None and first > f.interval.hi:
                reason += f": the earliest any run arrives at one is {decimal_number(first)} s"
        return reason
    if isinstance(f, mitl.Always) and isinstance(f.arg, mitl.Not) and isinstance(f.arg.arg, mitl.Prop):
        return f"every run visits {_a(f.arg.arg.name)} state{_window_words(f.interval)}"
    if isinstance(f, mitl.Always) and isinstance(f.arg, mitl.Prop):
        return f"no run stays in {f.arg.name} states{_window_words(f.interval)}"
    if isinstance(f, mitl.Prop):
        return f"no initial state is labelled {f.name}"
    return "no run of the WTS satisfies it"


def _reason(wts: WTS, formula: mitl.Formula, limits: _Limits) -> str:
    if not wts.initial:
        return "the WTS has no initial state"
    if _search(wts, mitl.Const(True), limits).lasso is None:
        return "the WTS has no infinite run: every path ends in a state without outgoing transitions"
    parts = mitl.conjuncts(formula)
    if len(parts) == 1:
        return f"{mitl.format_formula(formula)}: {_explain(formula, wts)}"
    for part in sorted(parts, key=_size):
        if _search(wts, part, limits).lasso is None:
            return f"{mitl.format_formula(part)}: {_explain(part, wts)}"
    return "no run of the WTS satisfies all conjuncts together, though each one alone is satisfiable"


#: Most paths and candidates searched for a plan that keeps a margin when no plan satisfies the
#: tightened formula (then nothing bounds the search; the tightening is exact for most formulas).
UNBOUNDED_MARGIN_SEARCH = 1000


def _robust_enough(formula: mitl.Formula, margin: Fraction, strong: mitl.Formula):
    """The exact test of a candidate plan: the formula holds and keeps ``margin`` per leg.

    Where the exact robustness search reaches its node limit, the tightened formula decides (it
    implies the margin, so no plan without it is ever accepted).
    """
    from tubeplan.logic.evaluator import evaluate
    from tubeplan.logic.legsearch import RobustnessLimitError
    from tubeplan.logic.robustness import per_leg_right_at_least

    def accepts(run: Run) -> bool:
        if not evaluate(formula, run).satisfied:
            return False
        try:
            return per_leg_right_at_least(formula, run, margin)
        except RobustnessLimitError:
            return evaluate(strong, run).satisfied
    return accepts


def _largest_margin(wts: WTS, formula: mitl.Formula, below: Fraction, unit: Fraction, limits: _Limits) -> tuple:
    """The largest multiple ``m`` of ``unit`` below ``below`` whose tightened formula has a plan, and
    the smallest top-level conjunct that ``m + unit`` leaves without a plan (None: only all together)."""
    lo, hi = 0, int(below / unit) + (0 if (below / unit).denominator == 1 else 1)  # lo: has a plan; hi: none
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _search(wts, tightened(formula, mid * unit), limits).lasso is not None:
            lo = mid
        else:
            hi = mid
    limiting = None
    for part in sorted(mitl.conjuncts(formula), key=_size):
        if _search(wts, tightened(part, hi * unit), limits).lasso is None:
            limiting = part
            break
    return lo * unit, limiting


def _plan_with_margin(wts: WTS, formula: mitl.Formula, found: _Search, margin: Fraction, limits: _Limits,
                      budget: int, extra: dict) -> tuple:
    """The least WTS lasso whose per-leg right time robustness is at least ``margin``, or (None, reason).

    The tightened formula (:func:`tubeplan.logic.timemargin.tightened`) has plans that keep the margin;
    its least product lasso bounds an exact best-first search of the WTS's lassos, pruned by the
    product of ``formula`` itself and decided by the exact robustness, so that a shorter plan that
    keeps the margin without satisfying the tightened formula is found too.
    """
    strong = tightened(formula, margin)
    bounded = _search(wts, strong, limits)
    product, unit = found.product, found.unit
    bound = math.inf if bounded.lasso is None else Fraction(bounded.lasso.cost * bounded.unit) / unit
    if bounded.lasso is None:  # nothing bounds the search: look a little way for a plan tightening misses
        budget = min(budget, UNBOUNDED_MARGIN_SEARCH)
    least = least_lasso(product, formula, bound, budget, accepts=_robust_enough(formula, margin, strong))
    extra["statistics"]["wts_lassos"] = {"complete": least.complete, "paths": least.paths,
                                        "candidates": least.candidates, "evaluated": least.evaluated}
    lasso = least.lasso
    if lasso is None and bounded.lasso is not None:
        lasso = _in_unit(bounded.lasso, bounded.unit, unit)
    if lasso is None:
        reached, limiting = _largest_margin(wts, formula, margin, unit, limits)
        plan = f" (`--time-margin {decimal_number(reached)}` plans for it)" if reached else ""
        which = (f"; {mitl.format_formula(limiting)} limits it" if limiting is not None else
                 "; the conjuncts together limit it")
        searched = "" if least.complete else (f", and a search of {least.paths + least.candidates} paths and "
                                              f"candidates found no other plan that keeps it")
        return None, (f"no plan keeps a time margin of {decimal_number(margin)} s (per-leg delays): the "
                      f"largest margin a plan keeps is {decimal_number(reached)} s{plan}{which}{searched}")
    if least.complete or least.lasso is not None:
        extra["least"] = {"proven": True}
    else:
        extra["least"] = {"proven": False, "lower_bound": decimal_number(least.lower_bound * unit),
                          "why": f"the search for a shorter plan that keeps the margin stopped after "
                                 f"{least.paths + least.candidates} paths and candidates (`max_lasso_search`)"}
    return lasso, None


def _margin_kept(formula: mitl.Formula, run: Run, margin: Fraction) -> dict:
    """The run file's ``time_margin``: the margin asked for and the plan's own per-leg right robustness."""
    from tubeplan.logic.legsearch import RobustnessLimitError
    from tubeplan.logic.robustness import per_leg_later

    try:
        later = per_leg_later(formula, run)
        kept: Any = "inf" if later == math.inf else decimal_number(later)
    except RobustnessLimitError:
        kept = None
    return {"required": decimal_number(margin), "per_leg_right": kept}


def _in_unit(lasso: Lasso, unit: Fraction, target: Fraction) -> Lasso:
    """``lasso`` (ticks of ``unit``) in ticks of ``target``, a unit that divides every one of its times."""
    scale = unit / target
    ticks = lambda t: int(t * scale)  # noqa: E731
    return Lasso([(s, ticks(t)) for s, t in lasso.prefix], [(s, ticks(t)) for s, t in lasso.cycle],
                 ticks(lasso.period))


def _unwritable(x) -> Optional[str]:
    """Why the exact number ``x`` cannot go into a run file, or None."""
    try:
        decimal_number(x)
    except FormatError as exc:
        return str(exc)
    return None


def _refuse_unwritable(wts: WTS, run: Run, duration) -> None:
    """Refuse a time of ``run`` the run file cannot hold exactly, located at the WTS transition that leads to it."""
    index = {(t.source, t.target): i for i, t in enumerate(wts.transitions)}
    steps = list(run.prefix) + list(run.cycle)
    closing = (run.cycle[-1].state, run.cycle[0].state)
    values = [("time", s.time, (a.state, s.state)) for a, s in zip(steps, steps[1:])]
    values += [("period", run.period, closing), ("duration", duration, closing)]
    for what, value, pair in values:
        problem = _unwritable(value)
        if problem:
            raise FormatError(f"{where(wts, f'transitions[{index[pair]}].duration')}: {problem}; it is the run's "
                              f"{what} after this transition")


def _time_unit_number(wts: WTS, unit: Fraction):
    """The time unit as a JSON number; one that has none is blamed on the first duration that has none."""
    problem = _unwritable(unit)
    if problem:
        bad = next((i for i, t in enumerate(wts.transitions) if _unwritable(t.duration)), None)
        at = where(wts, "" if bad is None else f"transitions[{bad}].duration")
        raise FormatError(f"{at}: {problem}; it is the time unit of the run" if at else
                          f"{problem}; it is the time unit of the run")
    return decimal_number(unit)


def synthesize(wts: WTS, formula: mitl.Formula, *, explain: bool = True, text: Optional[str] = None,
               max_product_nodes: Optional[int] = MAX_PRODUCT_NODES,
               max_clock_ticks: Optional[int] = MAX_CLOCK_TICKS,
               max_lasso_search: int = MAX_LASSO_SEARCH, time_margin=0) -> SynthResult:
    """Find an accepting lasso of least prefix duration + period, in its shortest form.

    Parameters
    ----------
    wts : WTS
        The weighted transition system (:func:`tubeplan.abstract_mission`, or a WTS file).
    formula : Formula
        The MITL formula (:func:`tubeplan.model.mitl.parse` reads one from text).
    explain : bool
        With no run, look for the conjunct to blame (a search per conjunct).
    text : str, optional
        The formula as the user wrote it, kept in the run file (default: as printed).
    max_product_nodes : int, optional
        Most nodes of the product; one more is an :class:`~tubeplan.core.errors.InputError`.
    max_clock_ticks : int, optional
        Largest time bound in ticks of the time unit; a larger one is a
        :class:`~tubeplan.logic.automaton.ClockRangeError`.
    max_lasso_search : int
        Most paths and candidates of the search for a WTS lasso shorter than the product's; past
        it the product's least lasso is kept, and the run's ``extra["least"]`` says
        ``{"proven": false, "lower_bound": ...}``: no WTS lasso that satisfies the formula is shorter
        than the bound. Otherwise it says ``{"proven": true}``.
    time_margin : number
        Seconds of delay the plan must tolerate: the least lasso whose per-leg right time
        robustness (:mod:`tubeplan.logic.robustness`) is at least this; the run's ``extra["time_margin"]``
        gives the margin asked for and the plan's own. With none, the run is unsatisfiable and its
        ``reason`` gives the largest margin a plan keeps and the window that limits it.

    Returns
    -------
    SynthResult
        ``run`` (satisfiable, or with the ``reason`` there is none), the automaton, the product
        and the time unit. A run whose times have no exact JSON number is an
        :class:`~tubeplan.core.errors.InputError`.
    """
    started = time.perf_counter()
    limits = _Limits(max_product_nodes, max_clock_ticks)
    found = _search(wts, formula, limits)
    tba, product, unit, lasso = found.tba, found.product, found.unit, found.lasso
    elapsed = time.perf_counter() - started
    log.info("synth: automaton %d locations, product %d nodes and %d edges in %d rounds, %.3f s",
             len(tba.locations), product.nodes, product.edges, product.rounds, elapsed)
    extra: dict[str, Any] = {
        "wts": {"sha256": wts.sha256} if wts.sha256 else {},
        **({"mission": decision} if (decision := decision_record(wts.mission)) is not None else {}),
        "automaton": {
            "locations": len(tba.locations),
            "clocks": max((c for loc in tba.locations for c, _ in loc.slots), default=-1) + 1,
            "acceptance_sets": len(tba.acceptance),
            "time_unit": _time_unit_number(wts, unit),
        },
        "product": {"nodes": product.nodes, "edges": product.edges, "rounds": product.rounds},
        "statistics": {"synth_seconds": round(elapsed, 6)},
    }
    text = text if text is not None else mitl.format_formula(formula)
    margin = Fraction(time_margin)
    reason: Optional[str] = None
    if lasso is not None and margin > 0:
        lasso, reason = _plan_with_margin(wts, formula, found, margin, limits, max_lasso_search, extra)
    elif lasso is not None:
        least = least_lasso(product, formula, lasso.cost, max_lasso_search)
        extra["statistics"]["wts_lassos"] = {"complete": least.complete, "paths": least.paths,
                                            "candidates": least.candidates, "evaluated": least.evaluated}
        if least.complete:
            extra["least"] = {"proven": True}
        else:
            extra["least"] = {
                "proven": False,
                "lower_bound": decimal_number(least.lower_bound * unit),
                "why": f"the search for a shorter WTS lasso stopped after {least.paths + least.candidates} paths "
                       f"and candidates (`max_lasso_search`): no WTS lasso costs less than the lower bound, and "
                       f"the plan is the least of the product's lassos",
            }
        if least.lasso is not None:
            log.info("synth: a WTS lasso of %s s beats the product's %s s", least.lasso.cost * unit,
                     lasso.cost * unit)
            lasso = least.lasso
    if lasso is None:
        if reason is None:
            reason = _reason(wts, formula, limits) if explain else "no accepting run"
        extra["statistics"]["total_seconds"] = round(time.perf_counter() - started, 6)
        return SynthResult(Run(False, formula=text, reason=reason, extra=extra), tba, product, unit, None)
    labels = {s.id: s.labels for s in wts.states}
    step = lambda sid, ticks: RunStep(sid, ticks * unit, labels[sid])
    run = Run(
        True,
        prefix=tuple(step(s, t) for s, t in lasso.prefix),
        cycle=tuple(step(s, t) for s, t in lasso.cycle),
        period=lasso.period * unit,
        formula=text,
        extra=extra,
    )
    _refuse_unwritable(wts, run, lasso.cost * unit)
    from tubeplan.logic.evaluator import evaluate

    if not evaluate(formula, run).satisfied:  # the automaton and the reference evaluator must agree
        raise RuntimeError(f"internal error: the plan found for {text} does not satisfy it by the reference "
                           "evaluator; please report this with the WTS and the formula")
    if margin > 0:
        extra["time_margin"] = _margin_kept(formula, run, margin)
    extra["duration"] = decimal_number(lasso.cost * unit)
    extra["statistics"]["total_seconds"] = round(time.perf_counter() - started, 6)
    return SynthResult(run, tba, product, unit, lasso)


def _formula_source(wts: WTS, text: Optional[str], source: str) -> str:
    if text is None:
        text = wts.specification
        if text is None:
            raise InputError(f"{source}: no formula: the WTS has no mission.specification; give `formula`")
    return text


_TBA_KINDS = ("tck", "dot", "json")
_PRODUCT_KINDS = ("tck", "xml")


def _export_kind(path, kinds: tuple, what: str) -> Optional[str]:
    if path is None:
        return None
    kind = Path(str(path)).suffix.lstrip(".").lower()
    if kind not in kinds:
        names = ", ".join(f".{k}" for k in kinds[:-1]) + f" or .{kinds[-1]}"
        raise InputError(f"{path}: {what} export needs a {names} file name")
    return kind


def query_path(xml_path: Union[str, Path]) -> Path:
    """The UPPAAL query file written beside an ``.xml`` product export: same name, suffix ``.q``."""
    return Path(str(xml_path)).with_suffix(".q")


def write_exports(wts: WTS, result: SynthResult, *, export_tba=None, export_product=None, name: str = "the WTS",
                  max_product_nodes: Optional[int] = MAX_PRODUCT_NODES,
                  max_export_edges: Optional[int] = MAX_EXPORT_EDGES, progress=None) -> None:
    """Write the automaton and/or the product network of ``result`` (:mod:`tubeplan.logic.exports`).

    Both are built from the part of the automaton that the runs of ``wts`` take
    (:func:`tubeplan.logic.exports.explore_wts`); an ``.xml`` product gets its query file beside it.
    """
    from tubeplan.core.outputs import ensure_writable
    from tubeplan.logic import exports

    tba_kind = _export_kind(export_tba, _TBA_KINDS, "automaton")
    product_kind = _export_kind(export_product, _PRODUCT_KINDS, "product")
    if tba_kind is None and product_kind is None:
        return
    for path in (export_tba, export_product, query_path(export_product) if product_kind == "xml" else None):
        if path is not None:
            ensure_writable(path)  # all or none of the files: an .xml without its .q is no export
    started = time.perf_counter()
    exp = exports.explore_wts(result.automaton, wts, result.unit, max_nodes=max_product_nodes,
                              max_edges=max_export_edges, progress=progress)
    log.info("export: %d locations, %d edges, %d clocks from %d product nodes in %.3f s", len(exp.locations),
             len(exp.edges), exp.clocks, exp.product_nodes, time.perf_counter() - started)
    if tba_kind is not None:
        write_text_atomic(export_tba, exports.tba_text(exp, tba_kind))
    if product_kind == "tck":
        write_text_atomic(export_product, exports.product_tck(exp, wts, name))
    elif product_kind == "xml":
        write_text_atomic(export_product, exports.product_uppaal(exp, wts, name))
        write_text_atomic(query_path(export_product), exports.uppaal_query(exp, wts))


def synth_file(wts_path: Union[str, Path], formula: Optional[str] = None, output: str = "-",
               export_tba: Optional[Union[str, Path]] = None, *, export_product: Optional[Union[str, Path]] = None,
               max_formula_size: int = MAX_FORMULA_SIZE,
               max_product_nodes: Optional[int] = MAX_PRODUCT_NODES,
               max_clock_ticks: Optional[int] = MAX_CLOCK_TICKS,
               max_export_edges: Optional[int] = MAX_EXPORT_EDGES, max_lasso_search: int = MAX_LASSO_SEARCH,
               progress=None, time_margin=None) -> Run:
    """``tubeplan synth``: read the WTS, synthesise, write the run file (and the exports).

    ``export_tba`` (``.tck``, ``.dot``, ``.json``) and ``export_product`` (``.tck``, or ``.xml``
    with a ``.q`` file beside it) are written before the run file; ``progress(done, known)``
    follows the exploration of the product they are built from. ``time_margin`` (None: the WTS's
    ``mission.time_margin``, or 0) is passed to :func:`synthesize`.
    """
    _export_kind(export_tba, _TBA_KINDS, "automaton")
    _export_kind(export_product, _PRODUCT_KINDS, "product")
    wts = load_wts(wts_path)
    text = _formula_source(wts, formula, str(wts_path))
    parsed = mitl.parse(text, max_size=max_formula_size)
    try:
        result = synthesize(wts, parsed, text=text, max_product_nodes=max_product_nodes,
                            max_clock_ticks=max_clock_ticks, max_lasso_search=max_lasso_search,
                            time_margin=wts.time_margin if time_margin is None else time_margin)
    except (ClockRangeError, ProductLimitError) as exc:  # say where the formula was written
        origin = "`formula`" if formula is not None else where(wts, "mission.specification")
        raise type(exc)(f"{origin}: {exc}") from None
    name = wts.mission.get("name") if isinstance(wts.mission, dict) else None
    write_exports(wts, result, export_tba=export_tba, export_product=export_product,
                  name=f"WTS {name}" if isinstance(name, str) else f"WTS {Path(str(wts_path)).name}",
                  max_product_nodes=max_product_nodes, max_export_edges=max_export_edges, progress=progress)
    write_text_atomic(output, dumps(run_to_dict(result.run)))
    return result.run
