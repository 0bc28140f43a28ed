"""The closed loop of one transition: obstacle avoidance, the tube, Algorithm 1, rejections."""
from __future__ import annotations

import dataclasses
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from helpers import rest

from tubeplan.control.closedloop import simulate_dwell, simulate_transition
from tubeplan.control.dynamics import rk4_step
from tubeplan.control.missioncontext import build_context
from tubeplan.model.missionfile import load_mission

FIXTURES = Path(__file__).parent / "fixtures"


def test_goes_around_an_obstacle_on_the_straight_line(corridor):
    m = corridor.mission
    a, b, c = (np.array(m.region(i).center) for i in "ABC")
    # the straight segment A -> C passes through B
    s = np.linspace(0, 1, 201)[:, None]
    assert np.min(np.linalg.norm(a + s * (c - a) - b, axis=1)) < m.region("B").radius
    res = simulate_transition(corridor, rest(corridor, "A"), "A", "C")
    assert res.accepted, res.reason
    dist = np.linalg.norm(res.real[:, :2] - b, axis=1) - m.region("B").radius
    # the nominal plan keeps r + e_radius from B at its nodes; between nodes (0.1 s apart) the path
    # may cut the grown obstacle by its sagitta (~1e-3 here), and the real state differs from the
    # nominal one by at most the measured deviation
    assert dist.min() >= m.robot.radius + corridor.tube.e_radius - 2e-3 - res.margins.max_e_deviation
    assert res.margins.min_obstacle_clearance == pytest.approx(dist.min() - m.robot.radius, abs=1e-12)
    assert res.ended_inside_target


def test_a_move_ends_docked_at_rest_at_the_centre_on_the_sampling_grid(corridor):
    res = simulate_transition(corridor, rest(corridor, "A"), "A", "D")
    assert res.accepted, res.reason
    S = corridor.substeps
    # exactly steps x h, h the decimal the mission states (0.1 is 1/10, not the nearest double)
    assert res.duration == res.steps * Fraction(1, 10) and isinstance(res.duration, Fraction)
    assert not corridor.mission.nmpc.nominal_reset
    m = corridor.mission
    centre = np.array(m.region("D").center)
    inner = m.region("D").radius - m.robot.radius - corridor.tube.e_radius
    # docking is tried from the first sampling time at which the grown ball lies inside D
    first = next(k for k in range(1, res.steps + 1) if np.linalg.norm(res.nominal[k * S, :2] - centre) <= inner)
    assert res.settled >= first and res.dock_steps > 0 and res.steps == res.settled + res.dock_steps
    # the move ends with the nominal at rest at the centre, and not before
    rest_state = np.concatenate([centre, [0, 0]])
    assert np.max(np.abs(res.nominal[-1] - rest_state)) < 1e-12
    assert np.max(np.abs(res.nominal[(res.steps - 1) * S] - rest_state)) > 1e-6
    assert res.entry_offset is not None and res.entry_offset < 1e-9
    # so Algorithm 1's test holds at the end, with room to spare
    eps = m.nmpc.terminal_epsilon
    assert np.linalg.norm(res.nominal[-1, :2] - centre) <= eps / math.sqrt(np.linalg.eigvalsh(corridor.P["D"]).min())
    assert res.t[-1] == pytest.approx(res.duration)


def test_without_disturbance_real_and_nominal_coincide(corridor):
    res = simulate_transition(corridor, rest(corridor, "D"), "D", "C", disturbance="none")
    assert res.accepted, res.reason
    assert res.margins.max_e_deviation < 1e-9 and res.margins.max_v_deviation < 1e-9


def test_disturbed_loop_stays_in_the_tube_and_inputs_in_the_box(corridor):
    res = simulate_transition(corridor, rest(corridor, "C"), "C", "A")
    assert res.accepted, res.reason
    assert 0 < res.margins.max_e_deviation <= corridor.tube.e_radius
    assert 0 < res.margins.max_v_deviation <= corridor.tube.v_radius
    lo, hi = np.array(corridor.mission.input.lower), np.array(corridor.mission.input.upper)
    assert np.all(res.inputs >= lo - 1e-12) and np.all(res.inputs <= hi + 1e-12)
    # the applied input is u_bar + kappa at the start of each substep (clipped), kappa = -k e - k e_v
    n, k = 2, corridor.tube.k
    assert np.array_equal(corridor.tube.gain, [[-k, 0, -k, 0], [0, -k, 0, -k]])
    e = res.real[:-1] - res.nominal[:-1]  # no reset: the nominal runs free, e is never zeroed
    expected = np.clip(res.nominal_inputs - k * e[:, :n] - k * e[:, n:], lo, hi)
    np.testing.assert_allclose(res.inputs, expected, atol=1e-9)


def test_nominal_reset_zeroes_the_error_at_every_sampling_time():
    m = load_mission(FIXTURES / "corridor.yaml")
    ctx = build_context(dataclasses.replace(m, nmpc=dataclasses.replace(m.nmpc, nominal_reset=True)), compile=False)
    res = simulate_transition(ctx, rest(ctx, "C"), "C", "A")
    assert res.accepted, res.reason
    S, n, k = ctx.substeps, 2, ctx.tube.k
    e = res.real[:-1] - res.nominal[:-1]
    e[::S] = 0.0  # at each t_k the nominal state is reset to the measured one
    lo, hi = np.array(m.input.lower), np.array(m.input.upper)
    expected = np.clip(res.nominal_inputs - k * e[:, :n] - k * e[:, n:], lo, hi)
    np.testing.assert_allclose(res.inputs, expected, atol=1e-9)


def test_lmi_feedback_is_the_gain_matrix_times_the_error():
    m = load_mission(FIXTURES / "five.yaml")
    ctx = build_context(m, compile=False)
    assert ctx.tube.certificate == "lmi"
    K = np.array(ctx.tube.gain)
    res = simulate_transition(ctx, rest(ctx, "A"), "A", "C")
    assert res.accepted, res.reason
    e = res.real[:-1] - res.nominal[:-1]
    lo, hi = np.array(m.input.lower), np.array(m.input.upper)
    np.testing.assert_allclose(res.inputs, np.clip(res.nominal_inputs + e @ K.T, lo, hi), atol=1e-9)
    assert 0 < res.margins.max_tube_ratio <= 1


def test_dwell_holds_inside_the_region(corridor):
    res = simulate_dwell(corridor, rest(corridor, "C"), "C", 1.0)
    assert res.accepted, res.reason
    assert res.duration == 1.0
    dist = np.linalg.norm(res.real[:, :2] - np.array(corridor.mission.region("C").center), axis=1)
    assert np.all(dist + corridor.mission.robot.radius <= corridor.mission.region("C").radius)


def test_paper_start_is_rejected_with_a_reason():
    m = load_mission(FIXTURES / "paper_given_tube.yaml")
    ctx = build_context(m, compile=False)
    start = np.r_[m.robot.initial_position, m.robot.initial_velocity]
    assert tuple(start[:2]) == (-3.8, 3.8)
    res = simulate_transition(ctx, start, "R1", "R3")
    assert not res.accepted
    assert res.duration is None
    # docs/method.md: with the paper's tube (radii 0.1/0.2, k = 3.5) the very first FHOCP is infeasible
    assert res.reason.startswith("FHOCP infeasible at t = 0 s"), res.reason


def test_without_nominal_reset_the_nominal_runs_free_inside_the_tube():
    text = (FIXTURES / "corridor.yaml").read_text().replace("max_transition_time: 15",
                                                             "max_transition_time: 15\n  nominal_reset: false")
    from tubeplan.model.missionfile import load_mission_text

    free = build_context(load_mission_text(text, "corridor"), compile=False)
    assert free.mission.nmpc.nominal_reset is False
    res = simulate_transition(free, rest(free, "A"), "A", "D")
    assert res.accepted, res.reason
    S = free.substeps
    # the nominal state is never reset: it is the nominal system driven by u_bar from the start
    phi = rk4_step(free.mission.dynamics.f_function(), 2, free.h, substeps=S)
    z = res.nominal[0].copy()
    for k in range(res.steps):
        z = np.array(phi(z, res.nominal_inputs[k * S])).ravel()
        np.testing.assert_allclose(res.nominal[(k + 1) * S], z, atol=1e-9)
    drift = np.linalg.norm(res.real[:, :2] - res.nominal[:, :2], axis=1)
    assert drift[-1] > 10 * drift[S]  # ... so the deviation accumulates (kept small by kappa)
    assert res.margins.max_e_deviation <= free.tube.e_radius


def test_each_disturbance_function_gets_its_own_step():
    # Monte Carlo trials hand the loop a fresh disturbance function each; an earlier one is freed
    # before the next is made, so its id is often reused (with this mission's context, all but a
    # few of the 40 below when steps were looked up by id): the step must follow the function itself
    import casadi as ca

    ctx = build_context(load_mission(FIXTURES / "five.yaml"), compile=False)

    def constant(c):
        t, chi, v, u = ca.SX.sym("t"), ca.SX.sym("chi", 2), ca.SX.sym("v", 2), ca.SX.sym("u", 2)
        return ca.Function("d", [t, chi, v, u], [ca.DM([c, -c])])

    z = np.r_[rest(ctx, "A"), rest(ctx, "A")]
    ends = []
    for i in range(40):
        out = ctx.step_function(constant(0.01 * (i + 1)))(z=z, u_bar=np.zeros(2), t0=0.0)
        ends.append(out["Z"].reshape(-1, 8)[-1, 2:4].copy())  # the real velocity after one interval
    speeds = [float(e[0]) for e in ends]
    assert all(a < b for a, b in zip(speeds, speeds[1:]))  # a larger push gives a larger velocity


@pytest.mark.slow
def test_compiled_solver_gives_the_same_transition():
    m = load_mission(FIXTURES / "corridor.yaml")
    compiled = build_context(m, compile=True)
    plain = build_context(m, compile=False)
    assert compiled.solver.compiled
    a = simulate_transition(compiled, rest(compiled, "A"), "A", "C")
    b = simulate_transition(plain, rest(plain, "A"), "A", "C")
    assert a.accepted and b.accepted and a.duration == b.duration
    np.testing.assert_allclose(a.real, b.real, atol=1e-6)
