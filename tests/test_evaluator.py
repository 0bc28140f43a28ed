"""The reference evaluator against a brute-force oracle, the paper's run, and ``tubeplan evaluate``."""
from __future__ import annotations

import json
from fractions import Fraction

import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeplan.cli.commands import cli
from tubeplan.core.errors import InputError
from tubeplan.logic.evaluator import Verdict, evaluate, evaluate_run, holds, truth_at
from tubeplan.model.formats import dumps, run_from_dict, run_to_dict
from tubeplan.model.mitl import (
    Always,
    And,
    Const,
    Eventually,
    Formula,
    Iff,
    Implies,
    Interval,
    Next,
    Not,
    Or,
    Prop,
    Until,
    format_formula,
    parse,
)
from tubeplan.model.run import Run, RunStep

F = Fraction
SPEC = "G[0,inf) !obs & F[6,12] goal1 & F[20,30] goal2"


def make_run(prefix, cycle, period) -> Run:
    """``prefix``/``cycle``: lists of (state, time, labels) with decimal-string times."""
    steps = lambda items: tuple(RunStep(s, F(t), frozenset(labels)) for s, t, labels in items)
    return Run(True, steps(prefix), steps(cycle), F(period))


# ---------------------------------------------------------------------------------------------
# the brute-force oracle: the semantics of docs/mitl.md on a finite unrolling


def reach(f: Formula, run: Run) -> Fraction:
    """How far after tau(i) a temporal operator at position i needs to look for its earliest
    candidate (a position in its interval where the argument holds, or fails for G).

    A bounded interval ends at its upper bound. For an unbounded one: if a candidate exists,
    the earliest one is no later than tau(i) + lo + (time of the first cycle entry) + period,
    since every cycle index recurs once per period once the cycle has started. For U the
    earliest position in the interval where the right side holds is a witness whenever any
    witness is (it comes no later), so the same bound serves.
    """
    if f.interval.hi is not None:
        return f.interval.hi
    return f.interval.lo + run.cycle[0].time + run.period


def horizon(f: Formula, run: Run, longest_step: Fraction) -> Fraction:
    """A time H such that whether position i satisfies f depends only on the positions with
    time <= tau(i) + H, when every temporal operator only looks as far as its ``reach``."""
    h = lambda g: horizon(g, run, longest_step)
    if isinstance(f, (Prop, Const)):
        return F(0)
    if isinstance(f, Not):
        return h(f.arg)
    if isinstance(f, (And, Or, Implies, Iff)):
        return max(h(f.left), h(f.right))
    if isinstance(f, Next):
        return longest_step + h(f.arg)
    if isinstance(f, Until):
        return reach(f, run) + max(h(f.left), h(f.right))
    return reach(f, run) + h(f.arg)


class Oracle:
    """Plain recursion over an explicit list of positions: the definitions of docs/mitl.md,
    with every temporal operator looking only as far as its ``reach``."""

    def __init__(self, run: Run, until_time: Fraction):
        self.run = run
        self.times, self.labels = [], []
        k = 0
        while not self.times or self.times[-1] <= until_time:
            _, t, labels = run.position(k)
            self.times.append(t)
            self.labels.append(labels)
            k += 1
        self.memo = {}

    def sat(self, f: Formula, i: int) -> bool:
        key = (f, i)
        if key not in self.memo:
            self.memo[key] = self._sat(f, i)
        return self.memo[key]

    def _sat(self, f, i):
        n, tau = len(self.times), self.times

        def later():
            far = tau[i] + reach(f, self.run)
            if far > tau[-1]:
                raise AssertionError("the unrolled run is too short for the oracle")
            return (j for j in range(i, n) if tau[j] <= far and f.interval.contains(tau[j] - tau[i]))

        if isinstance(f, Const):
            return f.value
        if isinstance(f, Prop):
            return f.name in self.labels[i]
        if isinstance(f, Not):
            return not self.sat(f.arg, i)
        if isinstance(f, And):
            return self.sat(f.left, i) and self.sat(f.right, i)
        if isinstance(f, Or):
            return self.sat(f.left, i) or self.sat(f.right, i)
        if isinstance(f, Implies):
            return (not self.sat(f.left, i)) or self.sat(f.right, i)
        if isinstance(f, Iff):
            return self.sat(f.left, i) == self.sat(f.right, i)
        if isinstance(f, Next):
            return f.interval.contains(tau[i + 1] - tau[i]) and self.sat(f.arg, i + 1)
        if isinstance(f, Eventually):
            return any(self.sat(f.arg, j) for j in later())
        if isinstance(f, Always):
            return all(self.sat(f.arg, j) for j in later())
        if isinstance(f, Until):
            return any(self.sat(f.right, j) and all(self.sat(f.left, k) for k in range(i, j)) for j in later())
        raise TypeError(f)


def oracle_truth(f: Formula, run: Run, i: int) -> bool:
    every = list(run.prefix) + list(run.cycle)
    steps = [b.time - a.time for a, b in zip(every, every[1:])]
    steps.append(run.period - (run.cycle[-1].time - run.cycle[0].time))
    _, tau_i, _ = run.position(i)
    return Oracle(run, tau_i + horizon(f, run, max(steps)) + max(steps)).sat(f, i)


# ---------------------------------------------------------------------------------------------
# random runs and formulas

DURATIONS = [F("0.5"), F(1), F("1.5"), F("2.5")]
BOUNDS = [F(0), F("0.5"), F(1), F("1.5"), F(2), F(3), F("4.5")]


@st.composite
def runs(draw):
    n_prefix = draw(st.integers(0, 3))
    n_cycle = draw(st.integers(1, 3))
    labels = st.frozensets(st.sampled_from("pqr"))
    time, prefix, cycle = F(0), [], []
    for k in range(n_prefix + n_cycle):
        if k:
            time += draw(st.sampled_from(DURATIONS))
        step = RunStep(f"s{k}", time, draw(labels))
        (prefix if k < n_prefix else cycle).append(step)
    period = cycle[-1].time - cycle[0].time + draw(st.sampled_from(DURATIONS))
    return Run(True, tuple(prefix), tuple(cycle), period)


@st.composite
def intervals(draw):
    lo = draw(st.sampled_from(BOUNDS))
    if draw(st.integers(0, 3)) == 0:
        return Interval(lo, None, draw(st.booleans()), False)
    hi = draw(st.sampled_from([b for b in BOUNDS if b >= lo] + [F(6)]))
    return Interval(lo, hi, draw(st.booleans()), draw(st.booleans()))


ATOMS = st.one_of(st.sampled_from("pqr").map(Prop), st.booleans().map(Const))
OPERATORS = [Not, And, Or, Implies, Iff, Next, Eventually, Always, Until]


@st.composite
def formulas(draw, depth: int, top: bool = True):
    """Formulas of depth <= ``depth`` with an operator on top: every kind, every interval kind."""
    if depth == 0 or (not top and draw(st.integers(0, 2)) == 0):
        return draw(ATOMS)
    op = draw(st.sampled_from(OPERATORS))
    sub = lambda: draw(formulas(depth - 1, top=False))
    if op is Not:
        return Not(sub())
    if op in (Next, Eventually, Always):
        return op(draw(intervals()), sub())
    if op is Until:
        return Until(draw(intervals()), sub(), sub())
    return op(sub(), sub())


@settings(max_examples=800, deadline=None)
@given(runs(), formulas(3))
def test_evaluator_agrees_with_brute_force_oracle(run, f):
    assert holds(f, run) == oracle_truth(f, run, 0), format_formula(f)


@settings(max_examples=100, deadline=None)
@given(runs(), formulas(3), st.integers(0, 8))
def test_evaluator_agrees_with_oracle_at_later_positions(run, f, i):
    # positions beyond the first cycle check that the cycle's truth does not depend on the repetition
    assert truth_at(f, run, i) == oracle_truth(f, run, i), (format_formula(f), i)


# ---------------------------------------------------------------------------------------------
# hand-checked cases at interval ends (exact rationals)


def test_interval_ends_are_exact():
    # p at t = 0.1 + 0.2 (written as decimals, so exactly 0.3)
    run = make_run([("a", "0", []), ("b", "0.1", []), ("c", "0.3", ["p"])], [("d", "1", [])], "1")
    assert holds(parse("F[0.3,0.3] p"), run)
    assert not holds(parse("F[0,0.3) p"), run)
    assert not holds(parse("F(0.3,inf) p"), run)
    assert holds(parse("X[0.1,0.1] X(0.1,0.2] p"), run)
    assert not holds(parse("X[0.1,0.1] X(0.1,0.2) p"), run)


def test_unbounded_operators_on_the_cycle():
    # cycle a(p) -> b(q) with period 3: p and q recur forever, never together
    run = make_run([("s", "0", [])], [("a", "1", ["p"]), ("b", "2", ["q"])], "3")
    assert holds(parse("G F p & G F q"), run)
    assert not holds(parse("F G p"), run)
    assert holds(parse("G (p -> X[1,1] q)"), run)
    assert holds(parse("G (q -> X[2,2] p)"), run)
    assert not holds(parse("G (q -> X[0,1] p)"), run)
    assert holds(parse("G[1,inf) (p | q)"), run)
    assert not holds(parse("G (p | q)"), run)  # position 0 carries neither
    assert holds(parse("F[1000,1000] p"), run)  # t = 1 + 333 * 3
    assert not holds(parse("F[1000.5,1001) (p | q)"), run)
    assert holds(parse("(!p) U[1,1] p"), run)
    assert not holds(parse("(!p) U[1.5,inf) p"), run)  # p at t = 1 ends the stretch of !p first
    assert holds(parse("true U (p & X q)"), run)
    assert truth_at(parse("p"), run, 1 + 2 * 1000) and not truth_at(parse("p"), run, 2 + 2 * 1000)


def test_until_stops_at_the_first_failure_even_across_the_cycle_end():
    # cycle r, p, {} (period 3): from the p position the left side fails next at the third
    # entry of this repetition, before r comes back in the next one
    run = make_run([], [("a", "0", ["r"]), ("b", "1", ["p"]), ("c", "2", [])], "3")
    assert not truth_at(parse("p U r"), run, 1)
    assert not truth_at(parse("p U r"), run, 4)
    assert truth_at(parse("(p | !r) U r"), run, 1)
    assert holds(parse("F (p & !(p U r))"), run)
    assert evaluate(parse("G (p -> p U r)"), run).position == 1


# ---------------------------------------------------------------------------------------------
# the paper's reported run (docs/method.md)

PAPER_PREFIX = [
    ("R1", "0", []),
    ("R3", "5.2", []),
    ("R5", "11.3", ["goal1"]),
    ("R9", "15.8", []),
    ("R12", "22.9", []),
]


def paper_run(goal2_time: str = "27.7") -> Run:
    """The paper's run, then a cycle R11 -> R12 -> R11 with durations 4.8 that never meets obs."""
    t = F(goal2_time)
    cycle = [("R11", str(t), ["goal2"]), ("R12", str(t + F("4.8")), [])]
    prefix = list(PAPER_PREFIX)
    if t != F("27.7"):
        prefix[-1] = ("R12", str(t - F("4.8")), [])
    return make_run(prefix, cycle, "9.6")


def test_the_papers_run_satisfies_the_papers_formula():
    run = paper_run()
    assert run.position(5)[1] == F("27.7") and run.position(2)[1] == F("11.3")
    verdict = evaluate(parse(SPEC), run)
    assert verdict == Verdict(True)
    assert str(verdict) == "satisfied"


def test_goal2_late_violates_the_deadline_conjunct():
    verdict = evaluate(parse(SPEC), paper_run("30.5"))
    assert not verdict.satisfied
    assert verdict.failing == parse("F[20,30] goal2")
    assert str(verdict) == (
        "violated: F[20,30] goal2: no position within [20,30] s carries goal2; "
        "goal2 first holds at position 5 (R11, t = 30.5 s)"
    )


def test_visiting_an_obstacle_names_the_first_offending_position():
    prefix = PAPER_PREFIX[:3] + [("R2", "15.8", ["obs"])] + PAPER_PREFIX[4:]
    run = make_run(prefix, [("R11", "27.7", ["goal2"]), ("R12", "32.5", [])], "9.6")
    verdict = evaluate(parse(SPEC), run)
    assert verdict.failing == parse("G !obs")
    assert (verdict.position, verdict.time, verdict.state) == (3, F("15.8"), "R2")
    assert verdict.explanation == "position 3 (R2, t = 15.8 s) carries obs"


def test_an_obstacle_in_a_later_repetition_of_the_cycle_is_found():
    run = make_run(PAPER_PREFIX, [("R11", "27.7", ["goal2"]), ("R4", "32.5", ["obs"])], "9.6")
    verdict = evaluate(parse(SPEC), run)
    assert (verdict.failing, verdict.position, verdict.time) == (parse("G !obs"), 6, F("32.5"))
    # obs again at 32.5 + 9.6 = 42.1 s: just outside [33,42], just inside [33,42.1]
    assert evaluate(parse("G[33,40] !obs"), run).satisfied
    assert evaluate(parse("G[33,42] !obs"), run).satisfied
    assert evaluate(parse("G[33,42.1] !obs"), run).position == 8


def test_explanations_of_other_operators():
    run = paper_run()
    assert evaluate(parse("F[0,5] goal1"), run).explanation == (
        "no position within [0,5] s carries goal1; goal1 first holds at position 2 (R5, t = 11.3 s)"
    )
    assert evaluate(parse("F (goal1 & goal2)"), run).explanation == (
        "no position within [0,inf) s satisfies goal1 & goal2; goal1 & goal2 never holds"
    )
    assert evaluate(parse("goal1"), run).explanation == "position 0 (R1, t = 0 s) does not carry goal1"
    assert evaluate(parse("X[6,7] true"), run).explanation == "the first step takes 5.2 s, outside [6,7]"
    v = evaluate(parse("!goal1 U[0,10] goal1"), run)
    assert v.explanation == (
        "no position within [0,10] s carries goal1 with !goal1 holding before it; "
        "!goal1 first fails at position 2 (R5, t = 11.3 s)"
    )
    assert v.position == 2
    assert evaluate(parse("!goal1 U goal1 & G F goal2 & F G !goal2"), run).failing == parse("F G !goal2")


def test_evaluate_run_needs_a_formula_and_a_run():
    run = paper_run()
    assert evaluate_run(Run(True, run.prefix, run.cycle, run.period, formula=SPEC)).satisfied
    with pytest.raises(InputError, match="no formula to evaluate"):
        evaluate_run(run)
    with pytest.raises(InputError, match="holds no run"):
        evaluate_run(Run(False, formula=SPEC, reason="no accepting run"))


# ---------------------------------------------------------------------------------------------
# tubeplan evaluate


def write_run(tmp_path, run: Run, formula=None, name="run.json"):
    data = run_to_dict(Run(run.satisfiable, run.prefix, run.cycle, run.period, formula=formula, reason=run.reason))
    path = tmp_path / name
    path.write_text(dumps(data), encoding="utf-8")
    return path


def invoke(*args, stdin=None):
    return CliRunner().invoke(cli, ["evaluate", *map(str, args)], input=stdin)


def test_cli_satisfied(tmp_path):
    result = invoke(write_run(tmp_path, paper_run(), SPEC))
    assert (result.exit_code, result.stdout) == (0, "satisfied\n")


def test_cli_violated_names_the_conjunct(tmp_path):
    result = invoke(write_run(tmp_path, paper_run("30.5"), SPEC))
    assert result.exit_code == 1
    assert result.stdout.startswith("violated: F[20,30] goal2: no position within [20,30] s carries goal2")


def test_cli_formula_option_overrides_and_reads_stdin(tmp_path):
    text = write_run(tmp_path, paper_run(), SPEC).read_text()
    result = invoke("-", "--formula", "F[0,5] goal1", stdin=text)
    assert result.exit_code == 1
    assert result.stdout.startswith("violated: F[0,5] goal1: ")
    assert invoke("-", "--formula", "F[5,12] goal1", stdin=text).exit_code == 0


def test_cli_malformed_inputs_exit_2_without_traceback(tmp_path):
    cases = {
        "no formula": (write_run(tmp_path, paper_run(), None, "a.json"), [], "no formula to evaluate"),
        "bad formula": (write_run(tmp_path, paper_run(), SPEC, "b.json"), ["--formula", "F[5,2] p"],
                        "formula syntax error at column 2: bad interval [5,2]"),
        "no run": (tmp_path / "c.json", [], "holds no run"),
        "not json": (tmp_path / "d.json", [], "not valid JSON"),
        "bad times": (tmp_path / "e.json", [], "times must increase strictly"),
        "missing": (tmp_path / "missing.json", [], "cannot read run"),
    }
    (tmp_path / "c.json").write_text(json.dumps(
        {"format": "tubeplan-run/1", "formula": SPEC, "satisfiable": False, "reason": "no accepting run"}))
    (tmp_path / "d.json").write_text("{ not json")
    bad = run_to_dict(paper_run())
    bad["prefix"][2]["time"] = 1
    (tmp_path / "e.json").write_text(json.dumps(bad))
    for name, (path, extra, message) in cases.items():
        result = invoke(path, *extra)
        assert result.exit_code == 2, name
        assert message in result.stderr, (name, result.stderr)
        assert result.stderr.startswith("error: "), name
        assert "Traceback" not in result.stderr + result.stdout, name
        assert result.stdout == "", name


def test_cli_run_file_error_gives_line_and_column(tmp_path):
    bad = run_to_dict(paper_run())
    bad["prefix"][2]["time"] = 1
    path = tmp_path / "run.json"
    path.write_text(dumps(bad))
    lines = dumps(bad).splitlines()  # keys sorted: "time" is the last key of its step
    line = next(i for i, text in enumerate(lines, 1) if text.endswith('"time": 1'))
    column = lines[line - 1].index("1") + 1
    result = invoke(path)
    assert result.exit_code == 2
    assert result.stderr == f"error: {path}:{line}:{column}: prefix[2].time: times must increase strictly\n"


def test_run_files_round_trip_through_the_format():
    run = paper_run()
    again = run_from_dict(json.loads(dumps(run_to_dict(run)), parse_float=Fraction, parse_int=Fraction))
    assert evaluate(parse(SPEC), again) == evaluate(parse(SPEC), run)
