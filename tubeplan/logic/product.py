"""The product of a WTS with a timed Büchi automaton, and the search for a least-duration lasso.

Time is exact: every duration and every bound of the formula is a multiple of the *time unit*,
the greatest common divisor of all of them (the coarsest unit that loses nothing), and clocks hold
integer ticks. A clock value above the largest constant its slot's obligations compare it with
behaves like any other such value in every later guard (a slot never gains obligations), so each
clock is capped just above that constant and the product is finite.

A product node is ``(WTS state, automaton location, clock values)`` after reading a position of
the run; an edge follows one WTS transition: all clocks advance by its duration, the automaton
reads the label of the target state and takes one of its edges enabled by the clock values.

The search (docs/formats.md) wants a lasso of least ``prefix duration + period``. Every node of such
a lasso of cost ``c`` lies at distance at most ``c`` from an initial node, so the product is built
on the fly by Dijkstra on durations up to a horizon ``H``; in the part built so far, every
strongly connected component that meets every acceptance set (generalised Büchi) is searched for
the node ``v`` minimising ``dist(v) + shortest closed walk through v visiting every set`` (a
Dijkstra over ``(node, sets visited)``). A lasso of cost at most ``H`` is optimal; otherwise the
horizon grows and the search resumes, until the product is exhausted.

The product lasso found is then written as the shortest timed run it allows: its cycle is reduced
to the smallest period of its WTS states and delays, and entered at the earliest product node from
which following that cycle leads back into it; of equally long product lassos, the one with the
shortest such run is kept. A product cycle may need several turns of a WTS cycle (the automaton's
clocks must first pass their bounds), so a WTS lasso that is not the projection of a least-cost
product lasso can occasionally be shorter still.
"""
from __future__ import annotations

import heapq
import math
import resource
from dataclasses import dataclass, field
from fractions import Fraction
from functools import reduce
from typing import Optional

import networkx as nx

from tubeplan.core.errors import InputError
from tubeplan.core.limits import MAX_PRODUCT_NODES
from tubeplan.logic.automaton import TimedBuchiAutomaton
from tubeplan.model.wts import WTS

__all__ = ["ProductLimitError", "time_unit", "Lasso", "Product", "ProductSearch", "shortest_form"]


def _fraction_gcd(a: Fraction, b: Fraction) -> Fraction:
    a, b = Fraction(a), Fraction(b)
    den = a.denominator * b.denominator // math.gcd(a.denominator, b.denominator)
    return Fraction(math.gcd(int(a * den), int(b * den)), den)


class ProductLimitError(InputError):
    """The product grew beyond its node limit (exit status 2): the formula asks too much of the WTS."""


def _peak_mb() -> float:
    """The peak resident memory of this process so far, in MB (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def time_unit(values) -> Fraction:
    """The greatest common divisor of the positive exact numbers in ``values`` (1 when none)."""
    pos = [Fraction(v) for v in values if v > 0]
    return reduce(_fraction_gcd, pos) if pos else Fraction(1)


@dataclass
class Lasso:
    """A lasso of the product: WTS states with times in ticks; ``cycle`` repeats every ``period``."""

    prefix: list  # [(state id, ticks)]
    cycle: list  # [(state id, ticks)], first entry at the end of the prefix
    period: int

    @property
    def cost(self) -> int:
        return self.cycle[0][1] + self.period


@dataclass(frozen=True)
class ProductSearch:
    """The outcome of :meth:`Product.search`: the least accepting lasso, or ``lasso is None`` when
    the whole reachable product has none; its cost in the product (ticks), and the work done."""

    lasso: Optional[Lasso]
    cost: Optional[int]
    rounds: int
    nodes: int
    edges: int

    @property
    def found(self) -> bool:
        return self.lasso is not None


@dataclass
class Product:
    """The on-the-fly product of ``wts`` and ``tba`` (durations and constants in ticks of ``unit``).

    At most ``max_nodes`` nodes are created (None: no limit); one more is an :class:`InputError`.
    """

    wts: WTS
    tba: TimedBuchiAutomaton
    unit: Fraction
    graph: nx.DiGraph = field(default_factory=nx.DiGraph)
    rounds: int = 0
    max_nodes: Optional[int] = MAX_PRODUCT_NODES

    def __post_init__(self):
        self.states = [s.id for s in self.wts.states]
        index = {sid: i for i, sid in enumerate(self.states)}
        props = self.tba.propositions
        self.letters = [frozenset(s.labels) & props for s in self.wts.states]
        self.succ: list[list[tuple[int, int]]] = [[] for _ in self.states]
        for t in self.wts.transitions:
            ticks = Fraction(t.duration) / self.unit
            if ticks.denominator != 1 or ticks <= 0:
                raise ValueError(f"duration {t.duration} is not a positive multiple of {self.unit}")
            self.succ[index[t.source]].append((index[t.target], int(ticks)))
        self.full = (1 << len(self.tba.acceptance)) - 1
        self._keys: list = []  # node id -> (state, location, clock values)
        self._ids: dict = {}
        self.dist: list = []
        self.pred: list = []
        self._settled: list = []
        self._heap: list = []
        self._acc_of_location: dict = {}
        self._clocked: dict = {}
        self._caps: dict = {}
        self._pending: dict = {}  # unsettled node -> [(settled source, weight)]
        self.adj: dict = {}  # settled node -> [(target, weight)]
        self._expanded: dict = {}  # other nodes whose successors were asked for
        for sid in self.wts.initial:
            s = index[sid]
            for edge in self.tba.step(self.tba.initial, self.letters[s], ()):
                nid = self._node((s, edge.target, tuple(0 for _ in self.tba.locations[edge.target].slots)))
                if self.dist[nid] != 0:
                    self.dist[nid] = 0
                    heapq.heappush(self._heap, (0, nid))

    # -- nodes ---------------------------------------------------------------------------

    def _node(self, key) -> int:
        nid = self._ids.get(key)
        if nid is None:
            if self.max_nodes is not None and len(self._keys) >= self.max_nodes:
                raise ProductLimitError(f"the product grew beyond {self.max_nodes} nodes and {self.edges} edges "
                                 f"({_peak_mb():.0f} MB so far): the formula's time bounds over the "
                                 "WTS's durations need more clock values than that; each further node costs "
                                 "about 2.6 kB; raise `max_product_nodes`, or coarsen durations and bounds")
            nid = self._ids[key] = len(self._keys)
            self._keys.append(key)
            self.dist.append(math.inf)
            self.pred.append(None)
            self._settled.append(False)
        return nid

    def initial_nodes(self, state: int) -> frozenset:
        """The nodes after reading the first position of a run that starts in WTS state index ``state``."""
        zeros = lambda lid: tuple(0 for _ in self.tba.locations[lid].slots)
        return frozenset(self._node((state, e.target, zeros(e.target)))
                         for e in self.tba.step(self.tba.initial, self.letters[state], ()))

    def successors(self, nid: int) -> list:
        """``[(node, ticks)]``: the nodes one WTS transition after ``nid``, each built once."""
        out = self.adj.get(nid)  # settled nodes keep their expansion
        if out is None:
            out = self._expanded.get(nid)
            if out is None:
                out = self._expanded[nid] = self._expand(nid)
        return out

    def state_index(self, nid: int) -> int:
        """The index (in :attr:`states`) of the WTS state of node ``nid``."""
        return self._keys[nid][0]

    def state_of(self, nid: int) -> str:
        return self.states[self._keys[nid][0]]

    def acceptance_mask(self, nid: int) -> int:
        lid = self._keys[nid][1]
        mask = self._acc_of_location.get(lid)
        if mask is None:
            mask = sum(1 << k for k in self.tba.accepting(lid))
            self._acc_of_location[lid] = mask
        return mask

    def _clocked_nodes(self, lid: int) -> list:
        """For each clocked obligation of a location: (clock, which is its slot index; automaton node)."""
        out = self._clocked.get(lid)
        if out is None:
            out = [(clock, self.tba.nodes[nid]) for clock, nid in self.tba.clocked_obligations(lid)]
            self._clocked[lid] = out
        return out

    def _slot_caps(self, lid: int) -> list:
        """Per slot, a value above every constant its obligations compare the clock with.

        A slot never gains obligations, so values above its own largest constant are all alike.
        """
        out = self._caps.get(lid)
        if out is None:
            out = [1 + max((n.hi if n.hi is not None else n.lo) for n in map(self.tba.nodes.__getitem__, nids))
                   for _, nids in self.tba.locations[lid].slots]
            self._caps[lid] = out
        return out

    def _expand(self, nid: int) -> list:
        s, lid, vals = self._keys[nid]
        caps, clocked = self._slot_caps(lid), self._clocked_nodes(lid)
        out = []
        for t, d in self.succ[s]:
            advanced = [min(v + d, cap) for v, cap in zip(vals, caps)]
            outcomes = tuple(node.outcome(advanced[i]) for i, node in clocked)
            for edge in self.tba.step(lid, self.letters[t], outcomes):
                new_vals = tuple(0 if src is None else min(advanced[src], cap)
                                 for src, cap in zip(edge.sources, self._slot_caps(edge.target)))
                out.append((self._node((t, edge.target, new_vals)), d))
        return out

    # -- exploration ---------------------------------------------------------------------

    def explore(self, horizon: int) -> bool:
        """Settle every node at distance at most ``horizon``; return whether the product is exhausted.

        :attr:`graph` holds the settled nodes and the edges between them.
        """
        heap, dist, graph, settled, pending = self._heap, self.dist, self.graph, self._settled, self._pending
        while heap and heap[0][0] <= horizon:
            d, nid = heapq.heappop(heap)
            if settled[nid] or d > dist[nid]:
                continue
            settled[nid] = True
            graph.add_node(nid)
            for src, w in pending.pop(nid, ()):
                graph.add_edge(src, nid, weight=w)
            out = self._expand(nid)
            self.adj[nid] = out
            for tid, w in out:
                if settled[tid]:
                    graph.add_edge(nid, tid, weight=w)
                else:
                    pending.setdefault(tid, []).append((nid, w))
                    if d + w < dist[tid]:
                        dist[tid] = d + w
                        self.pred[tid] = nid
                        heapq.heappush(heap, (d + w, tid))
        while heap and (settled[heap[0][1]] or heap[0][0] > dist[heap[0][1]]):
            heapq.heappop(heap)
        return not heap

    # -- lasso search --------------------------------------------------------------------

    def best_lasso(self, bound: float = math.inf) -> Optional[tuple]:
        """The least-cost lasso in the settled part, as ``(product cost, Lasso)``, or ``None``.

        In each strongly connected component that meets every acceptance set, the least lasso is
        ``min over v of dist(v) + cycle(v)``, where ``cycle(v)`` is the shortest closed walk through
        ``v`` inside the component that visits every set. Every such walk passes through each
        acceptance set, so it is found from the *hubs*, the component's nodes of its smallest set:
        for a hub ``a``, one search forward from ``a`` and one backward to ``a`` (both over
        ``(node, sets visited)``) give, for every ``v`` at once, the shortest walk ``v -> a -> v``
        with the sets it visits. That is two searches per hub instead of one per node; when the
        hubs are not fewer than half the component (or there is no acceptance set), one search per
        node is cheaper, in order of a lower bound that stops them early.
        """
        sub = self.graph
        best = None
        best_cost = bound

        def offer(cost: int, v: int, walk: list) -> None:
            nonlocal best, best_cost
            # ties are kept: of equally long product lassos, the one whose timed run is shortest
            # once written in its shortest form is returned
            lasso = shortest_form(self._earliest_entry(v, walk, cost))
            if best is None or (cost, lasso.cost) < (best[0], best[1].cost):
                best_cost = cost
                best = (cost, lasso)

        for comp in nx.strongly_connected_components(sub):
            if len(comp) == 1:
                (only,) = comp
                if not sub.has_edge(only, only):
                    continue
            mask = 0
            for n in comp:
                mask |= self.acceptance_mask(n)
            if mask != self.full:
                continue
            # a closed walk through v leaves v by one edge and comes back by one (the same one for a
            # self-loop): lb(v) bounds its length from below, so nodes are tried in order of
            # dist(v) + lb(v) and the search stops once that exceeds the best lasso found
            hubs = self._hubs(comp)
            if hubs is not None:
                # a lasso entering at v with a cycle through a costs at least dist(a) plus the way
                # from a back to v: at least a's cheapest edge inside comp
                leave = {a: min(w for x, w in self.adj[a] if x in comp) for a in hubs}
                for a in sorted(hubs, key=lambda a: (self.dist[a] + leave[a], self.dist[a], a)):
                    if self.dist[a] + leave[a] > best_cost:
                        break
                    for cost, v, walk in self._through(a, comp, best_cost):
                        if cost <= best_cost:
                            offer(cost, v, walk)
                continue
            bound_of = self._walk_bounds(comp)
            for v in sorted(comp, key=lambda n: (self.dist[n] + bound_of[n], self.dist[n], n)):
                if self.dist[v] + bound_of[v] > best_cost:
                    break
                found = self._cycle(v, comp, best_cost - self.dist[v] + 1)
                if found is not None:
                    length, walk = found
                    offer(self.dist[v] + length, v, walk)
        return best

    def _hubs(self, comp: set) -> Optional[list]:
        """Nodes that every accepting cycle of ``comp`` passes through, or None when they are too many to help.

        The smaller of the component's smallest acceptance set and a feedback vertex set (nodes
        whose removal leaves no cycle: every cycle meets it), so that formulas without acceptance
        sets are searched from a few nodes as well.
        """
        sets = [[n for n in comp if self.acceptance_mask(n) >> k & 1] for k in range(len(self.tba.acceptance))]
        hubs = min(sets, key=len) if sets else None
        if hubs is None or 2 * len(hubs) >= len(comp):  # only then is the feedback vertex set worth its cost
            feedback = self._feedback_nodes(comp)
            hubs = feedback if hubs is None or len(feedback) < len(hubs) else hubs
        return hubs if 2 * len(hubs) < len(comp) else None

    def _feedback_nodes(self, comp: set) -> list:
        """A feedback vertex set of ``comp``, greedily: peel off nodes on no cycle, then take the busiest node.

        Nodes without a predecessor or a successor left lie on no cycle and go; when none is left
        to peel, the node with the most in- times out-edges joins the set and goes. What remains at
        the end has no cycle, so every cycle of ``comp`` meets the set.
        """
        succ = {v: {x for x, _ in self.adj[v] if x in comp} for v in comp}
        pred: dict = {v: set() for v in comp}
        for v, xs in succ.items():
            for x in xs:
                pred[x].add(v)
        alive, chosen = set(comp), []
        for v in comp:  # self-loops: such a node must be in the set
            if v in succ[v]:
                chosen.append(v)
        queue = list(comp)

        def drop(v) -> None:
            alive.discard(v)
            for x in succ[v]:
                pred[x].discard(v)
                queue.append(x)
            for x in pred[v]:
                succ[x].discard(v)
                queue.append(x)

        for v in chosen:
            drop(v)
        while alive:
            while queue:
                v = queue.pop()
                if v in alive and (not succ[v] or not pred[v]):
                    drop(v)
            if not alive:
                break
            v = max(alive, key=lambda n: (len(pred[n]) * len(succ[n]), -n))
            chosen.append(v)
            drop(v)
        return chosen

    def _sweep(self, a: int, comp: set, bound: float, forward: bool) -> tuple:
        """Shortest walks from ``a`` (forward) or to ``a`` (backward) inside ``comp``, by sets visited.

        Returns ``(dist, step)`` over states ``(node, mask)``: ``mask`` holds the acceptance sets of
        every node on the walk, both ends included; ``step`` maps a state to its neighbour one edge
        nearer to ``a``. Walks of length ``bound`` or more are not followed.
        """
        start = (a, self.acceptance_mask(a))
        dist, step = {start: 0}, {}
        heap = [(0, start)]
        pred = self.graph.pred
        while heap:
            d, state = heapq.heappop(heap)
            if d > dist[state]:
                continue
            u, mask = state
            nexts = self.adj[u] if forward else ((x, pred[u][x]["weight"]) for x in pred[u])
            for w, weight in nexts:
                if w not in comp:
                    continue
                nd = d + weight
                nxt = (w, mask | self.acceptance_mask(w))
                if nd < bound and nd < dist.get(nxt, math.inf):
                    dist[nxt] = nd
                    step[nxt] = state
                    heapq.heappush(heap, (nd, nxt))
        return dist, step

    def _through(self, a: int, comp: set, best_cost: float) -> list:
        """For each node ``v`` of ``comp``, the least lasso entering at ``v`` whose cycle passes through ``a``.

        Returns ``(cost, v, walk)`` for each ``v`` whose lasso costs at most ``best_cost``, with the
        walk as :meth:`_cycle` gives it. The cycle through ``a`` itself comes from :meth:`_cycle`.
        """
        out = []
        own = self._cycle(a, comp, best_cost - self.dist[a] + 1)
        if own is not None:
            out.append((self.dist[a] + own[0], a, own[1]))
        reach = best_cost + 1 - min(self.dist[n] for n in comp)
        fwd, fstep = self._sweep(a, comp, reach, forward=True)
        bwd, bstep = self._sweep(a, comp, reach, forward=False)
        there: dict = {}  # v -> [(length a -> v, sets visited)]
        for (v, m), d in fwd.items():
            if v != a:
                there.setdefault(v, []).append((d, m))
        joins = []
        for (v, m), d in bwd.items():
            for df, mf in there.get(v, ()):
                cost = self.dist[v] + d + df
                if m | mf == self.full and cost <= best_cost:
                    joins.append((cost, self.dist[v], v, m, mf))
        if joins:
            least = min(joins)[0]
            for cost, _, v, m, mf in sorted(j for j in joins if j[0] == least):
                out.append((cost, v, self._join((v, m), (v, mf), bstep, fstep)))
        return out

    def _join(self, back: tuple, there: tuple, bstep: dict, fstep: dict) -> list:
        """The closed walk ``v -> a -> v`` of two sweeps, as ``[(node, ticks from v)]`` without the return to ``v``."""
        walk, state = [], back
        while state in bstep:  # from v towards a, following the backward sweep
            walk.append(state[0])
            state = bstep[state]
        walk.append(state[0])  # a
        tail, state = [], fstep[there]
        while state in fstep:  # the forward sweep, from v's predecessor back to a's successor
            tail.append(state[0])
            state = fstep[state]
        walk.extend(reversed(tail))
        out, t = [(walk[0], 0)], 0
        for x, y in zip(walk, walk[1:]):
            t += self.graph[x][y]["weight"]
            out.append((y, t))
        return out

    def _walk_bounds(self, comp: set) -> dict:
        """Per node of ``comp``, a lower bound on the length of a closed walk through it inside ``comp``."""
        pred = self.graph.pred
        out = {}
        for v in comp:
            into = min((pred[v][u]["weight"] for u in pred[v] if u in comp and u != v), default=math.inf)
            out[v] = min(w + (0 if x == v else into) for x, w in self.adj[v] if x in comp)
        return out

    def _earliest_entry(self, v: int, walk: list, cost: int) -> Lasso:
        """The lasso that enters the timed cycle of ``walk`` as early as the product allows.

        The cycle's WTS states and delays are reduced to their smallest period ``c``; every settled
        node ``u`` from which ``v`` is reached by following ``c`` backwards gives the accepting
        run (shortest path to ``u``) then ``c`` forever, of duration ``dist(u) + period(c)``:
        the product lasso through ``u``, ``v`` and ``walk``, written in its shortest form.
        """
        lasso = shortest_form(Lasso([], [(self.state_of(n), d) for n, d in walk], cost - self.dist[v]))
        states = [sid for sid, _ in lasso.cycle]
        times = [t for _, t in lasso.cycle] + [lasso.period]
        delays = [times[i + 1] - times[i] for i in range(len(states))]
        m = len(states)
        phase0 = next(i for i, (_, t) in enumerate(lasso.cycle) if t == 0)
        start = (v, phase0)
        seen = {start}
        queue = [start]
        best = start
        pred, graph = self.graph.pred, self.graph
        while queue:
            x, r = queue.pop()
            if self.dist[x] < self.dist[best[0]]:
                best = (x, r)
            back = (r - 1) % m
            for y in pred[x]:
                if self.state_of(y) == states[back] and graph[y][x]["weight"] == delays[back] \
                        and (y, back) not in seen:
                    seen.add((y, back))
                    queue.append((y, back))
        u, r = best
        t0 = self.dist[u]
        cycle, t = [], t0
        for i in range(m):
            cycle.append((states[(r + i) % m], t))
            t += delays[(r + i) % m]
        return Lasso(self._prefix(u), cycle, lasso.period)

    def _prefix(self, v: int) -> list:
        """The shortest path from an initial node to ``v``, ``v`` excluded, as (state, ticks)."""
        prefix = []
        n = self.pred[v]
        while n is not None:
            prefix.append((self.state_of(n), self.dist[n]))
            n = self.pred[n]
        prefix.reverse()
        return prefix

    def _cycle(self, v: int, comp: set, bound: float) -> Optional[tuple]:
        """Shortest closed walk from ``v`` inside ``comp`` visiting every acceptance set, shorter than ``bound``."""
        start = (v, self.acceptance_mask(v))
        dist = {start: 0}
        pred = {}
        heap = [(0, start)]
        best, best_last = bound, None
        adj = self.adj
        while heap:
            d, state = heapq.heappop(heap)
            if d >= best:
                break
            if d > dist[state]:
                continue
            u, mask = state
            for w, weight in adj[u]:
                if w not in comp:
                    continue
                nd = d + weight
                nmask = mask | self.acceptance_mask(w)
                if w == v and nmask == self.full:
                    if nd < best:
                        best, best_last = nd, state
                    continue
                nxt = (w, nmask)
                if nd < dist.get(nxt, math.inf) and nd < best:
                    dist[nxt] = nd
                    pred[nxt] = state
                    heapq.heappush(heap, (nd, nxt))
        if best_last is None:
            return None
        walk = []
        state = best_last
        while state != start:
            walk.append((state[0], dist[state]))
            state = pred[state]
        walk.append((v, 0))
        walk.reverse()
        return best, walk

    def search(self, initial_horizon: Optional[int] = None) -> "ProductSearch":
        """A least-cost accepting lasso in its shortest form, or the finding that the product has none."""
        max_d = max((d for succ in self.succ for _, d in succ), default=1)
        horizon = initial_horizon or 4 * max_d
        while True:
            self.rounds += 1
            exhausted = self.explore(horizon)
            found = self.best_lasso()
            if found is not None and (found[0] <= horizon or exhausted):
                return ProductSearch(found[1], found[0], self.rounds, self.nodes, self.edges)
            if exhausted:
                return ProductSearch(None, None, self.rounds, self.nodes, self.edges)
            horizon = min(2 * horizon, found[0]) if found is not None else 2 * horizon

    @property
    def nodes(self) -> int:
        return self.graph.number_of_nodes()

    @property
    def edges(self) -> int:
        return self.graph.number_of_edges()


def shortest_form(lasso: Lasso) -> Lasso:
    """The same timed run with the smallest cycle and prefix (docs/formats.md).

    A cycle made of repetitions of a shorter one (same states, same delays) shrinks to it; then the
    prefix's last entries are rolled into the cycle while they equal the cycle's last entries one
    period earlier.
    """
    prefix, cycle, period = list(lasso.prefix), list(lasso.cycle), lasso.period
    n = len(cycle)
    delays = [cycle[(i + 1) % n][1] - cycle[i][1] if i + 1 < n else period - (cycle[-1][1] - cycle[0][1])
              for i in range(n)]
    for m in range(1, n + 1):
        if n % m:
            continue
        if all(cycle[i][0] == cycle[i % m][0] and delays[i] == delays[i % m] for i in range(n)):
            period = sum(delays[:m])
            cycle = cycle[:m]
            break
    while prefix and prefix[-1][0] == cycle[-1][0] and prefix[-1][1] == cycle[-1][1] - period:
        cycle = [prefix.pop()] + cycle[:-1]
    return Lasso(prefix, cycle, period)
