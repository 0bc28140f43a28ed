"""How ``synth`` scales: product size, time and peak memory on families of WTSs and formulas.

Run ``python benchmarks/synth_scale.py``; it prints one table row per case. Time is measured in a
plain run, peak memory (Python allocations, tracemalloc) in a second run of the same case.
Goal: every case under 2 s and 500 MB. The column ``least`` says whether the plan is proven the least
WTS lasso (``proven``) or is the product's least lasso because the search for a shorter WTS lasso
reached its budget (``>=B``: no shorter plan than B seconds exists).
"""
from __future__ import annotations

import math
import random
import sys
import time
import tracemalloc
from fractions import Fraction as Fr

from tubeplan.model import mitl
from tubeplan.model.wts import WTS, State, Transition
from tubeplan.stages.synth import synthesize


def grid_wts(n, labels, seed, lo=Fr(2), hi=Fr(7), degree=4, self_loops=False):
    """``n`` states on a line of random points; each one linked to its ``degree`` nearest, durations on a 0.1 s grid."""
    rng = random.Random(seed)
    pts = [(rng.uniform(0, 10), rng.uniform(0, 10)) for _ in range(n)]
    ids = [f"R{i + 1}" for i in range(n)]
    states = tuple(State(ids[i], frozenset(labels.get(ids[i], ()))) for i in range(n))
    transitions = []
    dmax = max(math.dist(a, b) for a in pts for b in pts)
    for i in range(n):
        near = sorted(range(n), key=lambda j: math.dist(pts[i], pts[j]))[1: degree + 1]
        for j in near:
            frac = math.dist(pts[i], pts[j]) / dmax
            d = lo + Fr(round(float(hi - lo) * frac * 10), 10)
            transitions.append(Transition(ids[i], ids[j], max(d, lo)))
        if self_loops:
            transitions.append(Transition(ids[i], ids[i], Fr(1)))
    return WTS(states, (ids[0],), tuple(transitions))


def paper_wts():
    labels = {"R2": ["obs"], "R4": ["obs"], "R6": ["obs"], "R7": ["obs"], "R8": ["obs"], "R10": ["obs"],
              "R5": ["goal1"], "R11": ["goal2"]}
    base = grid_wts(14, labels, seed=3, lo=Fr(3), hi=Fr(9), degree=5, self_loops=True)
    chain = [("R1", "R3", "5.2"), ("R3", "R5", "6.1"), ("R5", "R9", "4.5"), ("R9", "R12", "7.1"),
             ("R12", "R11", "4.8")]
    keep = [t for t in base.transitions if (t.source, t.target) not in {(a, b) for a, b, _ in chain}]
    return WTS(base.states, base.initial, tuple(keep) + tuple(Transition(a, b, Fr(d)) for a, b, d in chain))


I = mitl.Interval
P, F, G, And, Imp, Not = mitl.Prop, mitl.Eventually, mitl.Always, mitl.And, mitl.Implies, mitl.Not


def conj(parts):
    out = parts[-1]
    for p in reversed(parts[:-1]):
        out = And(p, out)
    return out


def paper_formula():
    return conj([G(I(), Not(P("obs"))), F(I(Fr(6), Fr(12), True, True), P("goal1")),
                 F(I(Fr(20), Fr(30), True, True), P("goal2"))])


def pinwheel(a):
    n = len(a)
    ids = [f"p{i + 1}" for i in range(n)]
    wts = WTS(tuple(State(i, frozenset([i])) for i in ids), (ids[0],),
              tuple(Transition(x, y, Fr(1)) for x in ids for y in ids))
    f = conj([And(F(I(), P(p)), G(I(), Imp(P(p), F(I(Fr(1), Fr(ai), True, True), P(p))))) for p, ai in zip(ids, a)])
    return wts, f


def cases():
    yield "(a) paper formula, 14 states", paper_wts(), paper_formula()
    pq = {f"R{i}": ["p"] for i in (1, 2, 3, 5, 6, 8, 9)} | {f"R{i}": ["q"] for i in (4, 10)}
    w10 = grid_wts(10, pq, seed=1, degree=6)
    yield "(b) G(p -> F[0,20] q), 10 states", w10, G(I(), Imp(P("p"), F(I(Fr(0), Fr(20), True, True), P("q"))))
    yield "(b) G(p -> F[5,20] q), 10 states", w10, G(I(), Imp(P("p"), F(I(Fr(5), Fr(20), True, True), P("q"))))
    for a in [(2, 3), (2, 3, 4), (3, 4, 5), (3, 4, 5, 6), (4, 5, 6, 7), (4, 5, 6, 7, 8), (5, 6, 7, 8, 9)]:
        wts, f = pinwheel(a)
        yield f"(c) pinwheel a={a}", wts, f
    goals = {f"R{i}": [f"g{k}"] for k, i in enumerate((3, 7, 11, 15, 19))}
    w20 = grid_wts(20, goals, seed=2)
    windows = [(5, 25), (15, 40), (25, 60), (35, 80), (45, 100)]
    yield "(d) 5 timed goals, 20 states", w20, conj([F(I(Fr(a), Fr(b), True, True), P(f"g{k}"))
                                                      for k, (a, b) in enumerate(windows)])
    w2000 = grid_wts(2000, {"R1500": ["b"], "R300": ["c"]}, seed=1)
    yield "(e) G F b & G F c, 2000 states", w2000, And(G(I(), F(I(), P("b"))), G(I(), F(I(), P("c"))))
    yield "(e) G !b, 2000 states", w2000, G(I(), Not(P("b")))


def measure_full(wts, f):
    """Build the whole reachable product (no early stop), to show its size."""
    from tubeplan.logic.automaton import TimedBuchiAutomaton, formula_constants
    from tubeplan.logic.product import Product, time_unit

    t0 = time.perf_counter()
    unit = time_unit(list(formula_constants(f)) + [t.duration for t in wts.transitions])
    product = Product(wts, TimedBuchiAutomaton(f, unit), unit)
    product.explore(math.inf)
    return product, time.perf_counter() - t0


def measure(wts, f):
    t0 = time.perf_counter()
    result = synthesize(wts, f, explain=False)
    elapsed = time.perf_counter() - t0
    tracemalloc.start()
    synthesize(wts, f, explain=False)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return result, elapsed, peak


def least(run) -> str:
    """``proven`` when the plan is the least WTS lasso, ``>=B`` (a lower bound) when the search hit its budget."""
    if not run.satisfiable:
        return "-"
    least = run.extra["least"]
    return "proven" if least["proven"] else f">={least['lower_bound']}"


def main():
    head = (f"{'case':38} {'sat':>5} {'dur[s]':>7} {'unit':>5} {'locs':>5} {'nodes':>8} {'edges':>8} "
            f"{'time[s]':>8} {'peak[MB]':>8} {'least':>6}")
    print(head)
    print("-" * len(head))
    for name, wts, f in cases():
        result, elapsed, peak = measure(wts, f)
        run = result.run
        dur = run.extra.get("duration", "-")
        print(f"{name:38} {str(run.satisfiable):>5} {str(dur):>7} {str(result.unit):>5} "
              f"{len(result.automaton.locations):>5} {result.product.nodes:>8} {result.product.edges:>8} "
              f"{elapsed:>8.3f} {peak / 2**20:>8.1f} {least(run):>6}")
        sys.stdout.flush()
    print()
    print("whole reachable product (what an exhaustive construction would build):")
    for name, wts, f in cases():
        if name.startswith(("(b)", "(d)", "(a)")):
            product, elapsed = measure_full(wts, f)
            print(f"{name:38} nodes {product.nodes:>8} edges {product.edges:>8} time {elapsed:>7.3f} s")


if __name__ == "__main__":
    main()
