"""The closed loop as a step function: every way a loop stops, driven by fake FHOCP backends; the shared dynamics.

The fakes stand in for the solver only where a real one cannot be made to fail on cue: ``Failing``
wraps the real backend and reports chosen solves as failed; ``Constant`` returns a plan that holds
one input, so that the loop can be driven out of the tube, into a region, out of the workspace or
the velocity box. The real system, the tube's feedback and every certificate are the real ones.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from helpers import rest

from tubeplan.control.backends import FhocpBackend
from tubeplan.control.closedloop import Loop, simulate_dwell, simulate_transition
from tubeplan.control.dynamics import ball_inside, region_clearance, rk4, rk4_step
from tubeplan.control.fhocp import FhocpResult, WarmStart
from tubeplan.control.loopstate import Arrival, LoopState
from tubeplan.control.missioncontext import build_context
from tubeplan.core.tolerances import GEOMETRY_TOL, steps_covering, steps_within
from tubeplan.model.mission import Region
from tubeplan.model.missionfile import load_mission

FIXTURES = Path(__file__).parent / "fixtures"


class Failing:
    """The real backend, except that the solves ``fail(i)`` selects (0-based) report failure."""

    name = "failing"
    compiled = False

    def __init__(self, real, fail):
        self.real, self.fail, self.results = real, fail, []

    def solve(self, x0, target, u_ref, P, obstacles, warm=None):
        i = len(self.results)
        res = self.real.solve(x0, target, u_ref, P, obstacles, warm)
        if self.fail(i):
            res = dataclasses.replace(res, success=False, status="injected failure")
        self.results.append(res)
        return res

    def shift(self, result, x0):
        return self.real.shift(result, x0)


class Constant:
    """Every solve 'succeeds' with a plan that holds the input ``u`` over the horizon."""

    name = "constant"
    compiled = False

    def __init__(self, u, N):
        self.u, self.N, self.calls = np.asarray(u, float), N, 0

    def solve(self, x0, target, u_ref, P, obstacles, warm=None):
        self.calls += 1
        x0 = np.asarray(x0, float)
        return FhocpResult(True, "constant plan", np.tile(x0, (self.N + 1, 1)), np.tile(self.u, (self.N, 1)),
                           0.0, 0.0, 0, 0.0, self.name)

    def shift(self, result, x0):
        return WarmStart(np.zeros(0))


def with_(ctx, backend=None, **settings):
    """``ctx`` with another backend and some loop settings changed (the loop reads both from it)."""
    return dataclasses.replace(ctx, solver=backend or ctx.solver,
                               settings=dataclasses.replace(ctx.settings, **settings))


def test_the_fakes_follow_the_backend_protocol(corridor):
    assert isinstance(corridor.solver, FhocpBackend)
    assert isinstance(Failing(corridor.solver, bool), FhocpBackend)
    assert isinstance(Constant([0, 0], 3), FhocpBackend)


def test_failed_solves_are_replaced_by_the_tail_of_the_last_plan_and_counted(corridor):
    fake = Failing(corridor.solver, lambda i: i in (2, 3))
    res = simulate_transition(with_(corridor, fake), rest(corridor, "A"), "A", "C")
    assert res.accepted, res.reason
    # one solve per sampling time until Algorithm 1's test holds; the docking after it solves no FHOCP
    assert (res.solving.failures, res.solving.tail_steps, res.solving.solves) == (2, 2, res.settled)
    assert res.steps == res.settled + res.dock_steps
    assert res.stats()["failures"] == 2 and res.stats()["tail_steps"] == 2
    S, plan = corridor.substeps, fake.results[1]  # the last successful plan before the failures
    np.testing.assert_array_equal(res.nominal_inputs[2 * S], plan.u[1])
    np.testing.assert_array_equal(res.nominal_inputs[3 * S], plan.u[2])
    np.testing.assert_array_equal(res.nominal_inputs[4 * S], fake.results[4].u[0])  # a fresh plan again


@pytest.mark.parametrize("limit", [3, 5])
def test_too_many_failures_in_a_row_reject_the_pair(corridor, limit):
    ctx = with_(corridor, Failing(corridor.solver, lambda i: i >= 2), max_consecutive_failures=limit)
    res = simulate_transition(ctx, rest(corridor, "A"), "A", "C")
    assert not res.accepted and res.duration is None
    last = round((limit + 1) * corridor.h, 10)
    assert res.reason == f"FHOCP failed {limit} times in a row (last at t = {last:g} s: injected failure)"
    assert (res.solving.failures, res.solving.tail_steps, res.steps) == (limit, limit - 1, limit + 1)


def test_a_plan_whose_tail_runs_out_rejects_the_pair(corridor):
    ctx = with_(corridor, Failing(corridor.solver, lambda i: i >= 1), max_consecutive_failures=1000)
    res = simulate_transition(ctx, rest(corridor, "A"), "A", "C")
    N = corridor.ocp.N  # the first plan has N inputs: N - 1 of them replace failed solves
    assert res.reason == (f"FHOCP infeasible at t = {round(N * corridor.h, 10):g} s (injected failure) with no "
                          "earlier plan to fall back on")
    assert (res.solving.tail_steps, res.solving.failures, res.steps) == (N - 1, N, N)


def test_a_first_solve_that_fails_rejects_at_the_start(corridor):
    res = simulate_transition(with_(corridor, Failing(corridor.solver, lambda i: True)), rest(corridor, "A"), "A", "C")
    assert res.reason == "FHOCP infeasible at t = 0 s (injected failure) with no earlier plan to fall back on"
    assert res.steps == 0 and res.real.shape == (1, 4) and res.t.tolist() == [0.0]
    assert res.inputs.shape == (0, 2) and res.nominal_inputs.shape == (0, 2)


def test_leaving_the_tube_rejects_the_pair(corridor):
    # the nominal follows a plan the clipped real input cannot: the deviation outgrows the tube
    res = simulate_transition(with_(corridor, Constant([50.0, 0.0], corridor.ocp.N)), rest(corridor, "A"), "A", "C")
    assert res.reason.startswith("left the tube at t = 0.1 s: position deviation "), res.reason
    assert res.margins.max_tube_ratio > 1 and res.steps == 1


def test_a_diverging_simulation_is_rejected(corridor):
    t, chi, v, u = ca.SX.sym("t"), ca.SX.sym("chi", 2), ca.SX.sym("v", 2), ca.SX.sym("u", 2)
    nan = ca.Function("d", [t, chi, v, u], [ca.DM([np.nan, np.nan])])
    res = simulate_transition(corridor, rest(corridor, "A"), "A", "C", disturbance=nan)
    assert res.reason == "the simulation diverged at t = 0.1 s"


def test_the_velocity_box_is_enforced(corridor):
    # with no disturbance the real robot is the nominal one: the velocity box stops it, the tightened
    # box (2 - v_radius) first, on the nominal's continuous path
    up = corridor.ocp.input_bounds[1][1]
    res = simulate_transition(with_(corridor, Constant([0.0, up], corridor.ocp.N)), rest(corridor, "A"), "A", "C",
                              disturbance="none")
    tight = 2.0 - corridor.tube.v_radius
    k = math.ceil(tight / up / corridor.h - 1e-9)  # the interval in which v = up t passes the tightened bound
    excess = up * k * corridor.h - tight
    assert res.reason.startswith(f"the nominal velocity leaves the tightened velocity box by {excess:.3g} at t = ")
    assert res.steps == k and res.margins.max_velocity_excess == pytest.approx(excess, rel=1e-6)
    assert res.margins.max_tube_ratio == 0.0
    # without the criterion (as with nominal_reset) the real velocity box stops it, at the bound 2
    bare = dataclasses.replace(with_(corridor, Constant([0.0, up], corridor.ocp.N)), criterion=None)
    res = simulate_transition(bare, rest(corridor, "A"), "A", "C", disturbance="none")
    when = math.ceil(2.0 / up / corridor.h - 1e-9) * corridor.h  # v = up t reaches the bound 2
    assert res.reason == f"left the velocity box at t = {round(when, 10):g} s"


def test_a_move_past_max_transition_time_is_rejected(corridor):
    m = corridor.mission
    short = dataclasses.replace(corridor, mission=dataclasses.replace(
        m, nmpc=dataclasses.replace(m.nmpc, max_transition_time=1.0)), solver=Constant([0.0, 0.0], corridor.ocp.N))
    res = simulate_transition(short, rest(corridor, "A"), "A", "C")
    assert res.reason == ("not docked at rest at the centre of C after max_transition_time = 1 s (the nominal never "
                          "came within 0.35 of the centre)")
    assert res.steps == 10 and res.solving.solves == 10


def test_touching_a_region_outside_the_corridor_is_rejected(corridor):
    # with a corridor of width 0, B is no obstacle of A -> D's FHOCP; driving at it still rejects
    ctx = with_(corridor, Constant([0.5, 0.0], corridor.ocp.N), corridor=0.0)
    assert not ctx.obstacle_mask("A", "D").any() and corridor.obstacle_mask("A", "D")[1]
    res = simulate_transition(ctx, rest(corridor, "A"), "A", "D", disturbance="none")
    assert res.reason.startswith("touched region B (outside the FHOCP's obstacle corridor) at t = "), res.reason
    assert -GEOMETRY_TOL > res.margins.min_obstacle_clearance > -0.05


def test_leaving_the_workspace_is_rejected(corridor):
    res = simulate_transition(with_(corridor, Constant([-0.5, 0.0], corridor.ocp.N)), rest(corridor, "A"), "A", "C",
                              disturbance="none")
    assert res.reason.startswith("left the workspace at t = "), res.reason
    assert res.margins.min_workspace_clearance < -GEOMETRY_TOL


def test_a_dwell_must_keep_the_ball_inside_the_region(corridor):
    # an FHOCP-driven dwell (no docking: as with nominal_reset) whose plan pushes the robot out
    ctx = dataclasses.replace(with_(corridor, Constant([0.0, 1.0], corridor.ocp.N)), docking=None, criterion=None)
    res = simulate_dwell(ctx, rest(corridor, "C"), "C", 3.0, disturbance="none")
    # the ball (r = 0.1) leaves C (radius 0.5) once y = t^2 / 2 exceeds 0.4
    assert res.reason == f"could not stay inside C (at t = {round(math.ceil(math.sqrt(0.8) / 0.1) * 0.1, 10):g} s)"


def test_a_dwell_from_rest_at_the_centre_holds_it_there_without_solving(corridor):
    fake = Constant([0.0, 1.0], corridor.ocp.N)  # would push the robot out, if it were asked
    res = simulate_dwell(with_(corridor, fake), rest(corridor, "C"), "C", 3.0)
    assert res.accepted and res.duration == 3 and fake.calls == 0
    centre = np.concatenate([corridor.mission.region("C").center, [0, 0]])
    assert np.max(np.abs(res.nominal - centre)) < 1e-12  # the nominal rests at the centre throughout
    assert res.margins.max_tube_ratio <= 1 and res.ended_inside_target


def test_step_maps_a_frozen_state_to_the_next(corridor):
    goal = Arrival(corridor.terminal_radius("C"), 150, 15.0)
    loop = Loop(corridor, "A", "C", goal)
    s0 = loop.start(rest(corridor, "A"))
    s1 = loop.step(s0)
    assert (s0.k, s0.intervals, s0.plan) == (0, (), None)  # the old state is untouched
    assert s1.k == 1 and len(s1.intervals) == 1 and s1.plan.success and s1.running
    with pytest.raises(dataclasses.FrozenInstanceError):
        s1.k = 2
    np.testing.assert_array_equal(s1.z, s1.intervals[0].real[-1])
    end = loop.run(s1)
    assert isinstance(end, LoopState) and end.accepted
    whole = simulate_transition(corridor, rest(corridor, "A"), "A", "C")
    assert whole.steps == end.k
    np.testing.assert_array_equal(loop.result(end, rest(corridor, "A")).real, whole.real)


# ---------------------------------------------------------------------------------------------
# the shared dynamics


def test_rk4_integrates_cubics_exactly():
    # for z' = g(t), RK4 is Simpson's rule: exact for cubic g
    states = rk4(lambda z, t: 4 * t ** 3 - 2 * t, 0.0, 0.0, 0.25, 4)
    assert states[-1] == pytest.approx(1.0 ** 4 - 1.0 ** 2, abs=1e-15)
    assert len(states) == 5


def test_rk4_step_of_the_double_integrator_is_the_exact_discretisation():
    chi, v, u = ca.SX.sym("chi", 2), ca.SX.sym("v", 2), ca.SX.sym("u", 2)
    phi = rk4_step(ca.Function("f", [chi, v, u], [u]), 2, 0.3, substeps=3)
    x, w = np.array([0.5, -1.0, 2.0, 0.25]), np.array([-1.5, 0.75])
    h = 0.3
    exact = np.r_[x[:2] + h * x[2:] + h * h / 2 * w, x[2:] + h * w]
    np.testing.assert_allclose(np.array(phi(x, w)).ravel(), exact, rtol=0, atol=1e-15)


def test_ball_inside_is_the_one_containment_test():
    region = Region("R", (0.0, 0.0), 1.0, frozenset())
    r = 0.1
    xs = np.array([[0.9, 0.0], [0.9 + GEOMETRY_TOL / 2, 0.0], [0.9 + 2 * GEOMETRY_TOL, 0.0], [0.0, 0.5], [0.0, 0.95]])
    inside = ball_inside(xs, np.array([region.center]), np.array([region.radius]), r)[:, 0]
    assert inside.tolist() == [True, True, False, True, False]
    # away from the tolerance it agrees with the mission's own test and with the clearance
    for x, got in zip(xs[[0, 3, 4]], inside[[0, 3, 4]]):
        assert region.contains_ball(x, r) == got
    gap = region_clearance(xs, np.array([region.center]), np.array([region.radius]), r)[:, 0]
    assert np.array_equal(inside, gap <= -2 * r + GEOMETRY_TOL + 1e-15)


def test_grid_roundings_absorb_the_binary_representation_of_decimals():
    assert 0.3 / 0.1 < 3 and steps_within(0.3, 0.1) == 3
    assert 3 * 0.1 / 0.1 > 3 and steps_covering(3 * 0.1, 0.1) == 3  # a sum of three steps of 0.1
    assert steps_within(1.05, 0.1) == 10 and steps_covering(1.05, 0.1) == 11


def test_the_loop_follows_the_settings_it_is_given():
    from tubeplan.model.settings import LoopSettings

    m = load_mission(FIXTURES / "corridor.yaml")
    ctx = build_context(m, settings=LoopSettings(substeps=4, obstacle_slots=1), compile=False)
    assert (ctx.substeps, ctx.ocp.n_slots, ctx.settings.solver.backend) == (4, 1, m.nmpc.solver)
    res = simulate_transition(ctx, rest(ctx, "A"), "A", "C")
    assert res.accepted, res.reason
    assert len(res.t) == 4 * res.steps + 1 and res.inputs.shape == (4 * res.steps, 2)


@pytest.mark.parametrize("mission", ["corridor.yaml", "five.yaml"])  # a given tube and an LMI tube
def test_the_checks_of_an_interval_are_the_norms_and_clearances_they_stand_for(mission):
    from tubeplan.control.dynamics import workspace_clearance
    from tubeplan.control.loopstate import Interval, Margins

    ctx = build_context(load_mission(FIXTURES / mission), compile=False)
    ids = [r.id for r in ctx.mission.regions]
    loop = Loop(ctx, ids[0], ids[1], Arrival(0.1, 10, 1.0))
    rng = np.random.default_rng(7)
    n, r = ctx.mission.n, ctx.mission.robot.radius
    start = Margins(0.001, 0.002, 0.01, 5.0, 5.0)
    for _ in range(20):
        real = rng.normal(size=(ctx.substeps + 1, 2 * n))
        nominal = real + rng.normal(scale=rng.choice([1e-3, 1.0]), size=real.shape)
        interval = Interval(0.0, real, nominal, np.zeros((ctx.substeps, n)), np.zeros(n))
        margins, gaps = loop.measure(interval, start)
        clear = region_clearance(real[:, :n], loop.other_centers, loop.other_radii, r)
        np.testing.assert_array_equal(gaps, clear)
        assert margins == Margins(
            max(start.max_e_deviation, float(np.max(np.linalg.norm(real[:, :n] - nominal[:, :n], axis=1)))),
            max(start.max_v_deviation, float(np.max(np.linalg.norm(real[:, n:] - nominal[:, n:], axis=1)))),
            max(start.max_tube_ratio, float(np.max(ctx.tube.ratio(real - nominal)))),
            min(start.min_obstacle_clearance, float(clear.min())),
            min(start.min_workspace_clearance,
                float(workspace_clearance(real[:, :n], *loop.ws, r).min())))  # exactly, not approximately
