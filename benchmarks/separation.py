#!/usr/bin/env python3
"""Speed of the separation between robots against dense sampling, on one team in one run.

A team of ``--robots`` robots, each with a smooth random path of ``--samples`` samples on its own
time grid (piecewise linear, a radius and a tube), is checked three ways:

- ``pruned``: :func:`tubeplan.control.separation.team_separation` (closed-form closest approach on
  the merged grids, fine checks only where the per-block boxes come close);
- ``full``: the same with ``prune=False`` (every pair on its whole merged grid);
- ``dense``: the brute-force baseline, each pair's distance at ``--dense`` evenly spaced times
  (vectorised numpy), which only approximates the least from above.

It prints pairs per second for each, and checks that the sound lower bound is never above the
dense minimum and that the pruned and full results agree.

Usage: python benchmarks/separation.py [--robots 10] [--samples 3000] [--dense 100000] [--repeat 3]
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from itertools import combinations

import numpy as np

from tubeplan.control.separation import pair_separation, team_separation, timed_path


def team(robots: int, samples: int, seed: int = 0) -> list:
    """Robots wandering smoothly over a 20 x 20 workspace, each sampled on its own grid over [0, 100]."""
    rng = np.random.default_rng(seed)
    paths = []
    for i in range(robots):
        t = np.sort(rng.uniform(0, 100, samples))
        t[0], t[-1] = 0.0, 100.0
        t = np.unique(t)
        phases = rng.uniform(0, 2 * np.pi, (3, 2))
        rates = rng.uniform(0.02, 0.2, (3, 2))
        x = 10 + sum(3 * np.sin(rates[k] * t[:, None] + phases[k]) for k in range(3))
        paths.append(timed_path(t, x, radius=0.2, tube=0.1, robot=f"r{i}"))
    return paths


def dense(paths: list, points: int) -> dict:
    """Each pair's least distance at ``points`` evenly spaced times (the robots interpolated there)."""
    t = np.linspace(0, 100, points)
    at = [np.column_stack([np.interp(t, p.t, p.x[:, c]) for c in range(p.n)]) for p in paths]
    return {(i, j): float(np.linalg.norm(at[i] - at[j], axis=1).min()) for i, j in combinations(range(len(paths)), 2)}


def timed(fn, repeat: int) -> tuple:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--dense", type=int, default=100_000, help="times per pair of the baseline")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    paths = team(args.robots, args.samples)
    pairs = len(paths) * (len(paths) - 1) // 2
    pruned_s, pruned = timed(lambda: team_separation(paths), args.repeat)
    full_s, full = timed(lambda: team_separation(paths, prune=False), args.repeat)
    dense_s, brute = timed(lambda: dense(paths, args.dense), args.repeat)
    every = {ij: pair_separation(paths[ij[0]], paths[ij[1]]) for ij in brute}
    sound = all(every[ij].distance.lower <= d for ij, d in brute.items())
    agree = (pruned.tubed.pair == full.tubed.pair and abs(pruned.tubed.lower - full.tubed.lower) <= 1e-9)
    gap = max(d - every[ij].distance.lower for ij, d in brute.items())
    figures = {"robots": len(paths), "samples": args.samples, "pairs": pairs, "dense_times": args.dense,
               "pruned_pairs_per_s": pairs / pruned_s, "full_pairs_per_s": pairs / full_s,
               "dense_pairs_per_s": pairs / dense_s, "pairs_checked_in_full": len(pruned.pairs),
               "least_tubed_clearance": pruned.tubed.lower, "dense_above_exact_max": gap}
    print(f"{len(paths)} robots, {args.samples} samples each, {pairs} pairs")
    for name, seconds in (("pruned", pruned_s), ("full", full_s), (f"dense ({args.dense} times)", dense_s)):
        print(f"  {name:<24} {seconds * 1e3:9.2f} ms  {pairs / seconds:12.1f} pairs/s")
    print(f"  pairs checked in full by the prune: {len(pruned.pairs)} of {pairs}")
    print(f"  least with-tube clearance {pruned.tubed.lower:.6f} (robots {pruned.tubed.robots}, "
          f"t = {pruned.tubed.time:.3f}); dense sampling overestimates a pair's least distance by up to {gap:.2e}")
    print(f"  sound: the lower bound is {'never' if sound else 'SOMETIMES'} above the dense minimum; "
          f"pruned and full {'agree' if agree else 'DIFFER'}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump(figures, out, indent=1)
    raise SystemExit(0 if sound and agree else 1)


if __name__ == "__main__":
    main()
