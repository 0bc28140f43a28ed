"""Time robustness wherever margins are read: the report, execute's summary, `tubeplan evaluate`, the
timeline figure and the HTML page, on the paper-feasible plan replayed by hand (no solver)."""
from __future__ import annotations

import dataclasses
import json
from fractions import Fraction
from pathlib import Path

import pytest
from click.testing import CliRunner
from helpers import hand_built_mission, hand_execution, hand_replay, line

from tubeplan.cli.commands import cli
from tubeplan.control.tube import compute_tube
from tubeplan.logic.windows import window_slacks
from tubeplan.model.formats import Run, RunStep, dumps
from tubeplan.model.missionfile import load_mission_text
from tubeplan.model.mitl import parse
from tubeplan.report.htmlreport import render_html
from tubeplan.report.timeline import timeline_figure
from tubeplan.stages.execute import Execution
from tubeplan.stages.judge import judge_replay
from tubeplan.stages.replay import Replay

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
SPEC = "G !obs & F[6,12] goal1 & F[20,30] goal2"

# the paper's regions on a line: A (the start, -3, 0), R3, R5 (goal1), R11 (goal2); an obstacle aside
MISSION = hand_built_mission("paper plan", f"""\
  - {{id: R3, center: [-1.5, 0], radius: 0.5, labels: []}}
  - {{id: R5, center: [0, 0], radius: 0.5, labels: [goal1]}}
  - {{id: R11, center: [1.5, 0], radius: 0.5, labels: [goal2]}}
  - {{id: O, center: [0, 3], radius: 0.5, labels: [obs]}}
specification: "{SPEC}"
""")
CENTRES = {"A": (-3.0, 0.0), "R3": (-1.5, 0.0), "R5": (0.0, 0.0), "R11": (1.5, 0.0)}

#: the plan synth finds for missions/paper-feasible.yaml: a 1 s stay at the start, R3 at 3.9 s, goal1 at
#: 6.3 s, goal2 at 10.7 s, then stays of 1 s at goal2 (execute replays them until 31.7 s)
PLAN = [("A", "A", "1"), ("A", "R3", "2.9"), ("R3", "R5", "2.4"), ("R5", "R11", "4.4")]
STAYS = 21


def plan_execution(formula: str = SPEC) -> Execution:
    """The plan replayed as execute replays it (the prefix, then the stay repeated 21 times), each leg
    held to its planned time, judged on ``formula``."""
    mission = load_mission_text(MISSION, "paper plan")
    steps = PLAN + [("R11", "R11", "1")] * STAYS
    replay = hand_replay([(source, target, duration, line(CENTRES[source], CENTRES[target]))
                          for source, target, duration in steps], repetitions=STAYS)
    return hand_execution(mission, replay, formula)


@pytest.fixture(scope="module")
def ex():
    return plan_execution()


@pytest.fixture(scope="module")
def late():
    """The plan judged on a goal1 window it reaches 0.7 s too early for."""
    return plan_execution("G !obs & F[7,9] goal1")


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def windows(report: dict) -> dict:
    return {w["text"]: w for w in report["margins"]["windows"]}


# -- the report --------------------------------------------------------------------------------


def test_goal2_may_come_19_3_s_later_though_its_slack_is_0_7_s(ex):
    goal2 = windows(ex.to_dict())["F[20,30] goal2"]
    # the slack: the first arrival inside [20, 30] (20.7 s) is 0.7 s after the window opened
    assert (goal2["met_at"], goal2["slack"]) == (20.7, 0.7)
    # but the robot is at goal2 from 10.7 s on: every arrival may come 19.3 s later (10.7 s to 30 s), and no
    # advance (the first leg, 1 s, bounds it) leaves the window without a stay inside it
    assert goal2["time_robustness"] == {"left": "inf", "right": 19.3}
    # leg by leg, the stay ending at 20.7 s may be 9.3 s late before no arrival lies in the window
    assert goal2["time_robustness_per_leg"] == {"left": "inf", "right": 9.3}


def test_the_report_holds_every_window_and_the_whole_formula(ex):
    w = windows(ex.to_dict())
    assert w["F[6,12] goal1"]["time_robustness"] == {"left": 0.3, "right": 5.7}
    assert w["F[6,12] goal1"]["time_robustness_per_leg"] == {"left": 0.3, "right": 5.7}
    # nothing the timing does brings an obstacle into the run: infinite both ways, written "inf"
    assert w["G !obs"]["time_robustness"] == w["G !obs"]["time_robustness_per_leg"] == {"left": "inf", "right": "inf"}
    # the formula: the least of its conjuncts, goal1's window
    mg = ex.to_dict()["margins"]
    assert mg["time_robustness"] == mg["time_robustness_per_leg"] == {"left": 0.3, "right": 5.7}
    # the old keys stay as they were
    assert (w["F[6,12] goal1"]["slack_after_start"], w["F[6,12] goal1"]["slack_before_end"]) == (0.3, 5.7)


def test_the_report_file_writes_infinity_as_the_string_inf_and_satisfies_its_schema(ex):
    jsonschema = pytest.importorskip("jsonschema")
    from tubeplan.model.schema import schema_text

    text = dumps(ex.margins.to_dict())
    assert '"left": "inf"' in text and "Infinity" not in text
    report = json.loads(schema_text("report"))
    validator = jsonschema.Draft202012Validator({"$defs": report["$defs"], **report["properties"]["margins"]})
    assert list(validator.iter_errors(json.loads(text))) == []
    bad = json.loads(text)
    bad["time_robustness"]["right"] = "Infinity"
    assert not validator.is_valid(bad)


def test_a_replay_that_did_not_complete_has_no_time_robustness():
    mission = load_mission_text(MISSION, "paper plan")
    replay = Replay((), 1, 1, 1, failure="A -> R3 starting at 0.0 s: touched obstacle O")
    margins = judge_replay(replay, mission, compute_tube(mission), parse(SPEC)).margins.to_dict()
    assert "windows" not in margins
    assert margins["time_robustness"] is None and margins["time_robustness_per_leg"] is None


def test_a_violated_window_says_how_far_the_arrivals_must_move(late):
    # goal1 comes at 6.3 s: 0.7 s too early for [7, 9]; no advance helps
    assert not late.satisfied
    w = windows(late.to_dict())["F[7,9] goal1"]
    assert (w["satisfied"], w["met_at"], w["slack"]) == (False, None, None)
    assert w["time_robustness"] == {"left": "inf", "right": 0.7}
    assert w["time_robustness_per_leg"] == {"left": "inf", "right": 0.7}


def test_an_operators_robustness_is_the_least_over_its_openings():
    def at(state, time, *labels):
        return RunStep(state, Fraction(time), frozenset(labels))

    # a request at 0 s answered at 1 s, one at 10 s answered at 13 s, then a quiet cycle
    run = Run(True, prefix=(at("a", 0, "req"), at("b", 1, "srv"), at("a", 10, "req"), at("b", 13, "srv")),
              cycle=(at("c", 20),), period=Fraction(5))
    w = {x["text"]: x for x in window_slacks(parse("G (req -> F[0,4] srv)"), run)}["F[0,4] srv"]
    # the slack's tightest opening is the first (its answer 1 s after the window opened) ...
    assert (w["activations"], w["opened_at"], w["slack"]) == (2, 0, 1)
    # ... but the first answer may come 3 s later, the second only 1 s before it leaves [10, 14]; an
    # advance never moves an answer before its request (the leg after the request stays positive)
    assert w["time_robustness"] == w["time_robustness_per_leg"] == {"left": "inf", "right": 1}


def test_repetitions_a_realised_run_unrolls_change_nothing():
    def at(state, time, *labels):
        return RunStep(state, Fraction(time), frozenset(labels))

    # the same infinite run twice: a patrol of b and a every 12 s, its cycle once as replayed, and
    # unrolled into the prefix with half a repetition more, as a realised run holds it
    plan = Run(True, prefix=(at("h", 0),), cycle=(at("b", 5, "b"), at("a", 11, "a")), period=Fraction(12))
    realised = Run(True, prefix=(at("h", 0), at("b", 5, "b"), at("a", 11, "a"), at("b", 17, "b")),
                   cycle=(at("a", 23, "a"), at("b", 29, "b")), period=Fraction(12))
    formula = parse("G (a -> F[4,8] b) & F[0,6] b")
    keys = ("text", "time_robustness", "time_robustness_per_leg")
    assert [[w[k] for k in keys] for w in window_slacks(formula, realised)] == \
        [[w[k] for k in keys] for w in window_slacks(formula, plan)]
    inner = {w["text"]: w for w in window_slacks(formula, plan)}["F[4,8] b"]
    # each b comes 6 s after an a: 2 s from either end of [4, 8] after it
    assert inner["time_robustness"] == {"left": 2, "right": 2}


# -- the summary -------------------------------------------------------------------------------


def test_the_summary_says_per_window_how_far_the_arrivals_may_move(ex):
    lines = ex.summary().splitlines()
    assert "  time robustness: the arrivals may be 5.7 s later or 0.3 s earlier (the same per leg)" in lines
    assert ("  F[20,30] goal2: met at 20.7 s; the arrivals may be 19.3 s later; no advance changes the verdict "
            "(per leg: 9.3 s later)") in lines
    assert ("  F[6,12] goal1: met at 6.3 s; the arrivals may be 5.7 s later or 0.3 s earlier "
            "(the same per leg)") in lines
    assert "  G !obs: held throughout its window; no delay or advance of the arrivals changes the verdict" in lines
    # the formula's line comes before the windows'
    assert lines.index("  time robustness: the arrivals may be 5.7 s later or 0.3 s earlier (the same per leg)") \
        < next(k for k, text in enumerate(lines) if text.startswith("  G !obs"))


def test_the_summary_of_a_violated_window(late):
    lines = late.summary().splitlines()
    assert ("  F[7,9] goal1: never met; it takes the arrivals 0.7 s later to change the verdict; no advance does "
            "(the same per leg)") in lines
    assert "  time robustness: it takes the arrivals 0.7 s later to change the verdict; no advance does " \
           "(the same per leg)" in lines


# -- tubeplan evaluate -------------------------------------------------------------------------


PLAN_RUN = {"format": "tubeplan-run/1", "satisfiable": True, "formula": SPEC,
            "prefix": [{"state": "R1", "time": 0, "labels": []}, {"state": "R1", "time": 1, "labels": []},
                       {"state": "R3", "time": 3.9, "labels": []}, {"state": "R5", "time": 6.3, "labels": ["goal1"]}],
            "cycle": [{"state": "R11", "time": 10.7, "labels": ["goal2"]}], "period": 1}


def evaluate(tmp_path, *args):
    path = tmp_path / "run.json"
    path.write_text(json.dumps(PLAN_RUN))
    return CliRunner().invoke(cli, ["evaluate", str(path), *args])


def test_evaluate_prints_the_time_robustness_after_the_verdict(tmp_path):
    result = evaluate(tmp_path, "--robustness")
    assert result.exit_code == 0
    assert result.stdout == ("satisfied\n"
                             "time robustness: the arrivals may be 5.7 s later or 0.3 s earlier (the same per leg)\n")
    result = evaluate(tmp_path, "--robustness", "--formula", "F[20,30] goal2")
    assert result.stdout.splitlines()[1] == ("time robustness: the arrivals may be 19.3 s later; no advance changes "
                                             "the verdict (per leg: 9.3 s later)")
    result = evaluate(tmp_path, "--robustness", "--formula", "G !obs")
    assert result.stdout.splitlines()[1] == "time robustness: no delay or advance of the arrivals changes the verdict"


def test_evaluate_keeps_its_first_line_and_prints_it_alone_without_the_option(tmp_path):
    assert evaluate(tmp_path).stdout == "satisfied\n"
    result = evaluate(tmp_path, "--robustness", "--formula", "F[7,9] goal1")
    assert result.exit_code == 1
    first, second = result.stdout.splitlines()
    assert first == evaluate(tmp_path, "--formula", "F[7,9] goal1").stdout.rstrip("\n")
    assert first.startswith("violated: F[7,9] goal1: no position within [7,9] s carries goal1")
    assert second == ("time robustness: it takes the arrivals 0.7 s later to change the verdict; no advance does "
                      "(the same per leg)")


# -- the timeline and the HTML page ------------------------------------------------------------


def test_the_timeline_draws_the_robustness_from_the_arrival_that_met_each_window(ex):
    fig = timeline_figure(ex)
    ax = fig.axes[0]
    end = ax.get_xlim()[1]
    bars = [ln for ln in ax.get_lines() if ln.get_gid() == "time robustness"]
    spans = sorted((round(min(ln.get_xdata()), 6), round(max(ln.get_xdata()), 6), ln.get_linestyle()) for ln in bars)
    # goal1: 0.3 s earlier, 5.7 s later, the window's edges; goal2: 19.3 s later runs past the axes, and no
    # advance changes it (a short dashed arrow)
    solid = [(lo, hi) for lo, hi, style in spans if style == "-"]
    assert solid == [(6.0, 6.3), (6.3, 12.0), (20.7, round(end, 6))]
    assert any(style != "-" and hi == 20.7 for lo, hi, style in spans)
    # the per-leg 9.3 s later of goal2, marked where it ends: the window's end
    legs = [ln for ln in ax.get_lines() if ln.get_gid() == "time robustness per leg"]
    assert [float(ln.get_xdata()[0]) for ln in legs] == [pytest.approx(30.0)]
    notes = [t.get_text() for t in ax.texts]
    assert any(n.startswith("met at 20.7 s; the arrivals may be 19.3 s later") and "per leg: 9.3 s later" in n
               for n in notes)
    assert not any("slack" in n for n in notes)
    legend = " ".join(t.get_text() for t in fig.legends[0].get_texts())
    assert "time robustness" in legend and "each leg late" in legend


def test_the_html_window_table_shows_later_and_earlier(ex):
    text = render_html(ex, [])
    assert "<th>later [s]</th>" in text and "<th>earlier [s]</th>" in text
    row = text[text.index("<code>F[20,30] goal2</code>"):]
    row = row[:row.index("</tr>")]
    assert '<span>19.3<br><span class="note">per leg: 9.3</span></span>' in row
    assert "<span>any</span>" in row
    assert ("<dt>Time robustness</dt><dd>the arrivals may be 5.7 s later or 0.3 s earlier (the same per leg)</dd>"
            in text)


# -- a real replay -----------------------------------------------------------------------------


@pytest.mark.slow
def test_execute_reports_the_robustness_of_the_paper_feasible_plan(tmp_path):
    run = tmp_path / "run.json"
    run.write_text(json.dumps(PLAN_RUN))
    report = tmp_path / "report.json"
    result = CliRunner().invoke(cli, ["execute", str(MISSIONS / "paper-feasible.yaml"), str(run), "-o", str(report)])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    assert windows(data)["F[20,30] goal2"]["time_robustness"] == {"left": "inf", "right": 19.3}
    assert data["margins"]["time_robustness"] == {"left": 0.3, "right": 5.7}
    assert ("  F[20,30] goal2: met at 20.7 s; the arrivals may be 19.3 s later; no advance changes the verdict "
            "(per leg: 9.3 s later)") in result.stderr.splitlines()


def test_a_per_leg_robustness_not_computed_reads_n_a(ex):
    # the per-leg search has a limit: past it the report holds null, and every reader says n/a
    margins = dataclasses.replace(ex.margins, time_robustness_per_leg=None,
                                  windows=[dict(w, time_robustness_per_leg=None) for w in ex.margins.windows])
    limited = dataclasses.replace(ex, margins=margins)
    lines = limited.summary().splitlines()
    assert "  time robustness: the arrivals may be 5.7 s later or 0.3 s earlier (per leg: n/a)" in lines
    assert "  F[20,30] goal2: met at 20.7 s; the arrivals may be 19.3 s later; no advance changes the verdict " \
           "(per leg: n/a)" in lines
    assert '19.3<br><span class="note">per leg: n/a</span>' in render_html(limited, [])
