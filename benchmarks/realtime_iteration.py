#!/usr/bin/env python3
"""The real-time iteration in the closed loop: one SQP step per sampling time, the converged solver behind it.

For each mission (default: every mission of ``missions/`` and ``benchmarks/missions/``) it runs
every pair of ``abstract`` in this process twice, one after the other: with the default solver
(compiled fatrop, IPOPT behind it) and with one SQP step in front of that solver. The SQP step is
CasADi's ``sqpmethod`` limited to one iteration with the full step (no line search) and hpipm as
its QP solver, started from the shifted plan of the previous sampling time and its duals. Its
answer is taken when its largest constraint violation is at most ``--accept`` (default 1e-3);
otherwise the converged solver solves the same FHOCP from the same start. The first input of a
taken step drives the loop, and every substep is certified as always, so a taken step never makes
an uncertified transition; it can make a different one.

For each mission it prints what a default of tubeplan would have to give up for it: the pairs lost
and gained, the durations moved (in sampling steps), the share of sampling times on which the SQP
step was taken, the median time of an SQP step and of a converged solve, and the CPU time of all
pairs against the default's. Then the distribution of the SQP steps' violations and how far each
step moved the plan (both decide how often it can be taken).

The SQP step's functions are not compiled (the default solver's are); a compile would at best
halve its time, which the figures allow for.

Usage: python benchmarks/realtime_iteration.py [--missions M.yaml ...] [--accept 1e-3]
       [--hessian gauss-newton|eigen-clip]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
MISSIONS = sorted((HERE.parent / "missions").glob("*.yaml")) + sorted((HERE / "missions").glob("*.yaml"))


def sqp_step(nlp, hessian: str):
    """``sqpmethod`` with one full step and hpipm on ``nlp``, and the row order hpipm needs.

    hpipm takes the rows stage by stage with each stage's dynamics first, so the dynamics of stage
    0 move before the initial condition (the same problem).
    """
    import casadi as ca

    d = nlp.data
    nx = d.nx
    order = np.r_[nx:2 * nx, 0:nx, 2 * nx:nlp.lbg.size]
    problem = dict(nlp.nlp, g=nlp.nlp["g"][order.tolist()])
    soft = d.terminal == "soft"
    qp = {"error_on_fail": False, "N": d.N, "nx": [nx] * d.N + [nx + soft],
          "nu": [d.n] * (d.N - 1) + [d.n + soft, 0], "ng": [nx] + [d.n_slots] * (d.N - 1) + [d.n_slots + 1],
          "hpipm": {"iter_max": 100, "mode": "speed"}}
    options = {"qpsol": "hpipm", "qpsol_options": qp, "print_header": False, "print_iteration": False,
               "print_status": False, "print_time": False, "error_on_fail": False, "max_iter": 1,
               "max_iter_ls": 0, "expand": True}
    if hessian == "gauss-newton":  # the cost's Hessian alone: convex, no duals needed
        x, p = problem["x"], problem["p"]
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", problem["g"].numel())
        H = ca.hessian(problem["f"], x)[0]
        options["hess_lag"] = ca.Function("hess_lag", [x, p, lam_f, lam_g], [lam_f * H],
                                          ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    else:
        options["convexify_strategy"] = hessian
    return ca.nlpsol("fhocp_rti", "sqpmethod", problem, options), order


def real_time_backend(converged, hessian: str, accept: float, log: dict):
    """A backend with ``solve_nlp``: one SQP step, taken when its violation is at most ``accept``."""
    from tubeplan.control.backends import Fallback
    from tubeplan.control.fhocp import FhocpResult

    nlp = converged.nlp
    solver, order = sqp_step(nlp, hessian)
    inverse = np.argsort(order)
    lbg, ubg = nlp.lbg[order], nlp.ubg[order]

    class RealTimeIteration:
        name, compiled = "sqp-rti", False

        def __init__(self):
            self.nlp = nlp

        def solve_nlp(self, p, start) -> FhocpResult:
            args = {"x0": start.w, "p": p, "lbx": nlp.lbw, "ubx": nlp.ubw, "lbg": lbg, "ubg": ubg}
            if start.lam_g is not None:
                args["lam_g0"], args["lam_x0"] = start.lam_g[order], start.lam_x
            t0 = time.perf_counter()
            out = solver(**args)
            ms = (time.perf_counter() - t0) * 1e3
            w = np.asarray(out["x"], float).ravel()
            g = np.asarray(out["g"], float).ravel()[inverse]
            viol = nlp.violation(w, g) if np.all(np.isfinite(w)) else float("inf")
            taken = bool(viol <= accept)
            log["violation"].append(viol)
            log["moved"].append(float(np.abs(w - start.w).max()))
            log["sqp_ms"].append(ms)
            log["taken"] += taken
            x, u, s = nlp.unpack(w)
            return FhocpResult(taken, "one SQP step", x, u, float(np.asarray(out["f"]).ravel()[0]), s, 1, ms,
                               self.name, False, viol, np.asarray(out["lam_g"], float).ravel()[inverse],
                               np.asarray(out["lam_x"], float).ravel())

    converged_solve = converged.solve_nlp

    def timed(p, start):
        result = converged_solve(p, start)
        log["converged_ms"].append(result.solve_ms)
        return result

    converged.solve_nlp = timed
    return Fallback(RealTimeIteration(), converged)


def run_pairs(ctx) -> tuple:
    """``{(source, target): duration}`` of the accepted pairs, the rejected ones, and the CPU seconds."""
    from tubeplan.control.dynamics import HOLD_TOLERANCE
    from tubeplan.stages import simulate
    from tubeplan.stages.pairs import AbstractOptions, plan_pairs

    holdable = {rid: res < HOLD_TOLERANCE for rid, (_, res) in ctx.hold.items()}
    tasks, _ = plan_pairs(ctx.mission, ctx.tube, holdable, AbstractOptions(loop=ctx.settings))
    cpu = time.process_time()
    outcomes = [simulate.run_pair(ctx, task) for task in tasks]
    cpu = time.process_time() - cpu
    accepted = {(o.source, o.target): o.duration for o in outcomes if o.accepted}
    return accepted, sum(not o.accepted for o in outcomes), cpu


def measure(path: Path, hessian: str, accept: float) -> dict:
    from tubeplan.control.missioncontext import build_context
    from tubeplan.control.tube import compute_tube
    from tubeplan.model.missionfile import load_mission

    mission = load_mission(path)
    tube = compute_tube(mission)
    ctx = build_context(mission, tube)
    ctx.solver.finish_compile()
    base, base_rejected, base_cpu = run_pairs(ctx)
    log: dict = {"violation": [], "moved": [], "sqp_ms": [], "converged_ms": [], "taken": 0}
    fresh = build_context(mission, tube)
    rti_ctx = dataclasses.replace(fresh, solver=real_time_backend(fresh.solver, hessian, accept, log))
    cand, cand_rejected, cand_cpu = run_pairs(rti_ctx)
    h = mission.nmpc.sampling_time
    moved = {pair: int((cand[pair] - base[pair]) / h) for pair in set(base) & set(cand) if cand[pair] != base[pair]}
    return {"mission": path.name, "accepted": len(base), "rejected": base_rejected,
            "lost": sorted(set(base) - set(cand)), "gained": sorted(set(cand) - set(base)), "moved": moved,
            "steps": len(log["violation"]), "taken": log["taken"], "cpu": cand_cpu / base_cpu,
            "sqp_ms": statistics.median(log["sqp_ms"]) if log["sqp_ms"] else float("nan"),
            "converged_ms": statistics.median(log["converged_ms"]) if log["converged_ms"] else float("nan"),
            "violation": log["violation"], "step": log["moved"]}


def _pairs(pairs) -> str:
    return ", ".join(f"{a}:{b}" for a, b in pairs) or "none"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", nargs="+", type=Path, default=MISSIONS)
    ap.add_argument("--accept", type=float, default=1e-3, help="largest violation of a taken SQP step")
    ap.add_argument("--hessian", default="gauss-newton", help="gauss-newton (default) or a convexify_strategy")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("TUBEPLAN_CACHE", str(Path(tmp) / "solver-cache"))
        print(f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; one SQP step ({a.hessian}) taken when its "
              f"violation is at most {a.accept:g}")
        violations, steps, worst = [], [], True
        for path in a.missions:
            r = measure(path, a.hessian, a.accept)
            violations += r["violation"]
            steps += r["step"]
            far = {pair: k for pair, k in r["moved"].items() if abs(k) > 1}
            reliable = not r["lost"] and not r["gained"] and not far
            worst = worst and reliable
            moved = ", ".join(f"{s}:{t} {k:+d}" for (s, t), k in sorted(r["moved"].items())) or "none"
            print(f"\n{r['mission']}: defaults accept {r['accepted']}, reject {r['rejected']}")
            print(f"  lost {_pairs(r['lost'])}; gained {_pairs(r['gained'])}; durations moved (steps) {moved}")
            share = r["taken"] / r["steps"] if r["steps"] else float("nan")
            print(f"  SQP step taken at {r['taken']} of {r['steps']} sampling times ({share:.0%}); median "
                  f"{r['sqp_ms']:.3f} ms per SQP step, {r['converged_ms']:.3f} ms per converged solve; "
                  f"CPU {r['cpu']:.2f} of the defaults'; {'reliable' if reliable else 'NOT reliable'}")
        if violations:
            q = (10, 50, 90)
            print("\nall missions: SQP step violation p10/p50/p90 "
                  + " / ".join(f"{v:.1e}" for v in np.percentile(violations, q))
                  + "; largest change of the plan p10/p50/p90 "
                  + " / ".join(f"{v:.3f}" for v in np.percentile(steps, q)))
        print(f"verdict: {'reliable' if worst else 'not reliable'} on {len(a.missions)} missions")
    return 0


if __name__ == "__main__":
    sys.exit(main())
