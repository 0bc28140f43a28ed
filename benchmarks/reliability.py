#!/usr/bin/env python3
"""Is a change of the loop's settings as reliable as the defaults? Every mission, pair by pair, in one run.

For each mission (default: every mission of ``missions/`` and ``benchmarks/missions/``) it runs
``abstract`` with the default :class:`~tubeplan.model.settings.LoopSettings` and with each candidate,
one after the other in this process tree, and compares the candidate's WTS with the default's:

- **lost**: pairs the defaults accept and the candidate rejects (a certified transition lost);
- **gained**: the other way round;
- **longer / shorter**: accepted by both, with durations that differ, counted by how many
  sampling steps; a difference of more than one step makes the candidate unreliable;
- **CPU**: the candidate's CPU time (this process and its workers) over the defaults'.

A candidate is reliable when it loses no pair, gains none, and moves no duration by more than one
sampling step on every mission. The compiled solver of each candidate's problem is built before its
run is timed (a change of ``obstacle_slots`` is another problem, with its own compile).

Candidates are written ``FIELD=VALUE`` (a field of ``LoopSettings``, e.g. ``obstacle_slots=4``),
``solver.FIELD=VALUE`` (a field of ``SolverOptions``, e.g. ``solver.fallback_max_iter=30``) or
``fatrop.OPTION=VALUE`` / ``ipopt.OPTION=VALUE`` (a solver option, e.g. ``fatrop.mu_init=0.01``),
several joined by ``+``.

Usage: python benchmarks/reliability.py CANDIDATE [CANDIDATE ...] [--missions M.yaml ...] [--workers 2]
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import os
import resource
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

HERE = Path(__file__).resolve().parent
MISSIONS = sorted((HERE.parent / "missions").glob("*.yaml")) + sorted((HERE / "missions").glob("*.yaml"))


def settings_of(candidate: str):
    """The :class:`LoopSettings` that ``candidate`` (``a=1+fatrop.b=2``) describes."""
    from tubeplan.model.settings import LoopSettings

    settings = LoopSettings()
    for change in candidate.split("+"):
        name, _, text = change.partition("=")
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            value = text
        solver, _, option = name.partition(".")
        if solver == "solver":  # a field of SolverOptions
            settings = settings.with_solver(**{option: value})
        elif option:
            options = dict(getattr(settings.solver, solver))
            options[option] = value
            settings = settings.with_solver(**{solver: options})
        else:
            settings = dataclasses.replace(settings, **{name: value})
    return settings


def _cpu() -> float:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def abstract_with(mission, tube, settings, workers: int) -> tuple:
    """The WTS's transitions ``{(source, target): duration}``, the rejected pairs, and the CPU seconds."""
    from tubeplan.control.missioncontext import build_context
    from tubeplan.stages.abstract import abstract_mission
    from tubeplan.stages.pairs import AbstractOptions

    build_context(mission, tube, settings=settings).finish_compile()  # compiled before the timed run
    cpu = _cpu()
    wts = abstract_mission(mission, tube, workers=workers, options=AbstractOptions(loop=settings))
    cpu = _cpu() - cpu
    return {(t.source, t.target): t.duration for t in wts.transitions}, len(wts.rejected), cpu


def compare(base: dict, cand: dict, h: Fraction) -> dict:
    lost = sorted(set(base) - set(cand))
    gained = sorted(set(cand) - set(base))
    moved = {}
    for pair in set(base) & set(cand):
        steps = (cand[pair] - base[pair]) / h
        if steps:
            moved[pair] = int(steps)
    return {"lost": lost, "gained": gained, "moved": moved}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("candidates", nargs="+", help="FIELD=VALUE or fatrop.OPTION=VALUE, joined by +")
    ap.add_argument("--missions", nargs="*", type=Path, default=MISSIONS)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("TUBEPLAN_CACHE", str(Path(tmp) / "solver-cache"))
        from tubeplan.control.tube import compute_tube
        from tubeplan.model.missionfile import load_mission
        from tubeplan.model.settings import LoopSettings

        candidates = {c: settings_of(c) for c in a.candidates}
        verdict = {c: True for c in candidates}
        cpu_ratio: dict = {c: [] for c in candidates}
        print(f"{os.cpu_count()} CPUs, {a.workers} workers, load {os.getloadavg()[0]:.2f}")
        for path in a.missions:
            mission = load_mission(path)
            tube = compute_tube(mission)
            h = Fraction(mission.nmpc.step)
            t0 = time.perf_counter()
            base, rejected, base_cpu = abstract_with(mission, tube, LoopSettings(), a.workers)
            print(f"\n{path.name}: defaults accept {len(base)}, reject {rejected} "
                  f"(CPU {base_cpu:.2f} s, wall {time.perf_counter() - t0:.1f} s)")
            for name, settings in candidates.items():
                cand, _, cand_cpu = abstract_with(mission, tube, settings, a.workers)
                d = compare(base, cand, h)
                far = {p: s for p, s in d["moved"].items() if abs(s) > 1}
                ok = not d["lost"] and not d["gained"] and not far
                verdict[name] &= ok
                cpu_ratio[name].append(cand_cpu / base_cpu)
                moved = ", ".join(f"{s}:{t} {n:+d}" for (s, t), n in sorted(d["moved"].items())) or "none"
                print(f"  {name}: {'same' if ok else 'DIFFERENT'}; lost {d['lost'] or 'none'}, "
                      f"gained {d['gained'] or 'none'}, durations moved (steps) {moved}; "
                      f"CPU {cand_cpu:.2f} s = {cand_cpu / base_cpu:.2f} of the defaults'")
        print()
        for name in candidates:
            ratios = sorted(cpu_ratio[name])
            print(f"{name}: {'reliable' if verdict[name] else 'NOT reliable'} on {len(a.missions)} missions; "
                  f"CPU time ratio median {ratios[len(ratios) // 2]:.2f} (from {ratios[0]:.2f} to {ratios[-1]:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
