#!/usr/bin/env python3
"""Speed of ``tubeplan abstract`` against a plain Opti + IPOPT baseline, on one machine, in one run.

For the 12-region grid mission (132 ordered pairs) it runs, each as its own process:

- the baseline ``python benchmarks/naive_baseline.py MISSION`` (the paper's FHOCP written the plain
  way with CasADi Opti and IPOPT, solved from scratch at every step; nominal closed loops only, one
  process; it prints one JSON line with ``median_solve_ms`` and ``wall_s``); ``--baseline PATH``
  names another script that takes a mission file and prints the same line;
- ``tubeplan abstract MISSION --workers W`` (everything: loading, ``check``, building the solver,
  real closed loops with the disturbance, tube checks, writing the WTS), with the compiled solver
  already in the disk cache (the one-off compile is measured separately, with an empty cache),
  three times (the machine is shared): the run with the median wall time counts;

and reports the ratios of the median FHOCP solve time and of the wall time, the absolute figures, the
peak memory of each process tree (sum of the resident sets, sampled every 20 ms), the transition
durations compared pair by pair, and the wall time of ``abstract`` for 4, 8, 12 and 16 regions.
``--pairs A:B,C:D`` limits both to those pairs of the 12-region mission (a short check of the
setup, not a benchmark).

Needs tubeplan installed (``pip install .``); run it from anywhere.

Usage: python benchmarks/abstract_speed.py [--workers 2] [--repeat 3] [--baseline PATH] [--pairs A:B,...]
       [--no-scaling] [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
MISSIONS = HERE / "missions"
#: The plain implementation compared with, carried in this folder.
BASELINE = HERE / "naive_baseline.py"
PAGE = os.sysconf("SC_PAGE_SIZE")


def _tree(pid: int) -> list:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as fh:
                    todo.extend(int(c) for c in fh.read().split())
        except OSError:
            pass
    return out


def _rss(pids) -> int:
    total = 0
    for p in pids:
        try:
            with open(f"/proc/{p}/statm") as fh:
                total += int(fh.read().split()[1]) * PAGE
        except OSError:
            pass
    return total


def measure(cmd: list, env=None) -> dict:
    """Run ``cmd``; its wall time, stdout, and the peak summed RSS of its process tree."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    peak = 0
    while proc.poll() is None:
        peak = max(peak, _rss(_tree(proc.pid)))
        time.sleep(0.02)
    out, err = proc.communicate()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed ({proc.returncode}):\n{err[-2000:]}")
    return {"wall_s": wall, "stdout": out, "stderr": err, "peak_rss_mb": peak / 2 ** 20}


def run_abstract(mission: Path, workers: int, out: Path, env=None, pairs=None) -> dict:
    res = measure([sys.executable, "-m", "tubeplan", "abstract", str(mission), "-o", str(out), "--workers",
                   str(workers), "-q", *(["--pairs", pairs] if pairs else [])], env=env)
    res["wts"] = json.loads(out.read_text())
    return res


def compare_durations(wts: dict, yard: dict) -> dict:
    mine = {(t["source"], t["target"]): t["duration"] for t in wts["transitions"]}
    theirs = {(t["source"], t["target"]): t["duration"] for t in yard["transitions"]}
    both = [p for p in theirs if p in mine and theirs[p] is not None]
    differ = [p for p in both if abs(mine[p] - theirs[p]) > 0.1 + 1e-9]
    return {
        "pairs": len(theirs), "both_accepted": len(both),
        "differ_by_more_than_0.1s": len(differ),
        "max_abs_difference_s": max((abs(mine[p] - theirs[p]) for p in both), default=0.0),
        "only_tubeplan": sum(1 for p in theirs if theirs[p] is None and p in mine),
        "only_baseline": sum(1 for p in theirs if theirs[p] is not None and p not in mine),
        "examples": [{"pair": f"{s}:{t}", "tubeplan": mine[(s, t)], "baseline": theirs[(s, t)]}
                     for s, t in differ[:5]],
    }


def measure_all(a, tmp: Path) -> dict:
    """Every run of the benchmark, its files under ``tmp``; the report as a dict."""
    mission = MISSIONS / "grid12.yaml"
    report: dict = {"machine": {"cpus": os.cpu_count(), "load_avg_at_start": os.getloadavg()},
                    "workers": a.workers, "mission": str(mission.relative_to(HERE.parent))}

    # the one-off compile of the solver, with an empty solver cache
    cold_env = dict(os.environ, TUBEPLAN_CACHE=str(tmp / "solver-cache"))
    cold = run_abstract(mission, a.workers, tmp / "cold.json", env=cold_env, pairs=a.pairs)
    report["cold_wall_s"] = round(cold["wall_s"], 2)

    yard = measure([sys.executable, str(a.baseline), str(mission), *(["--pairs", a.pairs] if a.pairs else [])])
    ydoc = json.loads(yard["stdout"].strip().splitlines()[-1])
    # --repeat warm runs (the machine is shared): the one with the median wall time counts
    runs = sorted((run_abstract(mission, a.workers, tmp / f"warm{i}.json", env=cold_env, pairs=a.pairs)
                   for i in range(a.repeat)), key=lambda r: r["wall_s"])
    warm = runs[len(runs) // 2]
    st = warm["wts"]["stats"]
    report["tubeplan_runs_wall_s"] = [round(r["wall_s"], 2) for r in runs]
    report["tubeplan_runs_median_solve_ms"] = [r["wts"]["stats"]["median_solve_ms"] for r in runs]
    report["pairs"] = ydoc["pairs"]
    report["baseline"] = {"wall_s": round(ydoc["wall_s"], 2), "process_wall_s": round(yard["wall_s"], 2),
                           "median_solve_ms": round(ydoc["median_solve_ms"], 3), "solves": ydoc["solves"],
                           "reached": ydoc["reached"], "peak_rss_mb": round(yard["peak_rss_mb"], 1)}
    report["tubeplan"] = {"wall_s": round(warm["wall_s"], 2), "median_solve_ms": st["median_solve_ms"],
                          "solves": st["solves"], "transitions": len(warm["wts"]["transitions"]),
                          "rejected": len(warm["wts"]["rejected"]), "solver_fallbacks": st["solver_fallbacks"],
                          "peak_rss_mb": round(warm["peak_rss_mb"], 1), "inner_wall_s": st["wall_s"]}
    single = run_abstract(mission, 1, tmp / "single.json", env=cold_env, pairs=a.pairs)  # one process
    report["tubeplan_1_worker"] = {"wall_s": round(single["wall_s"], 2),
                                   "median_solve_ms": single["wts"]["stats"]["median_solve_ms"]}
    report["ratios"] = {
        "median_solve": round(ydoc["median_solve_ms"] / st["median_solve_ms"], 2),
        "median_solve_1_worker": round(ydoc["median_solve_ms"] / single["wts"]["stats"]["median_solve_ms"], 2),
        "wall_1_worker": round(yard["wall_s"] / single["wall_s"], 2),
        "wall_loops_only": round(ydoc["wall_s"] / st["wall_s"], 2),
        "wall_vs_baseline_process": round(yard["wall_s"] / warm["wall_s"], 2),
    }
    report["durations"] = compare_durations(warm["wts"], ydoc)

    if not a.no_scaling and not a.pairs:  # the scaling runs every pair of every grid
        rows = []
        for n in (4, 8, 12, 16):
            m = MISSIONS / f"grid{n}.yaml"
            measure([sys.executable, "-m", "tubeplan", "abstract", str(m), "-o", str(tmp / f"prime{n}.json"),
                     "--pairs", "R1:R2", "--workers", "1", "-q"], env=cold_env)  # compiles the FHOCP, not timed
            r = warm if n == 12 else run_abstract(m, a.workers, tmp / f"g{n}.json", env=cold_env)
            s = r["wts"]["stats"]
            rows.append({"regions": n, "pairs": s["pairs"], "wall_s": round(r["wall_s"], 2),
                         "solves": s["solves"], "median_solve_ms": s["median_solve_ms"],
                         "wall_per_pair_ms": round(1000 * r["wall_s"] / max(s["pairs"], 1), 1)})
        report["scaling"] = rows
    report["machine"]["load_avg_at_end"] = os.getloadavg()
    return report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline", "--yardstick", type=Path, default=BASELINE,
                    help="The plain Opti + IPOPT implementation to compare with (default: %(default)s).")
    ap.add_argument("--pairs", default=None,
                    help="Only these pairs of the 12-region mission, A:B,C:D (a short check, not a benchmark).")
    ap.add_argument("--no-scaling", action="store_true", help="Skip the 4/8/16-region runs.")
    ap.add_argument("--repeat", type=int, default=3, help="Warm tubeplan runs; the median one counts.")
    ap.add_argument("--json", type=Path, default=None, help="Also write the figures as JSON here.")
    a = ap.parse_args()
    if not a.baseline.is_file():
        ap.error(f"the baseline {a.baseline} does not exist; give its path with --baseline PATH "
                 "(a plain CasADi Opti + IPOPT implementation of the FHOCP that reads a mission file)")
    tmp = Path(tempfile.mkdtemp(prefix="tubeplan-bench-"))
    try:  # the folder holds a compiled solver cache and every WTS written: remove it afterwards
        report = measure_all(a, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    y, t = report["baseline"], report["tubeplan"]
    print(f"mission {report['mission']}: {report['pairs']} ordered pairs, {a.workers} workers, {os.cpu_count()} CPUs, "
          f"load average at start {report['machine']['load_avg_at_start'][0]:.2f}")
    print(f"{'':28}{'baseline':>12}{'tubeplan':>12}{'ratio':>8}")
    print(f"{'median FHOCP solve (ms)':28}{y['median_solve_ms']:>12.3f}{t['median_solve_ms']:>12.3f}"
          f"{report['ratios']['median_solve']:>8.1f}")
    print(f"{'wall, whole command (s)':28}{y['process_wall_s']:>12.2f}{t['wall_s']:>12.2f}"
          f"{report['ratios']['wall_vs_baseline_process']:>8.1f}")
    print(f"{'wall, closed loops only (s)':28}{y['wall_s']:>12.2f}{t['inner_wall_s']:>12.2f}"
          f"{report['ratios']['wall_loops_only']:>8.1f}")
    s1 = report["tubeplan_1_worker"]
    print(f"{'median solve, 1 worker (ms)':28}{y['median_solve_ms']:>12.3f}{s1['median_solve_ms']:>12.3f}"
          f"{report['ratios']['median_solve_1_worker']:>8.1f}")
    print(f"{'wall, 1 worker (s)':28}{y['process_wall_s']:>12.2f}{s1['wall_s']:>12.2f}"
          f"{report['ratios']['wall_1_worker']:>8.1f}")
    print(f"{'FHOCP solves':28}{y['solves']:>12}{t['solves']:>12}")
    print(f"{'peak memory (MB, all procs)':28}{y['peak_rss_mb']:>12.1f}{t['peak_rss_mb']:>12.1f}")
    print(f"tubeplan warm runs: wall {report['tubeplan_runs_wall_s']} s, median solve "
          f"{report['tubeplan_runs_median_solve_ms']} ms (the median run is shown)")
    print(f"first run with an empty solver cache (compiles the FHOCP): {report['cold_wall_s']:.2f} s")
    d = report["durations"]
    print(f"durations: {d['both_accepted']} pairs reached by both, {d['differ_by_more_than_0.1s']} differ by "
          f"more than 0.1 s (largest {d['max_abs_difference_s']:.2f} s); accepted only by tubeplan "
          f"{d['only_tubeplan']}, reached only by the baseline {d['only_baseline']}")
    if "scaling" in report:
        print(f"{'regions':>8}{'pairs':>7}{'wall (s)':>10}{'ms/pair':>9}{'solves':>8}{'median ms':>11}")
        for r in report["scaling"]:
            print(f"{r['regions']:>8}{r['pairs']:>7}{r['wall_s']:>10.2f}{r['wall_per_pair_ms']:>9.1f}"
                  f"{r['solves']:>8}{r['median_solve_ms']:>11.3f}")
    if a.json:
        a.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
