#!/usr/bin/env python3
"""Do plans composed of WTS transitions keep to their schedule when executed? Figures per mission.

For every mission it runs the CLI of the ``tubeplan`` installed with the running interpreter (the
``tubeplan`` script next to ``sys.executable``, else ``python -m tubeplan``), one stage after the
other, in a temporary folder:

- ``abstract MISSION -o wts.json --workers 2 -q`` (no pair cache): wall time, accepted and
  rejected pairs, mean and max transition duration (self-loops, the dwell stays, left out);
- ``synth wts.json -o run.json``: prefix duration (time of the first cycle entry), period, and
  their sum, the plan's duration;
- ``execute MISSION run.json -o report.json``: exit status, ``satisfied``, the verdicts,
  ``guarantee.scope`` and ``guarantee.reasons``, the bounded windows (least slack, any missed), and
  the schedule: per replayed leg its planned end (``planned[1]``) against its executed ``end``; the
  largest |executed - planned| arrival difference, the number of legs off schedule, and the largest
  difference of a leg's executed and planned durations.

A stage that fails (no run found, execute violated or refused, timeout) is recorded, never fatal.
One temporary XDG_CACHE_HOME serves the whole run (TUBEPLAN_CACHE is unset), so the user's caches
are not written and a compiled FHOCP solver stays warm for the later missions that pose the same
problem; the abstract wall time of the first mission of each problem includes its compile.

Default missions: ``missions/*.yaml`` except paper.yaml and unreachable.yaml, and
``benchmarks/missions/*.yaml``. The same script measures old and new code: run it with the
interpreter of the venv to measure.

Usage: python benchmarks/plan_composition.py [MISSION ...] [--json FILE] [--workers 2] [--timeout 1800]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SKIP = {"paper.yaml", "unreachable.yaml"}
# an executed arrival further than this from the planned one is off schedule (times are multiples of h >= 1 ms)
SCHEDULE_TOLERANCE = 1e-6


def default_missions() -> list[Path]:
    own = [p for p in sorted((ROOT / "missions").glob("*.yaml")) if p.name not in SKIP]
    return own + sorted((ROOT / "benchmarks" / "missions").glob("*.yaml"))


def tubeplan_command() -> list[str]:
    """The ``tubeplan`` next to ``sys.executable`` when there is one, else ``python -m tubeplan``."""
    script = Path(sys.executable).with_name("tubeplan")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "tubeplan"]


def run_stage(args: list[str], cwd: Path, env: dict, timeout: float) -> dict:
    """Run one CLI stage; its exit status, wall time and the tail of its stderr."""
    t0 = time.perf_counter()
    # a session of its own, so that a timeout ends the stage's worker processes too
    proc = subprocess.Popen(tubeplan_command() + args, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return {"status": None, "wall_s": round(time.perf_counter() - t0, 3), "error": f"timeout after {timeout} s"}
    out = {"status": proc.returncode, "wall_s": round(time.perf_counter() - t0, 3)}
    if proc.returncode != 0:
        out["stderr"] = stderr.strip()[-2000:]
    return out


def load(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def abstract_figures(wts: dict) -> dict:
    moves = [t for t in wts.get("transitions", []) if t["source"] != t["target"]]
    durations = [float(t["duration"]) for t in moves]
    return {
        "accepted": len(moves),
        "rejected": len(wts.get("rejected", [])),
        "self_loops": len(wts.get("transitions", [])) - len(moves),
        "mean_duration": round(sum(durations) / len(durations), 4) if durations else None,
        "max_duration": max(durations) if durations else None,
        "tool_wall_s": wts.get("stats", {}).get("wall_s"),
        "compiled_solver": wts.get("stats", {}).get("compiled_solver"),
        "tube_mode": wts.get("tube", {}).get("mode"),
    }


def synth_figures(run: dict) -> dict:
    out = {"satisfiable": run.get("satisfiable"), "reason": run.get("reason")}
    if run.get("satisfiable") and run.get("cycle"):
        prefix = float(run["cycle"][0]["time"])
        period = float(run["period"])
        out.update(prefix=prefix, period=period, duration=round(prefix + period, 6),
                   legs=len(run.get("prefix", [])) + len(run["cycle"]))
    return out


def execute_figures(report: dict) -> dict:
    guarantee = report.get("guarantee") or {}
    verdicts = report.get("verdicts") or {}
    legs = []
    for t in report.get("transitions", []):
        planned = t.get("planned") or [None, None]
        end = t.get("end")
        diff = None if end is None or planned[1] is None else round(float(end) - float(planned[1]), 6)
        legs.append({"source": t.get("source"), "target": t.get("target"), "planned_end": planned[1],
                     "end": end, "planned_duration": t.get("planned_duration"), "duration": t.get("duration"),
                     "arrival_diff": diff, "accepted": t.get("accepted"), "reason": t.get("reason")})
    diffs = [abs(leg["arrival_diff"]) for leg in legs if leg["arrival_diff"] is not None]
    overruns = [float(leg["duration"]) - float(leg["planned_duration"]) for leg in legs
                if leg["duration"] is not None and leg["planned_duration"] is not None]
    bounded = [{k: w.get(k) for k in ("text", "window_at", "met_at", "deadline", "satisfied", "slack")}
               for w in (report.get("margins") or {}).get("windows", []) if w.get("deadline") is not None]
    slacks = [w["slack"] for w in bounded if w["satisfied"] and w["slack"] is not None]
    return {
        "satisfied": report.get("satisfied"),
        "verdicts": {k: (v or {}).get("satisfied") for k, v in verdicts.items()},
        "explanation": (verdicts.get("timed_run") or {}).get("explanation"),
        "scope": guarantee.get("scope"),
        "reasons": guarantee.get("reasons", []),
        "failure": report.get("failure"),
        "max_arrival_diff": max(diffs) if diffs else None,
        "legs_off_schedule": sum(1 for d in diffs if d > SCHEDULE_TOLERANCE),
        "legs_replayed": len(legs),
        "max_leg_overrun": round(max(overruns, key=abs), 6) if overruns else None,
        "least_window_slack": min(slacks) if slacks else None,
        "windows_missed": sum(1 for w in bounded if not w["satisfied"]),
        "bounded_windows": bounded,
        "legs": legs,
    }


def measure(mission: Path, env: dict, workers: int, timeout: float) -> dict:
    """All three stages of one mission, in a temporary folder of its own."""
    fig: dict = {"mission": str(mission), "name": mission.stem}
    with tempfile.TemporaryDirectory(prefix="plan-composition-") as tmp:
        work = Path(tmp)
        abstract = ["abstract", str(mission), "-o", "wts.json", "--workers", str(workers), "-q"]
        st = run_stage(abstract, work, env, timeout)
        wts = load(work / "wts.json") if st["status"] == 0 else None
        fig["abstract"] = {**st, **(abstract_figures(wts) if wts else {})}
        if wts is None:
            return fig
        st = run_stage(["synth", "wts.json", "-o", "run.json", "-q"], work, env, timeout)
        run = load(work / "run.json")
        fig["synth"] = {**st, **(synth_figures(run) if run else {})}
        if st["status"] != 0 or not run or not run.get("satisfiable"):
            return fig
        st = run_stage(["execute", str(mission), "run.json", "-o", "report.json", "-q"], work, env, timeout)
        report = load(work / "report.json")
        fig["execute"] = {**st, **(execute_figures(report) if report else {})}
    return fig


def first_line(text) -> str:
    return (text or "").strip().splitlines()[0][:300] if (text or "").strip() else "(no message)"


def fmt(value, spec: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return format(value, spec)


COLUMNS = [("mission", 18), ("abs s", 7), ("acc", 4), ("rej", 4), ("mean d", 6), ("max d", 5), ("prefix", 6),
           ("period", 6), ("plan", 7), ("exec", 4), ("sat", 3), ("scope", 11), ("max|dt|", 7), ("off", 5),
           ("leg+", 5), ("slack", 5)]


def table_row(fig: dict) -> list[str]:
    a, s, e = fig.get("abstract", {}), fig.get("synth", {}), fig.get("execute", {})
    scope = e.get("scope")
    scope = {"all admissible disturbances": "all", "the simulated disturbance only": "simulated"}.get(scope, scope)
    synth_status = s.get("status")
    plan = fmt(s.get("duration"), ".1f") if s.get("duration") is not None else (
        "-" if synth_status == 0 or not s else "timeout" if synth_status is None else f"exit {synth_status}")
    off = f"{e['legs_off_schedule']}/{e['legs_replayed']}" if "legs_off_schedule" in e else "-"
    slack = "miss" if e.get("windows_missed") else fmt(e.get("least_window_slack"), ".2f")
    abstract = fmt(a.get("wall_s"), ".1f") if a.get("status") == 0 else (
        "timeout" if a.get("status") is None else f"exit {a['status']}")
    return [fig["name"], abstract,
            fmt(a.get("accepted")), fmt(a.get("rejected")), fmt(a.get("mean_duration"), ".2f"),
            fmt(a.get("max_duration"), ".1f"), fmt(s.get("prefix"), ".1f"), fmt(s.get("period"), ".1f"), plan,
            fmt(e.get("status")), fmt(e.get("satisfied")), fmt(scope), fmt(e.get("max_arrival_diff"), ".2f"), off,
            fmt(e.get("max_leg_overrun"), "+.2f"), slack]


def print_table(figures: list[dict], out) -> None:
    print(" ".join(name.rjust(width) if i else name.ljust(width) for i, (name, width) in enumerate(COLUMNS)), file=out)
    for fig in figures:
        cells = table_row(fig)
        print(" ".join(c.rjust(w) if i else c.ljust(w) for i, (c, (_, w)) in enumerate(zip(cells, COLUMNS))), file=out)
    notes = []
    for fig in figures:
        a, s, e = fig.get("abstract", {}), fig.get("synth", {}), fig.get("execute", {})
        if a.get("status") != 0:
            notes.append(f"{fig['name']}: abstract: {a.get('error') or first_line(a.get('stderr'))}")
        if s.get("status") not in (None, 0):
            notes.append(f"{fig['name']}: synth: {s.get('reason') or s.get('error') or first_line(s.get('stderr'))}")
        for reason in e.get("reasons", []):
            notes.append(f"{fig['name']}: guarantee: {reason}")
        if e.get("explanation"):
            notes.append(f"{fig['name']}: timed run: {e['explanation']}")
        if e.get("failure"):
            notes.append(f"{fig['name']}: failure: {e['failure']}")
        if e.get("error") or (e.get("status") not in (None, 0, 1) and "satisfied" not in e):
            notes.append(f"{fig['name']}: execute: {e.get('error') or first_line(e.get('stderr'))}")
    if notes:
        print("", file=out)
        for note in notes:
            print(note, file=out)
    print("\nabs s: abstract wall time; acc/rej: pairs; mean d/max d: transition durations (s, no self-loops);\n"
          "plan = prefix + period (s); exec: execute's exit status; scope: guarantee.scope;\n"
          "max|dt|: largest |executed - planned| arrival (s); off: legs off schedule / legs replayed;\n"
          "leg+: executed - planned duration of the leg that differs most (s);\n"
          "slack: least slack of a bounded window that was met (s), miss when one was not", file=out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("missions", nargs="*", type=Path, help="mission files (default: the repository's examples)")
    ap.add_argument("--json", type=Path, help="also write every figure to this JSON file")
    ap.add_argument("--workers", type=int, default=2, help="abstract's worker processes (default 2)")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds one stage may take (default 1800)")
    args = ap.parse_args()
    missions = [m.resolve() for m in args.missions] or default_missions()
    missing = [str(m) for m in missions if not m.is_file()]
    if missing:
        ap.error(f"no such mission file: {', '.join(missing)}")

    figures = []
    with tempfile.TemporaryDirectory(prefix="plan-composition-cache-") as cache:
        env = {k: v for k, v in os.environ.items() if k != "TUBEPLAN_CACHE"}
        env["XDG_CACHE_HOME"] = cache
        version = subprocess.run(tubeplan_command() + ["--version"], capture_output=True, text=True, env=env,
                                 cwd=cache).stdout.strip()
        print(f"{version} ({sys.executable})", file=sys.stderr)
        for mission in missions:
            print(f"{mission.name} ...", file=sys.stderr, flush=True)
            figures.append(measure(mission, env, args.workers, args.timeout))
    print_table(figures, sys.stdout)
    if args.json:
        args.json.write_text(json.dumps({"tubeplan": version, "python": sys.executable, "missions": figures},
                                        indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
