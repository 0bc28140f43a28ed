"""The verdict logic of execute on hand-built trajectories (no solver involved)."""
from __future__ import annotations

import numpy as np
import pytest
from helpers import hand_built_mission, hand_replay

from tubeplan.control.tube import compute_tube
from tubeplan.model.missionfile import load_mission_text
from tubeplan.model.mitl import avoided_propositions, formula_horizon, parse, split_polarities
from tubeplan.stages.judge import guarantee, judge_replay
from tubeplan.stages.replay import Replay

MISSION = hand_built_mission("hand-built", """\
  - {id: G, center: [3, 0], radius: 0.5, labels: [goal]}
  - {id: O, center: [0, 1.2], radius: 0.5, labels: [obs]}
specification: "G !obs & F[2,4] goal"
""")

@pytest.fixture(scope="module")
def mission():
    return load_mission_text(MISSION, "hand-built")


def _replay(mission, duration, path, offset=None, planned=None):
    """Prefix A -> G in ``duration`` (planned: the same, or ``planned``), then a 1 s dwell cycle at G,
    as execute would replay it."""
    return hand_replay([("A", "G", duration, path, {"offset": offset, "planned": planned}),
                        ("G", "G", 1.0, lambda s: (3.0, 0.0))])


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
    assert j.verdicts.satisfied and all(v.satisfied for _, v in j.verdicts.items())
    always, window = j.margins.windows  # G !obs, then F[2,4] goal
    assert (always["operator"], always["satisfied"], always["violated_at"]) == ("G", True, None)
    assert window["met_at"] == pytest.approx(3.0)
    assert window["slack_after_start"] == pytest.approx(1.0)
    assert window["slack_before_end"] == pytest.approx(1.0)
    # the straight line passes 1.2 below O's centre: clearance 1.2 - 0.5 - 0.1
    assert j.margins.avoided_region_clearance["O"] == pytest.approx(0.6, abs=1e-6)


def test_goal_reached_too_late(mission):
    j = _judge(mission, _replay(mission, 5.0, straight))
    assert not j.satisfied
    for key in ("timed_run", "trajectory"):
        assert not getattr(j.verdicts, key).satisfied
        assert getattr(j.verdicts, key).failing == "F[2,4] goal"
    assert j.verdicts.tube.satisfied
    assert j.margins.windows[1]["met_at"] is None


def test_touching_an_avoided_region(mission):
    j = _judge(mission, _replay(mission, 3.0, grazing))
    # the timed run only arrives at A and G, but the robot touched O on the way: a visit it does not record
    assert not j.verdicts.timed_run.satisfied
    assert "touched region O on the way, at t = 1.5" in j.verdicts.timed_run.explanation
    assert not j.verdicts.trajectory.satisfied
    assert j.verdicts.trajectory.failing == "G !obs"
    assert j.margins.avoided_region_clearance["O"] == pytest.approx(-0.05, abs=1e-4)  # reported to 4 decimals
    assert not j.satisfied
    assert not j.robust["satisfied"] and "comes 0.15 into region O" in j.robust["explanation"]


def test_leaving_the_tube(mission):
    bump = lambda t: 0.15 * np.exp(-((t - 1.5) ** 2) / 0.05)  # nominal 0.15 away at t = 1.5 s, tube 0.1
    j = _judge(mission, _replay(mission, 3.0, straight, offset=bump))
    assert j.verdicts.timed_run.satisfied and j.verdicts.trajectory.satisfied
    assert not j.verdicts.tube.satisfied
    assert "left the tube" in j.verdicts.tube.explanation
    assert j.margins.tube["max_e_deviation"] == pytest.approx(0.15, abs=1e-6)  # reported to 6 decimals
    assert not j.satisfied


def test_a_rejected_transition_violates():
    replay = Replay((), 1, 1, 1, failure="A -> G starting at 0.0 s: touched obstacle O")
    mission = load_mission_text(MISSION, "hand-built")
    j = _judge(mission, replay)
    assert not j.satisfied
    assert "touched obstacle O" in j.verdicts.timed_run.explanation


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
    assert j.margins.avoided_region_clearance["O"] == pytest.approx(0.05, abs=1e-3)
    assert not j.robust["satisfied"]  # ...but a robot 0.1 away from the nominal one might not
    assert "A -> G: the nominal path, its ball grown by the tube (r + e = 0.2), comes 0.05 into region O at t = 1.49 s" \
        in j.robust["explanation"]
    assert "move O or shrink it" in j.robust["explanation"]


def test_robust_verdict_holds_on_a_window_met_at_its_last_instant(mission):
    # arriving at 4.0 s meets F[2,4] goal; the robust verdict, on the same exact times, agrees
    j = _judge(mission, _replay(mission, 4.0, straight))
    assert j.satisfied and j.robust["satisfied"]


def test_robust_verdict_fails_on_a_leg_off_its_schedule(mission):
    # planned to arrive at 3 s, arrived at 4 s: the timed run still meets F[2,4] goal, but it is not the plan
    j = _judge(mission, _replay(mission, 4.0, straight, planned=3.0))
    assert j.satisfied
    assert not j.robust["satisfied"]
    assert "A -> G arrives at 4 s, planned at 3 s" in j.robust["explanation"]


def test_guarantee_of_a_given_tube_is_the_simulated_disturbance_only(mission):
    j = _judge(mission, _replay(mission, 3.0, straight))
    g = guarantee(mission, compute_tube(mission), j.verdicts, j.robust)
    assert g.scope == "the simulated disturbance only"
    assert any("not certified" in r for r in g.reasons)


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
    (window,) = j.margins.windows
    assert window["operator"] == "U" and window["conjunct"] == "!obs U[2,4] goal"
    assert window["met_at"] == pytest.approx(3.0)
    assert (window["slack_after_start"], window["slack_before_end"]) == pytest.approx((1.0, 1.0))
    # the left side failing first: the until is never met
    j = judge_replay(replay, mission, tube, parse("obs U[2,4] goal"))
    assert j.margins.windows[0]["met_at"] is None


# ---------------------------------------------------------------------------------------------
# every timed operator in margins.windows, with its slack (hand-computed on a hand-built run)


def _hand_run():
    from fractions import Fraction

    from tubeplan.model.formats import Run, RunStep

    def at(state, time, *labels):
        return RunStep(state, Fraction(time), frozenset(labels))

    # S@0, A@2 {c}, D@5 {drop}, B@9, H@12 {home}, then H {home} every 2 s from 14 on
    return Run(True, prefix=(at("S", 0), at("A", 2, "c"), at("D", 5, "drop"), at("B", 9), at("H", 12, "home")),
               cycle=(at("H", 14, "home"),), period=Fraction(2))


def _windows(formula):
    from tubeplan.logic.windows import window_slacks

    return {w["text"]: w for w in window_slacks(parse(formula), _hand_run())}


def test_every_timed_operator_has_its_slack_in_the_margins():
    w = _windows("F[0,50] (drop & F[3,15] home) & G[0,20] !obs & (!c U[1,8] drop) & G (drop -> F[0,10] home)"
                 " & X[1,3] c")
    assert list(w) == ["F[0,50] (drop & F[3,15] home)", "F[3,15] home", "G[0,20] !obs", "!c U[1,8] drop",
                       "G (drop -> F[0,10] home)", "F[0,10] home", "X[1,3] c"]
    # opened at 0, met on reaching D at 5 (home at 12 lies in [5+3, 5+15]): 5 after [0,50] opened, 45 before it closes
    outer = w["F[0,50] (drop & F[3,15] home)"]
    assert (outer["nested"], outer["opened_at"], outer["met_at"]) == (False, 0, 5)
    assert (outer["slack_after_start"], outer["slack_before_end"], outer["slack"]) == (5, 45, 5)
    # nested: opened where its parent was met (5), window [8, 20], met at 12
    inner = w["F[3,15] home"]
    assert (inner["nested"], inner["operator"], inner["opened_at"], inner["window_at"]) == (True, "F", 5, [8, 20])
    assert (inner["met_at"], inner["slack_after_start"], inner["slack_before_end"], inner["slack"]) == (12, 4, 8, 4)
    assert inner["deadline"] == 20 and inner["activations"] == 1 and inner["satisfied"] is True
    # no obstacle anywhere: holds, and no failing position to bound the slack
    g = w["G[0,20] !obs"]
    assert (g["operator"], g["satisfied"], g["violated_at"], g["slack"]) == ("G", True, None, None)
    # c holds at 2, before drop at 5: the until fails where its left side fails
    u = w["!c U[1,8] drop"]
    assert (u["operator"], u["satisfied"], u["met_at"], u["violated_at"]) == ("U", False, None, 2)
    # under G (drop -> .): opened only where drop holds (5), window [5, 15], home at 12
    resp = w["F[0,10] home"]
    assert (resp["opened_at"], resp["met_at"], resp["slack_after_start"], resp["slack_before_end"]) == (5, 12, 7, 3)
    assert resp["slack"] == 3 and resp["activations"] == 1
    # the next position comes 2 s later, inside [1, 3], and carries c
    x = w["X[1,3] c"]
    assert (x["operator"], x["met_at"], x["slack_after_start"], x["slack_before_end"]) == ("X", 2, 1, 1)


def test_a_nested_window_reports_its_tightest_activation():
    w = _windows("G (!home -> F[0,8] home)")
    resp = w["F[0,8] home"]
    # opened at S@0 ([0,8]: missed), A@2 ([2,10]: missed), D@5 ([5,13]: 12, 1 s before the end), B@9 ([9,17]: 12)
    assert (resp["activations"], resp["failed_activations"]) == (4, 2)
    assert (resp["opened_at"], resp["satisfied"], resp["met_at"], resp["deadline"]) == (0, False, None, 8)
    top = w["G (!home -> F[0,8] home)"]
    assert (top["satisfied"], top["violated_at"]) == (False, 0)
    w = _windows("G (drop | c -> F[0,8] home)")
    resp = w["F[0,8] home"]
    # opened at A@2 ([2,10]: missed) and D@5: the missed one is the tightest
    assert (resp["activations"], resp["failed_activations"], resp["opened_at"]) == (2, 1, 2)


def test_the_slack_of_an_always_is_how_far_its_window_could_widen():
    # c holds at 2 only: G[3,4] !c (no position inside [3,4]) could open 1 s earlier before taking in 2
    g = _windows("G[3,4] !c")["G[3,4] !c"]
    assert (g["satisfied"], g["slack"]) == (True, 1)
    # G[0,4] !home: home first at 12, 8 s after the window closes
    g = _windows("G[0,4] !home")["G[0,4] !home"]
    assert (g["satisfied"], g["slack"]) == (True, 8)
