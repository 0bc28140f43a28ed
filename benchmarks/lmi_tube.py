#!/usr/bin/env python3
"""Time to certify the LMI tube of a mission, each repetition in a fresh process.

For every mission given (default: the paper's example and the other example missions) a fresh
Python process loads the mission and computes its tube as ``tubeplan check`` does, and reports:

- ``import_s``: importing cvxpy (once per process; part of what a user waits for);
- ``enclosure_s``: the interval enclosure of the Jacobians (and its sub-boxes);
- ``lmi_s``: the whole LMI synthesis: building the SDP once, the scan over lambda, the checks;
- ``solves`` and ``per_solve_ms``: how many SDPs the scan solved, and the mean time of one;
- ``total_s``: enclosure + LMI, i.e. the cost of the tube in ``check``, ``abstract`` and ``run``;
- the tube found: lambda, the worst input tightening, the radii, the gain norm, the vertices.

Each figure is the median of ``--repeat`` fresh processes (the machine is shared and noisy).

Usage: python benchmarks/lmi_tube.py [MISSION ...] [--repeat 3] [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = [ROOT / "missions" / name for name in ("paper.yaml", "paper-feasible.yaml", "patrol.yaml")]


def child(path: str) -> dict:
    """Measure one mission in this (fresh) process."""
    t0 = time.perf_counter()
    import cvxpy  # noqa: F401  (what the LMI step imports first)

    import_s = time.perf_counter() - t0
    import numpy as np

    from tubeplan.control.lmi import synthesize
    from tubeplan.control.tube import mission_enclosure, tube_room
    from tubeplan.model.missionfile import load_mission

    mission = load_mission(path)
    t0 = time.perf_counter()
    enc = mission_enclosure(mission)
    enclosure_s = time.perf_counter() - t0
    half = (np.array(mission.input.upper) - np.array(mission.input.lower)) / 2
    e_room, v_room = tube_room(mission)
    t0 = time.perf_counter()
    result = synthesize(enc.lo, enc.hi, half, mission.dynamics.disturbance_bound, e_bound=e_room, v_bound=v_room,
                        max_gain=mission.tube.max_gain)
    lmi_s = time.perf_counter() - t0
    c = result.certificate
    return {"mission": mission.name, "import_s": import_s, "enclosure_s": enclosure_s, "boxes": enc.boxes,
            "lmi_s": lmi_s, "total_s": enclosure_s + lmi_s, "solves": result.solves,
            "per_solve_ms": 1000 * lmi_s / result.solves if result.solves else None, "certified": result.success,
            "lambda": c.rate if c else None, "tightening": max(c.tightening) if c else None,
            "e_radius": c.e_radius if c else None, "v_radius": c.v_radius if c else None,
            "gain_norm": c.gain_norm if c else None, "vertices": c.vertices if c else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("missions", nargs="*", type=Path, default=DEFAULT)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child)))
        return 0
    rows = []
    for path in args.missions:
        runs = []
        for _ in range(args.repeat):
            out = subprocess.run([sys.executable, __file__, "--child", str(path)], capture_output=True, text=True,
                                 check=True)
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        row = dict(runs[0])
        for key in ("import_s", "enclosure_s", "lmi_s", "total_s", "per_solve_ms"):
            values = [r[key] for r in runs if r[key] is not None]
            row[key] = statistics.median(values) if values else None
        rows.append(row)
    print(f"{'mission':<16} {'import':>7} {'enclosure':>9} {'LMI':>7} {'total':>7} {'SDPs':>5} {'per SDP':>8}   "
          f"{'lambda':>7} {'tighten':>8} {'e_r':>7} {'v_r':>7} {'|K|':>7} {'vertices':>8}")
    for r in rows:
        per = f"{r['per_solve_ms']:.1f} ms" if r["per_solve_ms"] else "-"
        print(f"{r['mission']:<16} {r['import_s']:6.2f}s {r['enclosure_s']:8.3f}s {r['lmi_s']:6.2f}s "
              f"{r['total_s']:6.2f}s {r['solves']:>5} {per:>8}   {r['lambda'] or 0:7.3g} {r['tightening']:8.4g} "
              f"{r['e_radius']:7.3g} {r['v_radius']:7.3g} {r['gain_norm']:7.4g} {r['vertices']:>8}")
    print(f"(medians of {args.repeat} fresh processes; total = enclosure + LMI, as paid by check/abstract/run)")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
