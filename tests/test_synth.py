"""synth against independent oracles: brute-force lasso enumeration and a lasso evaluator.

The oracles (a naive lasso evaluator checked against the reference evaluator, and the lasso
enumeration) live in ``tests/helpers.py``, shared with the automaton and TChecker tests.
"""
from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path

import networkx as nx
import pytest
from click.testing import CliRunner
from helpers import (
    all_lassos,
    check_holds,
    formula_strategy,
    paper_formula,
    paper_wts,
    paper_wts_file,
    pinwheel,
    wts_of,
    wts_strategy,
)
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from tubeplan.cli.commands import cli
from tubeplan.logic.automaton import TimedBuchiAutomaton, formula_constants
from tubeplan.logic.product import Lasso, Product, shortest_form, time_unit
from tubeplan.model import mitl
from tubeplan.model.formats import dumps, load_run, wts_to_dict
from tubeplan.model.run import Run
from tubeplan.model.wts import WTS, State, Transition
from tubeplan.stages.synth import synthesize

Fr = Fraction


def assert_valid_run(wts: WTS, run: Run):
    duration = {(t.source, t.target): t.duration for t in wts.transitions}
    every = list(run.prefix) + list(run.cycle)
    assert every[0].state in wts.initial and every[0].time == 0
    for a, b in zip(every, every[1:]):
        assert duration[a.state, b.state] == b.time - a.time
    closing = run.period - (run.cycle[-1].time - run.cycle[0].time)
    assert duration[run.cycle[-1].state, run.cycle[0].state] == closing
    for s in every:
        assert s.labels == wts.labels(s.state)


def cost(run: Run) -> Fraction:
    return run.cycle[0].time + run.period


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(wts_strategy(), formula_strategy())
def test_synth_agrees_with_brute_force(wts, formula):
    result = synthesize(wts, formula, explain=False)
    satisfying = [r for r in all_lassos(wts) if check_holds(formula, r)]
    if not result.run.satisfiable:
        event("unsatisfiable")
        assert satisfying == [], "synth found no run, brute force found one"
        return
    event("satisfiable")
    run = result.run
    assert_valid_run(wts, run)
    assert check_holds(formula, run)
    if satisfying:
        # the plan is the least WTS lasso: never longer than any lasso brute force finds
        best = min(satisfying, key=cost)
        assert cost(run) <= cost(best), (cost(run), cost(best))
    assert run.extra["least"] == {"proven": True}


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(wts_strategy(), formula_strategy(), st.integers(0, 12))
def test_a_search_cut_short_gives_a_lower_bound_no_lasso_beats(wts, formula, budget):
    """With a budget of a few paths, the plan is the product's and ``least`` says how far below it a
    plan could be: no lasso that brute force finds is shorter than the lower bound."""
    run = synthesize(wts, formula, explain=False, max_lasso_search=budget).run
    if not run.satisfiable:
        return
    satisfying = [r for r in all_lassos(wts) if check_holds(formula, r)]
    least = run.extra["least"]
    if least["proven"]:
        assert all(cost(run) <= cost(r) for r in satisfying)
    else:
        event("cut short")
        assert least["lower_bound"] <= cost(run)
        assert all(least["lower_bound"] <= cost(r) for r in satisfying)


def test_a_long_bounded_always_costs_no_more_than_the_unbounded_one():
    """``G[0,100] !obs`` is met by the cycle that meets ``G !obs``; the product's own least lasso
    must first let its clock pass 100 s, the robot need not."""
    wts = wts_of([("h", []), ("a", ["a"]), ("o", ["obs"])],
                 [("h", "a", 2), ("a", "h", 3), ("h", "o", 1), ("o", "h", 1), ("a", "a", 1)], ["h"])
    always = synthesize(wts, mitl.parse("G !obs")).run
    bounded = synthesize(wts, mitl.parse("G[0,100] !obs")).run
    assert cost(bounded) == cost(always) == 3  # h -> a, then a's 1 s self-loop
    assert bounded.extra["statistics"]["wts_lassos"]["complete"]


# -- known answers ----------------------------------------------------------------------------


def test_pinwheel_2_3_4_has_no_run():
    wts, f = pinwheel((2, 3, 4))
    assert not synthesize(wts, f, explain=False).run.satisfiable


def test_pinwheel_3_4_5_has_a_run():
    wts, f = pinwheel((3, 4, 5))
    run = synthesize(wts, f, explain=False).run
    assert run.satisfiable
    assert_valid_run(wts, run)
    assert check_holds(f, run)


def test_paper_formula_gives_the_papers_route():
    wts, f = paper_wts(), paper_formula()
    run = synthesize(wts, f).run
    assert run.satisfiable
    assert_valid_run(wts, run)
    assert check_holds(f, run)
    steps = [run.position(i) for i in range(len(run.prefix) + 3 * len(run.cycle))]
    assert not any("obs" in labels for _, _, labels in steps)
    assert any("goal1" in labels and 6 <= time <= 12 for _, time, labels in steps)
    assert any("goal2" in labels and 20 <= time <= 30 for _, time, labels in steps)
    # R1 -> R3 -> R5 -> R9 -> R12 -> R11 at 27.7 s, then the 2 s dwell forever
    assert [s.state for s in run.prefix] == ["R1", "R3", "R5", "R9", "R12"]
    assert [(s.state, s.time) for s in run.cycle] == [("R11", Fr("27.7"))]
    assert run.period == 2


def test_unsatisfiable_reason_names_the_conjunct():
    wts = paper_wts()
    I = mitl.Interval
    f = mitl.And(paper_formula(), mitl.Eventually(I(Fr(1), Fr(2), True, True), mitl.Prop("goal2")))
    run = synthesize(wts, f).run
    assert not run.satisfiable
    assert run.reason == ("F[1,2] goal2: no run reaches a goal2 state between 1 s and 2 s: the earliest any run "
                          "arrives at one is 6 s")


def test_exact_time_open_and_closed_bounds():
    # a -> b takes exactly 1.5 s: F[0,1.5] b holds, F[0,1.5) b does not
    wts = wts_of([("a", []), ("b", ["b"])], [("a", "b", "1.5"), ("b", "b", "1")], ["a"])
    I = mitl.Interval
    closed = mitl.Eventually(I(Fr(0), Fr(3, 2), True, True), mitl.Prop("b"))
    half_open = mitl.Eventually(I(Fr(0), Fr(3, 2), True, False), mitl.Prop("b"))
    assert synthesize(wts, closed).run.satisfiable
    assert not synthesize(wts, half_open).run.satisfiable
    # X constrains the next delay
    assert synthesize(wts, mitl.Next(I(Fr(3, 2), Fr(3, 2), True, True), mitl.Prop("b"))).run.satisfiable
    assert not synthesize(wts, mitl.Next(I(Fr(0), Fr(3, 2), False, False), mitl.Prop("b"))).run.satisfiable


def test_shortest_form_shrinks_cycle_and_rolls_prefix():
    lasso = Lasso(prefix=[("a", 0), ("b", 1)], cycle=[("a", 3), ("b", 4), ("a", 6), ("b", 7)], period=6)
    short = shortest_form(lasso)
    assert short.prefix == []
    assert short.cycle == [("a", 0), ("b", 1)]
    assert short.period == 3


# -- the command line ---------------------------------------------------------------------------

PAPER_SPEC = "G[0,inf) !obs & F[6,12] goal1 & F[20,30] goal2"


def synth_cli(*args):
    return CliRunner().invoke(cli, ["synth", *map(str, args)])


@pytest.fixture
def paper_file(tmp_path):
    return paper_wts_file(tmp_path, PAPER_SPEC)


def test_cli_run_found(paper_file, tmp_path):
    out = tmp_path / "run.json"
    result = synth_cli(paper_file, "-o", out)
    assert result.exit_code == 0, result.output
    run = load_run(out)
    assert run.satisfiable and run.formula == PAPER_SPEC
    assert check_holds(paper_formula(), run)
    assert run.extra["automaton"]["locations"] > 0 and run.extra["product"]["nodes"] > 0
    assert len(run.extra["wts"]["sha256"]) == 64
    assert "synth_seconds" in run.extra["statistics"]
    assert "run found" in result.stderr


def test_cli_stdout_by_default_and_formula_override(paper_file):
    result = synth_cli(paper_file, "--formula", "F[20,30] goal2", "-q")
    assert result.exit_code == 0
    assert '"formula": "F[20,30] goal2"' in result.stdout and result.stderr == ""


def test_cli_no_run_exit_1_with_reason(paper_file, tmp_path):
    out = tmp_path / "run.json"
    result = synth_cli(paper_file, "--formula", PAPER_SPEC + " & F[1,2] goal2", "-o", out)
    assert result.exit_code == 1
    run = load_run(out)
    assert not run.satisfiable
    assert run.reason == ("F[1,2] goal2: no run reaches a goal2 state between 1 s and 2 s: the earliest any run "
                          "arrives at one is 6 s")
    assert "no accepting run: F[1,2] goal2" in result.stderr


@pytest.mark.parametrize("content, args, message", [
    ("{", [], "not valid JSON"),
    ('{"format": "tubeplan-wts/1", "states": [{"id": "a", "labels": []}], "initial": ["a"], '
     '"transitions": [{"source": "a", "target": "a", "duration": 0}]}', ["--formula", "F a"],
     "transitions[0].duration: must be positive, got 0"),
    ('{"format": "tubeplan-wts/1", "states": [{"id": "a", "labels": []}], "initial": ["a"], '
     '"transitions": [{"source": "a", "target": "a", "duration": -1.5}]}', ["--formula", "F a"],
     "transitions[0].duration: must be positive, got -1.5"),
    ('{"format": "tubeplan-wts/1", "states": [{"id": "a", "labels": []}], "initial": ["a"], '
     '"transitions": [{"source": "a", "target": "a", "duration": 1}]}', [],
     "no formula: the WTS has no mission.specification; give --formula"),
    ('{"format": "tubeplan-wts/1", "states": [{"id": "a", "labels": [], "center": ["x", 1]}], '
     '"initial": ["a"], "transitions": [{"source": "a", "target": "a", "duration": 1}]}', ["--formula", "F a"],
     "states[0].center[0]: must be a number, got a string"),
    ('{"format": "tubeplan-wts/1", "states": [{"id": "a", "labels": []}], "initial": ["a"], '
     '"transitions": [{"source": "a", "target": "a", "duration": NaN}]}', ["--formula", "F a"],
     "transitions[0].duration: NaN is not a JSON number"),
    ('{"format": "tubeplan-wts/1", "states": [{"id": "a", "labels": []}], "initial": ["a"], '
     '"transitions": [{"source": "a", "target": "a", "duration": 1e999999999}]}', ["--formula", "F a"],
     "transitions[0].duration: 1e999999999 is out of range"),
    ('{"format": "tubeplan-wts/1", "states": [{"id": "a", "labels": ["p"]}, {"id": "b", "labels": []}], '
     '"initial": ["a"], "transitions": [{"source": "a", "target": "b", "duration": 0.1234567890123}, '
     '{"source": "b", "target": "a", "duration": 100000.1}]}', ["--formula", "G F p"],
     "100000.2234567890123 cannot be written as a JSON number without rounding"),
    ('{"format": "tubeplan-wts/1", "name": "caf\xe9"}'.encode("latin-1"), ["--formula", "F a"],
     "not UTF-8 text (invalid continuation byte at byte 41)"),
    (None, ["--formula", "F[1,2 goal2"], "formula syntax error at column 7"),
    (None, ["--export-tba", "tba.xml"], "automaton export needs a .tck, .dot or .json file name"),
])
def test_cli_malformed_input_exit_2(tmp_path, paper_file, content, args, message):
    path = paper_file
    if content is not None:
        path = tmp_path / "bad.json"
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    out = tmp_path / "run.json"
    result = synth_cli(path, *args, "-o", out)
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("error: ") and message in result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()


def test_cli_wts_error_gives_line_and_column(tmp_path):
    path = tmp_path / "wts.json"
    path.write_text('{"format": "tubeplan-wts/1",\n'
                    ' "states": [{"id": "a", "labels": ["p"]}],\n'
                    ' "initial": ["a"],\n'
                    ' "transitions": [\n'
                    '   {"source": "a", "target": "a", "duration": 1},\n'
                    '   {"source": "a", "target": "c", "duration": 1}]}\n')
    result = synth_cli(path, "--formula", "F p")
    assert result.exit_code == 2
    assert result.stderr == f"error: {path}:6:30: transitions[1].target: unknown state 'c'\n"


def test_cli_caret_under_the_bad_column(paper_file):
    result = synth_cli(paper_file, "--formula", "F[1,2 goal2")
    assert result.stderr.splitlines()[-2:] == ["  F[1,2 goal2", "        ^"]


@pytest.mark.parametrize("spec, reason", [
    ("G !obs & F goal1 & F[0.5,1.5] goal1 & F[40,50] goal2 & G[0,1] !goal2",
     "F[0.5,1.5] goal1: no run reaches a goal1 state between 0.5 s and 1.5 s: the earliest any run arrives at one "
     "is 2 s"),
    ("F[0,30] goal2 & G !goal2", "G !goal2: every run visits a goal2 state"),
    ("F[0,2] goal1 & G !obs",
     "no run of the WTS satisfies all conjuncts together, though each one alone is satisfiable"),
    ("obs", "obs: no initial state is labelled obs"),
])
def test_reason_names_the_smallest_failing_conjunct(spec, reason):
    run = synthesize(paper_wts(), mitl.parse(spec)).run
    assert not run.satisfiable and run.reason == reason


def test_reason_when_the_wts_has_no_infinite_run():
    wts = wts_of([("a", []), ("b", ["p"])], [("a", "b", "1")], ["a"])
    run = synthesize(wts, mitl.Eventually(mitl.Interval(), mitl.Prop("p"))).run
    assert run.reason == "the WTS has no infinite run: every path ends in a state without outgoing transitions"
    wts = wts_of([("a", [])], [("a", "a", "1")], [])
    assert synthesize(wts, mitl.Const(True)).run.reason == "the WTS has no initial state"


# -- the product's least lasso, against a search over (node, sets visited) in networkx ------------


def least_product_lasso(product) -> float:
    """min over v of dist(v) + the shortest closed walk through v inside its SCC visiting every set."""
    import math

    import networkx as nx

    g = product.graph
    best = math.inf
    for comp in nx.strongly_connected_components(g):
        layered = nx.DiGraph()
        for u in comp:
            for w in g.successors(u):
                if w in comp:
                    for m in range(product.full + 1):
                        layered.add_edge((u, m), (w, m | product.acceptance_mask(w)), weight=g[u][w]["weight"])
        for v in comp:
            # a closed walk ends with an edge into v: one step from any (u, m) with v a successor
            lengths = nx.single_source_dijkstra_path_length(layered, (v, product.acceptance_mask(v))) \
                if layered.has_node((v, product.acceptance_mask(v))) else {}
            for (u, m), d in lengths.items():
                if u in comp and g.has_edge(u, v) and m | product.acceptance_mask(v) == product.full:
                    best = min(best, product.dist[v] + d + g[u][v]["weight"])
    return best


@st.composite
def larger_wts(draw):
    n = draw(st.integers(4, 9))
    ids = [f"s{i}" for i in range(n)]
    states = tuple(State(i, frozenset(draw(st.lists(st.sampled_from(["a", "b", "c"]), max_size=1)))) for i in ids)
    pairs = [(ids[i], ids[(i + 1) % n]) for i in range(n)]
    pairs += draw(st.lists(st.tuples(st.sampled_from(ids), st.sampled_from(ids)), max_size=2 * n))
    pairs = list(dict.fromkeys(pairs))
    transitions = tuple(Transition(a, b, draw(st.sampled_from([Fr(1), Fr(2), Fr(3), Fr(5, 2)]))) for a, b in pairs)
    return WTS(states, (ids[0],), transitions)


RECURRING = ["G F a", "G F a & G F b", "G F a & G F b & G F c", "G (a -> F[0,4] b)", "F G !c & G F a",
             "G F (a & F[1,3] b)", "(!a U b) & G F c", "G F[0,6] a",
             # no acceptance set: searched from a feedback vertex set
             "G !c", "G[0,7] !a", "F[2,5] b", "G (a -> F[0,3] b)", "true"]


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(larger_wts(), st.sampled_from(RECURRING))
def test_the_products_least_lasso_agrees_with_a_layered_graph_search(wts, text):
    formula = mitl.parse(text)
    unit = time_unit(list(formula_constants(formula)) + [t.duration for t in wts.transitions])
    product = Product(wts, TimedBuchiAutomaton(formula, unit), unit)
    product.explore(math.inf)
    found = product.best_lasso()
    expected = least_product_lasso(product)
    if found is None:
        assert expected == math.inf
        return
    event("hubs" if any(product._hubs(c) for c in nx.strongly_connected_components(product.graph)
                        if len(c) > 1) else "per node")
    assert found[0] == expected
    lasso = found[1]
    # the lasso is a real run of the WTS of the cost found (in its shortest form, at most that)
    assert lasso.cost <= found[0]


@pytest.mark.slow
def test_the_cycle_searches_grow_with_the_accepting_nodes_not_with_the_component(monkeypatch):
    import sys
    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    try:
        from synth_scale import grid_wts
    finally:
        sys.path.pop(0)
    wts = grid_wts(2000, {"R1500": ["b"], "R300": ["c"]}, 1)
    calls = {"cycle": 0, "sweep": 0}
    for name in calls:
        original = getattr(Product, f"_{name}")

        def counted(self, *args, _original=original, _name=name, **kwargs):
            calls[_name] += 1
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(Product, f"_{name}", counted)
    result = synthesize(wts, mitl.parse("G F b & G F c"), explain=False)
    assert result.run.satisfiable
    nodes = result.product.nodes
    # both recurring states are on the plan's cycle
    assert {"R1500", "R300"} <= {s.state for s in result.run.cycle}
    # per component, at most three searches per node of its smallest acceptance set (a few here),
    # where one search per node would be thousands
    assert calls["cycle"] + calls["sweep"] < nodes / 20, (calls, nodes)


def test_the_lasso_search_limit_keeps_the_products_answer_and_says_so(tmp_path):
    """With no budget for the WTS-lasso search, ``G[0,10] !obs`` gets the product's least lasso
    (13 s: its clock must first pass 10 s) and the run file says the plan is not proven least;
    with the default budget it gets s0 -> s2 and s2's 3 s loop (6 s)."""
    wts = wts_of([("s0", []), ("s1", ["obs"]), ("s2", [])],
                 [("s1", "s1", 1), ("s0", "s2", 3), ("s2", "s2", 3), ("s2", "s1", 3)], ["s0"])
    formula = mitl.parse("G[0,10] !obs")
    unlimited = synthesize(wts, formula).run
    limited = synthesize(wts, formula, max_lasso_search=0).run
    assert cost(unlimited) == 6 and unlimited.extra["least"] == {"proven": True}
    assert cost(limited) == 13 and limited.extra["least"]["proven"] is False
    assert "max_lasso_search" in limited.extra["least"]["why"]
    # the lower bound is honest: the least plan (6 s) is not below it
    assert 0 <= limited.extra["least"]["lower_bound"] <= 6
    assert check_holds(formula, limited) and check_holds(formula, unlimited)
    # on the command line the limit is --max-lasso-search
    path = tmp_path / "wts.json"
    path.write_text(dumps(wts_to_dict(wts)))
    out = tmp_path / "run.json"
    res = synth_cli(path, "--formula", "G[0,10] !obs", "-o", out, "--max-lasso-search", "0")
    assert res.exit_code == 0, res.output
    run = load_run(out)
    assert cost(run) == 13 and run.extra["least"]["proven"] is False
    res = synth_cli(path, "--formula", "G[0,10] !obs", "-o", out)
    assert res.exit_code == 0 and cost(load_run(out)) == 6


@pytest.mark.slow
def test_five_timed_goals_on_twenty_states_are_met_by_a_repeated_cycle_proven_least():
    """The 20-state case of benchmarks/synth_scale.py: the product's least lasso takes 53.4 s, but a
    39.8 s lasso meets the later windows on its cycle's second turn; the search proves it least."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("synth_scale", Path(__file__).parents[1] / "benchmarks" /
                                                  "synth_scale.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    goals = {f"R{i}": [f"g{k}"] for k, i in enumerate((3, 7, 11, 15, 19))}
    wts = bench.grid_wts(20, goals, seed=2)
    windows = [(5, 25), (15, 40), (25, 60), (35, 80), (45, 100)]
    text = " & ".join(f"F[{a},{b}] g{k}" for k, (a, b) in enumerate(windows))
    result = synthesize(wts, mitl.parse(text), explain=False)
    run = result.run
    products = synthesize(wts, mitl.parse(text), explain=False, max_lasso_search=0).run
    assert cost(products) == Fraction("53.4") and products.extra["least"]["proven"] is False
    assert cost(run) == Fraction("39.8") and run.extra["least"] == {"proven": True}
    assert check_holds(mitl.parse(text), run)
    # the later goals are met only on later turns of the cycle: its period is shorter than their windows' ends
    assert run.period < 45
