"""The bounds of tubeplan.control.motionbounds against independent oracles: a brute-force distance to a
segment, finely integrated trajectories of real missions, paths whose deviation from the chord is
known in closed form, and the analytic bounds of linear dynamics."""
from __future__ import annotations

import math
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from helpers import _HAND_BUILT
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeplan import load_mission
from tubeplan.control.motionbounds import (
    MotionBounds,
    chord_deviation,
    motion_bounds,
    path_box_clearance,
    path_region_clearance,
    velocity_box_excess,
)
from tubeplan.model.mission import Mission
from tubeplan.model.missionfile import load_mission_text
from tubeplan.model.teamfile import load_any_mission

ROOT = Path(__file__).parent.parent
MISSIONS = ROOT / "missions"
#: fine RK4 steps per coarse sample spacing
FINE = 1000
#: a fixed seed per case, so that every run integrates the same trajectories
SEEDS = {("paper-feasible", 0.01): 1, ("paper-feasible", 0.1): 2, ("patrol", 0.01): 3, ("patrol", 0.1): 4}


def _mission(f: str, workspace=((-4, -4), (4, 4)), velocity=((-4, -4), (4, 4)), inputs=((-2, -2), (2, 2))):
    """The hand-built test mission with dynamics ``f`` (a YAML list) and the given boxes."""
    text = (_HAND_BUILT.replace("f: [ux, uy]", f"f: {f}")
            .replace("workspace: {lower: [-5, -5], upper: [5, 5]}",
                     f"workspace: {{lower: {list(workspace[0])}, upper: {list(workspace[1])}}}")
            .replace("velocity: {lower: [-4, -4], upper: [4, 4]}",
                     f"velocity: {{lower: {list(velocity[0])}, upper: {list(velocity[1])}}}")
            .replace("input: {lower: [-2, -2], upper: [2, 2]}",
                     f"input: {{lower: {list(inputs[0])}, upper: {list(inputs[1])}}}")
            .replace("radius: 0.5, labels: []", "radius: 0.5, labels: [a]"))
    return load_mission_text(f"tubeplan: 1\nname: t\n{text}specification: \"F a\"\n")


# -- the distance to a segment ---------------------------------------------------------------


def _brute_distance(a, b, c, points=10_000, levels=3):
    """min over the segment a -> b of |p - c|, by dense sampling refined twice around the best sample.

    The distance along a segment is convex, so the minimiser lies within one spacing of the best
    sample; three levels of 10^4 samples leave a spacing of 4e-12 of the segment's length."""
    lo, hi = 0.0, 1.0
    for _ in range(levels):
        t = np.linspace(lo, hi, points)
        dist = np.linalg.norm(a[None, :] + t[:, None] * (b - a)[None, :] - c[None, :], axis=1)
        k = int(np.argmin(dist))
        best = float(dist[k])
        step = (hi - lo) / (points - 1)
        lo, hi = max(0.0, t[k] - step), min(1.0, t[k] + step)
    return best


_coord = st.floats(-10, 10, allow_nan=False)


@st.composite
def _segments_and_balls(draw):
    n = draw(st.integers(1, 3))
    S = draw(st.integers(1, 3))
    m = draw(st.integers(1, 3))
    chi = np.array(draw(st.lists(st.lists(_coord, min_size=n, max_size=n), min_size=S + 1, max_size=S + 1)))
    if draw(st.booleans()):  # a segment of length 0 (the robot at rest)
        chi[1] = chi[0]
    if draw(st.booleans()):  # a centre on a segment's line, where the distance can be 0
        chi_t = draw(st.floats(-0.5, 1.5))
        centers = np.array([chi[0] + chi_t * (chi[1] - chi[0])] * m)
    else:
        centers = np.array(draw(st.lists(st.lists(_coord, min_size=n, max_size=n), min_size=m, max_size=m)))
    radii = np.array(draw(st.lists(st.floats(0, 3), min_size=m, max_size=m)))
    return chi, centers, radii


@settings(max_examples=60, deadline=None)
@given(_segments_and_balls())
def test_chord_distance_equals_brute_force_and_is_never_above_it(case):
    chi, centers, radii = case
    clearance = path_region_clearance(chi, 0.1, 0.0, centers, radii, 0.0)
    assert clearance.shape == (len(chi) - 1, len(centers))
    for i in range(len(chi) - 1):
        for j in range(len(centers)):
            brute = _brute_distance(chi[i], chi[i + 1], centers[j]) - radii[j]
            assert abs(clearance[i, j] - brute) <= 1e-9
            assert clearance[i, j] <= brute  # a lower bound: the brute-force minimum is never below the true one


def test_chord_distance_cases_by_hand():
    chi = np.array([[0.0, 0.0], [2.0, 0.0]])
    centers = np.array([[1.0, 1.0], [-3.0, 4.0], [5.0, 4.0], [1.0, 0.0]])
    clearance = path_region_clearance(chi, 0.1, 0.0, centers, np.zeros(4), 0.0)[0]
    # the foot of the perpendicular inside the segment, beyond each end, on the segment
    np.testing.assert_allclose(clearance, [1.0, 5.0, 5.0, 0.0], rtol=0, atol=1e-12)  # less the rounding allowance
    assert np.all(clearance <= [1.0, 5.0, 5.0, 0.0])


# -- paths whose deviation from the chord is known exactly -------------------------------------


@pytest.mark.parametrize("a, dt", [(1.0, 1.0), (7.5, 0.1), (0.3, 0.01)])
def test_the_chord_correction_is_sharp(a, dt):
    """chi(t) = (t, -(a/2) t (dt - t)) has |chi''| = a and sags a dt^2/8 below its chord at the
    midpoint: the bound is attained, so the factor 1/8 can be neither smaller nor needlessly larger."""
    t = np.linspace(0.0, dt, 100_001)
    path = np.stack([t, -0.5 * a * t * (dt - t)], axis=1)
    coarse = path[[0, -1]]
    sag = a * dt ** 2 / 8
    # a ball below the chord, a box face below it, a velocity that bends below its box's floor
    centre, radius = np.array([[dt / 2, -1.0]]), np.array([0.25])
    true = float((np.linalg.norm(path - centre, axis=1) - radius[0]).min())
    bound = float(path_region_clearance(coarse, dt, a, centre, radius, 0.0)[0, 0])
    assert bound <= true <= bound + 1e-12 + 1e-9 * sag
    lower, upper = np.array([-10.0, -1.0]), np.array([10.0, 1.0])
    true_box = float(np.minimum(path - lower, upper - path).min())
    assert true_box == pytest.approx(1.0 - sag, abs=1e-12)
    bound_box = float(path_box_clearance(coarse, dt, a, lower, upper)[0])
    assert bound_box <= true_box <= bound_box + 1e-12
    v = path[:, 1:]  # read as a velocity with |v''| = a
    v_lower, v_upper = np.array([-0.0]), np.array([1.0])
    excess = float(velocity_box_excess(v[[0, -1]], dt, a, v_lower, v_upper)[0])
    true_excess = float((v_lower - v).max())
    assert excess >= true_excess >= excess - 1e-12
    assert chord_deviation(a, dt) == pytest.approx(sag, rel=1e-15)


# -- real trajectories of real missions --------------------------------------------------------


def _fine_step(mission, h):
    """One classical RK4 step of length h of chi' = v, v' = f(chi, v, u), u held, as a CasADi
    function accumulated over FINE steps (the trajectory at every fine step)."""
    n = mission.n
    f = mission.dynamics.f_function()
    x, u = ca.SX.sym("x", 2 * n), ca.SX.sym("u", n)
    rhs = lambda z: ca.vertcat(z[n:], f(z[:n], z[n:], u))
    k1 = rhs(x)
    k2 = rhs(x + h / 2 * k1)
    k3 = rhs(x + h / 2 * k2)
    k4 = rhs(x + h * k3)
    step = ca.Function("step", [x, u], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    return step.mapaccum(FINE)


def _trajectories(mission, dt, count, intervals, seed):
    """Finely integrated trajectories from random states in the inner half of the domain, with a
    random constant input in the input box on each sub-interval: ``(fine, inputs)`` per trajectory,
    ``fine`` of shape (intervals * FINE + 1, 2n), cut after the last sub-interval that stays in the
    domain (the premise of the bounds)."""
    rng = np.random.default_rng(seed)
    n = mission.n
    accumulated = _fine_step(mission, dt / FINE)
    lo = np.r_[mission.workspace.lower, mission.velocity.lower]
    hi = np.r_[mission.workspace.upper, mission.velocity.upper]
    u_lo, u_hi = np.array(mission.input.lower), np.array(mission.input.upper)
    out = []
    for _ in range(count):
        x = (lo + hi) / 2 + (hi - lo) / 4 * rng.uniform(-1, 1, 2 * n)
        fine = [x[None, :]]
        for _ in range(intervals):
            u = rng.uniform(u_lo, u_hi)
            piece = np.array(accumulated(fine[-1][-1], np.tile(u[:, None], FINE))).T
            if not np.all((lo <= piece) & (piece <= hi)):
                break
            fine.append(piece)
        if len(fine) > 1:
            out.append(np.concatenate(fine))
    return out


@pytest.mark.parametrize("name", ["paper-feasible", "patrol"])
@pytest.mark.parametrize("dt", [0.01, 0.1])
def test_bounds_hold_for_finely_integrated_trajectories(name, dt):
    mission = load_mission(MISSIONS / f"{name}.yaml")
    n = mission.n
    bounds = motion_bounds(mission)
    assert bounds.finite
    intervals = 12 if dt == 0.1 else 20
    trajectories = _trajectories(mission, dt, 6, intervals, seed=SEEDS[name, dt])
    centers = np.array([r.center for r in mission.regions])
    radii = np.array([r.radius for r in mission.regions])
    margin = mission.robot.radius
    w_lo, w_hi = np.array(mission.workspace.lower), np.array(mission.workspace.upper)
    v_lo, v_hi = np.array(mission.velocity.lower), np.array(mission.velocity.upper)
    corr = float(chord_deviation(bounds.accel, dt))
    jerk_corr = chord_deviation(np.array(bounds.jerk), dt)
    tested = 0
    for fine in trajectories:
        coarse = fine[::FINE]
        chi, v = coarse[:, :n], coarse[:, n:]
        region = path_region_clearance(chi, dt, bounds.accel, centers, radii, margin)
        box = path_box_clearance(chi, dt, bounds.accel, w_lo, w_hi)
        box_per_coordinate = path_box_clearance(chi, dt, bounds.f_max, w_lo, w_hi)
        excess = velocity_box_excess(v, dt, bounds.jerk, v_lo, v_hi)
        assert region.shape == (len(coarse) - 1, len(centers)) and box.shape == excess.shape == (len(coarse) - 1,)
        for i in range(len(coarse) - 1):
            piece = fine[i * FINE:(i + 1) * FINE + 1]
            p, q = piece[:, :n], piece[:, n:]
            true_region = (np.linalg.norm(p[:, None, :] - centers[None], axis=2) - radii - margin).min(axis=0)
            true_box = np.minimum(p - w_lo, w_hi - p).min()
            true_excess = np.maximum(q - v_hi, v_lo - q).max()
            # the RK4 solution stands in for the true one; its error is far below 1e-12 at these steps
            assert np.all(region[i] <= true_region + 1e-12)
            assert box_per_coordinate[i] <= true_box + 1e-12 and box[i] <= box_per_coordinate[i]
            assert excess[i] >= true_excess - 1e-12
            # and not vacuous: the chord is within the correction of the path, so the bound within twice it
            assert np.all(true_region - region[i] <= 2 * corr + 1e-12)
            assert true_box - box[i] <= 2 * corr + 1e-12
            assert excess[i] - true_excess <= 2 * jerk_corr.max() + 1e-12
            tested += 1
    assert tested >= 30, tested  # enough sub-intervals stayed in the domain to test something


@pytest.mark.parametrize("name, accel", [("paper-feasible", 12.6145), ("patrol", 3.6770)])
def test_the_correction_is_small_at_fine_sampling(name, accel):
    """At dt = 0.01 the path's deviation from the chord is at most accel * 1e-4 / 8: 1.6e-4 on
    paper-feasible (|f| up to about 8.4 and 9.4, x^2 and y^2 at the workspace's corners) and 4.6e-5 on
    patrol (|u| + 0.5 |v| + 0.1 = 2.6 per coordinate), below the 1e-3 that would matter next to
    regions 0.42 to 0.7 in radius."""
    bounds = motion_bounds(load_mission(MISSIONS / f"{name}.yaml"))
    assert bounds.accel == pytest.approx(accel, abs=1e-4)
    assert float(chord_deviation(bounds.accel, 0.01)) < 1e-3
    assert float(chord_deviation(bounds.accel, 0.01)) == pytest.approx(accel * 1e-4 / 8, rel=1e-4)


# -- motion_bounds against analytic figures ----------------------------------------------------


def _above(value, exact):
    return exact <= value <= exact * (1 + 1e-12)


def test_linear_dynamics_give_the_analytic_bounds():
    # |ux - 0.5 vx| <= 1.5 + 0.5 * 3 = 3 (at ux = -1.5, vx = 3); |uy - 0.5 vy| <= 2 + 0.5 * 1 = 2.5
    mission = _mission("[ux - 0.5*vx, uy - 0.5*vy]", velocity=((-2, -1), (3, 1)), inputs=((-1.5, -0.5), (1, 2)))
    bounds = motion_bounds(mission)
    assert isinstance(bounds, MotionBounds) and bounds.finite and bounds.reasons == ()
    assert bounds.v_max == (3.0, 1.0)
    assert _above(bounds.f_max[0], 3.0) and _above(bounds.f_max[1], 2.5)
    assert _above(bounds.accel, math.sqrt(3.0 ** 2 + 2.5 ** 2))
    # d/dt (u - 0.5 v) = -0.5 v' = -0.5 f
    assert _above(bounds.jerk[0], 0.5 * 3.0) and _above(bounds.jerk[1], 0.5 * 2.5)
    assert bounds.boxes >= 2


def test_position_coupling_enters_the_jerk_through_the_speed():
    # d/dt (ux + 0.2 y) = 0.2 vy, |vy| <= 1.5; d/dt uy = 0
    mission = _mission("[ux + 0.2*y, uy]", velocity=((-1, -1.5), (1, 1)))
    bounds = motion_bounds(mission)
    assert _above(bounds.f_max[0], 2.0 + 0.8) and bounds.f_max[1] == 2.0
    assert _above(bounds.jerk[0], 0.2 * 1.5) and bounds.jerk[1] == 0.0


def test_motion_bounds_is_fast_on_the_shipped_missions():
    paths = sorted(MISSIONS.glob("*.yaml")) + sorted((ROOT / "benchmarks" / "missions").glob("*.yaml"))
    assert len(paths) >= 8
    for path in paths:
        loaded = load_any_mission(path)
        for mission in [loaded] if isinstance(loaded, Mission) else [r.mission for r in loaded.robots]:
            start = time.perf_counter()
            bounds = motion_bounds(mission)
            assert time.perf_counter() - start < 0.5, path
            assert bounds.finite, path


def test_an_undefined_f_has_no_bound_and_says_why():
    bounds = motion_bounds(_mission("[log(x) + ux, uy]"))
    assert not bounds.finite and bounds.accel == math.inf and bounds.f_max[0] == math.inf
    assert bounds.f_max[1] == 2.0
    assert any("log" in reason for reason in bounds.reasons)
    chi = np.zeros((3, 2))
    assert np.all(path_region_clearance(chi, 0.1, bounds.accel, np.ones((2, 2)), np.full(2, 0.1), 0.1) == -math.inf)
    assert np.all(path_box_clearance(chi, 0.1, bounds.accel, -np.ones(2), np.ones(2)) == -math.inf)
    assert np.all(velocity_box_excess(chi, 0.1, bounds.jerk, -np.ones(2), np.ones(2)) == math.inf)


def test_a_branch_cut_leaves_the_acceleration_bounded_but_not_the_jerk():
    bounds = motion_bounds(_mission("['ux + abs(vx)', 'uy*atan2(y, x)']"))
    assert math.isfinite(bounds.accel) and bounds.jerk[1] == math.inf and not bounds.finite
    assert _above(bounds.jerk[0], 1.0 * 6.0)  # Clarke's gradient of abs times |vx'| <= 2 + 4
    assert any("atan2" in reason for reason in bounds.reasons)


# -- edge cases --------------------------------------------------------------------------------


def test_one_sample_and_no_balls():
    one = np.array([[0.5, -0.5]])
    assert path_region_clearance(one, 0.1, 1.0, np.ones((3, 2)), np.ones(3), 0.0).shape == (0, 3)
    assert path_box_clearance(one, 0.1, 1.0, -np.ones(2), np.ones(2)).shape == (0,)
    assert velocity_box_excess(one, 0.1, (1.0, 1.0), -np.ones(2), np.ones(2)).shape == (0,)
    chi = np.zeros((4, 2))
    assert path_region_clearance(chi, 0.1, 1.0, np.zeros((0, 2)), np.zeros(0), 0.0).shape == (3, 0)


def test_constant_samples_move_by_exactly_the_correction():
    chi = np.full((3, 2), 0.25)
    box = path_box_clearance(chi, 0.2, (1.0, 2.0), np.zeros(2), np.ones(2))
    assert np.all(box <= 0.25 - 2.0 * 0.04 / 8) and np.all(box >= 0.25 - 2.0 * 0.04 / 8 - 1e-15)
    excess = velocity_box_excess(chi, 0.2, 0.0, np.zeros(2), np.ones(2))
    assert np.all(excess >= -0.25) and np.all(excess <= -0.25 + 1e-15)


@pytest.mark.parametrize("call", [
    lambda: path_region_clearance(np.zeros((2, 2)), 0.0, 1.0, np.zeros((1, 2)), np.ones(1), 0.0),
    lambda: path_region_clearance(np.zeros((2, 2)), 0.1, -1.0, np.zeros((1, 2)), np.ones(1), 0.0),
    lambda: path_region_clearance(np.zeros((2, 2)), 0.1, (1.0, 1.0), np.zeros((1, 2)), np.ones(1), 0.0),
    lambda: path_region_clearance(np.zeros((2, 2)), 0.1, 1.0, np.zeros((1, 2)), np.ones(2), 0.0),
    lambda: path_region_clearance(np.zeros((0, 2)), 0.1, 1.0, np.zeros((1, 2)), np.ones(1), 0.0),
    lambda: path_box_clearance(np.zeros((2, 2)), math.nan, 1.0, np.zeros(2), np.ones(2)),
    lambda: path_box_clearance(np.zeros((2, 2)), 0.1, (1.0, 1.0, 1.0), np.zeros(2), np.ones(2)),
    lambda: path_box_clearance(np.zeros((2, 2)), 0.1, 1.0, np.zeros(3), np.ones(2)),
    lambda: velocity_box_excess(np.zeros(2), 0.1, 1.0, np.zeros(2), np.ones(2)),
    lambda: velocity_box_excess(np.zeros((2, 2)), 0.1, math.nan, np.zeros(2), np.ones(2)),
])
def test_malformed_arguments_are_refused(call):
    with pytest.raises(ValueError):
        call()
