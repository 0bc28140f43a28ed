"""The least WTS lasso: the robot's plan of least ``prefix duration + period``, not the product's.

The product search (:mod:`tubeplan.product`) finds a product lasso of least cost, and writes its
projection in shortest form. That is not always the least *WTS* lasso: a product cycle may need
several turns of a WTS cycle before the automaton's clocks pass their bounds (``G[0,100] !obs``
needs the clock of its obligation to pass 100 s), and then a product lasso whose projection cannot
be shortened may cost less in the product than one that is a WTS cycle repeated from the start.

:func:`least_lasso` closes the gap exactly, with the product's answer of cost ``S`` (in shortest
form) as the bound. Every WTS lasso ``(p, c)`` in shortest form is the path ``p c`` closed by the
edge from its last state back to the first state of ``c``, of cost ``|p c| + closing``. Paths are
grown best-first by a lower bound on the cost of any lasso they lead to (their duration, plus the
least way back to the cycle's start, or, before the cycle has begun, the least way on to some state
and round a cycle through it), and each closing is queued as a candidate at its cost in the same
queue, so candidates come out in order of cost. A candidate is decided by the reference evaluator
(:mod:`tubeplan.evaluator`) on the exact lasso; the first one satisfied is a least WTS lasso. Only
candidates cheaper than ``S`` are tried, so when none is satisfied the product's answer is least.

Pruning keeps this small and exact: with each path goes the set of product nodes that reading it
can reach; an empty set means no accepting run starts with that path, so neither the path nor any
extension of it, nor any lasso it closes, can satisfy the formula. A candidate that is not in its
own shortest form is skipped: its shortest form is a cheaper candidate, tried already. ``budget``
bounds the number of paths and candidates; when it is reached the search stops and says so, and the
product's answer is kept. The queue's least bound at that moment is then a proven lower bound on the
least WTS lasso: every lasso not yet tried comes from an entry of the queue and costs at least its bound.
"""
from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Callable, Optional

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
    lower_bound: int  # no WTS lasso that satisfies the formula costs less (ticks)


def _run(lasso: Lasso, unit: Fraction, labels: dict) -> Run:
    step = lambda sid, ticks: RunStep(sid, ticks * unit, labels[sid])
    return Run(True, tuple(step(s, t) for s, t in lasso.prefix), tuple(step(s, t) for s, t in lasso.cycle),
               lasso.period * unit)


def _reverse_distances(product: Product, target: int) -> list:
    """Per WTS state index, the least duration (ticks) of a WTS path from it to ``target`` (inf: none)."""
    pred: list = [[] for _ in product.states]
    for s, out in enumerate(product.succ):
        for t, d in out:
            pred[t].append((s, d))
    dist = [math.inf] * len(product.states)
    dist[target] = 0
    heap = [(0, target)]
    while heap:
        d, t = heapq.heappop(heap)
        if d > dist[t]:
            continue
        for s, w in pred[t]:
            if d + w < dist[s]:
                dist[s] = d + w
                heapq.heappush(heap, (d + w, s))
    return dist


def _lasso_bounds(product: Product) -> list:
    """Per WTS state index, a lower bound on ``prefix duration + period`` of a WTS lasso that goes on from it.

    A cycle through ``s0`` leaves ``s0`` by one transition and comes back by one, so it lasts at
    least the sum of the shortest of each (the self-loop alone, if that is shorter); the bound from
    ``s`` is the least over ``s0`` of the way from ``s`` to ``s0`` plus that. It never exceeds the
    true remaining cost, and along a transition it drops by at most the transition's duration.
    """
    n = len(product.states)
    out_min = [min((d for _, d in out), default=math.inf) for out in product.succ]
    in_min = [math.inf] * n
    loop = [math.inf] * n
    pred: list = [[] for _ in range(n)]
    for s, out in enumerate(product.succ):
        for t, d in out:
            in_min[t] = min(in_min[t], d)
            pred[t].append((s, d))
            if s == t:
                loop[s] = min(loop[s], d)
    bound = [min(loop[s], out_min[s] + in_min[s]) for s in range(n)]
    heap = [(b, s) for s, b in enumerate(bound) if b < math.inf]
    heapq.heapify(heap)
    while heap:
        b, t = heapq.heappop(heap)
        if b > bound[t]:
            continue
        for s, w in pred[t]:
            if b + w < bound[s]:
                bound[s] = b + w
                heapq.heappush(heap, (b + w, s))
    return bound


def least_lasso(product: Product, formula, bound, budget: int = DEFAULT_BUDGET,
                accepts: Optional[Callable[[Run], bool]] = None) -> LassoSearch:
    """A WTS lasso cheaper than ``bound`` ticks that satisfies ``formula``, the cheapest of all, or None.

    ``accepts`` decides a candidate in place of the reference evaluator (it must imply that
    ``formula`` holds: the product of ``formula`` prunes the search); ``bound`` may be ``math.inf``.
    """
    if accepts is None:
        accepts = lambda run: evaluate(formula, run).satisfied  # noqa: E731
    wts = product.wts
    index = {sid: i for i, sid in enumerate(product.states)}
    labels = {s.id: s.labels for s in wts.states}
    onward = _lasso_bounds(product)
    back: dict = {}  # cycle start -> distances back to it

    def step(nodes: frozenset, target: int, ticks: int) -> frozenset:
        return frozenset(tid for nid in nodes for tid, d in product.successors(nid)
                         if d == ticks and product.state_index(tid) == target)

    def to_start(s: int, first: int) -> float:
        table = back.get(first)
        if table is None:
            table = back[first] = _reverse_distances(product, first)
        return table[s]

    counter = itertools.count()
    heap: list = []
    # entries: (lower bound, kind, tiebreak, cost, path, nodes, cycle start); kind 0 = candidate, 1 = path.
    # A path's lower bound is its duration plus a bound on what closing it still costs, so entries
    # come out in order of the least cost of any lasso they lead to, and candidates (exact) in order of cost.
    for sid in wts.initial:
        s = index[sid]
        nodes = product.initial_nodes(s)
        if nodes:
            heapq.heappush(heap, (onward[s], 1, next(counter), 0, ((s, 0),), nodes, None))
    # A prefix that reaches the same WTS state with the same product nodes as a cheaper one is
    # dominated: any lasso continuing it is accepted iff the same continuation of the cheaper one is
    # (the accepting run goes through one of those nodes). Paths whose cycle has begun are not
    # compared: their future depends on the cycle's word, not only on where they are.
    settled: set = set()
    paths = candidates = evaluated = 0
    while heap:
        low = heap[0][0]
        if low >= bound:
            break
        if paths + candidates >= budget:
            return LassoSearch(None, False, paths, candidates, evaluated, low)
        _, kind, _, cost, path, nodes, start = heapq.heappop(heap)
        if kind == 0:  # a candidate: the path closed back to position ``start``
            candidates += 1
            lasso = Lasso([(product.states[s], t) for s, t in path[:start]],
                          [(product.states[s], t) for s, t in path[start:]], cost - path[start][1])
            if shortest_form(lasso).cost < cost:
                continue
            evaluated += 1
            if accepts(_run(lasso, product.unit, labels)):
                return LassoSearch(lasso, True, paths, candidates, evaluated, cost)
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
            head = path[first][0]
            if head == target:
                heapq.heappush(heap, (t + d, 0, next(counter), t + d, path, nodes, first))
            longer = path + ((target, t + d),)
            if start is None:
                heapq.heappush(heap, (t + d + onward[target], 1, next(counter), t + d, longer, nxt, None))
            low_cycle = t + d + to_start(target, head)
            if low_cycle < bound:
                heapq.heappush(heap, (low_cycle, 1, next(counter), t + d, longer, nxt, first))
    return LassoSearch(None, True, paths, candidates, evaluated, bound)
