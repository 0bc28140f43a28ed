"""The mission file: loading, defaults, located errors through the CLI, and expressions vs numpy."""
from __future__ import annotations

import math
import pickle
from pathlib import Path

import casadi
import numpy as np
import pytest
from click.testing import CliRunner
from helpers import FIXTURES, GOOD, PAPER, run_check
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tubeplan.cli.commands import cli
from tubeplan.core.errors import MissionError, SpecSyntaxError
from tubeplan.model.expr import compile_expr, parse_expr
from tubeplan.model.missionfile import load_mission, load_mission_text

# name, key path, line, column, words the message must contain (all exit status 2)
MALFORMED = [
    ("broken_yaml", "", 5, 1, "invalid YAML"),
    ("unknown_key", "robot.radus", 6, 3, "unknown key 'radus' in robot (allowed: radius, initial); did you mean 'radius'?"),
    ("unknown_top_key", "bound", 21, 1, "did you mean 'bounds'?"),
    ("wrong_type", "robot.radius", 6, 11, "must be a number, got a string 'big'"),
    ("boolean_number", "robot.radius", 6, 11, "must be a number, got a boolean true"),
    ("wrong_length", "robot.initial.position", 7, 23, "must have 2 entries (one per coordinate), got 3"),
    ("negative_radius", "regions[1].radius", 27, 40, "must be positive, got -0.7"),
    ("overlapping_regions", "regions[2]", 28, 5, "region pond overlaps region home"),
    ("region_outside_workspace", "regions[1]", 27, 5, "region shop (center (4.5, 0), radius 1) is not inside the workspace"),
    ("robot_in_no_region", "robot.initial.position", 7, 23, "the robot starts in no region"),
    ("robot_larger_than_region", "regions[0].radius", 26, 40, "region home is not larger than the robot: radius 1 <= robot radius 1.2"),
    ("undeclared_name", "dynamics.f[0]", 13, 16, "undeclared name 'vz'"),
    ("time_outside_disturbance", "dynamics.f[1]", 14, 19, "undeclared name 't'"),
    ("expression_syntax", "dynamics.f[1]", 14, 16, "expression syntax error: unexpected end of the expression"),
    ("unknown_function", "dynamics.f[1]", 14, 12, "unknown function 'sinh'"),
    ("wrong_arity", "dynamics.f[1]", 14, 12, "atan2 takes 2 arguments, got 1"),
    ("formula_syntax", "specification", 29, 33, "formula syntax error"),
    ("duplicate_id", "regions[2].id", 28, 10, "duplicate region id 'shop' (also regions[1])"),
    ("keyword_label", "regions[1].labels[1]", 27, 58, "must be a proposition"),
    ("missing_required_key", "", 2, 1, "missing required top-level key 'specification'"),
    ("wrong_version", "tubeplan", 2, 11, "unsupported mission format version 2"),
    ("duplicate_yaml_key", "name", 4, 1, "duplicate key 'name'"),
    ("reserved_name", "dynamics.position[1]", 9, 17, "'pi' is reserved"),
    ("not_positive_definite", "nmpc.R", 24, 6, "must be positive definite"),
    ("horizon_not_multiple", "nmpc.horizon", 23, 12, "must be a whole number (at least 1) of sampling times"),
]


@pytest.mark.parametrize("name, path, line, column, words", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_mission_is_one_located_message_and_status_2(name, path, line, column, words):
    file = FIXTURES / "bad" / f"{name}.yaml"
    result = run_check(file)
    assert result.exit_code == 2
    assert result.stdout == ""
    first = result.stderr.splitlines()[0]
    prefix = f"error: {file}:{line}:{column}: " + (f"{path}: " if path else "")
    assert first.startswith(prefix), first
    assert words in first
    assert sum(line.startswith("error:") for line in result.stderr.splitlines()) == 1


@pytest.mark.parametrize("name, path, line, column, words", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_library_raises_mission_error_with_location(name, path, line, column, words):
    with pytest.raises(MissionError) as info:
        load_mission(FIXTURES / "bad" / f"{name}.yaml")
    assert (info.value.path, info.value.line, info.value.column) == (path, line, column)


def test_an_integer_too_long_for_python_is_a_located_error(tmp_path):
    file = tmp_path / "big.yaml"
    file.write_text(GOOD.read_text().replace("radius: 0.1", "radius: 1" + "0" * 5000, 1))
    result = run_check(file)
    assert result.exit_code == 2
    assert result.stderr.startswith(f"error: {file}:") and "robot.radius: an integer of 5001 digits is out of range" in result.stderr


def test_syntax_errors_show_the_text_with_a_caret():
    result = run_check(FIXTURES / "bad" / "undeclared_name.yaml")
    lines = result.stderr.splitlines()
    assert lines[1:3] == ["  ux - 0.1*vz", "           ^"]
    result = run_check(FIXTURES / "bad" / "formula_syntax.yaml")
    lines = result.stderr.splitlines()
    assert lines[1] == "  G !obs & F[0,20 goal"
    assert lines[2].index("^") == lines[1].index("goal")


def test_missing_file_is_status_2():
    result = run_check(FIXTURES / "nope.yaml")
    assert result.exit_code == 2
    assert result.stderr.startswith(f"error: {FIXTURES / 'nope.yaml'}: no such file")


def test_good_mission_values_and_defaults():
    m = load_mission(GOOD)
    assert m.name == "small" and m.n == 2 and m.initial_region == "home"
    assert m.dynamics.position == ("x", "y") and m.dynamics.f_text == ("ux - 0.1*vx", "uy - 0.1*vy")
    assert m.region("shop").labels == frozenset({"goal"}) and m.region("shop").center == (3.0, 0.0)
    assert m.nmpc.Q == tuple(tuple(float(i == j) for j in range(4)) for i in range(4))  # default identity
    assert m.nmpc.R == ((0.5, 0.0), (0.0, 0.5))
    assert m.nmpc.P == m.nmpc.Q
    assert m.nmpc.terminal_epsilon == pytest.approx((1.0 - 0.1) / 2)  # half the room in the smallest region
    assert (m.nmpc.nominal_reset, m.nmpc.max_transition_time, m.nmpc.terminal, m.nmpc.solver) == (False, 30.0, "soft", "auto")
    assert m.nmpc.steps == 10
    assert (m.tube.mode, m.tube.k, m.tube.rho, m.tube.max_gain) == ("auto", "auto", "auto", None)
    assert m.abstraction.dwell is None and m.abstraction.skip_labels == ()
    assert m.warnings == ()
    assert len(m.sha256) == 64
    assert m.location("regions[1].radius") == (27, 40)


MINIMAL = """\
tubeplan: 1
workspace: {lower: [-2], upper: [2]}
robot: {radius: 0.1, initial: {position: [0.5]}}
dynamics: {position: [p], velocity: [w], input: [a], f: [a], disturbance_bound: 0.1}
constraints: {velocity: {lower: [-1], upper: [1]}, input: {lower: [-1], upper: [1]}}
nmpc: {sampling_time: 0.2, horizon: 1}
regions: [{id: A, center: [0.5], radius: 0.5}, {id: B, center: [-1.2], radius: 0.5, labels: [b]}]
specification: "F b & F treasure"
"""


def test_minimal_mission_defaults_and_unused_proposition_warning():
    m = load_mission_text(MINIMAL, "tiny")
    assert m.name == "tiny" and m.n == 1
    assert m.robot.initial_velocity == (0.0,)
    assert m.dynamics.disturbance_text == ("0",)
    assert m.bounds.lipschitz is None and m.bounds.J_lower is None
    assert m.initial_region == "A"
    assert [w.code for w in m.warnings] == ["unused-proposition"]
    assert "'treasure'" in m.warnings[0].message and m.warnings[0].line == 8
    d = m.dynamics.disturbance_function()
    assert float(d(1.0, [0.3], [0.0], [0.5])) == 0.0


def test_unused_proposition_is_refused_as_run_refuses_it_unless_allowed(tmp_path):
    file = tmp_path / "m.yaml"
    text = GOOD.read_text().replace('F[0,20] goal"', 'F[0,20] goal & F treasure"')
    file.write_text(text)
    result = run_check(file)
    assert result.exit_code == 2
    line = next(i for i, s in enumerate(text.splitlines(), 1) if "treasure" in s)
    column = text.splitlines()[line - 1].index("treasure") + 1  # at the proposition, inside the formula
    assert result.stderr.startswith(f"error: {file}:{line}:{column}: specification: proposition 'treasure' ")
    assert "--allow-unused-propositions goes on" in result.stderr
    allowed = run_check(file, "--allow-unused-propositions")
    assert allowed.exit_code == 0
    assert f"warning: {file}:{line}:{column}: specification:" in allowed.stdout and "'treasure'" in allowed.stdout


def test_mission_pickles_and_rebuilds_its_functions():
    m = load_mission(PAPER)
    m2 = pickle.loads(pickle.dumps(m))
    assert m2 == m
    f = m2.dynamics.f_function()
    x, y, u1, u2 = -1.3, 0.4, 0.2, -0.7
    got = np.array(f([x, y], [0.1, 0.2], [u1, u2])).ravel()
    want = [0.25 * x**2 + u1, (0.1 - 0.1 * math.exp(-x)) / (1 + math.exp(-x)) + 0.25 * y**2 + u2 + 0.1 * u2**3]
    np.testing.assert_allclose(got, want, rtol=1e-14)
    d = np.array(m2.dynamics.disturbance_function()(2.0, [x, y], [0, 0], [u1, u2])).ravel()
    np.testing.assert_allclose(d, [0.25 * math.cos(2.0), 0.25 * math.sin(2.0)], rtol=1e-14)


def test_paper_mission_is_the_papers_example():
    m = load_mission(PAPER)
    assert len(m.regions) == 14 and all(r.radius == 0.7 for r in m.regions)
    labels = {r.id: set(r.labels) for r in m.regions}
    assert {i for i, ls in labels.items() if ls == {"obs"}} == {"R2", "R4", "R6", "R7", "R8", "R10"}
    assert labels["R5"] == {"goal1"} and labels["R11"] == {"goal2"}
    assert m.initial_region == "R1" and m.robot.initial_position == (-3.8, 3.8)
    assert m.input == type(m.input)((-2.125, -2.125), (2.125, 2.125))
    assert (m.nmpc.sampling_time, m.nmpc.horizon, m.nmpc.steps) == (0.1, 1.2, 12)
    assert (m.bounds.lipschitz, m.bounds.J_lower, m.dynamics.disturbance_bound) == (2.5, 1.0, 0.25)


# ------------------------------------------------------------------------------------------------
# Expressions against numpy


def evaluate(text, **values):
    symbols = {k: casadi.SX.sym(k) for k in values}
    fn = casadi.Function("e", list(symbols.values()), [compile_expr(parse_expr(text), symbols)])
    return float(fn(*values.values()))


PRECEDENCE = [
    ("-x^2", lambda x, y: -(x**2)),
    ("-x**2", lambda x, y: -(x**2)),
    ("2^3^2", lambda x, y: 2.0 ** 9),
    ("x^-2", lambda x, y: x**-2),
    ("x - y - 1", lambda x, y: (x - y) - 1),
    ("x / y / 2", lambda x, y: (x / y) / 2),
    ("x * y ^ 2", lambda x, y: x * y**2),
    ("-x * y", lambda x, y: -x * y),
    ("1.5e-1 * x + .5", lambda x, y: 0.15 * x + 0.5),
    ("2 * pi * x", lambda x, y: 2 * math.pi * x),
    ("atan2(y, x) + min(x, y) - max(x, y)", lambda x, y: math.atan2(y, x) + min(x, y) - max(x, y)),
    ("abs(x)^3 + tanh(y) + sqrt(abs(y)) + log(1 + x^2)",
     lambda x, y: abs(x) ** 3 + math.tanh(y) + math.sqrt(abs(y)) + math.log(1 + x**2)),
    ("(0.1 - 0.1*exp(-x))/(1 + exp(-x))", lambda x, y: 0.1 * math.tanh(x / 2)),
    ("sin(x)*cos(y) - tan(x/5)", lambda x, y: math.sin(x) * math.cos(y) - math.tan(x / 5)),
    ("+x - -y", lambda x, y: x + y),
]


@pytest.mark.parametrize("text, oracle", PRECEDENCE, ids=[p[0] for p in PRECEDENCE])
def test_expression_precedence_and_functions_against_python(text, oracle):
    rng = np.random.default_rng(7)
    for x, y in rng.uniform(-3, 3, size=(20, 2)):
        assert evaluate(text, x=x, y=y) == pytest.approx(oracle(x, y), rel=1e-12, abs=1e-12)


# random fully parenthesised expressions, printed to text and evaluated directly with numpy
_UNARY = {"exp": lambda a: np.exp(np.tanh(a)), "sin": np.sin, "cos": np.cos, "tanh": np.tanh, "abs": np.abs}
_BINARY = {"+": np.add, "-": np.subtract, "*": np.multiply, "min": np.minimum, "max": np.maximum,
           # atan2 tells -0.0 from +0.0 on its branch cut (y = 0, x < 0), and whether a zero made of
           # constants comes out signed depends on how CasADi folds them (-(pi - pi) is -0.0 there,
           # -0.0/pi is +0.0): both answers are right, so such cases are left out (the sample points
           # are random, so a zero here always comes from constants)
           "atan2": lambda a, b: _atan2(a, b)}


def _atan2(a, b):
    assume(not np.any((np.asarray(a) == 0) & (np.asarray(b) < 0)))
    return np.arctan2(a, b)


def _leaf():
    return st.one_of(
        st.sampled_from(["x", "y", "z"]).map(lambda n: (n, lambda e, n=n: e[n])),
        st.floats(-10, 10, allow_nan=False).map(lambda c: (repr(c), lambda e, c=c: c + 0 * e["x"])),
        st.just(("pi", lambda e: math.pi + 0 * e["x"])),
    )


def _extend(children):
    def unary(pair):
        (name, (text, fn)) = pair
        if name == "exp":  # keep exp bounded: exp(tanh(.))
            return (f"exp(tanh({text}))", lambda e: _UNARY["exp"](fn(e)))
        return (f"{name}({text})", lambda e: _UNARY[name](fn(e)))

    def binary(triple):
        op, (ta, fa), (tb, fb) = triple
        if op in ("min", "max", "atan2"):
            return (f"{op}({ta}, {tb})", lambda e: _BINARY[op](fa(e), fb(e)))
        return (f"({ta}) {op} ({tb})", lambda e: _BINARY[op](fa(e), fb(e)))

    def divide(pair):
        (ta, fa), (tb, fb) = pair
        return (f"({ta}) / (1 + ({tb})^2)", lambda e: fa(e) / (1 + fb(e) ** 2))

    def power(pair):
        (ta, fa), k = pair
        return (f"({ta})^{k}", lambda e: fa(e) ** k)

    def negate(child):
        ta, fa = child
        return (f"-({ta})", lambda e: -fa(e))

    return st.one_of(
        st.tuples(st.sampled_from(sorted(_UNARY)), children).map(unary),
        st.tuples(st.sampled_from(sorted(_BINARY)), children, children).map(binary),
        st.tuples(children, children).map(divide),
        st.tuples(children, st.integers(0, 3)).map(power),
        children.map(negate),
    )


@settings(max_examples=60, deadline=None)
@given(st.recursive(_leaf(), _extend, max_leaves=8))
def test_random_expressions_compile_like_numpy(pair):
    text, oracle = pair
    x, y, z = (casadi.SX.sym(n) for n in "xyz")
    fn = casadi.Function("e", [x, y, z], [compile_expr(parse_expr(text), {"x": x, "y": y, "z": z})])
    points = np.random.default_rng(3).uniform(-2, 2, size=(3, 25))
    got = np.array(fn.map(25)(points[0], points[1], points[2])).ravel()
    want = np.broadcast_to(oracle({"x": points[0], "y": points[1], "z": points[2]}), got.shape)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("text, column", [("x +", 4), ("x ** * 2", 6), ("(x", 3), ("2x", 2), ("x $ 2", 3),
                                          ("sin(x, y)", 1), ("", 1)])
def test_expression_syntax_error_columns(text, column):
    with pytest.raises(SpecSyntaxError) as info:
        parse_expr(text)
    assert info.value.column == column
    assert info.value.caret.splitlines()[1].index("^") - 2 == column - 1


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_mutated_missions_load_or_raise_mission_error(data):
    lines = GOOD.read_text().splitlines(keepends=True)
    kind = data.draw(st.sampled_from(["delete", "duplicate", "replace"]))
    i = data.draw(st.integers(0, len(lines) - 1))
    if kind == "delete":
        del lines[i]
    elif kind == "duplicate":
        lines.insert(i, lines[i])
    else:
        j = data.draw(st.integers(0, max(len(lines[i]) - 2, 0)))
        ch = data.draw(st.sampled_from(list("{}[]:,-'\"#&*!|>%@` \t0x.9e")))
        lines[i] = lines[i][:j] + ch + lines[i][j + 1:]
    try:
        mission = load_mission_text("".join(lines), "mutant", file="mutant.yaml")
    except MissionError as exc:
        assert str(exc).startswith("mutant.yaml")
        assert exc.line is None or 1 <= exc.line <= len(lines) + 1
    else:
        assert mission.n >= 1


def test_numbers_written_without_a_dot_still_count_as_numbers():
    text = GOOD.read_text().replace("radius: 0.1", "radius: 1e-1")
    assert load_mission_text(text).robot.radius == 0.1


def test_expression_grammar_ships_with_the_package():
    from importlib import resources

    from tubeplan.core.resources import grammar_text

    text = grammar_text("expr.lark")
    assert 'POW: "**" | "^"' in text
    packaged = resources.files("tubeplan").joinpath("grammar", "expr.lark")
    source = Path(__file__).parent.parent / "grammar" / "expr.lark"
    assert text == (packaged.read_text() if packaged.is_file() else source.read_text())


def test_check_reads_the_mission_from_stdin():
    result = CliRunner().invoke(cli, ["check", "-"], input=GOOD.read_text())
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith("mission small (<stdin>)")
    result = CliRunner().invoke(cli, ["check", "-"], input="tubeplan: [1\n")
    assert result.exit_code == 2 and result.stderr.startswith("error: <stdin>:")
