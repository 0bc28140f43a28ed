"""Plans with a time margin: the tightened formula, ``synth --time-margin`` and ``planning.time_margin``.

Oracles: per-leg delays applied to the planned run by brute force and judged by the reference
evaluator (the tightened formula must imply the formula on every delayed run), and the least plan
with the margin found by enumerating every small lasso of small WTSs with the exact robustness.
"""
from __future__ import annotations

import itertools
import json
from fractions import Fraction

from click.testing import CliRunner
from helpers import all_lassos, check_holds, formula_strategy, wts_of, wts_strategy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tubeplan.cli.commands import cli
from tubeplan.logic.robustness import per_leg_right_at_least
from tubeplan.logic.timemargin import has_upper_bounded_window, tightened
from tubeplan.model import mitl
from tubeplan.model.formats import dumps, wts_to_dict
from tubeplan.model.run import Run, RunStep
from tubeplan.stages.synth import synthesize


def cost(run: Run) -> Fraction:
    return run.cycle[0].time + run.period


def delayed(run: Run, delays: tuple, turns: int = 2) -> Run:
    """``run`` with its first legs (prefix, then ``turns`` repetitions of the cycle) late by ``delays``,
    each added to every later arrival; written as a lasso whose cycle starts after the delayed legs."""
    steps = list(run.prefix) + [RunStep(s.state, s.time + m * run.period, s.labels)
                                for m in range(turns) for s in run.cycle]
    late, out = Fraction(0), []
    for i, s in enumerate(steps):
        if 0 < i <= len(delays):
            late += delays[i - 1]
        out.append(RunStep(s.state, s.time + late, s.labels))
    cycle = tuple(RunStep(s.state, s.time + turns * run.period + late, s.labels) for s in run.cycle)
    return Run(True, tuple(out), cycle, run.period)


# -- the tightened formula -------------------------------------------------------------------------


def test_tightening_moves_each_window_by_the_margin():
    t = lambda text, s: mitl.format_formula(tightened(mitl.parse(text), Fraction(s)))  # noqa: E731
    assert t("G !obs & F[6,12] goal1 & F[20,30] goal2", 3) == "G !obs & F[6,9] goal1 & F[20,27] goal2"
    assert t("G (pick -> F[0,9.8] drop)", 3) == "G (pick -> F[0,6.8] drop)"
    assert t("G[5,10] !a", 3) == "G[2,10] !a"  # an arrival at 2 s may slip into the window
    assert t("!mud U[4,10] goal", 3) == "!mud U[4,7] goal"
    assert t("F[0,2] a", 3) == "false"  # no delay of 3 s can be absorbed
    assert t("!F[0,10] a", 3) == "!F[0,10] a"  # an arrival at 10 s or earlier, once 3 s late, is at most 13 s
    assert t("F a & G F b", 3) == "F a & G F b"
    assert has_upper_bounded_window(mitl.parse("G (a -> F[0,4] b)"))
    assert not has_upper_bounded_window(mitl.parse("G !obs & G F a & F[5,inf) b"))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(wts_strategy(), formula_strategy(), st.sampled_from([Fraction(1, 2), Fraction(1), Fraction(2)]),
       st.randoms(use_true_random=False))
def test_a_run_that_satisfies_the_tightened_formula_satisfies_the_formula_whatever_the_delays(wts, formula, margin,
                                                                                            rnd):
    strong = tightened(formula, margin)
    runs = [r for r in all_lassos(wts, 2, 2) if check_holds(strong, r)]
    grid = [Fraction(0), margin / 2, margin]
    for run in rnd.sample(runs, min(3, len(runs))):
        legs = len(run.prefix) + 2 * len(run.cycle) - 1
        for delays in itertools.product(grid, repeat=min(legs, 3)):
            if sum(delays) <= margin:
                assert check_holds(formula, delayed(run, delays)), (str(strong), run, delays)


# -- synth with a margin ------------------------------------------------------------------------------

#: From h the robot reaches a at 1 s; from a, b (labelled b) is 5 s away and c (labelled b too) 3 s.
#: The least plan cycles a -> b -> a (6 s) and meets ``F[0,5] b`` with no time to spare; the plan
#: through c takes a second longer and keeps 2 s.
RESPONSE = dict(states=[("h", []), ("a", ["a"]), ("b", ["b"]), ("c", ["b"])],
                transitions=[("h", "a", 1), ("a", "b", 5), ("b", "a", 1), ("a", "c", 3), ("c", "a", 4)],
                initial=["h"])
RESPONSE_FORMULA = "G F a & G (a -> F[0,5] b)"


def test_a_margin_chooses_the_plan_that_keeps_it():
    wts = wts_of(RESPONSE["states"], RESPONSE["transitions"], RESPONSE["initial"])
    formula = mitl.parse(RESPONSE_FORMULA)
    plain = synthesize(wts, formula).run
    assert cost(plain) == 7 and {s.state for s in plain.cycle} == {"a", "b"}
    assert not per_leg_right_at_least(formula, plain, Fraction(1, 10))
    for margin in (1, 2):
        run = synthesize(wts, formula, time_margin=margin).run
        assert run.satisfiable and cost(run) == 8 and {s.state for s in run.cycle} == {"a", "c"}
        assert per_leg_right_at_least(formula, run, Fraction(margin))
        assert run.extra["time_margin"] == {"required": margin, "per_leg_right": 2}
        assert run.extra["least"] == {"proven": True}


def test_a_margin_no_plan_keeps_exits_1_with_the_largest_margin_and_the_window_that_limits_it(tmp_path):
    wts = wts_of(RESPONSE["states"], RESPONSE["transitions"], RESPONSE["initial"])
    path = tmp_path / "wts.json"
    path.write_text(dumps(wts_to_dict(wts)))
    out = tmp_path / "run.json"
    res = CliRunner().invoke(cli, ["synth", str(path), "--formula", RESPONSE_FORMULA, "--time-margin", "2.5",
                                   "-o", str(out)])
    assert res.exit_code == 1, res.output
    assert "no plan keeps a time margin of 2.5 s" in res.output
    assert "the largest margin a plan keeps is 2 s (`--time-margin 2` plans for it)" in res.output
    assert "G (a -> F[0,5] b) limits it" in res.output
    assert json.loads(out.read_text())["satisfiable"] is False
    res = CliRunner().invoke(cli, ["synth", str(path), "--formula", RESPONSE_FORMULA, "--time-margin", "2",
                                   "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "time margin: asked 2 s, the plan keeps 2 s" in res.output


def test_the_mission_margin_travels_in_the_wts_and_is_synths_default(tmp_path):
    wts = wts_of(RESPONSE["states"], RESPONSE["transitions"], RESPONSE["initial"])
    data = wts_to_dict(wts)
    data["mission"] = {"specification": RESPONSE_FORMULA, "time_margin": 1}
    path = tmp_path / "wts.json"
    path.write_text(dumps(data))
    out = tmp_path / "run.json"
    res = CliRunner().invoke(cli, ["synth", str(path), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["duration"] == 8
    res = CliRunner().invoke(cli, ["synth", str(path), "--time-margin", "0", "-o", str(out)])
    assert res.exit_code == 0 and json.loads(out.read_text())["duration"] == 7


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(wts_strategy(), formula_strategy(), st.sampled_from([Fraction(1, 2), Fraction(1), Fraction(3, 2)]))
def test_the_plan_with_a_margin_is_the_least_lasso_that_keeps_it(wts, formula, margin):
    result = synthesize(wts, formula, explain=False, time_margin=margin).run
    keeping = [r for r in all_lassos(wts, 2, 2)
               if check_holds(formula, r) and per_leg_right_at_least(formula, r, margin)]
    if not result.satisfiable:
        assert keeping == [] or "found no other plan" in (result.reason or ""), result.reason
        return
    assert check_holds(formula, result) and per_leg_right_at_least(formula, result, margin)
    if keeping:
        assert cost(result) <= min(map(cost, keeping))
