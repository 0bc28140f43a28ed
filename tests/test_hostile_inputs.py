"""Hostile but well-formed inputs: values that are not finite or are huge, flat chains, lax JSON,
and the options that must not change an exit status. Each case is run as a user runs it, through
the command line, and judged on the status, the message and the files left behind."""
from __future__ import annotations

import json
import math
import re

import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli

#: A small mission: a point robot with linear damping, two regions.
BASE = """\
tubeplan: 1
workspace: {lower: [-3, -3], upper: [3, 3]}
robot: {radius: 0.1, initial: {position: [-2, -2]}}
dynamics: {position: [x, y], velocity: [vx, vy], input: [ux, uy],
  f: [ux - 0.5*vx, uy - 0.5*vy], disturbance: [DIST, 0], disturbance_bound: 0.075}
constraints: {velocity: {lower: [-2, -2], upper: [2, 2]}, input: {lower: [-1.5, -1.5], upper: [1.5, 1.5]}}
nmpc: {sampling_time: 0.1, horizon: 1.0}
regions: [{id: home, center: [-2, -2], radius: 0.5}, {id: a, center: [-2, 0], radius: 0.5, labels: [a]}]
specification: "G F a"
"""
#: Line and column (1-based) of the first character of the disturbance's first entry in BASE.
DIST_LINE, DIST_COLUMN = 5, BASE.splitlines()[4].index("DIST") + 1


def mission(tmp_path, disturbance="0.05*sin(2*t)", name="m.yaml"):
    path = tmp_path / name
    path.write_text(BASE.replace("DIST", disturbance))
    return path


def invoke(*args, stdin=None):
    result = CliRunner().invoke(cli, [str(a) for a in args], input=stdin)
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    return result


def findings(result, code):
    return [f for f in json.loads(result.stdout)["findings"] if f["code"] == code]


# -- the simulated disturbance ------------------------------------------------------------------


@pytest.mark.parametrize("text", ["log(t)", "1/t", "sqrt(t-1)", "1/0", "0/0", "sqrt(-1)", "exp(1000)", "1e999",
                                  "10^400", "exp(t)", "x/(t-3)"])
def test_a_disturbance_that_is_not_finite_is_an_error_at_its_entry(tmp_path, text):
    result = invoke("check", "--json", mission(tmp_path, text))
    assert result.exit_code == 1
    [found] = findings(result, "disturbance-not-finite")
    assert found["severity"] == "error"
    assert found["path"] == "dynamics.disturbance[0]"
    assert found["line"] == DIST_LINE
    assert "not finite" in found["message"] and "t = " in found["message"]


def test_the_message_names_the_term_and_the_time(tmp_path):
    result = invoke("check", mission(tmp_path, "0.01 + x*log(t)"))
    assert result.exit_code == 1
    [line] = [s for s in result.stdout.splitlines() if "[disturbance-not-finite]" in s]
    # the column of `log`, inside the expression
    assert line.startswith(f"error: {tmp_path / 'm.yaml'}:{DIST_LINE}:{DIST_COLUMN + len('0.01 + x*')}: ")
    assert "log of an interval reaching 0" in line
    assert "at t = 0 s, x = -3" in line


def test_a_disturbance_not_finite_only_late_is_found_at_that_time(tmp_path):
    result = invoke("check", "--json", mission(tmp_path, "0.01*exp(t/100)"))
    [found] = findings(result, "disturbance-not-finite")
    t = float(found["message"].split("at t = ")[1].split(" s")[0])
    assert 100 * math.log(1.7976931348623157e308) <= t <= 1e5  # exp overflows beyond t = 70,978 s


def test_a_disturbance_beyond_its_bound_is_a_warning_with_the_point(tmp_path):
    result = invoke("check", "--json", mission(tmp_path, "1e300"))
    assert result.exit_code == 0
    [found] = findings(result, "disturbance-exceeds-bound")
    assert found["severity"] == "warning"
    assert "||d|| = 1e+300 > disturbance_bound = 0.075" in found["message"]


def test_a_disturbance_within_its_bound_is_proven_so(tmp_path):
    result = invoke("check", "--json", mission(tmp_path))
    assert result.exit_code == 0
    [found] = findings(result, "disturbance-bound")
    assert "||d|| <= 0.05 <= disturbance_bound = 0.075" in found["message"] and "proven" in found["message"]
    assert not findings(result, "disturbance-exceeds-bound")


def test_abstract_refuses_a_disturbance_that_is_not_finite_also_with_a_cache(tmp_path):
    path = mission(tmp_path, "log(t)")
    result = invoke("abstract", "-q", path, "--cache", tmp_path / "cache", "-o", tmp_path / "w.json")
    assert result.exit_code == 1
    assert "disturbance-not-finite" in result.output or "not finite" in result.output
    assert not (tmp_path / "w.json").exists()


# -- the pair cache -----------------------------------------------------------------------------


def test_the_pair_cache_keeps_a_diverged_pair_without_crashing(tmp_path):
    from tubeplan.stages.paircache import PairCache
    from tubeplan.stages.pairs import PairOutcome, PairTask

    nan, inf = float("nan"), float("inf")
    task = PairTask("home", "a", (("rest", (-2.0, -2.0, 0.0, 0.0)),), (), key="k" * 64)
    diverged = PairOutcome("home", "a", False, "the simulation diverged at t = 0.1 s", None,
                           {"least_clearance": nan, "largest_error": inf, "solves": 3}, task.key,
                           trajectories=(((-2.0, -2.0), (nan, nan)),))
    cache = PairCache(tmp_path / "cache")
    cache.put(diverged)
    back = cache.get(task, 0.1, 1000, 2)
    assert cache.invalid == []
    assert back is not None and back.reason == diverged.reason and not back.accepted
    assert back.stats == {"least_clearance": None, "largest_error": None, "solves": 3}
    # an accepted pair whose path is not finite is never stored
    cache.put(PairOutcome("a", "home", True, "accepted", 1, {}, "j" * 64, trajectories=(((nan, 0.0),),)))
    assert not (tmp_path / "cache" / ("j" * 64 + ".json")).exists()


# -- execute on a replay that diverges ----------------------------------------------------------


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """``run.json`` synthesised for BASE, by the command line."""
    folder = tmp_path_factory.mktemp("planned")
    path = mission(folder)
    assert invoke("abstract", "-q", path, "--workers", "1", "-o", folder / "wts.json").exit_code == 0
    assert invoke("synth", "-q", folder / "wts.json", "-o", folder / "run.json").exit_code == 0
    return folder / "run.json"


def test_execute_summarises_a_replay_that_diverged(tmp_path, planned):
    huge = mission(tmp_path, "1e300")
    result = invoke("execute", huge, planned, "-o", tmp_path / "r.json", "--allow-mismatch")
    assert result.exit_code == 1
    assert "VIOLATED" in result.stderr and "left the tube" in result.stderr
    assert "RuntimeWarning" not in result.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["verdicts"]["tube"]["satisfied"] is False


def test_run_refuses_negative_trials_before_any_work(tmp_path):
    result = invoke("run", mission(tmp_path), "--out", tmp_path / "out", "--trials", "-1")
    assert result.exit_code == 2
    assert "--trials must not be negative, got -1" in result.stderr
    assert not (tmp_path / "out").exists()


# -- the LMI solver on numbers beyond its range -------------------------------------------------

PANIC = BASE.replace("ux - 0.5*vx", "ux*1e300 - 0.5*vx").replace("DIST", "0") + "tube: {mode: lmi}\n"


def test_a_jacobian_beyond_the_solvers_range_is_not_certified_with_the_reason(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text(PANIC)
    result = invoke("check", path)
    assert result.exit_code == 1
    [line] = [s for s in result.stdout.splitlines() if "[tube-not-certified]" in s]
    assert line.startswith(f"error: {path}:10:7: tube: the LMI does not certify the tube: a Jacobian entry reaches 1e+300")


def test_a_panic_of_the_sdp_solver_is_a_failed_solve(monkeypatch):
    from tubeplan.control import lmi
    monkeypatch.setattr(lmi, "MAX_JACOBIAN", math.inf)
    lo = [[0.0, 0.0, -0.5, 0.0, 1e300, 0.0], [0.0, 0.0, 0.0, -0.5, 0.0, 1.0]]
    result = lmi.synthesize(lo, lo, [1.5, 1.5], 0.075)
    assert not result.success and result.certificate is None


# -- --debug adds a traceback and keeps the status ----------------------------------------------


@pytest.mark.parametrize("case", [
    ["evaluate", "{run}", "--formula", "()"],
    ["check", "{missing}"],
    ["synth", "{mission}"],
    ["check", "{infeasible}"],
    ["execute", "{mission}", "{run}", "--trials", "-1"],
])
def test_debug_adds_a_traceback_and_keeps_the_exit_status(tmp_path, planned, case):
    infeasible = tmp_path / "bad.yaml"
    infeasible.write_text(PANIC)
    names = {"run": planned, "missing": tmp_path / "nope.yaml", "mission": mission(tmp_path),
             "infeasible": infeasible}
    args = [a.format(**names) for a in case]
    plain = CliRunner().invoke(cli, args)
    debug = CliRunner().invoke(cli, args[:1] + ["--debug"] + args[1:])
    assert plain.exit_code in (1, 2)
    assert debug.exit_code == plain.exit_code
    assert "Traceback" not in plain.output
    if plain.exit_code == 2:
        assert "Traceback" in debug.stderr


# -- durations on too fine a grid ----------------------------------------------------------------


@pytest.mark.parametrize("duration", ["5e-324", "1e-310", "1e-300"])
def test_synth_refuses_a_duration_that_makes_the_time_unit_too_fine(tmp_path, planned, duration):
    wts = json.loads((planned.parent / "wts.json").read_text())
    wts["states"].append({"center": [2, 2], "id": "b", "labels": ["b"], "radius": 0.5})
    first = dict(wts["transitions"][0])
    wts["transitions"] += [dict(first, source="a", target="b", duration=3.0),
                           dict(first, source="b", target="a", duration=3.0)]
    wts["transitions"][0]["duration"] = "FINE"
    path = tmp_path / "w.json"
    path.write_text(json.dumps(wts, indent=1).replace('"FINE"', duration))
    result = invoke("synth", path, "--formula", "G F a & G F b", "-o", tmp_path / "r.json")
    assert result.exit_code == 2
    line = next(i for i, s in enumerate(path.read_text().splitlines(), 1) if s.strip() == f'"duration": {duration},')
    assert result.stderr.startswith(f"error: {path}:{line}:")
    assert f"transitions[0].duration: a duration of {duration} s makes synth's time unit" in result.stderr
    assert not (tmp_path / "r.json").exists()


# -- flat chains: their length is no nesting ----------------------------------------------------


def test_a_disturbance_that_is_a_sum_of_many_terms_is_accepted(tmp_path):
    terms = " + ".join(f"0.0001*sin({k}*t)" for k in range(1, 301))  # 300 terms, 600 operators
    result = invoke("check", "--json", mission(tmp_path, terms))
    assert result.exit_code == 0, result.output
    [found] = findings(result, "disturbance-bound")
    assert "||d|| <= 0.03" in found["message"]


def test_a_long_sum_means_what_it_says():
    import casadi

    from tubeplan.model.expr import compile_expr, parse_expr

    x = casadi.SX.sym("x")
    text = " - ".join(["x"] * 2) + "".join(f" + {k}*x - {k + 1}" for k in range(500))
    value = float(casadi.evalf(casadi.substitute(compile_expr(parse_expr(text), {"x": x}), x, 2.0)))
    assert value == 2 - 2 + sum(2 * k - (k + 1) for k in range(500))


def test_real_nesting_is_still_limited():
    from tubeplan.core.errors import SpecSyntaxError
    from tubeplan.model.expr import parse_expr

    with pytest.raises(SpecSyntaxError, match="nested more than 100 levels deep"):
        parse_expr("sin(" * 101 + "t" + ")" * 101)
    with pytest.raises(SpecSyntaxError, match="nested more than 100 levels deep"):
        parse_expr("/".join(["t"] * 102))  # division is not associative: each one nests


def test_a_formula_of_many_conjuncts_is_within_the_depth_limit(planned):
    formula = " & ".join(["F a"] * 101)
    for command in (["synth", planned.parent / "wts.json"], ["evaluate", planned]):
        result = invoke(*command, "--formula", formula, "--max-formula-size", "5000", "-q")
        assert result.exit_code == 0, result.output


def test_chains_of_and_and_or_print_back_to_themselves():
    from tubeplan.model import mitl

    for text in ["a & b & c & d & e", "a | b | c | d", "a & (b & c)", "(a | b) & (c | d) & e", "a & b | c & d & e"]:
        f = mitl.parse(text)
        assert mitl.parse(str(f)) == f
    assert len(mitl.conjuncts(mitl.parse(" & ".join(f"F p{k}" for k in range(400)), max_size=5000))) == 400


# -- small inputs that would ask for very long work --------------------------------------------


def test_a_horizon_beyond_the_limit_is_refused_with_its_cost(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text(BASE.replace("DIST", "0").replace("horizon: 1.0}", "horizon: 100.0}"))
    result = invoke("check", path)
    assert result.exit_code == 2
    assert result.stderr.startswith(f"error: {path}:7:37: nmpc.horizon: the horizon 100 s is 1000 sampling times")
    assert "at most 200" in result.stderr and "s of CPU" in result.stderr


def test_a_replay_of_too_many_steps_is_refused_with_an_estimate(tmp_path, planned):
    result = invoke("execute", mission(tmp_path), planned, "--formula", "F[0,3000] a", "-o", tmp_path / "r.json")
    assert result.exit_code == 2
    assert "sampling steps of 0.1 s; that is about 2 min at a typical 4 ms per step" in result.stderr
    assert "--max-replay-steps" in result.stderr
    assert not (tmp_path / "r.json").exists()


@pytest.mark.slow
def test_the_trials_count_towards_the_replay_limit(tmp_path, planned):
    args = ["execute", mission(tmp_path), planned, "--formula", "F[0,150] a", "-o", tmp_path / "r.json"]
    refused = invoke(*args, "--trials", "10")
    assert refused.exit_code == 2
    assert "in each of 11 replays (the run and 10 trials)" in refused.stderr
    assert invoke(*args, "--trials", "10", "--max-replay-steps", "1").exit_code == 2
    # within the limit, the same replay runs
    assert invoke(*args, "-q").exit_code in (0, 1)


def random_wts(states: int = 100, seed: int = 1) -> dict:
    """A WTS of ``states`` states, four random moves out of each, durations on a 0.1 s grid."""
    import random

    rng = random.Random(seed)
    doc = {"format": "tubeplan-wts/1", "initial": ["s0"], "transitions": [],
           "states": [{"id": f"s{i}", "labels": ["a"] if i % 7 == 0 else []} for i in range(states)],
           "mission": {"specification": "F[0,60] c"}}
    for i in range(states):
        for j in sorted(set(rng.sample(range(states), 4)) - {i}):
            doc["transitions"].append({"source": f"s{i}", "target": f"s{j}",
                                       "duration": rng.choice([0.1, 0.2, 0.3, 0.5])})
    return doc


def test_a_product_beyond_its_limit_is_refused_at_the_formula_with_its_size(tmp_path):
    path = tmp_path / "w.json"
    path.write_text(json.dumps(random_wts(), indent=1))
    result = invoke("synth", path, "--formula", "F[0,60] c", "--max-product-nodes", "2000", "-o", tmp_path / "r.json")
    assert result.exit_code == 2
    assert result.stderr.startswith("error: --formula: the product grew beyond 2000 nodes and ")
    assert "MB so far" in result.stderr and "--max-product-nodes" in result.stderr
    located = invoke("synth", path, "--max-product-nodes", "2000", "-o", tmp_path / "r.json")
    assert located.exit_code == 2
    assert re.match(rf"error: {re.escape(str(path))}:\d+:\d+: mission.specification: the product grew",
                    located.stderr)
    assert not (tmp_path / "r.json").exists()


# -- the JSON readers are as strict as the mission reader ---------------------------------------


def test_a_key_twice_in_a_json_object_is_refused_where_it_repeats(tmp_path, planned):
    text = planned.read_text()
    at = text.index('"period"')
    path = tmp_path / "run.json"
    path.write_text(text[:at] + '"period": -1,\n  ' + text[at:])
    line = path.read_text()[:path.read_text().index('"period": 5')].count("\n") + 1
    for args in (["evaluate", path], ["execute", mission(tmp_path), path, "-o", tmp_path / "r.json"]):
        result = invoke(*args)
        assert result.exit_code == 2
        assert result.stderr.startswith(f"error: {path}:{line}:3: period: the key 'period' appears twice")
    wts = json.loads((planned.parent / "wts.json").read_text())
    text = json.dumps(wts, indent=1).replace('"format": "tubeplan-wts/1"',
                                             '"format": "tubeplan-wts/1", "format": "tubeplan-wts/1"')
    (tmp_path / "w.json").write_text(text)
    result = invoke("synth", tmp_path / "w.json", "-o", tmp_path / "r.json")
    assert result.exit_code == 2 and "format: the key 'format' appears twice" in result.stderr


@pytest.mark.parametrize("label", ["a b", "true", "", "A", "F"])
def test_labels_that_are_no_propositions_are_refused(tmp_path, planned, label):
    wts = json.loads((planned.parent / "wts.json").read_text())
    wts["states"][1]["labels"] = [label]
    (tmp_path / "w.json").write_text(json.dumps(wts, indent=1))
    result = invoke("synth", tmp_path / "w.json", "-o", tmp_path / "r.json")
    assert result.exit_code == 2
    assert re.match(r"error: .*w\.json:\d+:\d+: states\[1\]\.labels\[0\]: must be a proposition: lower-case "
                    rf"letters, digits and _, not starting with a digit, not a formula keyword; got {re.escape(repr(label))}\n",
                    result.stderr)
    run = json.loads(planned.read_text())
    run["cycle"][0]["labels"] = [label]
    (tmp_path / "r.json").write_text(json.dumps(run, indent=1))
    result = invoke("evaluate", tmp_path / "r.json")
    assert result.exit_code == 2 and "cycle[0].labels[0]" in result.stderr


def test_an_empty_state_id_and_no_initial_state_are_malformed(tmp_path, planned):
    wts = json.loads((planned.parent / "wts.json").read_text())
    for change, words in ((lambda d: d["states"][0].update(id=""), "states[0].id: must not be empty"),
                          (lambda d: d.update(initial=[]), "initial: must list at least one initial state")):
        doc = json.loads(json.dumps(wts))
        change(doc)
        (tmp_path / "w.json").write_text(json.dumps(doc, indent=1))
        result = invoke("synth", tmp_path / "w.json", "-o", tmp_path / "r.json")
        assert result.exit_code == 2 and words in result.stderr
    run = json.loads(planned.read_text())
    run["cycle"][0]["state"] = ""
    (tmp_path / "r.json").write_text(json.dumps(run, indent=1))
    assert "cycle[0].state: must not be empty" in invoke("evaluate", tmp_path / "r.json").stderr


def test_a_label_mismatch_is_located_in_both_files(tmp_path, planned):
    run = json.loads(planned.read_text())
    k = next(i for i, s in enumerate(run["cycle"]) if s["labels"] == ["a"])
    run["cycle"][k]["labels"] = []
    path = tmp_path / "r.json"
    path.write_text(json.dumps(run, indent=1))
    m = mission(tmp_path)
    result = invoke("execute", m, path, "-o", tmp_path / "report.json")
    assert result.exit_code == 2
    assert re.match(rf"error: {re.escape(str(path))}:\d+:\d+: cycle\[{k}\]\.labels: ", result.stderr)
    assert f"but in {m}:8:" in result.stderr and "(regions[1].labels) it carries {a}" in result.stderr


@pytest.mark.parametrize("args, words", [
    (["execute", "{mission}", "{run}", "--formula", ""], "the formula is empty"),
    (["abstract", "{mission}", "--pairs", ""], "--pairs is empty"),
    (["synth", "{wts}", "--formula", "  "], "the formula is empty"),
])
def test_empty_options_are_refused(tmp_path, planned, args, words):
    names = {"mission": mission(tmp_path), "run": planned, "wts": planned.parent / "wts.json"}
    result = invoke(*[a.format(**names) for a in args], "-o", tmp_path / "out.json")
    assert result.exit_code == 2 and words in result.stderr
    assert not (tmp_path / "out.json").exists()


def test_a_disturbance_with_poles_between_the_samples_is_a_warning(tmp_path):
    result = invoke("check", "--json", mission(tmp_path, "0.01*tan(t)"))
    assert result.exit_code == 0
    [found] = findings(result, "disturbance-may-be-undefined")
    assert found["severity"] == "warning" and "tan of an interval that may reach a pole" in found["message"]
