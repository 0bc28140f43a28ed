#!/usr/bin/env python3
"""Candidate FHOCP solvers against the default (compiled fatrop) on the FHOCPs a mission really poses.

It runs the pairs of a mission (default ``benchmarks/missions/grid12.yaml``) in this process with
the default solver and records the first ``--solves`` FHOCPs that fatrop solved (parameters and
warm start). Each candidate, CasADi's ``sqpmethod`` (tolerances 1e-6, at most 50 iterations) with
a QP solver and a Hessian (exact, convexified, or Gauss-Newton: the cost's alone), then solves every
recorded FHOCP from the same warm start (the shifted plan and its duals). A candidate with an
iteration limit of 1 (and no line search) is the real-time iteration: one SQP step per sampling
time. For each it prints: how many it failed (for the real-time iteration: none can converge, so
none counts as failed), its mean iterations, how far its first input (the one the loop applies) is
from fatrop's (median, 90th percentile and largest; above 1e-3 counted as "another optimum"), the
median constraint violation of its answer, and the median time per solve of each, measured one
after the other on the same FHOCP. The candidates' problem functions are not
compiled (fatrop's are): the time says what a compile could at best remove, the failures and
optima do not depend on it.

The NLP's rows are reordered for the structure hpipm needs (the dynamics of stage 0 before the
initial condition); the solution is the same problem's.

Candidates are written ``QPSOL:HESSIAN[:ITERATIONS]`` (HESSIAN: exact, regularize, eigen-reflect,
eigen-clip, gauss-newton), e.g. ``hpipm:eigen-clip`` or ``hpipm:gauss-newton:1``. The candidate
``fatrop:codegen`` is the default solver itself, generated whole as C by CasADi's code generator
(fatrop's algorithm included, not only the problem functions) and compiled against the fatrop and
blasfeo libraries that CasADi ships: what is left when no CasADi layer stands between the loop's
call and fatrop.

Usage: python benchmarks/solver_candidates.py [MISSION] [--solves 300] [--candidates hpipm:eigen-clip,...]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT_MISSION = HERE / "missions" / "grid12.yaml"
DEFAULT_CANDIDATES = ("hpipm:exact,hpipm:regularize,hpipm:eigen-clip,daqp:eigen-clip,"
                      "hpipm:eigen-clip:1,hpipm:gauss-newton:1,fatrop:codegen")


def record(mission_path: Path, limit: int):
    """The context and the first ``limit`` FHOCPs (parameters, warm start, fatrop's result) fatrop solved."""
    from tubeplan.control.dynamics import HOLD_TOLERANCE
    from tubeplan.control.missioncontext import build_context
    from tubeplan.control.tube import compute_tube
    from tubeplan.model.missionfile import load_mission
    from tubeplan.stages import simulate
    from tubeplan.stages.pairs import AbstractOptions, plan_pairs

    mission = load_mission(mission_path)
    tube = compute_tube(mission)
    ctx = build_context(mission, tube)
    ctx.solver.finish_compile()
    primary = ctx.solver.primary
    holdable = {rid: res < HOLD_TOLERANCE for rid, (_, res) in ctx.hold.items()}
    tasks, _ = plan_pairs(mission, tube, holdable, AbstractOptions(), None)
    recorded: list = []
    solve = primary.solve_nlp

    def keep(p, start):
        result = solve(p, start)
        if result.success and len(recorded) < limit:
            recorded.append((p.copy(), start, result))
        return result

    primary.solve_nlp = keep
    for task in tasks:
        if len(recorded) >= limit:
            break
        simulate.run_pair(ctx, task)
    primary.solve_nlp = solve
    return primary, recorded


def _gauss_newton(problem: dict):
    """The Hessian of the cost alone (the constraints' curvature left out), as ``sqpmethod``'s ``hess_lag``."""
    import casadi as ca

    x, p = problem["x"], problem["p"]
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", problem["g"].numel())
    H = ca.hessian(problem["f"], x)[0]
    return ca.Function("hess_lag", [x, p, lam_f, lam_g], [lam_f * H], ["x", "p", "lam_f", "lam_g"],
                       ["hess_gamma_x_x"])


def candidate_solver(nlp, qpsol: str, hessian: str, iterations: int):
    """``sqpmethod`` on ``nlp`` with ``qpsol``, and the row order it solves in."""
    import casadi as ca

    d = nlp.data
    nx = d.nx
    order = np.r_[nx:2 * nx, 0:nx, 2 * nx:nlp.lbg.size]  # stage 0: dynamics, then the initial condition
    problem = dict(nlp.nlp, g=nlp.nlp["g"][order.tolist()])
    qp_options: dict = {"error_on_fail": False}
    if qpsol == "hpipm":
        soft = d.terminal == "soft"
        qp_options.update(N=d.N, nx=[nx] * d.N + [nx + soft], nu=[d.n] * (d.N - 1) + [d.n + soft, 0],
                          ng=[nx] + [d.n_slots] * (d.N - 1) + [d.n_slots + 1],
                          hpipm={"iter_max": 100, "mode": "speed"})
    options = {"qpsol": qpsol, "qpsol_options": qp_options, "print_header": False, "print_iteration": False,
               "print_status": False, "print_time": False, "error_on_fail": False, "tol_pr": 1e-6,
               "tol_du": 1e-6, "max_iter": iterations, "expand": True}
    if iterations == 1:
        options["max_iter_ls"] = 0  # the full step
    if hessian == "gauss-newton":
        options["hess_lag"] = _gauss_newton(problem)
    elif hessian != "exact":
        options["convexify_strategy"] = hessian
    return ca.nlpsol("candidate", "sqpmethod", problem, options), order


def generated_fatrop(primary, folder: Path):
    """The default fatrop solver generated whole as C, compiled in ``folder`` and loaded; its row order."""
    import subprocess

    import casadi as ca

    home = Path(ca.__file__).parent
    solver = ca.nlpsol("fhocp_fatrop", "fatrop", primary.nlp.nlp, primary._solver_options())
    source = folder / "fhocp_fatrop.c"
    generator = ca.CodeGenerator(str(source.name), {"with_header": True})
    generator.add(solver)
    generator.generate(str(folder) + os.sep)
    library = folder / "libfhocp_fatrop.so"
    subprocess.run(["gcc", *primary.options.jit_flags, "-fPIC", "-shared", str(source), f"-I{home / 'include'}",
                    f"-L{home}", "-lfatrop", "-lblasfeo", f"-Wl,-rpath,{home}", "-o", str(library)], check=True)
    return ca.external("fhocp_fatrop", str(library)), np.arange(primary.nlp.lbg.size)


def compare(primary, recorded, qpsol: str, hessian: str, iterations: int, folder: Path) -> dict:
    nlp = primary.nlp
    if qpsol == "fatrop":
        solver, order = generated_fatrop(primary, folder)
    else:
        solver, order = candidate_solver(nlp, qpsol, hessian, iterations)
    lbg, ubg = nlp.lbg[order], nlp.ubg[order]
    failed, taken, apart, violation, ours, theirs = 0, [], [], [], [], []
    for p, start, reference in recorded:
        t0 = time.perf_counter()
        primary.solve_nlp(p, start)
        ours.append(time.perf_counter() - t0)
        lam_g = start.lam_g[order] if start.lam_g is not None else 0.0
        t0 = time.perf_counter()
        out = solver(x0=start.w, p=p, lbx=nlp.lbw, ubx=nlp.ubw, lbg=lbg, ubg=ubg, lam_g0=lam_g)
        theirs.append(time.perf_counter() - t0)
        stats = solver.stats() if qpsol != "fatrop" else {"success": True, "iter_count": reference.iterations}
        if not stats["success"] and iterations > 1:
            failed += 1
            continue
        taken.append(stats["iter_count"])
        w, g = np.asarray(out["x"]).ravel(), np.asarray(out["g"]).ravel()
        violation.append(float(max(np.maximum(lbg - g, 0).max(), np.maximum(g - ubg, 0).max())))
        _, u, _ = nlp.unpack(w)
        apart.append(float(np.abs(u[0] - reference.u[0]).max()))
    nan = float("nan")
    name = "fatrop, generated as C" if qpsol == "fatrop" else f"{qpsol}, {hessian}, {iterations} it."
    return {"candidate": name, "failed": failed,
            "iterations": statistics.fmean(taken) if taken else nan,
            "du_median": statistics.median(apart) if apart else nan,
            "du_p90": float(np.percentile(apart, 90)) if apart else nan, "du_max": max(apart, default=nan),
            "other_optimum": sum(a > 1e-3 for a in apart),
            "violation": statistics.median(violation) if violation else nan,
            "fatrop_ms": 1e3 * statistics.median(ours), "candidate_ms": 1e3 * statistics.median(theirs)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission", nargs="?", type=Path, default=DEFAULT_MISSION)
    ap.add_argument("--solves", type=int, default=300)
    ap.add_argument("--candidates", default=DEFAULT_CANDIDATES, help="QPSOL:HESSIAN[:ITERATIONS],...")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("TUBEPLAN_CACHE", str(Path(tmp) / "solver-cache"))
        primary, recorded = record(a.mission, a.solves)
        print(f"{a.mission}: {len(recorded)} FHOCPs fatrop solved, {os.cpu_count()} CPUs, "
              f"load {os.getloadavg()[0]:.2f}")
        print(f"{'SQP: QP solver, Hessian, limit':34} {'failed':>6} {'iter':>5} {'|du0| median':>12} {'p90':>9} "
              f"{'max':>9} {'other opt.':>10} {'violation':>9} {'fatrop ms':>9} {'SQP ms':>9}")
        for spec in a.candidates.split(","):
            qpsol, _, rest = spec.partition(":")
            hessian, _, iterations = rest.partition(":")
            r = compare(primary, recorded, qpsol, hessian or "exact", int(iterations or 50), Path(tmp))
            print(f"{r['candidate']:34} {r['failed']:>6} {r['iterations']:>5.2f} {r['du_median']:>12.2e} "
                  f"{r['du_p90']:>9.2e} {r['du_max']:>9.2e} {r['other_optimum']:>10} {r['violation']:>9.1e} "
                  f"{r['fatrop_ms']:>9.3f} {r['candidate_ms']:>9.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
