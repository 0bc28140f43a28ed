"""The least WTS lasso: the robot's plan of least ``prefix duration + period``, not the product's.

The product search (:mod:`tubeplan.product`) finds a product lasso of least cost, and writes its
projection in shortest form. That is not always the least *WTS* lasso: a product cycle may need
several turns of a WTS cycle before the automaton's clocks pass their bounds (``G[0,100] !obs``
needs the clock of its obligation to pass 100 s), and then a product lasso whose projection cannot
be shortened may cost less in the product than one that is a WTS cycle repeated from the start.

:func:`least_lasso` closes the gap exactly, with the product's answer of cost ``S`` (in shortest
form) as the bound. Every WTS lasso ``(p, c)`` in shortest form is the path ``p c`` closed by the
edge from its last state back to the first state of ``c``, of cost ``|p c| + closing``. Paths are
grown best-first by duration, and each closing is queued as a candidate at its cost in the same
queue, so candidates come out in order of cost. A candidate is decided by the reference evaluator
(:mod:`tubeplan.evaluator`) on the exact lasso; the first one satisfied is a least WTS lasso. Only
candidates cheaper than ``S`` are tried, so when none is satisfied the product's answer is least.

Pruning keeps this small and exact: with each path goes the set of product nodes that reading it
can reach; an empty set means no accepting run starts with that path, so neither the path nor any
extension of it, nor any lasso it closes, can satisfy the formula. A candidate that is not in its
own shortest form is skipped: its shortest form is a cheaper candidate, tried already. ``budget``
bounds the number of paths and candidates; when it is reached the search stops and says so, and the
product's answer is kept.
"""
from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass
from fractions import Fraction
from typing import Optional

from tubeplan.evaluator import evaluate
from tubeplan.limits import MAX_LASSO_SEARCH
from tubeplan.product import Lasso, Product, shortest_form
from tubeplan.run import Run, RunStep

__all__ = ["LassoSearch", "least_lasso", "DEFAULT_BUDGET"]

#: Paths and candidates examined at most before the product's answer is kept as it is.
DEFAULT_BUDGET = MAX_LASSO_SEARCH


@dataclass(frozen=True)
class LassoSearch:
    """The outcome: a cheaper lasso (or None), whether the search was complete, and its size."""

    lasso: Optional[Lasso]
    complete: bool
    paths: int
    candidates: int
    evaluated: int


def _run(lasso: Lasso, unit: Fraction, labels: dict) -> Run:
    step = lambda sid, ticks: RunStep(sid, ticks * unit, labels[sid])
    return Run(True, tuple(step(s, t) for s, t in lasso.prefix), tuple(step(s, t) for s, t in lasso.cycle),
               lasso.period * unit)


def least_lasso(product: Product, formula, bound: int, budget: int = DEFAULT_BUDGET) -> LassoSearch:
    """A WTS lasso cheaper than ``bound`` ticks that satisfies ``formula``, the cheapest of all, or None."""
    wts = product.wts
    index = {sid: i for i, sid in enumerate(product.states)}
    labels = {s.id: s.labels for s in wts.states}

    def step(nodes: frozenset, target: int, ticks: int) -> frozenset:
        return frozenset(tid for nid in nodes for tid, d in product.successors(nid)
                         if d == ticks and product.state_index(tid) == target)

    counter = itertools.count()
    heap: list = []
    # entries: (cost, kind, tiebreak, path, nodes, cycle start); kind 0 = candidate, 1 = path
    for sid in wts.initial:
        s = index[sid]
        nodes = product.initial_nodes(s)
        if nodes:
            heapq.heappush(heap, (0, 1, next(counter), ((s, 0),), nodes, None))
    # A prefix that reaches the same WTS state with the same product nodes as a cheaper one is
    # dominated: any lasso continuing it is accepted iff the same continuation of the cheaper one is
    # (the accepting run goes through one of those nodes). Paths whose cycle has begun are not
    # compared: their future depends on the cycle's word, not only on where they are.
    settled: set = set()
    paths = candidates = evaluated = 0
    while heap:
        if paths + candidates >= budget:
            return LassoSearch(None, False, paths, candidates, evaluated)
        cost, kind, _, path, nodes, start = heapq.heappop(heap)
        if cost >= bound:
            break
        if kind == 0:  # a candidate: the path closed back to position ``start``
            candidates += 1
            lasso = Lasso([(product.states[s], t) for s, t in path[:start]],
                          [(product.states[s], t) for s, t in path[start:]], cost - path[start][1])
            if shortest_form(lasso).cost < cost:
                continue
            evaluated += 1
            if evaluate(formula, _run(lasso, product.unit, labels)).satisfied:
                return LassoSearch(lasso, True, paths, candidates, evaluated)
            continue
        s, t = path[-1]
        if start is None:  # still in the prefix: dominance applies
            key = (s, nodes)
            if key in settled:
                continue
            settled.add(key)
        paths += 1
        for target, d in product.succ[s]:
            if t + d >= bound:
                continue
            nxt = step(nodes, target, d)
            if not nxt:
                continue  # no accepting run starts with this path
            # close a cycle back to its start (or, from the prefix, to this very position)
            first = start if start is not None else len(path) - 1
            if path[first][0] == target:
                heapq.heappush(heap, (t + d, 0, next(counter), path, nodes, first))
            if start is None:
                heapq.heappush(heap, (t + d, 1, next(counter), path + ((target, t + d),), nxt, None))
            heapq.heappush(heap, (t + d, 1, next(counter), path + ((target, t + d),), nxt,
                                  first if start is not None else len(path) - 1))
    return LassoSearch(None, True, paths, candidates, evaluated)
