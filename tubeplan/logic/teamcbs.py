"""Decoupled team synthesis: each robot's least lasso from its own product, then conflict-based search.

Each robot is planned alone (:func:`plan_robot`: the single-robot product and least-lasso search,
its formula conjoined with the constraints of its node of the search tree). A node of the tree
holds every robot's constraints and plans; nodes are expanded best-first by joint cost
(:func:`tubeplan.logic.team.joint_cost`). A node whose joint run misses a team window
``F_I (ri.p & rj.q)`` branches on the meeting: a time ``t`` of ``I`` on the time unit's grid and
the robot that arrives then, the others being in their regions at ``t`` (:func:`present`). A node
whose plans the caller's ``conflicts`` callback finds in conflict (two robots, a closed interval of
time, the region or edge each one occupies) branches in two: one robot or the other may not
occupy its region or edge during that interval (:func:`avoid`), so it waits by a stay elsewhere, or
takes another edge. The first node with neither is the plan.

Constraints are formulas over state propositions (``@s``: the robot is at state ``s``), so that
each robot's search stays the exact single-robot one. The plan is proven least only when its cost
equals the greatest of the robots' own least costs, a lower bound of every team plan's; otherwise
that bound is given (the tree's order is not monotone in the joint period, the least common
multiple of the robots' periods).
"""
from __future__ import annotations

import heapq
import itertools
import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Callable, Mapping, Optional, Sequence

from tubeplan.core.decimals import decimal_number
from tubeplan.core.errors import InputError
from tubeplan.core.limits import MAX_CBS_NODES, MAX_LASSO_SEARCH, MAX_TEAM_PRODUCT_NODES
from tubeplan.logic.automaton import TimedBuchiAutomaton, formula_constants
from tubeplan.logic.evaluator import evaluate
from tubeplan.logic.lassos import least_lasso
from tubeplan.logic.product import Product, time_unit
from tubeplan.logic.team import TeamLimitError, TeamPlan, TeamRobot, joint_cost, joint_run, judge, lasso_run
from tubeplan.logic.teamproduct import team_reason, window_parts
from tubeplan.model import mitl
from tubeplan.model.run import Run
from tubeplan.model.wts import WTS, State

__all__ = ["Conflict", "RobotPlan", "state_prop", "avoid", "present", "occupancies",
           "plan_robot", "synthesize_decoupled"]


@dataclass(frozen=True)
class Conflict:
    """Two robots that occupy ``resources`` (each ``("region", s)`` or ``("edge", s, t)``) during the
    closed interval ``[lo, hi]`` of the shared clock, in a way that must not happen."""

    robots: tuple
    lo: Fraction
    hi: Fraction
    resources: tuple


@dataclass(frozen=True)
class RobotPlan:
    """One robot's least lasso under its constraints (None: none), and whether the search was complete."""

    run: Optional[Run]
    complete: bool
    lower_bound: Fraction


def state_prop(sid: str) -> str:
    """The proposition of a robot's search that holds at its positions at WTS state ``sid``."""
    return f"@{sid}"


def _at(sid: str) -> mitl.Formula:
    return mitl.Prop(state_prop(sid))


def _conj(parts: Sequence[mitl.Formula]) -> mitl.Formula:
    out: mitl.Formula = mitl.Const(True)
    for p in parts:
        out = p if isinstance(out, mitl.Const) else mitl.And(out, p)
    return out


def _disj(parts: Sequence[mitl.Formula]) -> mitl.Formula:
    out: mitl.Formula = mitl.Const(False)
    for p in parts:
        out = p if isinstance(out, mitl.Const) else mitl.Or(out, p)
    return out


def _step(s: str, t: str, d: Fraction) -> mitl.Formula:
    """At ``s``, with the next position at ``t`` exactly ``d`` later: the transition ``s -> t`` of ``d``."""
    return mitl.And(_at(s), mitl.Next(mitl.Interval(d, d, True, True), _at(t)))


def _durations(wts: WTS, s: str, t: str) -> list:
    return sorted({Fraction(x.duration) for x in wts.transitions if x.source == s and x.target == t})


def _starts(lo: Fraction, lo_closed: bool, hi: Fraction, hi_closed: bool) -> mitl.Interval:
    """The start times ``tau`` from ``lo`` to ``hi``, clipped at 0."""
    if lo < 0:
        return mitl.Interval(Fraction(0), hi, True, hi_closed)
    return mitl.Interval(lo, hi, lo_closed, hi_closed)


def avoid(wts: WTS, resource: tuple, lo: Fraction, hi: Fraction) -> mitl.Formula:
    """The constraint that the robot does not occupy ``resource`` at any time of ``[lo, hi]``.

    A region ``s`` is occupied at an arrival there and throughout a stay (a self-loop, ``[tau, tau +
    d]``); an edge ``s -> t`` during its move ``(tau, tau + d)``.
    """
    lo, hi = Fraction(lo), Fraction(hi)
    if resource[0] == "region":
        s = resource[1]
        parts: list[mitl.Formula] = [mitl.Always(mitl.Interval(lo, hi, True, True), mitl.Not(_at(s)))]
        parts += [mitl.Not(mitl.Eventually(_starts(lo - d, True, hi, True), _step(s, s, d)))
                  for d in _durations(wts, s, s)]
        return _conj(parts)
    _, s, t = resource
    return _conj([mitl.Not(mitl.Eventually(_starts(lo - d, False, hi, False), _step(s, t, d)))
                  for d in _durations(wts, s, t)])


def present(wts: WTS, labels: Sequence[str], t: Fraction) -> mitl.Formula:
    """The robot is at time ``t`` in a state carrying ``labels``: it arrives there then, or stays there across ``t``."""
    t = Fraction(t)
    carrying = [s.id for s in wts.states if set(labels) <= s.labels]
    stays: list[mitl.Formula] = [mitl.Eventually(_starts(t - d, False, t, False), _step(s, s, d))
             for s in carrying for d in _durations(wts, s, s)]
    return _disj([arrives(labels, t), *stays])


def arrives(labels: Sequence[str], t: Fraction) -> mitl.Formula:
    """The robot arrives at time ``t`` at a state carrying ``labels``."""
    return mitl.Eventually(mitl.Interval(Fraction(t), Fraction(t), True, True), _conj([mitl.Prop(p) for p in labels]))


def occupancies(run: Run, horizon: Fraction) -> list:
    """The robot's occupancies up to ``horizon``: ``(resource, lo, hi)``, with ``("region", s)`` at
    each arrival (``lo == hi``) and over each stay, and ``("edge", s, t)`` over each move (open ends)."""
    out: list[tuple] = []
    i = 0
    while True:
        here, nxt = run.position(i), run.position(i + 1)
        if here[1] > horizon:
            return out
        out.append((("region", here[0]), here[1], here[1]))
        kind = ("region", here[0]) if here[0] == nxt[0] else ("edge", here[0], nxt[0])
        out.append((kind, here[1], nxt[1]))
        i += 1


def _labelled(wts: WTS) -> WTS:
    """``wts`` with each state's own proposition :func:`state_prop` among its labels."""
    states = tuple(State(s.id, s.labels | {state_prop(s.id)}, s.center, s.radius) for s in wts.states)
    return WTS(states, wts.initial, wts.transitions)


def plan_robot(robot: TeamRobot, constraints: Sequence[mitl.Formula] = (), *,
               max_nodes: Optional[int] = MAX_TEAM_PRODUCT_NODES,
               max_lasso_search: int = MAX_LASSO_SEARCH) -> RobotPlan:
    """The robot's least lasso (prefix duration + period) that satisfies its formula and ``constraints``.

    The single-robot product of its WTS (with :func:`state_prop` labels) and the automaton of the
    conjunction, then the least-lasso search it bounds, as ``synth`` does.
    """
    formula = _conj([robot.formula, *constraints])
    wts = _labelled(robot.wts)
    unit = time_unit(list(formula_constants(formula)) + [t.duration for t in wts.transitions])
    product = Product(wts, TimedBuchiAutomaton(formula, unit), unit, max_nodes=max_nodes)
    found = product.search()
    if found.lasso is None:
        return RobotPlan(None, True, Fraction(0))
    least = least_lasso(product, formula, found.lasso.cost, max_lasso_search)
    lasso = least.lasso or found.lasso
    run = lasso_run(lasso, unit, {s.id: s.labels for s in robot.wts.states}, mitl.format_formula(robot.formula))
    return RobotPlan(run, least.complete, least.lower_bound * unit)


def _windows(team: Optional[mitl.Formula]) -> list:
    if team is None:
        return []
    out = []
    for c in mitl.conjuncts(team):
        window = window_parts(c)
        if window is None or window[0].hi is None:
            raise InputError(f"team formula {c}: the decoupled mode takes only windows F[a,b] (r1.p & r2.q & ...) "
                             "of robots in regions; plan this one in the exact mode")
        out.append((c, window))
    return out


def _meetings(c: mitl.Formula, window: tuple, robots: Mapping[str, TeamRobot], unit: Fraction) -> list:
    """Per meeting time of the window on the grid of ``unit`` and per robot arriving then, the new
    constraint of each robot of the window."""
    interval, pairs = window
    wanted: dict = {}
    for rid, label in pairs:
        if rid not in robots:
            raise InputError(f"team formula {c}: no robot {rid}")
        wanted.setdefault(rid, []).append(label)
    t = interval.lo
    out = []
    while t <= interval.hi:
        if interval.contains(t):
            for k in wanted:
                out.append({rid: arrives(labels, t) if rid == k else present(robots[rid].wts, labels, t)
                            for rid, labels in wanted.items()})
        t += unit
    return out


def synthesize_decoupled(robots: Sequence[TeamRobot], team: Optional[mitl.Formula] = None,
                         conflicts: Optional[Callable[[Mapping[str, Run]], Optional[Conflict]]] = None, *,
                         max_cbs_nodes: int = MAX_CBS_NODES, max_nodes: Optional[int] = MAX_TEAM_PRODUCT_NODES,
                         max_lasso_search: int = MAX_LASSO_SEARCH) -> TeamPlan:
    """A team plan by conflict-based search over the robots' own least lassos (module docstring).

    Parameters
    ----------
    robots : sequence of TeamRobot
        The robots, each with its WTS and its own formula.
    team : Formula, optional
        None, or a conjunction of windows ``F[a,b] (r1.p & r2.q & ...)`` (bounded); anything else is an
        :class:`~tubeplan.core.errors.InputError` (the exact mode plans it).
    conflicts : callable, optional
        ``conflicts(runs) -> Optional[Conflict]``: the first conflict between the robots' runs (keyed
        by robot id), or None when they are free of conflicts. The geometry lives with the caller.
    max_cbs_nodes : int
        Most nodes of the conflict tree expanded; one more is a :class:`~tubeplan.logic.team.TeamLimitError`.
    max_nodes, max_lasso_search : int
        The limits of each robot's own search (:func:`plan_robot`).

    Returns
    -------
    TeamPlan
        ``mode == "decoupled"``, with ``least`` proven or a lower bound, or the reason there is no plan.
    """
    started = time.perf_counter()
    windows = _windows(team)
    by_id = {r.id: r for r in robots}
    if len(by_id) != len(robots) or not robots:
        raise InputError("a team has at least one robot, and robot ids must differ")
    formulas = {r.id: mitl.format_formula(r.formula) for r in robots}
    text = None if team is None else mitl.format_formula(team)
    cache: dict = {}

    def plan(rid: str, constraints: tuple) -> RobotPlan:
        key = (rid, constraints)
        if key not in cache:
            cache[key] = plan_robot(by_id[rid], constraints, max_nodes=max_nodes, max_lasso_search=max_lasso_search)
        return cache[key]

    root = {r.id: plan(r.id, ()) for r in robots}
    missing = [rid for rid, p in root.items() if p.run is None]
    if missing:
        return TeamPlan(False, "decoupled", reason=team_reason([by_id[rid] for rid in missing], None, max_nodes,
                                                               joint=False),
                        formulas=formulas, team=text)
    lower = max(joint_cost(p.run) if p.complete else p.lower_bound for p in root.values() if p.run is not None)
    unit = time_unit([t.duration for r in robots for t in r.wts.transitions]
                     + [x for c, _ in windows for x in formula_constants(c)])
    counter = itertools.count()
    heap: list = []

    def push(constraints: dict) -> None:
        plans = {rid: plan(rid, constraints[rid]) for rid in by_id}
        runs = {rid: p.run for rid, p in plans.items() if p.run is not None}
        if len(runs) == len(plans):
            cost = joint_cost(joint_run(runs))
            heapq.heappush(heap, (cost, next(counter), constraints, runs, all(p.complete for p in plans.values())))

    push({rid: () for rid in by_id})
    expanded = 0
    while heap:
        cost, _, constraints, runs, complete = heapq.heappop(heap)
        expanded += 1
        if expanded > max_cbs_nodes:
            raise TeamLimitError(f"the conflict tree of {len(robots)} robots grew beyond {max_cbs_nodes} expanded "
                                 f"nodes ({len(heap)} waiting, {len(cache)} robot searches): raise `max_cbs_nodes`, "
                                 "or plan in the exact mode")
        joint = joint_run(runs, text)
        missed = next(((c, w) for c, w in windows if not evaluate(c, joint).satisfied), None)
        if missed is not None:
            for extra in _meetings(missed[0], missed[1], by_id, unit):
                push({rid: cs + ((extra[rid],) if rid in extra else ()) for rid, cs in constraints.items()})
            continue
        conflict = conflicts(runs) if conflicts is not None else None
        if conflict is not None:
            for rid, resource in zip(conflict.robots, conflict.resources):
                rule = avoid(by_id[rid].wts, resource, conflict.lo, conflict.hi)
                push({r: cs + ((rule,) if r == rid else ()) for r, cs in constraints.items()})
            continue
        failing = [f"{who}: {v}" for who, v in judge(robots, team, runs) if not v.satisfied]
        if failing:
            raise RuntimeError(f"internal error: the decoupled team plan fails the reference evaluator: {failing}")
        stats = {"cbs_nodes": expanded, "robot_searches": len(cache),
                 "seconds": round(time.perf_counter() - started, 6)}
        if complete and all(p.complete for p in root.values()) and cost == lower:
            least: dict = {"proven": True}
        else:
            least = {"proven": False, "lower_bound": decimal_number(lower),
                     "why": "no team plan is shorter than the longest of the robots' own least plans; the "
                            "decoupled mode's plan is least only when it meets that bound"}
        return TeamPlan(True, "decoupled", runs, joint, least, formulas=formulas, team=text, statistics=stats)
    reason = team_reason(robots, team, max_nodes, joint=False) or (
        "no combination of the robots' plans meets every team window" + (" free of conflicts" if conflicts else ""))
    return TeamPlan(False, "decoupled", reason=reason, formulas=formulas, team=text,
                    statistics={"cbs_nodes": expanded, "robot_searches": len(cache)})
