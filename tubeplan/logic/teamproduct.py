"""Exact team synthesis: the robots' WTSs moving concurrently, as one joint WTS, in the product with one automaton.

The joint WTS (:func:`joint_wts`) has a state at every time some robot arrives: per robot, the
state it arrives at, or the transition it is on and how far along it is (the *remaining time* of a
robot in mid-transition is ``d - elapsed``). From a joint state every arriving robot picks one of
its transitions, the others go on; the joint transition lasts until the next arrival, the least
remaining time. Its labels are those of the joint run (:func:`tubeplan.logic.team.joint_run`), and
its runs are exactly the joint runs of the robots' runs, so the single-robot product and lasso
search (:mod:`tubeplan.logic.product`, :mod:`tubeplan.logic.lassos`) serve unchanged, with the
formula ``on_own_run(f_1, r1) & ... & team`` (:func:`tubeplan.logic.team.on_own_run`).

What is minimised is the joint run's prefix duration plus its period, in shortest form
(:func:`tubeplan.logic.team.joint_cost`), as ``synth`` minimises its robot's; the period is the
least common multiple of the robots' periods.
"""
from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Optional, Sequence

from tubeplan.core.decimals import decimal_number
from tubeplan.core.errors import InputError
from tubeplan.core.limits import MAX_LASSO_SEARCH, MAX_TEAM_PRODUCT_NODES
from tubeplan.logic.automaton import TimedBuchiAutomaton, formula_constants
from tubeplan.logic.lassos import least_lasso
from tubeplan.logic.product import Lasso, Product, ProductLimitError, shortest_form, time_unit
from tubeplan.logic.team import (
    TeamLimitError,
    TeamPlan,
    TeamRobot,
    joint_cost,
    joint_run,
    judge,
    lasso_run,
    on_own_run,
    part_id,
    part_labels,
)
from tubeplan.model import mitl
from tubeplan.model.wts import WTS, State, Transition, earliest_arrival

__all__ = ["JointSystem", "joint_wts", "team_formula", "synthesize_team", "team_reason"]


@dataclass(frozen=True)
class JointSystem:
    """The joint WTS of a team, and each joint state's robot parts (``(s,)`` or ``(s, t, d, elapsed)``)."""

    robots: tuple
    wts: WTS
    parts: dict


def _check_robots(robots: Sequence[TeamRobot]) -> None:
    if not robots:
        raise InputError("a team has at least one robot")
    ids = [r.id for r in robots]
    if len(set(ids)) != len(ids):
        raise InputError(f"robot ids must differ: {', '.join(ids)}")


def joint_wts(robots: Sequence[TeamRobot], max_states: Optional[int] = MAX_TEAM_PRODUCT_NODES) -> JointSystem:
    """The reachable joint WTS of ``robots`` (module docstring), at most ``max_states`` states.

    Raises :class:`~tubeplan.logic.team.TeamLimitError` naming its size and the limit beyond it.
    """
    _check_robots(robots)
    succ: list[dict[str, list]] = [{s.id: [] for s in r.wts.states} for r in robots]
    for table, r in zip(succ, robots):
        for t in r.wts.transitions:
            table[t.source].append((t.target, Fraction(t.duration)))
    labels = [{s.id: s.labels for s in r.wts.states} for r in robots]
    ids: dict = {}
    order: list = []

    def node(parts: tuple) -> str:
        sid = ids.get(parts)
        if sid is None:
            if max_states is not None and len(ids) >= max_states:
                raise TeamLimitError(f"the joint WTS of {len(robots)} robots grew beyond {max_states} states "
                                     f"(robots with {', '.join(str(len(r.wts.states)) for r in robots)} states): "
                                     "raise `max_team_nodes`, or plan in the decoupled mode")
            sid = ids[parts] = "|".join(part_id(r.id, p) for r, p in zip(robots, parts))
            order.append(parts)
        return sid

    initial = [node(tuple((s,) for s in combo)) for combo in itertools.product(*(r.wts.initial for r in robots))]
    transitions = set()
    k = 0
    while k < len(order):
        parts = order[k]
        k += 1
        options = [[(p[0], t, d, Fraction(0)) for t, d in table[p[0]]] if len(p) == 1 else [p]
                   for p, table in zip(parts, succ)]
        for moves in itertools.product(*options):
            step = min(d - e for _, _, d, e in moves)
            after = tuple((t,) if d - e == step else (s, t, d, e + step) for s, t, d, e in moves)
            transitions.add((ids[parts], node(after), step))
    states = tuple(State(ids[p], frozenset().union(*(part_labels(r.id, q, lab[q[0]])
                                                       for r, q, lab in zip(robots, p, labels))))
                   for p in order)
    wts = WTS(states, tuple(initial), tuple(Transition(a, b, d) for a, b, d in sorted(transitions)))
    return JointSystem(tuple(robots), wts, {ids[p]: p for p in order})


def team_formula(robots: Sequence[TeamRobot], team: Optional[mitl.Formula] = None) -> mitl.Formula:
    """One formula over the joint run: every robot's formula read on its own run, and the team formula."""
    parts = [on_own_run(r.formula, r.id) for r in robots] + ([team] if team is not None else [])
    out = parts[0]
    for p in parts[1:]:
        out = mitl.And(out, p)
    return out


def _robot_runs(system: JointSystem, lasso: Lasso, unit: Fraction) -> dict:
    """Each robot's lasso run, read off a joint lasso: its arrivals, in shortest form."""
    out = {}
    for i, robot in enumerate(system.robots):
        prefix = [(system.parts[s][i][0], t) for s, t in lasso.prefix if len(system.parts[s][i]) == 1]
        cycle = [(system.parts[s][i][0], t) for s, t in lasso.cycle if len(system.parts[s][i]) == 1]
        own = shortest_form(Lasso(prefix, cycle, lasso.period))
        out[robot.id] = lasso_run(own, unit, {s.id: s.labels for s in robot.wts.states},
                                  mitl.format_formula(robot.formula))
    return out


def window_parts(f: mitl.Formula) -> Optional[tuple]:
    """``(interval, [(robot id, label)])`` when ``f`` is ``F_I (ri.p & ... & rj.q)``: robots in regions
    within a window; otherwise None."""
    if not isinstance(f, mitl.Eventually):
        return None
    props = mitl.conjuncts(f.arg)
    if not all(isinstance(p, mitl.Prop) and "." in p.name for p in props):
        return None
    return f.interval, [tuple(p.name.split(".", 1)) for p in props if isinstance(p, mitl.Prop)]


def _alone(wts: WTS, formula: mitl.Formula, max_nodes: Optional[int]) -> bool:
    unit = time_unit(list(formula_constants(formula)) + [t.duration for t in wts.transitions])
    return Product(wts, TimedBuchiAutomaton(formula, unit), unit, max_nodes=max_nodes).search().found


def team_reason(robots: Sequence[TeamRobot], team: Optional[mitl.Formula],
                max_nodes: Optional[int] = MAX_TEAM_PRODUCT_NODES, system: Optional[JointSystem] = None,
                joint: bool = True) -> str:
    """Why no team plan exists: the first robot whose own formula no run satisfies, else the smallest
    team conjunct no joint run satisfies (for a window, the robot that cannot be there in time).

    With ``joint`` false no joint WTS is built, and "" means no single formula is to blame.
    """
    for r in robots:
        if not r.wts.initial:
            return f"{r.id}: the WTS has no initial state"
        if not _alone(r.wts, r.formula, max_nodes):
            return f"{r.id}: {mitl.format_formula(r.formula)}: no run of its WTS satisfies it"
    by_id = {r.id: r for r in robots}
    for c in sorted(mitl.conjuncts(team), key=lambda f: len(str(f))) if team is not None else ():
        window = window_parts(c)
        if window is not None and window[0].hi is not None:
            for rid, label in window[1]:
                if rid not in by_id:
                    return f"team: {c}: no robot {rid}"
                first = earliest_arrival(by_id[rid].wts, label)
                if first is None:
                    return f"team: {c}: {rid} never reaches a {label} state"
                if first > window[0].hi or (first == window[0].hi and not window[0].hi_closed):
                    return (f"team: {c}: {rid} reaches a {label} state at {decimal_number(first)} s at the "
                            f"earliest, after the window {mitl.format_interval(window[0])}")
        if not joint:
            continue
        if system is None:
            system = joint_wts(robots, max_nodes)
        if not _alone(system.wts, c, max_nodes):
            return f"team: {c}: no joint run of the robots satisfies it"
    if not joint:
        return ""
    return "no joint run satisfies every formula together, though each one alone is satisfiable"


def synthesize_team(robots: Sequence[TeamRobot], team: Optional[mitl.Formula] = None, *,
                    max_nodes: Optional[int] = MAX_TEAM_PRODUCT_NODES,
                    max_lasso_search: int = MAX_LASSO_SEARCH, explain: bool = True) -> TeamPlan:
    """The team plan of least joint prefix duration + period, by the exact product (module docstring).

    Parameters
    ----------
    robots : sequence of TeamRobot
        The robots, each with its WTS and its own formula (over its own labels).
    team : Formula, optional
        The team formula over qualified propositions (``r1.home``, see :func:`~tubeplan.logic.team.qualify`).
    max_nodes : int, optional
        Most states of the joint WTS, and most nodes of its product with the automaton; beyond
        either a :class:`~tubeplan.logic.team.TeamLimitError` names the size and the limit.
    max_lasso_search : int
        Most paths and candidates of the search for a joint lasso shorter than the product's
        (:func:`tubeplan.logic.lassos.least_lasso`); past it ``least`` gives a lower bound.
    explain : bool
        With no plan, look for the formula to blame (:func:`team_reason`).

    Returns
    -------
    TeamPlan
        ``mode == "exact"``; a plan whose robots' runs the reference evaluator confirms, or the
        reason there is none.
    """
    started = time.perf_counter()
    system = joint_wts(robots, max_nodes)
    formula = team_formula(robots, team)
    durations = [t.duration for r in robots for t in r.wts.transitions]
    unit = time_unit(list(formula_constants(formula)) + durations)
    tba = TimedBuchiAutomaton(formula, unit)
    product = Product(system.wts, tba, unit, max_nodes=max_nodes)
    try:
        found = product.search()
    except ProductLimitError:
        raise TeamLimitError(f"the product of the joint WTS ({len(system.wts.states)} states, "
                             f"{len(system.wts.transitions)} transitions) with the automaton of the team's "
                             f"formulas grew beyond {max_nodes} nodes: raise `max_team_nodes`, or plan in the "
                             "decoupled mode") from None
    formulas = {r.id: mitl.format_formula(r.formula) for r in robots}
    text = None if team is None else mitl.format_formula(team)
    stats = {"joint_states": len(system.wts.states), "joint_transitions": len(system.wts.transitions),
             "automaton_locations": len(tba.locations), "product_nodes": product.nodes,
             "product_edges": product.edges, "time_unit": decimal_number(unit)}
    if found.lasso is None:
        reason = team_reason(robots, team, max_nodes, system) if explain else "no team plan"
        stats["seconds"] = round(time.perf_counter() - started, 6)
        return TeamPlan(False, "exact", reason=reason, formulas=formulas, team=text, statistics=stats)
    least = least_lasso(product, formula, found.lasso.cost, max_lasso_search)
    lasso = least.lasso or found.lasso
    runs = _robot_runs(system, lasso, unit)
    joint = joint_run(runs, text)
    failing = [f"{who}: {v}" for who, v in judge(robots, team, runs) if not v.satisfied]
    if failing or joint_cost(joint) != lasso.cost * unit:
        raise RuntimeError("internal error: the team plan found does not satisfy its formulas by the reference "
                           f"evaluator, or its joint run differs from the product's: {'; '.join(failing)}")
    proven = {"proven": True} if least.complete else {
        "proven": False, "lower_bound": decimal_number(least.lower_bound * unit),
        "why": f"the search for a shorter joint lasso stopped after {least.paths + least.candidates} paths and "
               "candidates (`max_lasso_search`); the plan is the least of the product's lassos"}
    stats["seconds"] = round(time.perf_counter() - started, 6)
    return TeamPlan(True, "exact", runs, joint, proven, formulas=formulas, team=text, statistics=stats)
