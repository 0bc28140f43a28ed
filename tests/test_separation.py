"""The separation between robots (tubeplan.control.separation) against closed forms and brute force.

The oracles: closest approaches worked out by hand, dense sampling of the very paths the bounds are
about (piecewise-linear ones interpolated exactly, curved ones evaluated from their formula), the
least over all pairs by exhaustion, and the conflict intervals' ends solved by hand."""
from __future__ import annotations

import math
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeplan.control.motionbounds import MotionBounds
from tubeplan.control.separation import (
    closest_approach,
    first_conflict,
    pair_conflicts,
    pair_separation,
    team_conflicts,
    team_separation,
    timed_path,
    trajectory_path,
)
from tubeplan.model.wts import Trajectory

ROOT = Path(__file__).resolve().parent.parent
#: what the bounds may differ from the exact value by (their rounding allowance is far below)
ROUND = 1e-9


def _at(path, t):
    """The piecewise-linear path at times ``t``, resting before its first sample and after its last."""
    return np.column_stack([np.interp(t, path.t, path.x[:, c]) for c in range(path.n)])


def _dense_distance(a, b, lo, hi, points=20_001):
    t = np.union1d(np.linspace(lo, hi, points), np.concatenate((a.t, b.t)))
    t = t[(t >= lo) & (t <= hi)]
    return t, np.linalg.norm(_at(a, t) - _at(b, t), axis=1)


# -- the closed form -----------------------------------------------------------------------------


@pytest.mark.parametrize("dp, dv, duration, distance, s", [
    ([2.0, 0.0], [-2.0, 0.0], 2.0, 0.0, 1.0),               # head-on, meeting half-way
    ([-1.0, 2.0], [1.0, -1.0], 2.0, math.sqrt(0.5), 1.5),   # crossing at right angles, one late
    ([0.0, 1.0], [0.0, 0.0], 5.0, 1.0, 0.0),                 # parallel: the same velocity
    ([3.0, 4.0], [-1.0, 0.0], 1.0, math.hypot(2.0, 4.0), 1.0),  # closest after the interval: its end
    ([3.0, 4.0], [1.0, 0.0], 1.0, 5.0, 0.0),                 # moving apart: its start
    ([1.0], [-1.0], 3.0, 0.0, 1.0),                          # one dimension
    ([1.0, 1.0, 1.0], [-1.0, -1.0, 0.0], 4.0, 1.0, 1.0),     # three dimensions
])
def test_closest_approach_by_hand(dp, dv, duration, distance, s):
    d, when = closest_approach(dp, dv, duration)
    assert float(d) == pytest.approx(distance, abs=1e-15)
    assert float(when) == pytest.approx(s, abs=1e-15)


def test_closest_approach_is_vectorised():
    dp = np.array([[2.0, 0.0], [0.0, 1.0]])
    dv = np.array([[-2.0, 0.0], [0.0, 0.0]])
    d, s = closest_approach(dp, dv, np.array([2.0, 3.0]))
    np.testing.assert_allclose(d, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(s, [1.0, 0.0], atol=1e-15)


def _line(t0, t1, x0, x1, **kw):
    return timed_path([t0, t1], [x0, x1], **kw)


def test_head_on():
    a = _line(0, 2, [-1, 0], [1, 0], radius=0.1)
    b = _line(0, 2, [1, 0], [-1, 0], radius=0.2)
    sep = pair_separation(a, b)
    assert sep.distance.lower == 0.0 and sep.distance.upper <= ROUND and sep.distance.time == pytest.approx(1.0)
    assert sep.free.lower <= -0.3 <= sep.free.upper and sep.free.upper - sep.free.lower <= ROUND


def test_crossing_at_right_angles_one_late():
    a = _line(0, 2, [-1, 0], [1, 0])
    b = _line(0, 2, [0, -2], [0, 0])
    sep = pair_separation(a, b)
    assert sep.distance.lower <= math.sqrt(0.5) <= sep.distance.upper
    assert sep.distance.upper - sep.distance.lower <= ROUND
    assert sep.distance.time == pytest.approx(1.5, abs=1e-12)


def test_parallel_paths_keep_their_distance():
    a = timed_path([0, 1, 3], [[0, 0], [1, 0], [3, 0]], radius=0.25)
    b = timed_path([0, 2, 3], [[0, 1], [2, 1], [3, 1]], radius=0.25)
    sep = pair_separation(a, b)
    assert sep.free.lower == pytest.approx(0.5, abs=ROUND) and sep.free.lower <= 0.5 <= sep.free.upper


def test_one_at_rest():
    a = timed_path([0], [[0, 1]], radius=0.3)                 # one sample: at rest throughout
    b = _line(0, 4, [-2, 0], [2, 0], radius=0.2)
    sep = pair_separation(a, b)
    assert sep.free.lower <= 0.5 <= sep.free.upper and sep.free.upper - sep.free.lower <= ROUND
    assert sep.free.time == pytest.approx(2.0, abs=1e-12)


def test_passing_exactly_at_the_boundary():
    a = timed_path([0], [[0, 1]], radius=0.5)
    b = _line(0, 4, [-2, 0], [2, 0], radius=0.5)
    sep = pair_separation(a, b)
    assert sep.free.lower <= 0.0 <= sep.free.upper and max(-sep.free.lower, sep.free.upper) <= ROUND
    assert pair_conflicts(a, b) == []                         # touching is clear within GEOMETRY_TOL
    strict = pair_conflicts(a, b, tolerance=0.0)              # but not provably clear
    assert len(strict) == 1
    start, end, clearance, when = strict[0]
    assert start <= 2.0 <= end and end - start <= 1e-6 and -ROUND <= clearance <= 0.0


def test_robots_rest_before_and_after_their_samples():
    # a waits at the origin until t = 2, then leaves; b passes it at t = 1, half a unit off
    a = timed_path([2, 3], [[0, 0], [0, -3]])
    b = _line(0, 2, [-1, 0.5], [1, 0.5])
    sep = pair_separation(a, b)
    assert sep.distance.lower <= 0.5 <= sep.distance.upper and sep.distance.time == pytest.approx(1.0)
    # after its last sample b rests at (1, 0.5): a window after both paths sees rest only
    later = pair_separation(a, b, (5.0, 6.0))
    assert later.distance.lower == pytest.approx(math.hypot(1.0, 3.5), abs=ROUND)
    instant = pair_separation(a, b, (1.0, 1.0))
    assert instant.distance.lower == pytest.approx(0.5, abs=ROUND) and instant.distance.time == 1.0


# -- the brute-force oracle ----------------------------------------------------------------------

_coord = st.floats(-5, 5, allow_nan=False)


@st.composite
def _linear_path(draw, n, radius=0.0):
    k = draw(st.integers(1, 8))
    gaps = draw(st.lists(st.floats(0.05, 2.0), min_size=k, max_size=k))
    t0 = draw(st.floats(-1.0, 2.0))
    t = t0 + np.concatenate(([0.0], np.cumsum(gaps[:-1])))
    x = np.array(draw(st.lists(st.lists(_coord, min_size=n, max_size=n), min_size=k, max_size=k)))
    if k > 1 and draw(st.booleans()):                         # a stretch at rest
        x[1] = x[0]
    tube = draw(st.one_of(st.floats(0, 0.5), st.lists(st.floats(0, 0.5), min_size=k, max_size=k)))
    return timed_path(t, x, radius=draw(st.floats(0, 0.5)) if radius is None else radius, tube=tube)


@st.composite
def _linear_pair(draw):
    n = draw(st.integers(1, 3))
    a, b = draw(_linear_path(n, None)), draw(_linear_path(n, None))
    if draw(st.booleans()):                                   # b through a's position at some time: d = 0
        s = draw(st.floats(a.t[0], a.t[-1]))
        t = np.union1d(b.t, [s])
        x = _at(b, t)
        x[int(np.searchsorted(t, s))] = _at(a, [s])[0]
        b = timed_path(t, x, radius=b.radius, tube=np.interp(t, b.t, b.tube))
    return a, b


def _lipschitz(a, b):
    """A bound on how fast the distance between two piecewise-linear paths changes."""
    speed = lambda p: max((np.linalg.norm(np.diff(p.x, axis=0), axis=1) / np.diff(p.t)).max(initial=0.0), 0.0)
    return speed(a) + speed(b)


@settings(max_examples=150, deadline=None)
@given(_linear_pair())
def test_linear_paths_against_dense_sampling(pair):
    a, b = pair
    sep = pair_separation(a, b)
    lo, hi = min(a.t[0], b.t[0]), max(a.t[-1], b.t[-1])
    t, d = _dense_distance(a, b, lo, hi)
    spacing = float(np.diff(t).max(initial=0.0))
    assert sep.distance.lower <= d.min()                      # never above a distance the paths reach
    assert sep.distance.upper >= d.min() - _lipschitz(a, b) * spacing / 2 - ROUND  # never below the least
    assert sep.distance.upper - sep.distance.lower <= ROUND   # piecewise linear: exact to rounding
    attained = np.linalg.norm(_at(a, [sep.distance.time]) - _at(b, [sep.distance.time]))
    assert attained == pytest.approx(sep.distance.upper, abs=ROUND)  # ... at the time it gives
    r = a.radius + b.radius
    assert sep.free.lower == pytest.approx(sep.distance.lower - r, abs=ROUND)
    tube_a = np.interp(t, a.t, a.tube)                       # one tube between its end values
    tube_b = np.interp(t, b.t, b.tube)
    assert sep.tubed.lower <= (d - r - tube_a - tube_b).min()


def _circle(radius, omega, phase, centre):
    """A point going round a circle, ``|x'| = radius omega``, ``|x''| = radius omega^2``."""
    return lambda t: np.column_stack([centre[0] + radius * np.cos(omega * t + phase),
                                      centre[1] + radius * np.sin(omega * t + phase)])


@settings(max_examples=50, deadline=None)
@given(st.floats(0.2, 2.0), st.floats(0.3, 3.0), st.floats(0, 6.3), st.floats(-3, 3), st.floats(-3, 3),
       st.integers(3, 40), st.integers(3, 40), st.sampled_from(["accel", "speed", "both"]))
def test_curved_paths_stay_within_their_bounds(radius, omega, phase, cx, cy, ka, kb, bound):
    curve_a = _circle(radius, omega, phase, (cx, cy))
    curve_b = _circle(1.0, 1.0, 0.0, (0.0, 0.0))
    ta, tb = np.linspace(0, 5, ka), np.sort(np.linspace(0.3, 4.7, kb) + 0.01 * np.sin(np.arange(kb)))
    kw = lambda r, w: {"accel": r * w * w} if bound == "accel" else (
        {"speed": r * w} if bound == "speed" else {"accel": r * w * w, "speed": r * w})
    a = timed_path(ta, curve_a(ta), **kw(radius, omega))
    b = timed_path(tb, curve_b(tb), **kw(1.0, 1.0))
    assert not a.linear
    sep = pair_separation(a, b, (0.0, 5.0))
    t = np.linspace(0, 5, 100_001)
    xb = curve_b(np.clip(t, tb[0], tb[-1]))                   # at rest outside its samples
    d = np.linalg.norm(curve_a(t) - xb, axis=1)
    spacing = t[1] - t[0]
    lipschitz = radius * omega + 1.0
    assert sep.distance.lower <= d.min() + ROUND
    assert sep.distance.upper >= d.min() - lipschitz * spacing / 2 - ROUND


def test_the_speed_stray_and_the_motion_bounds():
    t = np.array([0.0, 0.5, 1.5])
    x = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    p = timed_path(t, x, speed=2.0)
    np.testing.assert_allclose(p.stray, [0.5, 1.0], rtol=1e-15)              # speed h / 2
    assert np.all(p.stray >= [0.5, 1.0])
    q = timed_path(t, x, accel=4.0)
    np.testing.assert_allclose(q.stray, [0.125, 0.5], rtol=1e-15)            # accel h^2 / 8
    motion = MotionBounds(accel=4.0, jerk=(0.0, 0.0), f_max=(4.0, 4.0), v_max=(1.2, 1.6), boxes=0)
    m = timed_path(t, x, motion=motion)                                      # speed |(1.2, 1.6)| = 2
    np.testing.assert_allclose(m.stray, [0.125, 0.5], rtol=1e-15)            # the lesser of the two
    with pytest.raises(ValueError, match="speed"):
        timed_path(t, x, speed=1.0)                                          # 1 apart in 0.5 s


def test_a_path_that_uses_its_whole_stray_is_within_the_bound():
    """Out and back at full speed: at the middle the robot is ``v h / 2`` off its (zero) chord."""
    v, h = 2.0, 1.0
    a = timed_path([0.0, h], [[0.0, 0.0], [0.0, 0.0]], speed=v)
    b = timed_path([0.0], [[v * h / 2, 0.0]])                 # exactly where a gets to at h / 2
    sep = pair_separation(a, b)
    assert sep.distance.lower <= 0.0 <= sep.distance.upper
    assert sep.distance.lower == 0.0                          # the bound is met: the true least is 0
    assert sep.distance.upper == pytest.approx(v * h / 2, abs=ROUND)  # attained at a's samples


# -- tubes ---------------------------------------------------------------------------------------


def test_constant_tubes_subtract():
    a = _line(0, 2, [-1, 0], [1, 0], radius=0.1, tube=0.05)
    b = timed_path([0], [[0, 1]], radius=0.2, tube=0.15)
    sep = pair_separation(a, b)
    assert sep.free.lower == pytest.approx(0.7, abs=ROUND)
    assert sep.tubed.lower == pytest.approx(0.5, abs=ROUND) and sep.tubed.upper == pytest.approx(0.5, abs=ROUND)


def test_a_tube_per_sample_is_bounded_by_its_end_values():
    # closest at t = 1, between a's samples whose tube is 0.3 and 0.1: [d - r - 0.3, d - r - 0.1]
    a = _line(0, 2, [-1, 0], [1, 0], tube=[0.3, 0.1])
    b = timed_path([0], [[0, 1]])
    sep = pair_separation(a, b)
    assert sep.tubed.lower == pytest.approx(0.7, abs=ROUND) and sep.tubed.upper == pytest.approx(0.9, abs=ROUND)
    # closest at a sample, where the tube is known: exact
    c = timed_path([0, 1, 2], [[-1, 0], [0, 0], [1, 0]], tube=[0.3, 0.2, 0.1])
    at_sample = pair_separation(c, b)
    assert at_sample.tubed.upper == pytest.approx(0.8, abs=ROUND)
    assert at_sample.tubed.lower == pytest.approx(0.7, abs=ROUND)         # within reach of 0.3 nearby


# -- teams ---------------------------------------------------------------------------------------


@st.composite
def _team(draw):
    n = draw(st.integers(1, 3))
    count = draw(st.integers(2, 6))
    paths = [draw(_linear_path(n, None)) for _ in range(count)]
    return [timed_path(p.t, p.x, radius=p.radius, tube=p.tube, robot=f"r{i}") for i, p in enumerate(paths)]


@settings(max_examples=60, deadline=None)
@given(_team())
def test_the_least_pair_is_that_of_exhaustion(paths):
    every = {(i, j): pair_separation(paths[i], paths[j], (min(p.t[0] for p in paths), max(p.t[-1] for p in paths)))
             for i in range(len(paths)) for j in range(i + 1, len(paths))}
    for prune in (False, True):
        team = team_separation(paths, prune=prune)
        for kind in ("free", "tubed"):
            least = min(getattr(s, kind).lower for s in every.values())
            got = getattr(team, kind)
            assert got.lower == pytest.approx(least, abs=ROUND)
            assert getattr(every[got.pair], kind).lower == pytest.approx(least, abs=ROUND)
            assert got.upper == pytest.approx(min(getattr(s, kind).upper for s in every.values()), abs=ROUND)
            assert got.robots == (f"r{got.pair[0]}", f"r{got.pair[1]}")


def test_a_long_team_prunes_and_agrees():
    rng = np.random.default_rng(7)
    t = np.linspace(0, 100, 2001)
    paths = [timed_path(t, np.cumsum(rng.normal(0, 0.05, (len(t), 2)), axis=0) + [3 * i, 0], radius=0.2, tube=0.1)
             for i in range(6)]
    pruned, full = team_separation(paths), team_separation(paths, prune=False)
    assert pruned.tubed.pair == full.tubed.pair and pruned.free.pair == full.free.pair
    assert pruned.tubed.lower == pytest.approx(full.tubed.lower, abs=ROUND)
    assert pruned.free.upper == pytest.approx(full.free.upper, abs=ROUND)
    assert len(pruned.pairs) < len(full.pairs)                # far-apart pairs were never checked in full


def test_a_team_needs_two_robots_of_one_dimension():
    with pytest.raises(ValueError, match="two"):
        team_separation([timed_path([0], [[0, 0]])])
    with pytest.raises(ValueError, match="dimension"):
        team_separation([timed_path([0], [[0, 0]]), timed_path([0], [[0]])])


# -- conflicts -----------------------------------------------------------------------------------


def test_a_head_on_conflict_spans_the_closed_form_interval():
    # relative distance 2 |t - 1|, reach 0.1 + 0.2 + 0.05 + 0.05 = 0.4: conflict on (0.8, 1.2)
    t = np.linspace(0, 2, 41)                                  # many samples: one interval across them
    a = timed_path(t, np.column_stack([-1 + t, 0 * t]), radius=0.1, tube=0.05, robot="a")
    b = timed_path([0, 2], [[1, 0], [-1, 0]], radius=0.2, tube=0.05, robot="b")
    (start, end, clearance, when), = pair_conflicts(a, b)
    assert start == pytest.approx(0.8, abs=1e-8) and end == pytest.approx(1.2, abs=1e-8)
    assert start <= 0.8 + 1e-9 / 2 and clearance == pytest.approx(-0.4, abs=ROUND) and when == pytest.approx(1.0)
    found = first_conflict([a, b])
    assert found is not None and found.robots == ("a", "b") and found.pair == (0, 1)
    assert (found.start, found.end) == pytest.approx((start, end), abs=1e-12)


def test_two_meetings_give_two_conflicts_and_the_first_comes_first():
    a = timed_path([0, 2, 4], [[-1, 0], [1, 0], [-1, 0]], radius=0.1)   # out and back
    b = timed_path([0], [[0, 0]], radius=0.1)                           # waits in the way
    c = timed_path([0], [[0, 5]], radius=0.1)                           # far away
    hits = pair_conflicts(a, b)
    assert [(round(s, 6), round(e, 6)) for s, e, _, _ in hits] == [(0.8, 1.2), (2.8, 3.2)]
    assert [k.pair for k in team_conflicts([a, b, c])] == [(0, 1)]
    assert pair_conflicts(a, c) == [] and first_conflict([a, c]) is None


@settings(max_examples=100, deadline=None)
@given(_linear_pair())
def test_every_overlap_lies_in_a_conflict(pair):
    a, b = pair
    lo, hi = min(a.t[0], b.t[0]), max(a.t[-1], b.t[-1])
    t, d = _dense_distance(a, b, lo, hi)
    clearance = d - a.radius - b.radius - np.interp(t, a.t, a.tube) - np.interp(t, b.t, b.tube)
    hits = pair_conflicts(a, b, tolerance=0.0)
    covered = np.zeros(len(t), bool)
    for start, end, least, _ in hits:
        covered |= (t >= start) & (t <= end)
        assert least <= clearance[(t >= start) & (t <= end)].min(initial=math.inf) + ROUND
    assert np.all(covered[clearance < -ROUND])                 # sound: no overlap outside them
    if len(a.t) > 1 and np.all(a.tube == a.tube[0]) and np.all(b.tube == b.tube[0]):
        for start, end, _, _ in hits:                          # and tight: at their ends the balls just touch
            for edge in (start, end):
                if lo < edge < hi:
                    gap = np.linalg.norm(_at(a, [edge]) - _at(b, [edge])) - a.radius - b.radius - a.tube[0] - b.tube[0]
                    assert abs(gap) <= 1e-6
    team = team_conflicts([a, b], tolerance=0.0)
    assert len(team) == min(len(hits), 1)
    if hits:
        assert (team[0].start, team[0].end) == pytest.approx(hits[0][:2], abs=1e-9)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="increasing"):
        timed_path([0, 0], [[0, 0], [1, 1]])
    with pytest.raises(ValueError, match="shape"):
        timed_path([0, 1], [[0, 0]])
    with pytest.raises(ValueError, match="tube"):
        timed_path([0, 1], [[0, 0], [1, 1]], tube=-1)
    with pytest.raises(ValueError, match="window"):
        pair_separation(timed_path([0], [[0]]), timed_path([0], [[1]]), (2.0, 1.0))


def test_the_benchmark_runs_and_checks_itself():
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "separation.py"), "--robots", "4",
                           "--samples", "300"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "pairs/s" in done.stdout and "sound" in done.stdout


def _leg(times, positions, tube=0.1, deviation=0.01):
    return Trajectory(tuple(Fraction(t) for t in times), tuple(map(tuple, positions)),
                      tuple((0.0, 0.0) for _ in times), tube, deviation)


def test_a_plan_joins_its_legs_waits_and_docking_residuals():
    # a -> b over [0, 1]; it waits at b until 3; b -> c over [3, 4]; c -> d from 4, docked 1e-6 off c
    legs = [(Fraction(0), _leg(["0", "0.5", "1"], [[0, 0], [1, 0], [2, 0]])),
            (Fraction(3), _leg(["0", "1"], [[2, 0], [2, 2]], tube=(0.1, 0.2))),
            (Fraction(4), _leg(["0", "1"], [[2, 2 + 1e-6], [0, 2]], deviation=None))]
    path = trajectory_path(legs, radius=0.3, robot="r1")
    np.testing.assert_array_equal(path.t, [0, 0.5, 1, 3, 4, 5])
    np.testing.assert_array_equal(path.x[:, 1], [0, 0, 0, 0, 2 + 1e-6, 2])
    np.testing.assert_array_equal(path.tube, [0.1, 0.1, 0.1, 0.1, 0.2, 0.1])  # at a join, the larger tube
    assert path.stray[:3].tolist() == [0.01, 0.01, 0.0]        # the wait: at rest
    assert 0.01 + 1e-6 <= path.stray[3] <= 0.01 + 1.1e-6       # the residual joins the interval before
    assert path.stray[4] == math.inf and path.robot == "r1" and path.radius == 0.3
    other = timed_path([0], [[2, 1]], radius=0.2)
    sep = pair_separation(path, other, (0.0, 2.5))             # only the first leg and the wait
    assert sep.free.lower == pytest.approx(0.5 - 0.01, abs=ROUND)
    assert pair_separation(path, other).tubed.lower == -math.inf  # no bound on the last leg: no claim
    with pytest.raises(ValueError, match="before"):
        trajectory_path([legs[1], legs[0]])
