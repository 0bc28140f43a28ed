#!/usr/bin/env python3
"""Where the time of ``tubeplan abstract`` goes, split into its parts, on one machine in one run.

For one mission (default ``missions/paper-feasible.yaml``) it measures, in this process:

- **check**: the tube certification (:func:`tubeplan.control.tube.compute_tube`, from an empty cache: the LMI scan);
- **compile**: building the solver with an empty solver cache (the C compile of the FHOCP) against
  loading it from the cache;
- every pair simulated one after the other with the compiled solver, the time split into
  **solver** (successful fatrop solves), **fallbacks** (the failed fatrop solve and the IPOPT solve
  behind it), **step function** (the CasADi function that integrates the real and nominal systems
  over one sampling interval), **certification** (the tube, clearance and box checks of every
  substep, :meth:`~tubeplan.control.closedloop.Loop.measure` and :meth:`~tubeplan.control.closedloop.Loop.certify`)
  and **Python overhead** (the rest of the loop: parameters, warm starts, the state, the result);
- **pool start-up**: a local pool of ``--workers`` processes until every worker has built its
  mission context;
- and the wall time of ``abstract_mission`` with that pool, for comparison.

It prints a table (seconds and shares) and, with ``--json FILE``, writes the figures. It also says
why fatrop failed on the solves that fell back to IPOPT (the return statuses, counted).

Usage: python benchmarks/profile_abstract.py [MISSION] [--workers 2] [--pairs A:B,C:D] [--json FILE]
"""
from __future__ import annotations

import argparse
import collections
import concurrent.futures as cf
import json
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_MISSION = HERE.parent / "missions" / "paper-feasible.yaml"


class Clock:
    """Seconds and calls accumulated under names."""

    def __init__(self):
        self.seconds = collections.Counter()
        self.calls = collections.Counter()

    def wrap(self, name, fn):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += time.perf_counter() - t0
                self.calls[name] += 1
        return timed


def _instrument(ctx, clock: Clock, statuses: collections.Counter, rescues: collections.Counter) -> None:
    """Time the solver, the step function and the checks of ``ctx``'s loops (wrappers, no edits)."""
    from tubeplan.control import closedloop
    from tubeplan.control.backends import Fallback

    solver = ctx.solver
    if isinstance(solver, Fallback):
        primary, secondary = solver.primary, solver.secondary
        primary_solve, secondary_solve = primary.solve_nlp, secondary.solve_nlp

        def first(p, start):
            t0 = time.perf_counter()
            res = primary_solve(p, start)
            name = "solver" if res.success else "fallbacks"
            clock.seconds[name] += time.perf_counter() - t0
            clock.calls[name] += 1
            if res.success:  # fatrop's own clock: the solver's iterations without the call around them
                own = primary.last_stats().get("fatrop", {})
                clock.seconds["fatrop's own time"] += own.get("time_total", 0.0)
                clock.seconds["fatrop's search directions"] += own.get("compute_sd_time", 0.0)
                clock.seconds["fatrop's function evaluations"] += sum(
                    own.get(f"eval_{part}_time", 0.0) for part in ("hess", "jac", "cv", "grad", "obj"))
                clock.seconds["fatrop's iterations"] += res.iterations
            if not res.success:
                statuses[res.status] += 1
            return res

        def second(p, start):
            t0 = time.perf_counter()
            res = secondary_solve(p, start)
            clock.seconds["fallbacks"] += time.perf_counter() - t0
            clock.calls["fallbacks"] += 1
            rescues[res.success] += 1
            if res.success:
                rescues["iterations"] = max(rescues["iterations"], res.iterations)
            return res

        primary.solve_nlp = first
        secondary.solve_nlp = second
    else:
        solver.solve_nlp = clock.wrap("solver", solver.solve_nlp)
    step = ctx.step_function("mission")
    ctx.steps_fn["mission"] = clock.wrap("step function", step)
    closedloop.Loop.measure = clock.wrap("certification", closedloop.Loop.measure)
    closedloop.Loop.certify = clock.wrap("certification", closedloop.Loop.certify)


def _noop() -> int:
    return os.getpid()


def _pool_start(workers: int, mission, tube, settings) -> float:
    """Seconds until a pool of ``workers`` processes has built its contexts and answered once each."""
    from tubeplan.stages import simulate

    t0 = time.perf_counter()
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(method),
                                  initializer=simulate._worker_init, initargs=(os.getpid(), mission, tube, settings))
    try:
        pids = set()
        while len(pids) < workers:  # the initializer has run in every process that answers
            pids.update(f.result() for f in [pool.submit(_noop) for _ in range(4 * workers)])
        return time.perf_counter() - t0
    finally:
        pool.shutdown(wait=True)


def profile(mission_path: Path, workers: int, pairs, tmp: Path) -> dict:
    os.environ["TUBEPLAN_CACHE"] = str(tmp / "solver-cache")
    t_import = time.perf_counter()
    from tubeplan.control import closedloop
    from tubeplan.control.dynamics import HOLD_TOLERANCE
    from tubeplan.control.missioncontext import build_context
    from tubeplan.control.tube import compute_tube
    from tubeplan.model.missionfile import load_mission
    from tubeplan.stages import abstract, simulate
    from tubeplan.stages.pairs import AbstractOptions, plan_pairs
    imports = time.perf_counter() - t_import

    mission = load_mission(mission_path)
    t0 = time.perf_counter()
    tube = compute_tube(mission)
    check = time.perf_counter() - t0

    t0 = time.perf_counter()
    build_context(mission, tube)  # empty cache: compiles
    cold_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    ctx = build_context(mission, tube)  # from the cache
    warm_build = time.perf_counter() - t0

    options = AbstractOptions()
    holdable = {rid: res < HOLD_TOLERANCE for rid, (_, res) in ctx.hold.items()}
    tasks, _ = plan_pairs(mission, tube, holdable, options, pairs)

    clock, statuses, rescues = Clock(), collections.Counter(), collections.Counter()
    measure, certify = closedloop.Loop.measure, closedloop.Loop.certify
    _instrument(ctx, clock, statuses, rescues)
    accepted = 0
    try:
        t0 = time.perf_counter()
        for task in tasks:
            accepted += simulate.run_pair(ctx, task).accepted
        loops = time.perf_counter() - t0
    finally:
        closedloop.Loop.measure, closedloop.Loop.certify = measure, certify

    pool = _pool_start(workers, mission, tube, ctx.settings) if workers > 1 else 0.0
    t0 = time.perf_counter()
    doc = abstract.abstract_mission(mission, tube, workers=workers, pairs=pairs, options=options)
    parallel = time.perf_counter() - t0

    stats = doc["stats"] if isinstance(doc, dict) else doc.stats  # the WTS document or the WTS
    parts = {name: clock.seconds[name] for name in ("solver", "fallbacks", "step function", "certification")}
    own, iterations = clock.seconds["fatrop's own time"], clock.seconds["fatrop's iterations"]
    parts["Python overhead"] = loops - sum(parts.values())
    return {
        "mission": str(mission_path), "pairs": len(tasks), "accepted": accepted, "workers": workers,
        "cpus": os.cpu_count(), "load_avg": os.getloadavg(),
        "imports_s": imports, "check_s": check, "compile_s": cold_build - warm_build,
        "context_from_cache_s": warm_build, "loops_sequential_s": loops, "parts_s": parts,
        "calls": dict(clock.calls), "fatrop_own_s": own, "fatrop_iterations": iterations,
        "fatrop_search_directions_s": clock.seconds["fatrop's search directions"],
        "fatrop_evaluations_s": clock.seconds["fatrop's function evaluations"],
        "fallback_statuses": dict(statuses),
        "ipopt_rescues": rescues[True], "ipopt_failures": rescues[False],
        "most_iterations_of_a_rescue": rescues["iterations"], "pool_start_s": pool,
        "abstract_parallel_s": parallel, "abstract_parallel_inner_s": stats["wall_s"],
        "solves": stats["solves"], "median_solve_ms": stats["median_solve_ms"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission", nargs="?", type=Path, default=DEFAULT_MISSION)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--pairs", default=None, help="Only these pairs, as A:B,C:D.")
    ap.add_argument("--json", type=Path, default=None, help="Also write the figures as JSON here.")
    a = ap.parse_args()
    from tubeplan.stages.pairs import parse_pairs

    pairs = parse_pairs(a.pairs) if a.pairs else None
    tmp = Path(tempfile.mkdtemp(prefix="tubeplan-profile-"))
    try:  # the folder holds the freshly compiled solver: remove it afterwards
        r = profile(a.mission, a.workers, pairs, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    loops = r["loops_sequential_s"]
    print(f"{r['mission']}: {r['pairs']} pairs ({r['accepted']} accepted), {r['cpus']} CPUs, "
          f"load average {r['load_avg'][0]:.2f}")
    print(f"{'part':34}{'seconds':>9}{'share':>8}{'calls':>8}")
    for name, s in r["parts_s"].items():
        calls = r["calls"].get(name, "")
        print(f"{name:34}{s:>9.2f}{100 * s / loops:>7.1f}%{calls:>8}")
    print(f"{'all pairs, one process':34}{loops:>9.2f}{100.0:>7.1f}%")
    solves = r["calls"].get("solver", 0)
    if solves and r["fatrop_own_s"]:
        print(f"  of the solver: fatrop's own clock {r['fatrop_own_s']:.2f} s, "
              f"{1e3 * r['fatrop_own_s'] / solves:.3f} ms and {r['fatrop_iterations'] / solves:.1f} iterations "
              "per solve")
        sd, ev = r["fatrop_search_directions_s"], r["fatrop_evaluations_s"]
        print(f"    per solve: search directions {1e6 * sd / solves:.0f} us, function evaluations "
              f"{1e6 * ev / solves:.0f} us, the rest of fatrop (line search, residuals, start) "
              f"{1e6 * (r['fatrop_own_s'] - sd - ev) / solves:.0f} us")
    print(f"{'check (tube certification)':34}{r['check_s']:>9.2f}")
    print(f"{'compile (empty solver cache)':34}{r['compile_s']:>9.2f}")
    print(f"{'context from the solver cache':34}{r['context_from_cache_s']:>9.2f}")
    print(f"{'pool start-up (' + str(r['workers']) + ' workers)':34}{r['pool_start_s']:>9.2f}")
    print(f"{'abstract, ' + str(r['workers']) + ' workers (wall)':34}{r['abstract_parallel_s']:>9.2f}")
    print(f"solves {r['solves']}, median {r['median_solve_ms']:.3f} ms; fatrop failures that fell back to IPOPT: "
          f"{dict(r['fallback_statuses']) or 'none'}; IPOPT solved {r['ipopt_rescues']} of them (in at most "
          f"{r['most_iterations_of_a_rescue']} iterations) and failed on {r['ipopt_failures']}")
    if a.json:
        a.json.write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
