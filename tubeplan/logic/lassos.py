"""The least WTS lasso: the robot's plan of least ``prefix duration + period``, not the product's.

The product search (:mod:`tubeplan.logic.product`) finds a product lasso of least cost, and writes its
projection in shortest form. That is not always the least *WTS* lasso: a product cycle may need
several turns of a WTS cycle before the automaton's clocks pass their bounds (``G[0,100] !obs``
needs the clock of its obligation to pass 100 s), and then a product lasso whose projection cannot
be shortened may cost less in the product than one that is a WTS cycle repeated from the start.
Deadlines do the same: a cycle may meet a later window on its second or third turn, so that the
robot pays for one turn where the product pays for all of them (five windows on a 20-state WTS:
53.4 s in the product, 39.8 s for the robot).

:func:`least_lasso` closes the gap exactly, with the product's answer of cost ``S`` (in shortest
form) as the bound. Every WTS lasso ``(p, c)`` in shortest form is the path ``p c`` closed by the
edge from its last state back to the first state of ``c``, of cost ``|p c| + closing``. Paths are
grown best-first by a lower bound on the cost of any lasso they lead to, and each closing is queued
as a candidate at its cost in the same queue, so candidates come out in order of cost. The bound is
the path's duration plus the least way on that still visits every *required* label (a proposition
``q`` of a top-level ``F_I q``, ``f U_I q`` or ``G F q``) the path has not visited: back to the
cycle's start, or, before the cycle has begun, on to some state and round a cycle through it. Every
satisfying run carries ``q`` somewhere, and every position after the first turn of the cycle
repeats one of the cycle's, so ``p c`` itself visits ``q``. A candidate is decided on the exact
lasso by the product (the graph of its product nodes at each cycle position has an accepting
strongly connected part), and the plan returned is confirmed by the reference evaluator
(:mod:`tubeplan.stages.synth`); the first candidate accepted is a least WTS lasso. Only candidates cheaper
than ``S`` are tried, so when none is accepted the product's answer is least.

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

import networkx as nx

from tubeplan.core.limits import MAX_LASSO_SEARCH
from tubeplan.logic.product import Lasso, Product, shortest_form
from tubeplan.model.mitl import Always, Eventually, Prop, Until, conjuncts
from tubeplan.model.run import Run, RunStep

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


def required_labels(formula) -> tuple:
    """Propositions some position of every satisfying run carries: each top-level conjunct ``F_I q``,
    ``f U_I q`` or ``G F q`` with ``q`` a proposition asks for a position labelled ``q``."""
    out = []
    for part in conjuncts(formula):
        if isinstance(part, Always) and part.interval.hi is None:
            part = part.arg
        target = part.arg if isinstance(part, Eventually) else part.right if isinstance(part, Until) else None
        if isinstance(target, Prop) and target.name not in out:
            out.append(target.name)
    return tuple(out)


#: Most (state, labels still to visit) pairs of a heuristic table; beyond it fewer labels are used.
MAX_LABEL_TABLE = 200_000
#: Most WTS states for a table of the way back to each cycle start through the labels still to visit.
MAX_JOINT_STATES = 200


class _Visits:
    """Lower bounds on the rest of a lasso's paid walk (its prefix and one turn of its cycle) that must
    still visit the required labels: a label any satisfying run carries is carried in that walk,
    since every later position repeats one of the cycle's.

    ``cycle(s, missing, s0)``: the least walk from ``s`` that visits every label of ``missing`` and
    ends at ``s0``; ``prefix(s, missing)``: the least walk from ``s`` that visits them (ending
    anywhere). Both are Dijkstra searches backwards over (state, labels missing), made once each.
    """

    def __init__(self, product: Product, labels: tuple):
        n = len(product.states)
        while labels and n << len(labels) > MAX_LABEL_TABLE:
            labels = labels[:-1]
        self.bit = {name: 1 << k for k, name in enumerate(labels)}
        self.full = (1 << len(labels)) - 1
        self.carries = [sum(self.bit.get(q, 0) for q in product.wts.labels(sid)) for sid in product.states]
        self.pred: list = [[] for _ in range(n)]
        for a, out in enumerate(product.succ):
            for b, d in out:
                self.pred[b].append((a, d))
        self._prefix = self._table([(x, 0) for x in range(n)])
        self._cycles: dict = {}

    def mask(self, state: int) -> int:
        return self.carries[state]

    def _table(self, sources: list) -> dict:
        """Least cost of (state, missing) for walks ending at a source with nothing missing."""
        best: dict = {}
        heap = []
        for x, c in sources:
            best[(x, 0)] = c
            heap.append((c, x, 0))
        heapq.heapify(heap)
        while heap:
            c, t, missing = heapq.heappop(heap)
            if c > best[(t, missing)]:
                continue
            # (s, m) -> (t, m minus what t carries): m is missing plus any part of t's labels
            own = self.carries[t] & self.full
            sub = own
            while True:
                before = missing | sub
                for s, d in self.pred[t]:
                    key = (s, before)
                    if c + d < best.get(key, math.inf):
                        best[key] = c + d
                        heapq.heappush(heap, (c + d, s, before))
                if sub == 0:
                    break
                sub = (sub - 1) & own
        return best

    def prefix(self, state: int, missing: int) -> float:
        return self._prefix.get((state, missing & ~self.carries[state]), math.inf)

    def cycle(self, state: int, missing: int, start: int) -> float:
        table = self._cycles.get(start)
        if table is None:
            if len(self.pred) <= MAX_JOINT_STATES:
                table = self._table([(start, 0)])
            else:  # a table per start is too large: the way back, and the labels on the way, bounded apart
                table = {(x, 0): d for x, d in enumerate(self._back(start))}
            self._cycles[start] = table
        missing &= ~self.carries[state]
        joint = table.get((state, missing))
        if joint is not None:
            return joint
        return max(table.get((state, 0), math.inf), self.prefix(state, missing))

    def _back(self, target: int) -> list:
        """Per state, the least duration of a WTS path from it to ``target``."""
        dist = [math.inf] * len(self.pred)
        dist[target] = 0
        heap = [(0, target)]
        while heap:
            d, t = heapq.heappop(heap)
            if d > dist[t]:
                continue
            for s, w in self.pred[t]:
                if d + w < dist[s]:
                    dist[s] = d + w
                    heapq.heappush(heap, (d + w, s))
        return dist


def _accepted(product: Product, path: tuple, first: int, period: int) -> bool:
    """Whether the product has an accepting run on the lasso ``path`` closed back to position ``first``.

    The run's nodes at each position of the cycle form a finite graph (node, cycle index); the
    lasso is accepted when some strongly connected part of it reachable from the cycle's entry has
    a cycle and meets every acceptance set.
    """
    def step(nodes, target: int, ticks: int):
        return {m for n in nodes for m, d in product.successors(n) if d == ticks and product.state_index(m) == target}

    nodes = set(product.initial_nodes(path[0][0]))
    for (_, t0), (s, t1) in zip(path[:first], path[1:first + 1]):
        nodes = step(nodes, s, t1 - t0)
    cycle = path[first:]
    length = len(cycle)
    delays = [cycle[k + 1][1] - cycle[k][1] for k in range(length - 1)] + [period - (cycle[-1][1] - cycle[0][1])]
    graph = nx.DiGraph()
    todo = [(n, 0) for n in nodes]
    graph.add_nodes_from(todo)
    while todo:
        n, k = todo.pop()
        nxt = (k + 1) % length
        for m in step((n,), cycle[nxt][0], delays[k]):
            if (m, nxt) not in graph:
                todo.append((m, nxt))
            graph.add_edge((n, k), (m, nxt))
    for comp in nx.strongly_connected_components(graph):
        if len(comp) == 1:
            (only,) = comp
            if not graph.has_edge(only, only):
                continue
        mask = 0
        for n, _ in comp:
            mask |= product.acceptance_mask(n)
        if mask == product.full:
            return True
    return False


def least_lasso(product: Product, formula, bound, budget: int = DEFAULT_BUDGET,
                accepts: Optional[Callable[[Run], bool]] = None) -> LassoSearch:
    """A WTS lasso cheaper than ``bound`` ticks that satisfies ``formula``, the cheapest of all, or None.

    ``accepts`` decides a candidate in place of the reference evaluator (it must imply that
    ``formula`` holds: the product of ``formula`` prunes the search); ``bound`` may be ``math.inf``.
    """
    wts = product.wts
    index = {sid: i for i, sid in enumerate(product.states)}
    labels = {s.id: s.labels for s in wts.states}
    onward = _lasso_bounds(product)
    visits = _Visits(product, required_labels(formula))
    full = visits.full

    def step(nodes: frozenset, target: int, ticks: int) -> frozenset:
        return frozenset(tid for nid in nodes for tid, d in product.successors(nid)
                         if d == ticks and product.state_index(tid) == target)

    counter = itertools.count()
    heap: list = []
    # entries: (lower bound, kind, tiebreak, cost, path, nodes, cycle start, labels visited); kind 0 =
    # candidate, 1 = path. A path's lower bound is its duration plus a bound on what closing it still
    # costs (the way back to the cycle's start, or on to a cycle, through every required label not
    # yet visited), so entries come out in order of the least cost of any lasso they lead to, and
    # candidates (exact) in order of cost.
    for sid in wts.initial:
        s = index[sid]
        nodes = product.initial_nodes(s)
        mask = visits.mask(s)
        if nodes:
            low = max(onward[s], visits.prefix(s, full & ~mask))
            heapq.heappush(heap, (low, 1, next(counter), 0, ((s, 0),), nodes, None, mask))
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
        _, kind, _, cost, path, nodes, start, mask = heapq.heappop(heap)
        if kind == 0:  # a candidate: the path closed back to position ``start``
            candidates += 1
            lasso = Lasso([(product.states[s], t) for s, t in path[:start]],
                          [(product.states[s], t) for s, t in path[start:]], cost - path[start][1])
            if shortest_form(lasso).cost < cost:
                continue
            evaluated += 1
            if not _accepted(product, path, start, cost - path[start][1]):
                continue
            if accepts is None or accepts(_run(lasso, product.unit, labels)):
                return LassoSearch(lasso, True, paths, candidates, evaluated, cost)
            continue
        s, t = path[-1]
        if start is None:  # still in the prefix: dominance applies
            key = (s, nodes, mask)  # the same labels visited: the same lower bound, so the cheaper comes first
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
            # close a cycle back to its start (or, from the prefix, to this very position); the closing
            # step arrives at the cycle's first position again, which adds no label
            first = start if start is not None else len(path) - 1
            head = path[first][0]
            if head == target and mask == full:
                heapq.heappush(heap, (t + d, 0, next(counter), t + d, path, nodes, first, mask))
            longer = path + ((target, t + d),)
            more = mask | visits.mask(target)
            if start is None:
                low = t + d + max(onward[target], visits.prefix(target, full & ~more))
                if low < bound:
                    heapq.heappush(heap, (low, 1, next(counter), t + d, longer, nxt, None, more))
            low_cycle = t + d + visits.cycle(target, full & ~more, head)
            if low_cycle < bound:
                heapq.heappush(heap, (low_cycle, 1, next(counter), t + d, longer, nxt, first, more))
    return LassoSearch(None, True, paths, candidates, evaluated, bound)
