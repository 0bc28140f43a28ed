#!/usr/bin/env python3
"""The plain baseline of ``abstract_speed.py``: the paper's FHOCP (18) with CasADi ``Opti`` and IPOPT.

For every ordered pair of regions of a mission it runs the nominal closed loop of Algorithm 1: at
every sampling time the finite-horizon problem is solved from scratch, its first input applied to the
nominal robot, until Algorithm 1's test holds. This is how one would write it without tubeplan's
engineering: no warm start (every solve starts from the current state held over the horizon, with
zero inputs), no compiled solver, no code generation, no obstacle corridor (every other region is an
obstacle of every problem), one process.

What is solved is the mission's own problem, as tubeplan states it: the dynamics of the mission
file, the tube tubeplan computes for it and the paper's tightened sets (workspace shrunk by
``r + e_radius``, the other regions grown by it as obstacles, velocity and input boxes shrunk by the
tube), the weights ``Q``, ``R`` and ``P`` (``P: auto`` the LQR cost-to-go of the linearisation at
the target), horizon ``T``, step ``h``, and the terminal set ``|xi_N|_P <= epsilon``, soft through a
penalised slack as tubeplan's default. The stage cost is (18a) with the input measured from the one
that holds the robot at rest at the target (zero on the grid missions, where ``f(chi, 0, 0) = 0``).
The problem is RK4 multiple shooting, one step per interval. There is no disturbance, no tube check
and no docking: the duration is the first sampling time at which
``|chi - chi_d| <= epsilon / sqrt(lambda_min(P))`` and ``|v| <= epsilon / sqrt(lambda_min(P))``.

It prints one JSON line: ``pairs``, ``reached``, ``solves``, ``failed_solves``, ``median_solve_ms``,
``max_solve_ms``, ``wall_s`` (the closed loops, without loading the mission), ``setup_s`` and
``transitions`` (``source``, ``target``, ``duration`` or null).

Usage: python benchmarks/naive_baseline.py MISSION [--pairs A:B,C:D] [--max-pairs N]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

from tubeplan.control.dynamics import holding_input
from tubeplan.control.fhocp import terminal_weight
from tubeplan.control.tube import compute_tube, tightened_sets
from tubeplan.model.missionfile import load_mission

#: IPOPT with its defaults but quiet, and the iteration limit tubeplan gives IPOPT.
IPOPT = {"print_level": 0, "sb": "yes", "max_iter": 200}
TERMINAL_PENALTY = 1e3  # of the soft terminal set's slack, as tubeplan's default


def rk4(f, n: int, h: float) -> ca.Function:
    """One RK4 step of ``chi' = v, v' = f(chi, v, u)``."""
    x, u = ca.MX.sym("x", 2 * n), ca.MX.sym("u", n)

    def g(z):
        return ca.vertcat(z[n:], f(z[:n], z[n:], u))

    k1 = g(x)
    k2 = g(x + h / 2 * k1)
    k3 = g(x + h / 2 * k2)
    k4 = g(x + h * k3)
    return ca.Function("rk4", [x, u], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


class Problem:
    """The FHOCP of one pair, as an ``Opti`` problem with the current state as its parameter."""

    def __init__(self, data: dict, source, target):
        n, N, h = data["n"], data["N"], data["h"]
        Q, R, P = data["Q"], data["R"], data["P"][target.id]
        u_hold = data["hold"][target.id]
        goal = np.concatenate([np.asarray(target.center, float), np.zeros(n)])
        opti = ca.Opti()
        x, u, slack = opti.variable(2 * n, N + 1), opti.variable(n, N), opti.variable()
        x0 = opti.parameter(2 * n)
        cost = 0
        for k in range(N):
            xi, du = x[:, k] - goal, u[:, k] - u_hold
            cost += h * (ca.bilin(Q, xi, xi) + ca.bilin(R, du, du))
            opti.subject_to(x[:, k + 1] == data["step"](x[:, k], u[:, k]))
            opti.subject_to(opti.bounded(data["u_lo"], u[:, k], data["u_hi"]))
        for k in range(1, N + 1):
            opti.subject_to(opti.bounded(data["p_lo"], x[:n, k], data["p_hi"]))
            opti.subject_to(opti.bounded(data["v_lo"], x[n:, k], data["v_hi"]))
            for region in data["regions"]:
                if region.id not in (source.id, target.id):
                    c = np.asarray(region.center, float)
                    opti.subject_to(ca.sumsqr(x[:n, k] - c) >= (region.radius + data["margin"]) ** 2)
        xi_N = x[:, N] - goal
        cost += ca.bilin(P, xi_N, xi_N) + TERMINAL_PENALTY * slack
        opti.subject_to(ca.bilin(P, xi_N, xi_N) <= data["epsilon"] ** 2 + slack)
        opti.subject_to(slack >= 0)
        opti.subject_to(x[:, 0] == x0)
        opti.minimize(cost)
        opti.solver("ipopt", {"print_time": False}, IPOPT)
        self.opti, self.x, self.u, self.slack, self.x0, self.N = opti, x, u, slack, x0, N

    def first_input(self, state: np.ndarray):
        """Solve from scratch at ``state``: the first input of the optimal plan, or None."""
        opti = self.opti
        opti.set_value(self.x0, state)
        opti.set_initial(self.x, np.tile(state.reshape(-1, 1), (1, self.N + 1)))
        opti.set_initial(self.u, 0)
        opti.set_initial(self.slack, 0)
        try:
            sol = opti.solve()
        except RuntimeError:  # IPOPT did not converge
            return None
        return np.atleast_1d(np.asarray(sol.value(self.u[:, 0]), float))


def mission_data(path: Path) -> dict:
    """The numbers of the mission's FHOCP: dynamics, tightened sets, weights, holding inputs."""
    mission = load_mission(path)
    tube = compute_tube(mission)
    sets = tightened_sets(mission, tube)
    nm, n = mission.nmpc, mission.n
    f = mission.dynamics.f_function()
    Q, R = np.array(nm.Q, float), np.array(nm.R, float)
    hold = {r.id: np.asarray(holding_input(mission, r.center, sets.input)[1], float) for r in mission.regions}
    if nm.P == "auto":
        P = {r.id: terminal_weight(f, n, nm.sampling_time, Q, R, r.center, hold[r.id]) for r in mission.regions}
    else:
        P = {r.id: np.array(nm.P, float) for r in mission.regions}
    return {
        "mission": mission, "n": n, "h": nm.sampling_time, "N": nm.steps, "Q": Q, "R": R, "P": P, "hold": hold,
        "step": rk4(f, n, nm.sampling_time), "regions": mission.regions, "margin": sets.obstacle_margin,
        "p_lo": np.asarray(sets.workspace.lower), "p_hi": np.asarray(sets.workspace.upper),
        "v_lo": np.asarray(sets.velocity.lower), "v_hi": np.asarray(sets.velocity.upper),
        "u_lo": np.asarray(sets.input.lower), "u_hi": np.asarray(sets.input.upper),
        "epsilon": nm.terminal_epsilon, "t_max": nm.max_transition_time,
    }


def closed_loop(data: dict, source, target, solve_times: list) -> tuple:
    """The nominal closed loop from rest at ``source``'s centre: ``(duration or None, failed solves)``."""
    n, h = data["n"], data["h"]
    problem = Problem(data, source, target)
    radius = data["epsilon"] / np.sqrt(np.linalg.eigvalsh(data["P"][target.id]).min())
    goal = np.asarray(target.center, float)
    state = np.concatenate([np.asarray(source.center, float), np.zeros(n)])
    steps = 0
    while steps * h < data["t_max"] - 1e-9:
        t0 = time.perf_counter()
        u = problem.first_input(state)
        solve_times.append(time.perf_counter() - t0)
        if u is None:
            return None, 1
        state = np.asarray(data["step"](state, u), float).ravel()
        steps += 1
        if np.linalg.norm(state[:n] - goal) <= radius and np.linalg.norm(state[n:]) <= radius:
            return round(steps * h, 10), 0
    return None, 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission", type=Path)
    ap.add_argument("--pairs", help="Only these pairs, SOURCE:TARGET separated by commas.")
    ap.add_argument("--max-pairs", type=int, default=None, help="Only the first N pairs.")
    a = ap.parse_args()
    t0 = time.perf_counter()
    data = mission_data(a.mission)
    regions = {r.id: r for r in data["regions"]}
    if a.pairs:
        pairs = [tuple(p.split(":")) for p in a.pairs.split(",")]
        unknown = sorted({i for p in pairs for i in p if i not in regions})
        if unknown or any(len(p) != 2 for p in pairs):
            ap.error(f"--pairs: SOURCE:TARGET of region ids; unknown: {', '.join(unknown) or '-'}")
    else:
        pairs = [(s, t) for s in regions for t in regions if s != t]
    pairs = pairs[: a.max_pairs] if a.max_pairs is not None else pairs
    setup = time.perf_counter() - t0
    times: list = []
    results, failed = [], 0
    t1 = time.perf_counter()
    for s, t in pairs:
        duration, fails = closed_loop(data, regions[s], regions[t], times)
        failed += fails
        results.append({"source": s, "target": t, "duration": duration})
    wall = time.perf_counter() - t1
    ms = np.array(times) * 1e3 if times else np.array([np.nan])
    print(json.dumps({
        "pairs": len(pairs), "reached": sum(r["duration"] is not None for r in results), "solves": len(times),
        "failed_solves": failed, "median_solve_ms": float(np.median(ms)), "max_solve_ms": float(np.max(ms)),
        "wall_s": wall, "setup_s": setup, "transitions": results,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
