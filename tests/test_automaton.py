"""The timed Büchi automaton: its exported form, run by an independent interpreter, against the evaluator.

The interpreter below reads the exported JSON (locations, guards as text, clock updates, labels)
and decides whether it accepts a lasso timed word; on random formulas and random lassos of random
WTSs this must agree with the naive lasso evaluator of ``tests/helpers.py`` (and the reference evaluator).
"""
from __future__ import annotations

import json
import re
from fractions import Fraction

import networkx as nx
import pytest
from helpers import all_lassos, check_holds, formula_strategy, paper_formula, wts_strategy
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from tubeplan.core.errors import InputError
from tubeplan.logic.automaton import TimedBuchiAutomaton, explore, formula_constants
from tubeplan.logic.exports import tba_text as export_text
from tubeplan.logic.product import time_unit
from tubeplan.model import mitl

Fr = Fraction
GUARD = re.compile(r"^(x\d+|z)(<=|>=|==|<|>)(\d+)$")
UPDATE = re.compile(r"^(x\d+|z)=(0|x\d+)$")


def accepts(data: dict, run, unit: Fraction, props: frozenset) -> bool:
    """Whether the exported automaton ``data`` accepts the lasso ``run`` (times in ticks of ``unit``)."""
    clocks = data["clocks"]
    consts = [int(GUARD.match(g).group(3)) for e in data["edges"] for g in e["guard"]]
    cap = max(consts, default=0) + 1
    initial = next(loc["id"] for loc in data["locations"] if loc["initial"])
    labels = {loc["id"]: set(loc["labels"]) for loc in data["locations"]}
    sets = sorted({l for ls in labels.values() for l in ls}) or ["acc"]
    edges: dict = {}
    for e in data["edges"]:
        edges.setdefault((e["source"], frozenset(e["letter"])), []).append(e)
    P, n = len(run.prefix), len(run.cycle)

    def successors(i, loc, vals):
        _, t, lab = run.position(i)
        delay = (t - run.position(i - 1)[1]) / unit if i else Fr(0)
        assert delay.denominator == 1
        now = {c: min(v + int(delay), cap) for c, v in zip(clocks, vals)}
        for e in edges.get((loc, frozenset(lab) & props), []):
            ok = True
            for g in e["guard"]:
                c, op, k = GUARD.match(g).groups()
                v, k = now[c], int(k)
                ok = ok and {"<": v < k, "<=": v <= k, "==": v == k, ">=": v >= k, ">": v > k}[op]
            if not ok:
                continue
            new = dict(now)
            for u in e["update"]:
                dst, src = UPDATE.match(u).groups()
                new[dst] = 0 if src == "0" else new[src]
            # indices run up to P + n (the cycle's first state, one period later), then back to P + 1
            j = i + 1 if i + 1 <= P + n else P + 1
            yield j, e["target"], tuple(new[c] for c in clocks)

    start = (0, initial, tuple(0 for _ in clocks))
    graph = nx.DiGraph()
    graph.add_node(start)
    stack, seen = [start], {start}
    while stack:
        node = stack.pop()
        for nxt in successors(*node):
            graph.add_edge(node, nxt)
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    for comp in nx.strongly_connected_components(graph):
        if len(comp) == 1 and not graph.has_edge(next(iter(comp)), next(iter(comp))):
            continue
        seen_labels = set().union(*(labels[loc] for _, loc, _ in comp))
        if all(s in seen_labels for s in sets):
            return True
    return False


def export_json(formula, wts):
    unit = time_unit(list(formula_constants(formula)) + [t.duration for t in wts.transitions])
    tba = TimedBuchiAutomaton(formula, unit)
    min_delay = int(min((t.duration for t in wts.transitions), default=unit) / unit)
    return json.loads(export_text(explore(tba, min_delay, limit=20_000), "json")), unit, tba.propositions


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(wts_strategy(), formula_strategy(2), st.randoms(use_true_random=False))
def test_exported_automaton_accepts_exactly_the_satisfying_lassos(wts, formula, rnd):
    try:
        data, unit, props = export_json(formula, wts)
    except InputError:
        event("automaton too large to export")
        return
    lassos = list(all_lassos(wts, 2, 2))
    for run in rnd.sample(lassos, min(6, len(lassos))):
        verdict = check_holds(formula, run)
        event(f"lasso {'satisfies' if verdict else 'violates'}")
        assert accepts(data, run, unit, props) == verdict


def test_every_interval_kind_in_the_guards():
    I = mitl.Interval
    f = mitl.And(mitl.Eventually(I(Fr(1), Fr(3), False, True), mitl.Prop("a")),
                 mitl.Always(I(Fr(2), None, True, False), mitl.Until(I(Fr(0), Fr(2), True, False),
                                                                      mitl.Prop("a"), mitl.Prop("b"))))
    exp = explore(TimedBuchiAutomaton(f))
    text = export_text(exp, "json")
    data = json.loads(text)
    guards = {g for e in data["edges"] for g in e["guard"]}
    # (1,3]: x<=1 below, x>1 inside, x==3 at the closed end, x>3 past
    assert {"x0<=1", "x0>1", "x0==3"} <= guards
    assert "x0<2" in guards  # [2,inf) below, and [0,2) inside
    assert data["acceptance"] == [] and all(loc["labels"] == ["acc"] for loc in data["locations"])


def test_unbounded_until_gives_an_acceptance_set():
    f = mitl.Always(mitl.Interval(), mitl.Eventually(mitl.Interval(Fr(2), None, True, False), mitl.Prop("p")))
    tba = TimedBuchiAutomaton(f)
    data = json.loads(export_text(explore(tba), "json"))
    assert data["acceptance"] == ["(true U[2,inf) p)"]
    accepting = [loc for loc in data["locations"] if loc["labels"]]
    assert accepting and len(accepting) < len(data["locations"])


def test_export_formats_and_bad_suffix():
    exp = explore(TimedBuchiAutomaton(paper_formula(), Fr(1, 10)))
    dot = export_text(exp, "dot")
    assert dot.startswith("digraph tba {") and "x0>=60" in dot and dot.rstrip().endswith("}")
    data = json.loads(export_text(exp, "json"))
    assert data["time_unit"] == "0.1" and len(data["locations"]) == len(exp.locations)
    with pytest.raises(InputError, match="unknown automaton export format"):
        export_text(exp, "xml")


def test_paper_automaton_is_small_and_shares_one_clock():
    tba = TimedBuchiAutomaton(paper_formula(), Fr(1, 10))
    exp = explore(tba, min_delay=45)
    # both deadlines are spawned at time 0 and share x0; G !obs needs no clock
    assert exp.clocks == 1
    assert len(exp.locations) == 4
