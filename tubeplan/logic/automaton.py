"""MITL to timed Büchi automaton (pointwise, non-strict semantics of docs/mitl.md).

Construction
------------
The formula is put in negation normal form over the operators ``U_I`` (until), ``R_I`` (its dual,
"release": ``a R_I b`` is ``!(!a U_I !b)``), ``X_I`` (strong next) and ``WX_I`` (weak next,
``!X_I f = WX_I !f``); ``F_I f = true U_I f`` and ``G_I f = false R_I f``.

This is the one-clock alternating timed automaton of Ouaknine and Worrell (LICS 2005), read over
the pointwise semantics, made explicit. Its locations are the temporal subformulas; an
*obligation* is a subformula together with the time elapsed since it was spawned. At a position
with clock value ``c`` an obligation unfolds as

* ``a U_I b``: ``(c in I and b now) or (a now and the obligation again at the next position)``,
  false once ``c`` has passed ``I``;
* ``a R_I b``: ``(c in I implies b now) and (a now or the obligation again at the next position)``,
  true once ``c`` has passed ``I``;
* ``X_I f`` / ``WX_I f``: spawned at one position, decided at the next one, where the clock holds
  the delay: ``delay in I and f`` / ``delay not in I or f``.

"``b`` now" spawns the temporal subformulas of ``b`` at the current position with a clock reset.
Obligations spawned at the same position share one clock, so a location of the explicit automaton
is a list of *slots* ``(clock, set of subformulas)`` ordered from oldest to youngest, plus a set of
*clockless* obligations. Clocks are numbered by age (``x0`` the oldest): when a slot is freed the
younger clocks move down (updates ``x_i := x_j`` with ``j > i``, a standard extension of timed
automata that TChecker accepts), so that a location does not record which clock happened to be
free. The explicit automaton is the subset (configuration) construction of the
alternating one, with three exact reductions:

1. an obligation ``U_I``/``R_I`` with an unbounded ``I`` whose clock is inside ``I`` will stay
   inside it forever, so the clock no longer matters: it becomes clockless, and all such copies of
   one subformula merge (they are the same obligation);
2. two copies of a bounded ``U_[0,b]`` (lower bound 0, closed) in different slots: the older one
   has the earlier deadline and implies the younger one, which is dropped; dually for
   ``R_[0,b]`` the younger one implies the older one, which is dropped;
3. of two alternatives whose obligations are nested sets only the smaller one is kept (the
   obligations are a positive combination, so fewer obligations accept at least as much).

Clock guards compare a slot's clock with the bounds of each of its subformulas: below ``I``,
inside ``I`` before its end, exactly at a closed end, or past it. A slot whose subformulas are all
discharged frees its clock; every slot lives at most ``C`` (the largest constant), so over timed
words whose delays are at least ``delta`` at most ``floor(C/delta) + 1`` clocks are ever in use.
The words produced by a WTS with positive durations are strictly monotone and divergent: every
bounded obligation is decided in finite time, every unbounded one becomes clockless in finite time.

Acceptance is generalised Büchi with one set per unbounded until subformula ``u``: the locations
with no clockless copy of ``u`` pending. This is exact: a young copy becomes clockless after a
finite time, and all clockless copies of ``u`` are discharged together at the first witness of
``u``, after which the location holds none (discharging as early as possible never loses a run).
Without unbounded untils every location is accepting. The product (:mod:`tubeplan.logic.product`)
handles the generalised condition directly by asking its cycles to visit every set.

The automaton is explored lazily: :meth:`TimedBuchiAutomaton.step` gives the edges out of a
location for a letter and the guard outcome of every obligation; the product computes the
outcomes from exact integer clock values. :func:`explore` enumerates every letter and every
consistent guard outcome of the whole reachable automaton; :mod:`tubeplan.logic.exports` follows the
runs of a WTS instead and writes the result (:func:`tubeplan.logic.exports.tba_text`: TChecker ``.tck``, Graphviz
``.dot`` or ``.json``). Constants are in integer ticks of ``time_unit`` seconds.
"""
from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Optional

from tubeplan.core.errors import InputError
from tubeplan.core.limits import MAX_CLOCK_TICKS
from tubeplan.model import mitl

__all__ = [
    "BELOW",
    "INSIDE",
    "AT_END",
    "PAST",
    "ClockRangeError",
    "Node",
    "Location",
    "Edge",
    "TimedBuchiAutomaton",
    "formula_constants",
    "explore",
    "ExportedAutomaton",
]

# guard outcome of an obligation's clock with respect to its interval
BELOW, INSIDE, AT_END, PAST = 0, 1, 2, 3

NEW = -1  # slot reference of an obligation spawned at the current position
CLOCKLESS = -2  # slot reference of an obligation whose clock no longer matters


@dataclass(frozen=True)
class Node:
    """A subformula in negation normal form; bounds in integer ticks, ``hi is None`` = infinity."""

    kind: str  # true false prop nprop and or U R X WX
    name: Optional[str] = None
    left: Optional[int] = None
    right: Optional[int] = None
    lo: int = 0
    lo_closed: bool = True
    hi: Optional[int] = None
    hi_closed: bool = False

    def outcome(self, c: int) -> int:
        """Where the clock value ``c`` lies with respect to the interval."""
        if c < self.lo or (c == self.lo and not self.lo_closed):
            return BELOW
        if self.hi is None or c < self.hi:
            return INSIDE
        if c == self.hi and self.hi_closed:
            return AT_END
        return PAST

    @property
    def first(self) -> int:
        """``left``: the (first) operand of an ``and``, ``or``, ``U``, ``R``, ``X`` or ``WX`` node."""
        assert self.left is not None, f"a {self.kind} node has no operand"
        return self.left

    @property
    def second(self) -> int:
        """``right``: the second operand of an ``and``, ``or``, ``U`` or ``R`` node."""
        assert self.right is not None, f"a {self.kind} node has no second operand"
        return self.right

    @property
    def proposition(self) -> str:
        """``name``: the proposition of a ``prop`` or ``nprop`` node."""
        assert self.name is not None, f"a {self.kind} node has no proposition"
        return self.name

    def guard(self, clock, outcome: int) -> list:
        """The clock constraints ``[(clock, op, constant)]`` that give ``outcome``."""
        lo_op = ">=" if self.lo_closed else ">"
        if outcome == BELOW:
            return [(clock, "<" if self.lo_closed else "<=", self.lo)]
        if outcome == INSIDE:
            out = [(clock, lo_op, self.lo)] if self.lo > 0 or not self.lo_closed else []
            return out + ([(clock, "<", self.hi)] if self.hi is not None else [])
        if outcome == AT_END:
            return [(clock, "==", self.hi)]
        return [(clock, ">" if self.hi_closed else ">=", self.hi)]

    def outcomes(self) -> tuple:
        """The outcomes a clock can have for this interval."""
        out: tuple[int, ...]
        if self.hi is None:
            out = (BELOW, INSIDE)
        else:
            out = (BELOW, INSIDE, AT_END, PAST) if self.hi_closed else (BELOW, INSIDE, PAST)
        return tuple(o for o in out if _feasible(self.guard(0, o)))


def _half_bounds(constraints) -> dict:
    """Per clock, twice the least and greatest value on the half-tick grid that meets ``constraints``.

    Constants are integers, so a set of constraints on one clock is satisfiable over the reals
    exactly when it is on the grid of half ticks (an open interval between integers holds k + 1/2).
    """
    bounds: dict[Any, tuple[int, Optional[int]]] = {}
    for clock, op, k in constraints:
        lo, hi = bounds.get(clock, (0, None))
        if op in (">", ">=", "=="):
            lo = max(lo, 2 * k + (op == ">"))
        if op in ("<", "<=", "=="):
            v = 2 * k - (op == "<")
            hi = v if hi is None else min(hi, v)
        bounds[clock] = (lo, hi)
    return bounds


def _feasible(constraints) -> bool:
    return all(hi is None or lo <= hi for lo, hi in _half_bounds(constraints).values())


@dataclass(frozen=True)
class Location:
    """Obligations: ``slots`` = ((clock, frozenset of node ids), ...) oldest first; ``free`` = clockless."""

    slots: tuple = ()
    free: frozenset = frozenset()
    initial: bool = False


@dataclass(frozen=True)
class Edge:
    """An automaton edge: the target location and, for each of its slots, where its clock comes from.

    ``sources[i]`` is the clock of the source location that clock ``i`` of the target takes over
    (``x_i := x_src``), or ``None`` when clock ``i`` is reset to 0 (the slot spawned now).
    """

    target: int
    sources: tuple


def formula_constants(f: mitl.Formula) -> set:
    """Every finite interval bound in ``f`` (exact), zero included."""
    out = set()
    interval = getattr(f, "interval", None)
    if interval is not None:
        out.add(interval.lo)
        if interval.hi is not None:
            out.add(interval.hi)
    for child in mitl.children(f):
        out |= formula_constants(child)
    return out


class ClockRangeError(InputError):
    """A time bound of the formula beyond the ticks a clock may count (exit status 2)."""


def _ticks(x: Fraction, unit: Fraction, max_ticks: Optional[int] = None) -> int:
    q = Fraction(x) / unit
    if q.denominator != 1:
        raise InputError(f"time bound {x} is not a multiple of the time unit {unit}")
    if max_ticks is not None and q > max_ticks:
        raise ClockRangeError(
            f"time bound {_dec(x)} s is {int(q)} ticks of the time unit {_dec(unit)} s (the greatest common "
            f"divisor of the durations and the bounds); at most {max_ticks} ticks (raise `max_clock_ticks`)")
    return int(q)


class TimedBuchiAutomaton:
    """The explicit timed Büchi automaton of an MITL formula (see the module docstring).

    Parameters
    ----------
    formula:
        The MITL AST.
    time_unit:
        Seconds per clock tick; every bound of the formula must be a multiple of it.
    max_ticks:
        The largest bound, in ticks, a clock may be compared with (:class:`ClockRangeError`
        beyond it): the product has up to that many clock values per obligation.
    """

    def __init__(self, formula: mitl.Formula, time_unit: Fraction = Fraction(1),
                 max_ticks: Optional[int] = MAX_CLOCK_TICKS):
        self.formula = formula
        self.time_unit = Fraction(time_unit)
        self.max_ticks = max_ticks
        self.nodes: list[Node] = []
        self._ids: dict[Node, int] = {}
        self.root = self._nnf(formula, False)
        self.propositions = frozenset(n.name for n in self.nodes if n.kind in ("prop", "nprop"))
        #: one generalised Büchi set per unbounded until subformula
        self.acceptance = tuple(i for i, n in enumerate(self.nodes) if n.kind == "U" and n.hi is None)
        self.locations: list[Location] = []
        self._location_ids: dict[Location, int] = {}
        self.initial = self._intern(Location(initial=True))
        self._now_cache: dict = {}
        self._step_cache: dict = {}

    # -- negation normal form -------------------------------------------------------------

    def _node(self, **kw) -> int:
        node = Node(**kw)
        nid = self._ids.get(node)
        if nid is None:
            nid = self._ids[node] = len(self.nodes)
            self.nodes.append(node)
        return nid

    def _const(self, value: bool) -> int:
        return self._node(kind="true" if value else "false")

    def _and(self, a: int, b: int) -> int:
        ka, kb = self.nodes[a].kind, self.nodes[b].kind
        if ka == "false" or kb == "false":
            return self._const(False)
        if ka == "true":
            return b
        if kb == "true" or a == b:
            return a
        return self._node(kind="and", left=a, right=b)

    def _or(self, a: int, b: int) -> int:
        ka, kb = self.nodes[a].kind, self.nodes[b].kind
        if ka == "true" or kb == "true":
            return self._const(True)
        if ka == "false":
            return b
        if kb == "false" or a == b:
            return a
        return self._node(kind="or", left=a, right=b)

    def _temporal(self, kind: str, interval: mitl.Interval, left: Optional[int], right: Optional[int]) -> int:
        if interval.empty:
            return self._const(kind in ("R", "WX"))
        u = self.time_unit
        return self._node(
            kind=kind,
            left=left,
            right=right,
            lo=_ticks(interval.lo, u, self.max_ticks),
            lo_closed=interval.lo_closed,
            hi=None if interval.hi is None else _ticks(interval.hi, u, self.max_ticks),
            hi_closed=interval.hi_closed,
        )

    def _nnf(self, f: mitl.Formula, neg: bool) -> int:
        if isinstance(f, mitl.Const):
            return self._const(f.value != neg)
        if isinstance(f, mitl.Prop):
            return self._node(kind="nprop" if neg else "prop", name=f.name)
        if isinstance(f, mitl.Not):
            return self._nnf(f.arg, not neg)
        if isinstance(f, (mitl.And, mitl.Or)):
            a, b = self._nnf(f.left, neg), self._nnf(f.right, neg)
            conj = isinstance(f, mitl.And) != neg
            return self._and(a, b) if conj else self._or(a, b)
        if isinstance(f, mitl.Implies):
            a, b = self._nnf(f.left, not neg), self._nnf(f.right, neg)
            return self._and(a, b) if neg else self._or(a, b)
        if isinstance(f, mitl.Iff):
            pa, na = self._nnf(f.left, False), self._nnf(f.left, True)
            pb, nb = self._nnf(f.right, False), self._nnf(f.right, True)
            if neg:
                return self._or(self._and(pa, nb), self._and(na, pb))
            return self._or(self._and(pa, pb), self._and(na, nb))
        if isinstance(f, mitl.Next):
            return self._temporal("WX" if neg else "X", f.interval, self._nnf(f.arg, neg), None)
        if isinstance(f, mitl.Eventually):
            if neg:
                return self._temporal("R", f.interval, self._const(False), self._nnf(f.arg, True))
            return self._temporal("U", f.interval, self._const(True), self._nnf(f.arg, False))
        if isinstance(f, mitl.Always):
            if neg:
                return self._temporal("U", f.interval, self._const(True), self._nnf(f.arg, True))
            return self._temporal("R", f.interval, self._const(False), self._nnf(f.arg, False))
        if isinstance(f, mitl.Until):
            a, b = self._nnf(f.left, neg), self._nnf(f.right, neg)
            return self._temporal("R" if neg else "U", f.interval, a, b)
        raise TypeError(f"not an MITL formula: {f!r}")

    # -- unfolding ------------------------------------------------------------------------

    def _now(self, nid: int, letter: frozenset) -> tuple:
        """DNF (tuple of frozensets of (node, slot ref)) of subformula ``nid`` at the current position."""
        key = (nid, letter)
        hit = self._now_cache.get(key)
        if hit is not None:
            return hit
        n = self.nodes[nid]
        k = n.kind
        out: tuple
        if k == "true":
            out = (frozenset(),)
        elif k == "false":
            out = ()
        elif k == "prop":
            out = (frozenset(),) if n.name in letter else ()
        elif k == "nprop":
            out = () if n.name in letter else (frozenset(),)
        elif k == "and":
            out = _conj(self._now(n.first, letter), self._now(n.second, letter))
        elif k == "or":
            out = _minimal(self._now(n.first, letter) + self._now(n.second, letter))
        elif k in ("X", "WX"):
            out = (frozenset([(nid, NEW)]),)
        else:
            out = self._obligation(nid, n.outcome(0), NEW, letter)
        self._now_cache[key] = out
        return out

    def _obligation(self, nid: int, outcome: int, slot: int, letter: frozenset) -> tuple:
        """DNF of an obligation held in ``slot`` whose clock has ``outcome``."""
        n = self.nodes[nid]
        inside = outcome in (INSIDE, AT_END)
        if n.kind == "X":
            return self._now(n.first, letter) if inside else ()
        if n.kind == "WX":
            return self._now(n.first, letter) if inside else (frozenset(),)
        carry_slot = CLOCKLESS if (n.hi is None and inside) else slot
        carry = (frozenset([(nid, carry_slot)]),)
        if n.kind == "U":
            if outcome == PAST:
                return ()
            now = self._now(n.second, letter) if inside else ()
            later = _conj(self._now(n.first, letter), carry) if outcome != AT_END else ()
            return _minimal(now + later)
        # R
        if outcome == PAST:
            return (frozenset(),)
        now = self._now(n.second, letter) if inside else (frozenset(),)
        later = (frozenset(),) if outcome == AT_END else _minimal(self._now(n.first, letter) + carry)
        return _conj(now, later)

    # -- locations and edges --------------------------------------------------------------

    def _intern(self, loc: Location) -> int:
        lid = self._location_ids.get(loc)
        if lid is None:
            lid = self._location_ids[loc] = len(self.locations)
            self.locations.append(loc)
        return lid

    def clocked_obligations(self, lid: int) -> list:
        """``[(clock, node id)]`` of a location's clocked obligations, oldest slot first.

        The order of the guard outcomes that :meth:`step` takes.
        """
        return [(clock, nid) for clock, nids in self.locations[lid].slots for nid in sorted(nids)]

    def accepting(self, lid: int) -> frozenset:
        """Indices of the acceptance sets that location ``lid`` belongs to."""
        free = self.locations[lid].free
        return frozenset(i for i, nid in enumerate(self.acceptance) if nid not in free)

    def step(self, lid: int, letter: frozenset, outcomes: tuple) -> tuple:
        """Edges out of location ``lid`` on ``letter`` (restricted to :attr:`propositions`).

        ``outcomes`` gives the guard outcome of every obligation of :meth:`clocked_obligations`,
        in that order (clockless ones are always inside their interval).
        """
        key = (lid, letter, outcomes)
        hit = self._step_cache.get(key)
        if hit is not None:
            return hit
        loc = self.locations[lid]
        if loc.initial:
            dnf = self._now(self.root, letter)
        else:
            clocked = self.clocked_obligations(lid)
            pending = [(nid, o, clock) for (clock, nid), o in zip(clocked, outcomes)]
            pending += [(nid, INSIDE, CLOCKLESS) for nid in sorted(loc.free)]
            dnf = (frozenset(),)
            for nid, outcome, ref in pending:
                dnf = _conj(dnf, self._obligation(nid, outcome, ref, letter))
                if not dnf:
                    break
        edges = [self._edge(loc, alt) for alt in _minimal(tuple(self._reduce(loc, alt) for alt in dnf))]
        out = tuple(dict.fromkeys(edges))
        self._step_cache[key] = out
        return out

    def _reduce(self, loc: Location, alt: frozenset) -> frozenset:
        """Drop copies that another copy of the same subformula implies (reduction 2)."""
        order = {clock: rank for rank, (clock, _) in enumerate(loc.slots)}
        order[NEW] = len(order)
        by_node: dict[int, list] = {}
        for nid, ref in alt:
            if ref != CLOCKLESS:
                by_node.setdefault(nid, []).append(ref)
        drop = set()
        for nid, refs in by_node.items():
            n = self.nodes[nid]
            if len(refs) < 2 or n.lo != 0 or not n.lo_closed or n.hi is None:
                continue
            refs.sort(key=order.__getitem__)
            keep = refs[0] if n.kind == "U" else refs[-1] if n.kind == "R" else None
            if keep is not None:
                drop |= {(nid, r) for r in refs if r != keep}
        return alt - drop if drop else alt

    def _edge(self, loc: Location, alt: frozenset) -> Edge:
        slots: dict[int, set] = {}
        free = set()
        for nid, ref in alt:
            if ref == CLOCKLESS:
                free.add(nid)
            else:
                slots.setdefault(ref, set()).add(nid)
        # clocks are numbered by age (x0 the oldest), so a location does not depend on which
        # clock happened to be free: the surviving clocks move down, the new one comes last
        sources = [clock for clock, _ in loc.slots if clock in slots]
        kept = [frozenset(slots[clock]) for clock in sources]
        if NEW in slots:
            sources.append(None)
            kept.append(frozenset(slots[NEW]))
        target = Location(tuple(enumerate(kept)), frozenset(free))
        return Edge(self._intern(target), tuple(sources))

    def describe(self, nid: int) -> str:
        """A readable text of NNF subformula ``nid``."""
        n = self.nodes[nid]
        if n.kind in ("true", "false"):
            return n.kind
        if n.kind == "prop":
            return n.proposition
        if n.kind == "nprop":
            return "!" + n.proposition
        if n.kind in ("and", "or"):
            op = " & " if n.kind == "and" else " | "
            return f"({self.describe(n.first)}{op}{self.describe(n.second)})"
        iv = self.interval_text(n)
        if n.kind in ("X", "WX"):
            return f"{n.kind}{iv} {self.describe(n.first)}"
        return f"({self.describe(n.first)} {n.kind}{iv} {self.describe(n.second)})"

    def interval_text(self, n: Node) -> str:
        u = self.time_unit
        lo = _dec(n.lo * u)
        hi = "inf" if n.hi is None else _dec(n.hi * u)
        return f"{'[' if n.lo_closed else '('}{lo},{hi}{']' if n.hi_closed else ')'}"

    def location_text(self, lid: int) -> str:
        loc = self.locations[lid]
        if loc.initial:
            return "init"
        parts = [f"x{clock}: " + ", ".join(self.describe(n) for n in sorted(nids)) for clock, nids in loc.slots]
        if loc.free:
            parts.append("-: " + ", ".join(self.describe(n) for n in sorted(loc.free)))
        return "; ".join(parts) if parts else "true"


def _dec(x: Fraction) -> str:
    """The exact decimal of ``x`` as MITL writes it, or ``p/q`` when it has none."""
    try:
        return mitl.format_number(x)
    except ValueError:
        return str(Fraction(x))


def _minimal(dnf: tuple) -> tuple:
    """Drop duplicate alternatives and those that contain another one."""
    uniq = sorted(set(dnf), key=len)
    out: list[frozenset] = []
    for alt in uniq:
        if not any(o <= alt for o in out):
            out.append(alt)
    return tuple(out)


def _conj(a: tuple, b: tuple) -> tuple:
    if not a or not b:
        return ()
    if len(a) == 1 and not a[0]:
        return b
    if len(b) == 1 and not b[0]:
        return a
    return _minimal(tuple(x | y for x in a for y in b))


# -- whole-automaton exploration and export --------------------------------------------------


@dataclass
class ExportedAutomaton:
    """A reachable part of the automaton: its locations and edges with their guards, for the exports."""

    tba: TimedBuchiAutomaton
    min_delay: int
    locations: list = field(default_factory=list)  # location ids, initial first
    edges: list = field(default_factory=list)  # (source, letter, guard, clock sources, target)
    clocks: int = 0
    #: the letters the automaton may read, smallest first (None: every subset of the propositions)
    letters: Optional[list] = None
    #: what the exploration was restricted to, one line for the exports' headers ("" = nothing)
    scope: str = ""
    #: product nodes the exploration built (0 when it enumerated letters and guard outcomes)
    product_nodes: int = 0


def _consistent(guards: list, order: list, min_delay: int) -> bool:
    """Whether the constraints of one edge can hold together (used to prune the export only).

    Each clock on its own is decided exactly (:func:`_half_bounds`); across clocks a relaxation is
    used that never removes a satisfiable edge: every delay is at least ``min_delay``, so a clock
    reset one position later is at least ``min_delay`` smaller, and the youngest is at least
    ``min_delay``. Strict bounds are relaxed to non-strict ones for this propagation.
    """
    bounds = _half_bounds(guards)
    if any(hi is not None and lo > hi for lo, hi in bounds.values()):
        return False
    # back to whole ticks, a strict bound k (2k + 1 or 2k - 1 half ticks) becoming k
    relaxed = {c: (lo // 2, None if hi is None else (hi + 1) // 2) for c, (lo, hi) in bounds.items()}
    lows = [relaxed.get(c, (0, None))[0] for c in order]
    highs = [relaxed.get(c, (0, None))[1] for c in order]
    if order:
        lows[-1] = max(lows[-1], min_delay)
    for i in range(len(order) - 2, -1, -1):  # oldest first: x[i] >= x[i+1] + min_delay
        lows[i] = max(lows[i], lows[i + 1] + min_delay)
    return all(h is None or lo <= h for lo, h in zip(lows, highs))


def _simplify(guard: list) -> tuple:
    """The tightest lower and upper bound per clock, as ``(clock name, op, constant)``."""
    out = []
    for clock in sorted({c for c, _, _ in guard}):
        lo = hi = None  # (value, strict)
        for c, op, k in guard:
            if c != clock:
                continue
            if op in (">", ">=", "=="):
                cand = (k, op == ">")
                lo = cand if lo is None or cand > lo else lo
            if op in ("<", "<=", "=="):
                cand = (k, op == "<")
                hi = cand if hi is None or (cand[0], not cand[1]) < (hi[0], not hi[1]) else hi
        name = f"x{clock}"
        if lo is not None and hi is not None and lo == hi and not lo[1]:
            out.append((name, "==", lo[0]))
            continue
        if lo is not None and (lo[0] > 0 or lo[1]):
            out.append((name, ">" if lo[1] else ">=", lo[0]))
        if hi is not None:
            out.append((name, "<" if hi[1] else "<=", hi[0]))
    return tuple(out)


def explore(tba: TimedBuchiAutomaton, min_delay: int = 1, limit: int = 200_000,
            letters: Optional[list] = None) -> ExportedAutomaton:
    """Enumerate the reachable automaton for timed words whose delays are at least ``min_delay`` ticks.

    Every letter over the formula's propositions (or only ``letters``) and every consistent guard
    outcome is tried; the number of guard outcomes grows exponentially with the clocks, so that
    :func:`tubeplan.logic.exports.explore_wts`, which follows the runs of a WTS, is what ``synth`` exports.
    Raises :class:`InputError` when more than ``limit`` edges would be written.
    """
    if min_delay < 1:
        raise ValueError("min_delay must be at least one tick")
    if letters is None:
        letters = _letters(tba.propositions)
    else:
        letters = sorted({frozenset(l) & tba.propositions for l in letters}, key=lambda l: (len(l), sorted(l)))
    out = ExportedAutomaton(tba, min_delay, letters=None if len(letters) == 2 ** len(tba.propositions) else letters)
    seen = {tba.initial}
    queue = deque([tba.initial])
    max_clock = -1
    while queue:
        lid = queue.popleft()
        out.locations.append(lid)
        loc = tba.locations[lid]
        order = [clock for clock, _ in loc.slots]
        per_slot = []  # for each slot, its outcome vectors that one clock can satisfy
        for clock, nids in loc.slots:
            nodes = [tba.nodes[nid] for nid in sorted(nids)]
            options = []
            for combo in itertools.product(*(n.outcomes() for n in nodes)):
                guard = [c for n, o in zip(nodes, combo) for c in n.guard(clock, o)]
                if _feasible(guard):
                    options.append((combo, guard))
            per_slot.append(options)
        for choice in itertools.product(*per_slot):
            combo = tuple(o for outcomes, _ in choice for o in outcomes)
            guard = [c for _, g in choice for c in g]
            if not _consistent(guard, order, min_delay):
                continue
            simple = _simplify(guard)
            for letter in letters:
                for edge in tba.step(lid, letter, combo):
                    out.edges.append((lid, letter, simple, edge.sources, edge.target))
                    if len(out.edges) > limit:
                        raise InputError(f"the automaton has more than {limit} edges: too large to export")
                    max_clock = max(max_clock, len(edge.sources) - 1)
                    if edge.target not in seen:
                        seen.add(edge.target)
                        queue.append(edge.target)
    out.clocks = max_clock + 1
    return out


def _letters(propositions) -> list:
    """Every subset of ``propositions``, smallest first (the letters an automaton can read)."""
    props = sorted(propositions)
    return [frozenset(c) for r in range(len(props) + 1) for c in itertools.combinations(props, r)]
