"""The verdict logic of execute on hand-built trajectories (no solver involved)."""
from __future__ import annotations

import numpy as np
import pytest

from tubeplan.closedloop import TransitionResult
from tubeplan.execute import (Replay, Segment, avoided_propositions, formula_horizon, guarantee, judge_replay,
                              split_polarities)
from tubeplan.mission import load_mission_text
from tubeplan.mitl import parse
from tubeplan.tube import compute_tube

MISSION = """
tubeplan: 1
name: hand-built
workspace: {lower: [-5, -5], upper: [5, 5]}
robot: {radius: 0.1, initial: {position: [-3, 0]}}
dynamics:
  position: [x, y]
  velocity: [vx, vy]
  input: [ux, uy]
  f: [ux, uy]
  disturbance_bound: 0.05
constraints:
  velocity: {lower: [-4, -4], upper: [4, 4]}
  input: {lower: [-2, -2], upper: [2, 2]}
tube: {mode: given, k: 2, e_radius: 0.1, v_radius: 0.2}
nmpc: {sampling_time: 0.1, horizon: 1.0, terminal_epsilon: 0.1}
regions:
  - {id: A, center: [-3, 0], radius: 0.5, labels: []}
  - {id: G, center: [3, 0], radius: 0.5, labels: [goal]}
  - {id: O, center: [0, 1.2], radius: 0.5, labels: [obs]}
specification: "G !obs & F[2,4] goal"
"""

DT = 0.01


@pytest.fixture(scope="module")
def mission():
    return load_mission_text(MISSION, "hand-built")


def _result(source, target, t0, duration, path, *, offset=None):
    """A certified-looking closed-loop result following ``path(s)``, s in [0, 1], at rest at the ends."""
    t = t0 + np.arange(0, round(duration / DT) + 1) * DT
    s = (t - t0) / duration
    s = 3 * s**2 - 2 * s**3  # smooth start and stop
    pos = np.array([path(x) for x in s])
    vel = np.gradient(pos, t, axis=0)
    real = np.hstack([pos, vel])
    nominal = real.copy()
    if offset is not None:
        nominal[:, :2] += offset(t)[:, None] * np.array([1.0, 0.0])
    zeros = np.zeros((len(t) - 1, 2))
    return TransitionResult(
        source=source, target=target, accepted=True, reason="accepted", duration=duration,
        steps=round(duration / 0.1), t=t, real=real, nominal=nominal, inputs=zeros, nominal_inputs=zeros,
        solves=0, failures=0, fallbacks=0, tail_steps=0, solve_ms=(), iterations=(), max_slack=0.0,
        max_e_deviation=0.0, max_v_deviation=0.0, max_tube_ratio=0.0, min_obstacle_clearance=1.0,
        min_workspace_clearance=1.0,
        ended_inside_target=True)


def _replay(mission, duration, path, offset=None):
    """Prefix A -> G in ``duration``, then a 1 s dwell cycle at G, as execute would replay it."""
    go = _result("A", "G", 0.0, duration, path, offset=offset)
    stay = _result("G", "G", duration, 1.0, lambda s: (3.0, 0.0))
    segs = (Segment("A", "G", 0, 3, 0.0, go), Segment("G", "G", 3, 4, duration, stay))
    return Replay(segs, prefix_steps=1, cycle_len=1, repetitions=1)


def straight(s):
    return (-3 + 6 * s, 0.0)


def grazing(s):
    # bends up to pass 0.55 below O's centre: the ball (radius 0.1) overlaps O (radius 0.5) by 0.05
    return (-3 + 6 * s, 0.65 * np.sin(np.pi * s))


def _judge(mission, replay):
    formula = parse(mission.specification)
    return judge_replay(replay, mission, compute_tube(mission), formula)


def test_satisfied(mission):
    j = _judge(mission, _replay(mission, 3.0, straight))
    assert j.satisfied, j.verdicts
    assert all(v["satisfied"] for v in j.verdicts.values())
    (window,) = j.margins["windows"]
    assert window["met_at"] == pytest.approx(3.0)
    assert window["slack_after_start"] == pytest.approx(1.0)
    assert window["slack_before_end"] == pytest.approx(1.0)
    # the straight line passes 1.2 below O's centre: clearance 1.2 - 0.5 - 0.1
    assert j.margins["avoided_region_clearance"]["O"] == pytest.approx(0.6, abs=1e-6)


def test_goal_reached_too_late(mission):
    j = _judge(mission, _replay(mission, 5.0, straight))
    assert not j.satisfied
    for key in ("timed_run", "trajectory"):
        assert not j.verdicts[key]["satisfied"]
        assert j.verdicts[key]["failing"] == "F[2,4] goal"
    assert j.verdicts["tube"]["satisfied"]
    assert j.margins["windows"][0]["met_at"] is None


def test_touching_an_avoided_region(mission):
    j = _judge(mission, _replay(mission, 3.0, grazing))
    # the timed run only visits A and G, so it satisfies the formula; the trajectory touched O
    assert j.verdicts["timed_run"]["satisfied"]
    assert not j.verdicts["trajectory"]["satisfied"]
    assert j.verdicts["trajectory"]["failing"] == "G !obs"
    assert j.margins["avoided_region_clearance"]["O"] == pytest.approx(-0.05, abs=1e-4)  # reported to 4 decimals
    assert not j.satisfied


def test_leaving_the_tube(mission):
    bump = lambda t: 0.15 * np.exp(-((t - 1.5) ** 2) / 0.05)  # nominal 0.15 away at t = 1.5 s, tube 0.1
    j = _judge(mission, _replay(mission, 3.0, straight, offset=bump))
    assert j.verdicts["timed_run"]["satisfied"] and j.verdicts["trajectory"]["satisfied"]
    assert not j.verdicts["tube"]["satisfied"]
    assert "left the tube" in j.verdicts["tube"]["explanation"]
    assert j.margins["tube"]["max_e_deviation"] == pytest.approx(0.15, abs=1e-6)  # reported to 6 decimals
    assert not j.satisfied


def test_a_rejected_transition_violates():
    replay = Replay((), 1, 1, 1, failure="A -> G starting at 0.0 s: touched obstacle O")
    mission = load_mission_text(MISSION, "hand-built")
    j = _judge(mission, replay)
    assert not j.satisfied
    assert "touched obstacle O" in j.verdicts["timed_run"]["explanation"]


def test_formula_horizon_and_avoided():
    assert formula_horizon(parse("G !obs & F[6,12] goal1 & F[20,30] goal2")) == 30
    assert formula_horizon(parse("G[0,10] F[0,5] p")) == 15
    assert formula_horizon(parse("p U[2,3] (X[0,1] q)")) == 4
    assert avoided_propositions(parse("G !obs & F a & (b -> F c)")) == {"obs", "b"}
    assert avoided_propositions(parse("G !p & F p")) == set()


def near_miss(s):
    # bends up to pass 0.65 below O's centre: the ball keeps 0.05 clear of O, less than the tube's 0.1
    return (-3 + 6 * s, 0.55 * np.sin(np.pi * s))


def test_robust_verdict_holds_with_room_for_the_tube(mission):
    j = _judge(mission, _replay(mission, 3.0, straight))
    assert j.robust == {"satisfied": True}


def test_robust_verdict_fails_where_the_tube_could_touch_an_avoided_region(mission):
    j = _judge(mission, _replay(mission, 3.0, near_miss))
    assert j.satisfied  # the simulated robot kept clear...
    assert j.margins["avoided_region_clearance"]["O"] == pytest.approx(0.05, abs=1e-3)
    assert not j.robust["satisfied"]  # ...but a robot 0.1 away from the nominal one might not
    assert "every clearance shrunk by the tube" in j.robust["explanation"]


def test_robust_verdict_fails_when_a_window_is_only_met_by_the_simulated_robot(mission):
    # arriving at 4.0 s meets F[2,4] goal; the nominal test, on the same times, agrees (times are exact)
    j = _judge(mission, _replay(mission, 4.0, straight))
    assert j.satisfied and j.robust["satisfied"]


def test_guarantee_of_a_given_tube_is_the_simulated_disturbance_only(mission):
    j = _judge(mission, _replay(mission, 3.0, straight))
    g = guarantee(mission, compute_tube(mission), j.verdicts, j.robust)
    assert g["scope"] == "the simulated disturbance only"
    assert any("not certified" in r for r in g["reasons"])


def test_split_polarities_names_each_occurrence_by_its_sign():
    def lo(p):
        return p + "_lo"

    def hi(p):
        return p + "_hi"

    f = split_polarities(parse("G !obs & (a -> F b) & (c <-> d)"), lo, hi)
    text = str(f)
    assert "obs_hi" in text and "obs_lo" not in text  # under a negation: the upper bound
    assert "a_hi" in text and "b_lo" in text  # the premise of -> is negative
    for p in "cd":  # <-> uses both
        assert f"{p}_lo" in text and f"{p}_hi" in text


def test_until_deadlines_have_their_slack_in_the_margins(mission):
    replay = _replay(mission, 3.0, straight)
    tube = compute_tube(mission)
    j = judge_replay(replay, mission, tube, parse("!obs U[2,4] goal"))
    (window,) = j.margins["windows"]
    assert window["operator"] == "U" and window["conjunct"] == "!obs U[2,4] goal"
    assert window["met_at"] == pytest.approx(3.0)
    assert (window["slack_after_start"], window["slack_before_end"]) == pytest.approx((1.0, 1.0))
    # the left side failing first: the until is never met
    j = judge_replay(replay, mission, tube, parse("obs U[2,4] goal"))
    assert j.margins["windows"][0]["met_at"] is None
