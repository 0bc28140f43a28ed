"""Docking: the nominal brought to rest exactly at a target's centre, in a few sampling steps."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tubeplan import load_mission
from tubeplan.control.docking import DockingProblem
from tubeplan.control.dynamics import rk4_step
from tubeplan.model.missionfile import load_mission_text

DOUBLE_INTEGRATOR = """\
tubeplan: 1
name: docking
workspace: {lower: [-5, -5], upper: [5, 5]}
robot: {radius: 0.1, initial: {position: [0, 0]}}
dynamics: {position: [x, y], velocity: [vx, vy], input: [ux, uy], f: [ux, uy], disturbance_bound: 0.01}
constraints: {velocity: {lower: [-2, -2], upper: [2, 2]}, input: {lower: [-1, -1], upper: [1, 1]}}
nmpc: {sampling_time: 0.1, horizon: 1.0}
regions: [{id: a, center: [0, 0], radius: 1}]
specification: "F a"
"""


def problem(mission, horizon=30, inputs=1.0, velocity=2.0):
    n = mission.n
    return DockingProblem(mission.dynamics.f_function(), n, mission.nmpc.sampling_time, 10, horizon,
                          (np.full(n, -velocity), np.full(n, velocity)), (np.full(n, -inputs), np.full(n, inputs)))


def simulate(mission, x0, inputs):
    Phi = rk4_step(mission.dynamics.f_function(), mission.n, mission.nmpc.sampling_time, 10)
    xs = [np.asarray(x0, float)]
    for u in inputs:
        xs.append(np.array(Phi(xs[-1], u)).ravel())
    return np.array(xs)


@pytest.fixture(scope="module")
def double():
    return load_mission_text(DOUBLE_INTEGRATOR, "docking")


def test_the_simulated_nominal_lands_at_rest_at_the_centre(double):
    dock = problem(double)
    x0 = np.array([0.3, -0.2, 0.4, 0.1])
    plan, _ = dock.plan(x0, [0, 0], [0, 0], 1.0)
    assert plan is not None
    xs = simulate(double, x0, plan.u)  # the closed loop's own integrator, open loop on the plan's inputs
    assert np.max(np.abs(xs[-1])) < 1e-12
    np.testing.assert_allclose(xs, plan.x, atol=1e-12)
    assert np.all(np.abs(plan.u) <= 1.0) and np.all(np.abs(xs[:, 2:]) <= 2.0)


def test_the_plan_is_the_shortest_admissible_one(double):
    """Against the plain search over every length (an independent oracle)."""
    dock = problem(double)
    rng = np.random.default_rng(3)
    for _ in range(8):
        x0 = np.concatenate([rng.uniform(-0.4, 0.4, 2), rng.uniform(-0.5, 0.5, 2)])
        plan, tried = dock.plan(x0, [0, 0], [0, 0], 1.0)
        goal = np.zeros(4)
        lengths = [N for N in range(1, dock.N + 1)
                   if (p := dock._solve(x0, goal, np.zeros(2), N)) is not None and dock._admissible(p, np.zeros(2), 1.0)]
        assert plan is not None and plan.steps == lengths[0]


def test_a_state_too_fast_for_the_inputs_cannot_dock_within_the_horizon(double):
    # 2 m/s with inputs of at most 1 m/s^2 needs 2 s to stop: not within a 1 s horizon
    plan, tried = problem(double, horizon=10).plan([0, 0, 2.0, 0], [0, 0], [0, 0], 5.0)
    assert plan is None and tried == 0  # the linearisation (exact here) admits no length: nothing is tried


def test_docking_never_leaves_the_radius(double):
    x0 = np.array([0.0, 0.0, 0.5, 0.0])  # moving away from the centre: it must overshoot and come back
    wide, _ = problem(double).plan(x0, [0, 0], [0, 0], 5.0)
    assert wide is not None
    reach = float(np.max(np.linalg.norm(wide.x[:, :2], axis=1)))
    assert reach > 0.125  # stopping from 0.5 m/s at 1 m/s^2 takes 0.125 m at least
    narrow, _ = problem(double).plan(x0, [0, 0], [0, 0], 0.9 * reach)
    # within the narrower radius a plan is found only if it keeps to it (here the loop tries again later)
    assert narrow is None or np.max(np.linalg.norm(narrow.x[:, :2], axis=1)) <= 0.9 * reach


def test_docking_on_the_papers_dynamics_needs_the_holding_input():
    m = load_mission(Path(__file__).resolve().parent.parent / "missions" / "paper-feasible.yaml")
    centre = np.array(m.region("R5").center)
    from tubeplan.control.dynamics import holding_input

    _, u_hold, _ = holding_input(m, centre, m.input)
    dock = problem(m, inputs=2.0, velocity=5.0)
    x0 = np.concatenate([centre + [0.1, -0.05], [0.1, 0.1]])
    plan, _ = dock.plan(x0, centre, u_hold, 0.3)
    assert plan is not None
    xs = simulate(m, x0, plan.u)
    assert np.max(np.abs(xs[-1] - np.concatenate([centre, [0, 0]]))) < 1e-12
    # and it stays there under the holding input: the centre is an equilibrium
    still = simulate(m, xs[-1], [u_hold] * 20)
    assert np.max(np.abs(still - still[0])) < 1e-9
