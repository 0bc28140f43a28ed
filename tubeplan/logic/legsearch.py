"""The per-leg search: a lasso's product with a timed automaton, by whole ticks added to or cut off its legs.

What it computes and why whole ticks and the order of infinitesimal ranks make it exact is
:mod:`tubeplan.logic.robustness`'s ("Per-leg delays"); this module is the search.

The search runs over the product of the lasso's positions with the timed Büchi automaton
(:class:`tubeplan.logic.automaton.TimedBuchiAutomaton`) of the formula's negation (of the formula
itself when the verdict is a violation): a node is a position, an automaton location, each
clock's value in whole ticks (capped above its slot's largest constant, as :mod:`tubeplan.logic.product`
caps them) and the order of the current rank among the ranks at which the clocks were reset. A
clock then holds ``ticks + eps * (rank now - rank at reset)`` for an infinitesimal ``eps``, which
lies below, at or above a whole constant by the ticks and the sign of the rank difference. For
delays, a *wait* edge adds one tick to the leg being taken (cost 1) and a *take* edge ends it (cost
0); for advances, a take cuts ``c`` ticks off the leg, from none to all of it (cost ``c``). A take
places the new rank anywhere in the order, except that a leg with no whole tick added (cut) may
not lower (raise) it, since ``e`` is monotone, and a leg cut whole must raise it, to stay positive.
The robustness is the least cost of a path to a cycle of cost-0 edges (the delays are then fixed:
a bounded total) that meets every acceptance set: a search by cost, one level per tick, that stops
at the first level holding such a cycle, at a bound (a margin asked about, or the uniform advance,
as a uniform shift is a per-leg perturbation), or when no new node is left (``inf``).

Delays keep every leg at least a tick long, so only finitely many clocks are ever running and the
search for them always ends. Advances may cut legs to instants and pack positions without end
into one instant. Two exact prunings keep that search small: a node whose obligations ask for a
letter no later position has is left out (:meth:`LegSearch.hopeless`), and so is a node that holds
the obligations of one reached at no higher cost and more (:meth:`LegSearch.dominated`). Where
many obligations with a lower bound run at a time, the orders of their fractions can still
outgrow the node limit (:class:`RobustnessLimitError`).
"""
from __future__ import annotations

import math
from bisect import bisect_left
from fractions import Fraction
from functools import lru_cache
from typing import Optional, Union

from tubeplan.logic.automaton import AT_END, BELOW, INSIDE, PAST, Node, TimedBuchiAutomaton
from tubeplan.model.run import Run

__all__ = ["MAX_ROBUSTNESS_NODES", "RobustnessLimitError", "LegSearch"]

#: nodes the per-leg search may build before it gives up with :class:`RobustnessLimitError`
MAX_ROBUSTNESS_NODES = 50_000


class RobustnessLimitError(RuntimeError):
    """The per-leg search built more nodes than its limit allows: the robustness is not known.

    Not an input error: the run and the formula are fine, the question is too large to answer
    within the limit; callers report the per-leg robustness as not available.
    """


def _outcome(node: Node, ticks: int, sign: int) -> int:
    """Where the clock value ``ticks + sign * eps`` (``eps`` infinitesimal) lies with respect to the interval."""
    if ticks < node.lo or (ticks == node.lo and (sign < 0 or (sign == 0 and not node.lo_closed))):
        return BELOW
    if node.hi is None or ticks < node.hi or (ticks == node.hi and sign < 0):
        return INSIDE
    if ticks == node.hi and sign == 0 and node.hi_closed:
        return AT_END
    return PAST


@lru_cache(maxsize=1 << 16)
def _normalised(values: tuple) -> tuple:
    """``values`` (None kept) replaced by their ranks among the distinct ones, 0 the least."""
    rank = {v: r for r, v in enumerate(sorted({v for v in values if v is not None}))}
    return tuple(None if v is None else rank[v] for v in values)


@lru_cache(maxsize=1 << 12)
def _places(live: tuple, current: int, rule: str) -> tuple:
    """One place for the next rank in each class it may take, in doubled coordinates.

    ``live`` are the (even, distinct, sorted) doubled ranks at which the clocks still compared
    with a constant were reset, ``current`` the current rank's: a new rank equal to one of
    ``live``, or in one of the gaps around them (an odd value in it), and only where ``rule``
    allows with respect to ``current``.
    """
    if not live:  # nothing to compare with: every place is alike (the constraint can always be met)
        return (current,)
    gaps = [(a, b) for a, b in zip((None,) + live, live + (None,))]
    out = []
    for a, b in gaps:
        lo, hi = (-math.inf if a is None else a), (math.inf if b is None else b)
        allowed = {"any": True, "not below": hi > current, "above": hi > current, "not above": lo < current,
                   "same": lo < current < hi}[rule]
        if allowed:
            out.append(live[0] - 1 if a is None else a + 1)
    for r in live:
        allowed = {"any": True, "not below": r >= current, "above": r > current, "not above": r <= current,
                   "same": r == current}[rule]
        if allowed:
            out.append(r)
    return tuple(out)


_CURRENT = (-1, ())  # the current rank's mark in a rank level
_SUBSUMERS_TRIED = 16  # nodes of the same support tried as subsumers of a new one


def _rank_word(letters: list, ranks: tuple) -> tuple:
    """A node's clocks as ``(capped, levels)``: the capped clocks' letters, and per rank (lowest
    first) its clocks' letters with the current rank's mark, each sorted."""
    levels: dict = {}
    capped: list = []
    for letter, r in zip(letters, ranks):
        (capped if r is None else levels.setdefault(r, [])).append(letter)
    levels.setdefault(ranks[-1], []).append(_CURRENT)
    return tuple(sorted(capped)), tuple(tuple(sorted(levels[r])) for r in sorted(levels))


def _within(small: tuple, big: tuple) -> bool:
    """Whether the sorted multiset ``small`` is contained in the sorted multiset ``big``."""
    j = 0
    for x in small:
        while j < len(big) and big[j] < x:
            j += 1
        if j == len(big) or big[j] != x:
            return False
        j += 1
    return True


def _embeds(small: tuple, big: tuple) -> bool:
    """Whether the rank word ``small`` maps into ``big``: capped clocks into capped ones, each rank
    level into a later level than the previous one's, as a multiset."""
    if not _within(small[0], big[0]):
        return False
    j, levels = 0, big[1]
    for level in small[1]:
        while j < len(levels) and not _within(level, levels[j]):
            j += 1
        if j == len(levels):
            return False
        j += 1
    return True


class LegSearch:
    """The product of a lasso's positions with an automaton, searched by ticks added to (or taken off) legs.

    A node is ``(position, location, ticks, ranks, waited, legs)``: the position just read (an
    index below ``P + L``), the automaton location, each clock's ticks (capped), the rank order
    (one entry per clock, None once its clock is capped, then the current rank last), for
    ``later`` whether ticks were added to the leg being taken (1) or not (0), and the number of
    legs taken so far when only the first ``legs`` legs may change (else 0).

    Edges and their costs: for ``later``, a *wait* adds one tick to the leg being taken (cost 1)
    and a *take* ends it (cost 0); for ``earlier``, a take cuts ``c`` ticks off the leg, from 0 to
    all of it (cost ``c``).
    """

    def __init__(self, tba: TimedBuchiAutomaton, run: Run, unit: Fraction, start: int, later: bool,
                 legs: Optional[int], max_nodes: int, prune: bool = True):
        self.tba, self.later, self.legs, self.max_nodes, self.prune = tba, later, legs, max_nodes, prune
        n = len(run.prefix) + len(run.cycle)
        steps = tuple(run.prefix) + tuple(run.cycle)
        self.next = [k + 1 if k + 1 < n else len(run.prefix) for k in range(n)]
        self.ticks = [int((run.time(k + 1) - run.time(k)) / unit) for k in range(n)]
        self.letters = [frozenset(s.labels) & tba.propositions for s in steps]
        self.full = (1 << len(tba.acceptance)) - 1
        self._caps: dict = {}
        self._clocked: dict = {}
        self._masks: dict = {}
        self._critical: dict = {}
        self._subsumers: dict = {}
        self._hopeless: dict = {}
        self._possibility: dict = {}
        self.prefix_length = len(run.prefix)
        self.start = []
        for edge in tba.step(tba.initial, self.letters[start], ()):
            slots = len(tba.locations[edge.target].slots)
            self.start.append((start, edge.target, (0,) * slots, (0,) * (slots + 1), 0, 0))

    def caps(self, lid: int) -> list:
        """Per clock of location ``lid``, a value above every constant its obligations compare it with."""
        out = self._caps.get(lid)
        if out is None:
            nodes = self.tba.nodes
            out = self._caps[lid] = [1 + max(nodes[n].hi if nodes[n].hi is not None else nodes[n].lo for n in nids)
                                     for _, nids in self.tba.locations[lid].slots]
        return out

    def clocked(self, lid: int) -> list:
        out = self._clocked.get(lid)
        if out is None:
            out = self._clocked[lid] = [(c, self.tba.nodes[n]) for c, n in self.tba.clocked_obligations(lid)]
        return out

    def mask(self, lid: int) -> int:
        out = self._masks.get(lid)
        if out is None:
            out = self._masks[lid] = sum(1 << k for k in self.tba.accepting(lid))
        return out

    def critical(self, lid: int) -> list:
        """Per clock of location ``lid``, the sorted values at which its obligations' outcomes change, and its cap.

        Between two of them (and at or past the cap) every guard outcome, whatever the sign of
        the rank difference, and whether the clock is capped in any later location, stay the same.
        """
        out = self._critical.get(lid)
        if out is None:
            nodes, caps = self.tba.nodes, self.caps(lid)
            out = self._critical[lid] = [
                tuple(sorted({v for n in nids for v in (nodes[n].lo, nodes[n].hi) if v is not None} | {cap}))
                for (_, nids), cap in zip(self.tba.locations[lid].slots, caps)]
        return out

    def edges(self, node: tuple) -> list:
        """``[(node, cost)]``: the nodes one wait or take after ``node``.

        The next rank may go anywhere, except that a leg that gets no whole tick more (fewer) may
        not lower (raise) it, as ``e`` is monotone, and a leg cut to an instant must raise it.
        """
        k, lid, ticks, ranks, waited, legs = node
        if self.legs is not None and legs >= self.legs:  # this leg and every later one keep their durations
            return self.takes(node, 0, 0, "same")
        if not self.later:
            leg = self.ticks[k]
            return (self.takes(node, 0, 0, "not above") + self.takes(node, 1, leg - 1, "any")
                    + self.takes(node, leg, leg, "above"))
        out = self.takes(node, 0, 0, "any" if waited else "not below")
        caps = self.caps(lid)
        grown = tuple(min(t + 1, cap) for t, cap in zip(ticks, caps))
        if grown != ticks or not waited:
            kept = tuple(None if t == cap else r for t, cap, r in zip(grown, caps, ranks)) + (ranks[-1],)
            out.append(((k, lid, grown, _normalised(kept), 1, legs), 1))
        return out

    def takes(self, node: tuple, first: int, last: int, rule: str) -> list:
        """``[(node, cut)]``: the current leg ends ``cut`` ticks early (``first <= cut <= last``) and the
        automaton reads the next position.

        ``rule`` says where the new rank may go with respect to the current one: ``"same"``,
        ``"not below"``, ``"not above"``, ``"above"`` or ``"any"``. Consecutive cuts after which
        every clock lies in the same interval between critical values (:meth:`critical`) take the
        same automaton edges, so those are computed once for each run of such cuts.
        """
        k, lid, ticks, ranks, _, legs = node
        caps, critical = self.caps(lid), self.critical(lid)
        leg = self.ticks[k]
        k2 = self.next[k]
        letter = self.letters[k2]
        legs2 = legs + 1 if self.legs is not None and legs < self.legs else legs
        current = 2 * ranks[-1]
        out = []
        cut = first
        while cut <= last:
            # the clocks' values after this leg, uncapped (a clock capped before stays past its cap)
            values = [t + leg - cut if t < cap else cap + leg for t, cap in zip(ticks, caps)]
            run = last - cut  # how many more cuts keep every clock in its interval
            for v, cap, points in zip(values, caps, critical):
                if v >= cap:
                    run = min(run, v - cap)
                    continue
                at = bisect_left(points, v)
                if points[at] == v:
                    run = 0
                    break
                run = min(run, v - (points[at - 1] if at else -1) - 1)
            moved = [min(v, cap) for v, cap in zip(values, caps)]
            live = [None if r is None or m == cap else 2 * r for m, cap, r in zip(moved, caps, ranks)]
            for target, sources, caps2, ranks2 in self._edges_at(lid, letter, moved, live, current, rule):
                for j in range(run + 1):
                    ticks2 = tuple(0 if src is None else min(values[src] - j, cap)
                                   for src, cap in zip(sources, caps2))
                    out.append(((k2, target, ticks2, ranks2, 0, legs2), cut + j))
            cut += run + 1
        return out

    def _edges_at(self, lid: int, letter: frozenset, moved: list, live: list, current: int, rule: str) -> list:
        """``[(target, clock sources, target caps, rank order)]`` of the automaton edges for clocks at ``moved``.

        A clock's rank difference matters now only when its ticks are one of its critical values
        (:meth:`critical`), so the automaton is asked once per sign pattern of those clocks.
        """
        caps_of, clocked, critical = self.caps, self.clocked(lid), self.critical(lid)
        exact = [c for c, (m, r) in enumerate(zip(moved, live)) if r is not None and m in critical[c]]
        steps: dict = {}
        out = []
        for place in _places(tuple(sorted({r for r in live if r is not None})), current, rule):
            pattern = tuple((place > live[c]) - (place < live[c]) for c in exact)
            edges = steps.get(pattern)
            if edges is None:
                signs = dict(zip(exact, pattern))
                outcomes = tuple(_outcome(n, moved[c], signs.get(c, 0)) for c, n in clocked)
                edges = steps[pattern] = self.tba.step(lid, letter, outcomes)
            for edge in edges:
                caps2 = caps_of(edge.target)
                ranks2 = tuple(place if src is None else None if min(moved[src], cap) == cap else live[src]
                               for src, cap in zip(edge.sources, caps2)) + (place,)
                out.append((edge.target, edge.sources, caps2, _normalised(ranks2)))
        return out

    def least_cost(self, bound: Union[int, float] = math.inf) -> Union[int, float]:
        """The least cost of a path to a cycle of cost-0 edges that meets every acceptance set.

        ``inf`` when the product holds none; ``bound`` when none costs less than ``bound``. The
        nodes are settled level by level (cost 0, 1, ...); at each level the cost-0 edges among
        its nodes are searched for such a cycle.
        """
        dist: dict = {}
        buckets: dict = {}
        cut_off = False  # whether an edge was left out for reaching the bound
        for node in self.start:
            dist[node] = 0
            buckets.setdefault(0, []).append(node)
        while buckets:
            level = min(buckets)
            if level >= bound:
                return bound
            stack = [u for u in dict.fromkeys(buckets.pop(level)) if dist[u] == level]
            members, succ = [], {}
            while stack:
                u = stack.pop()
                members.append(u)
                zero = []
                for v, w in self.edges(u):
                    cost = level + w
                    old = dist.get(v)
                    if old is not None and old <= cost:
                        if old == level and w == 0:
                            zero.append(v)
                        continue
                    if cost >= bound:
                        cut_off = True
                        continue
                    if old is None and self.prune and (
                            self.hopeless(v) or (not self.later and self.dominated(v, cost, dist))):
                        continue
                    if old is None and len(dist) >= self.max_nodes:
                        raise RobustnessLimitError(
                            f"the per-leg time robustness needs more than {self.max_nodes} search nodes "
                            f"(at {level} ticks so far): not computed")
                    dist[v] = cost
                    if w == 0:
                        zero.append(v)
                        stack.append(v)
                    else:
                        buckets.setdefault(cost, []).append(v)
                succ[u] = zero
            if self.accepting_cycle(members, succ):
                return level
        return bound if cut_off else math.inf

    def hopeless(self, node: tuple) -> bool:
        """Whether an obligation of ``node`` asks for what no later position can give.

        A sufficient test, on the letters of the positions after ``node``'s: an until needs its
        right side once, a next its argument, and a proposition some letter with (or without)
        it. Such a node accepts nothing.
        """
        k, lid = node[0], node[1]
        later = min(self.next[k], self.prefix_length)  # the first index whose letters all lie ahead
        key = (lid, later)
        out = self._hopeless.get(key)
        if out is None:
            letters = frozenset(self.letters[later:])
            loc = self.tba.locations[lid]
            nids = set(loc.free).union(*(nids for _, nids in loc.slots))
            out = self._hopeless[key] = not all(self._possible(n, letters) for n in nids)
        return out

    def _possible(self, nid: int, letters: frozenset) -> bool:
        """Whether NNF subformula ``nid`` may hold at some position whose letter is among ``letters``."""
        key = (nid, letters)
        out = self._possibility.get(key)
        if out is None:
            n = self.tba.nodes[nid]
            if n.kind in ("true", "false"):
                out = n.kind == "true"
            elif n.kind == "prop":
                out = any(n.name in l for l in letters)
            elif n.kind == "nprop":
                out = any(n.name not in l for l in letters)
            elif n.kind == "and":
                out = self._possible(n.first, letters) and self._possible(n.second, letters)
            elif n.kind == "or":
                out = self._possible(n.first, letters) or self._possible(n.second, letters)
            elif n.kind == "U":
                out = self._possible(n.second, letters)
            elif n.kind == "X":
                out = self._possible(n.first, letters)
            else:  # a release or a weak next may hold with its right side nowhere
                out = True
            self._possibility[key] = out
        return out

    def dominated(self, node: tuple, cost: int, dist: dict) -> bool:
        """Whether a node reached at no higher cost subsumes ``node``, which the search can then leave out.

        ``u`` subsumes ``v`` when they agree on the position, on the leg's state and on the
        clockless obligations, and the clocks of ``u`` map one to one onto clocks of ``v`` with the
        same ticks and obligations, keeping the rank order and the current rank's place in it. Then
        ``u`` holds a subset of the obligations of ``v`` with the same clock values, so that it
        accepts every continuation ``v`` accepts, at the same costs. Only advances make two clocks
        alike (positions packed into one instant), and only then can the obligations grow
        without end. The order is a well-quasi-order (Higman's lemma on the words of rank levels),
        so trying every earlier node would make that search finite; the latest few of the same
        clocks are tried, which keeps the test cheap and in practice cuts the packing short.
        """
        k, lid, ticks, ranks, waited, legs = node
        loc = self.tba.locations[lid]
        letters = [(t, tuple(sorted(nids))) for t, (_, nids) in zip(ticks, loc.slots)]
        bucket = self._subsumers.setdefault((k, waited, legs, loc.free, frozenset(letters)), [])
        word = _rank_word(letters, ranks)
        if len(set(letters)) < len(letters):
            # the latest nodes only: the antichain of a support can be long, and any subsumer
            # found is enough (pruning less keeps the search exact)
            for other, other_word in bucket[-_SUBSUMERS_TRIED:]:
                if dist.get(other, math.inf) <= cost and _embeds(other_word, word):
                    return True
        bucket.append((node, word))
        return False

    def accepting_cycle(self, members: list, succ: dict) -> bool:
        """Whether the take edges among ``members`` hold a cycle that meets every acceptance set (Tarjan)."""
        index: dict = {}
        low: dict = {}
        on_stack: set = set()
        stack: list = []
        counter = 0
        for root in members:
            if root in index:
                continue
            work = [(root, iter(succ[root]))]
            index[root] = low[root] = counter
            counter += 1
            stack.append(root)
            on_stack.add(root)
            while work:
                u, it = work[-1]
                advanced = False
                for v in it:
                    if v not in index:
                        index[v] = low[v] = counter
                        counter += 1
                        stack.append(v)
                        on_stack.add(v)
                        work.append((v, iter(succ[v])))
                        advanced = True
                        break
                    if v in on_stack:
                        low[u] = min(low[u], index[v])
                if advanced:
                    continue
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[u])
                if low[u] == index[u]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == u:
                            break
                    if len(comp) > 1 or u in succ[u]:
                        mask = 0
                        for w in comp:
                            mask |= self.mask(w[1])
                        if mask == self.full:
                            return True
        return False
