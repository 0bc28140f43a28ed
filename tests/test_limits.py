"""Inputs that used to hang, exhaust memory or end in a traceback are refused quickly and clearly.

Every refusal is one located message (``error: FILE:LINE:COL: key.path: message``) with exit
status 2 and no traceback. Every test runs under a deadline of a few seconds, so that a
regression fails fast instead of hanging the suite. The big inputs are generated here.
"""
from __future__ import annotations

import contextlib
import json
import re
import signal
from pathlib import Path

import pytest
from click.testing import CliRunner
from helpers import GOOD, paper_wts, paper_wts_file

from tubeplan.cli.commands import cli
from tubeplan.core import limits
from tubeplan.model import mitl
from tubeplan.model.formats import dumps, wts_to_dict
from tubeplan.model.mission import Mission
from tubeplan.model.missionfile import load_mission_text
from tubeplan.model.mitl import parse
from tubeplan.model.teamfile import load_any_mission

ROOT = Path(__file__).resolve().parent.parent
PATROL = ROOT / "missions" / "patrol.yaml"
PAPER_SPEC = "G !obs & F[6,12] goal1 & F[20,30] goal2"


class TookTooLong(BaseException):
    """Raised by the deadline; not an Exception, so that nothing on the way swallows it."""


@contextlib.contextmanager
def deadline(seconds: float):
    def fire(_signum, _frame):
        raise TookTooLong(f"more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def tubeplan(*args, stdin=None, seconds: float = 10):
    """``tubeplan ARGS`` as a user runs it, within ``seconds``; never a traceback."""
    with deadline(seconds):
        result = CliRunner().invoke(cli, [str(a) for a in args], input=stdin)
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    return result


def refused(result, prefix: str, words: str):
    """Exit status 2 and one ``error:`` line that starts with ``prefix`` and contains ``words``."""
    assert result.exit_code == 2, result.output
    first = result.stderr.splitlines()[0]
    assert first.startswith(f"error: {prefix}"), first
    assert words in first, first
    assert sum(line.startswith("error:") for line in result.stderr.splitlines()) == 1


def position(text: str, offset: int) -> str:
    """``LINE:COL`` (1-based) of ``offset`` in ``text``."""
    return f"{text.count(chr(10), 0, offset) + 1}:{offset - text.rfind(chr(10), 0, offset)}"


def mission_file(tmp_path, text: str, name="m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def good_with(old: str, new: str) -> str:
    text = GOOD.read_text()
    assert old in text
    return text.replace(old, new, 1)


@pytest.fixture
def paper_file(tmp_path):
    return paper_wts_file(tmp_path, PAPER_SPEC)


def patrol_run(tmp_path, formula="G !obs & G F a & G F b", satisfiable=True, first="home") -> Path:
    data = {"format": "tubeplan-run/1", "formula": formula, "satisfiable": satisfiable}
    if satisfiable:
        data.update(prefix=[{"state": first, "time": 0, "labels": []}],
                    cycle=[{"state": "a", "time": 5, "labels": ["a"]}, {"state": "b", "time": 10, "labels": ["b"]}],
                    period=10)
    else:
        data["reason"] = "no accepting run"
    path = tmp_path / "run.json"
    path.write_text(json.dumps(data, indent=1))
    return path


# ---------------------------------------------------------------------------------------------
# the defaults leave every example far inside


def formula_size_and_depth(f) -> tuple:
    below = [formula_size_and_depth(g) for g in mitl.children(f)]
    return 1 + sum(s for s, _ in below), 1 + max((d for _, d in below), default=0)


def test_every_example_mission_is_far_inside_the_limits():
    paths = sorted((ROOT / "missions").glob("*.yaml")) + sorted((ROOT / "benchmarks" / "missions").glob("*.yaml"))
    assert paths
    for path in paths:
        with deadline(10):
            loaded = load_any_mission(path)
        for m in [loaded] if isinstance(loaded, Mission) else [r.mission for r in loaded.robots]:
            assert m.nmpc.steps * 10 <= limits.MAX_HORIZON_STEPS, path
            size, depth = formula_size_and_depth(m.formula())
            assert size * 10 <= limits.MAX_FORMULA_SIZE and depth * 10 <= limits.MAX_NESTING, path


# ---------------------------------------------------------------------------------------------
# item 17: inputs that hang or grow memory


def billion_laughs(levels=9) -> str:
    lines = ["l0: &l0 [" + ", ".join(["lol"] * 10) + "]"]
    lines += [f"l{k}: &l{k} [" + ", ".join([f"*l{k - 1}"] * 10) + "]" for k in range(1, levels + 1)]
    return "\n".join(lines) + "\n"


def test_yaml_alias_expansion_is_limited(tmp_path):
    path = mission_file(tmp_path, billion_laughs())
    result = tubeplan("check", path)
    refused(result, f"{path}:4:", f"aliases expand the document beyond {limits.MAX_YAML_ALIAS_NODES} nodes")


def test_yaml_alias_expansion_within_the_limit_is_read():
    text = good_with("name: small", "description: &d hello\nname: *d")
    m = load_mission_text(text, file="m.yaml")
    assert m.name == m.description == "hello"


def test_a_bound_of_a_million_million_seconds_is_refused_by_synth(paper_file):
    result = tubeplan("synth", paper_file, "--formula", "G[0,1000000000000] !obs")
    refused(result, "--formula: ", "time bound 1000000000000 s is 10000000000000 ticks of the time unit 0.1 s")
    assert f"at most {limits.MAX_CLOCK_TICKS} ticks" in result.stderr and "--max-clock-ticks" in result.stderr


def test_a_bound_from_the_wts_is_located_in_the_wts(tmp_path):
    data = wts_to_dict(paper_wts())
    data["mission"] = {"name": "paper", "specification": "G[0,1000000000000] !obs"}
    path = tmp_path / "wts.json"
    text = dumps(data)
    path.write_text(text)
    result = tubeplan("synth", path)
    at = position(text, text.index('"G[0,1000000000000]'))
    refused(result, f"{path}:{at}: mission.specification: ", "time bound 1000000000000 s")


def test_product_nodes_are_limited(paper_file):
    result = tubeplan("synth", paper_file, "--formula", "G[0,100000] !obs", "--max-product-nodes", "2000")
    refused(result, "--formula: ", "product grew beyond 2000 nodes and ")
    assert "raise --max-product-nodes" in result.stderr


def test_product_of_a_2000_state_wts_is_limited(tmp_path):
    n = 2000
    states = [{"id": f"s{i}", "labels": []} for i in range(n)]
    transitions = [{"source": f"s{i}", "target": f"s{(i * 7 + k) % n}", "duration": 1 + k / 10}
                   for i in range(n) for k in range(1, 6)]
    path = tmp_path / "wts.json"
    path.write_text(json.dumps({"format": "tubeplan-wts/1", "states": states, "initial": ["s0"],
                                "transitions": transitions}))
    result = tubeplan("synth", path, "--formula", "F[0,100] b", "--max-product-nodes", "20000")
    refused(result, "--formula: ", "product grew beyond 20000 nodes")


def test_product_limit_can_be_raised(paper_file):
    result = tubeplan("synth", paper_file, "--formula", "G[0,100] !obs", "--max-product-nodes", "100000")
    assert result.exit_code == 0, result.output


def balanced_conjunction(leaves: int) -> str:
    parts = ["p"] * leaves
    while len(parts) > 1:
        parts = [f"({a} & {b})" for a, b in zip(parts[::2], parts[1::2])] + (parts[-1:] if len(parts) % 2 else [])
    return parts[0]


def test_formula_size_is_limited_and_can_be_raised(tmp_path):
    path = tmp_path / "wts.json"
    path.write_text(json.dumps({"format": "tubeplan-wts/1", "states": [{"id": "a", "labels": ["p"]}],
                                "initial": ["a"], "transitions": [{"source": "a", "target": "a", "duration": 1}]}))
    text = balanced_conjunction(256)  # 511 nodes, 9 levels deep
    result = tubeplan("synth", path, "--formula", text)
    refused(result, "formula syntax error at column ",
            f"the formula has more than {limits.MAX_FORMULA_SIZE} operators and propositions")
    assert "--max-formula-size" in result.stderr
    assert tubeplan("synth", path, "--formula", text, "--max-formula-size", "600").exit_code == 0
    run = tmp_path / "run.json"
    assert tubeplan("synth", path, "--formula", "G p", "-o", run).exit_code == 0
    refused(tubeplan("evaluate", run, "--formula", text), "formula syntax error", "more than 500 operators")
    assert tubeplan("evaluate", run, "--formula", text, "--max-formula-size", "600").exit_code == 0


def test_g_f_nested_a_hundred_times_is_refused_at_the_column_of_the_limit(paper_file):
    text = "G F " * 100 + "goal1"
    result = tubeplan("synth", paper_file, "--formula", text, seconds=5)
    refused(result, "formula syntax error at column 201: ",
            f"the formula is nested more than {limits.MAX_NESTING} levels deep")
    assert result.stderr.splitlines()[-2:] == ["  " + text, "  " + " " * 200 + "^"]


def test_fhocp_horizon_steps_are_limited(tmp_path):
    path = mission_file(tmp_path, good_with("horizon: 1.0", "horizon: 100000"))
    result = tubeplan("check", path)
    refused(result, f"{path}:23:12: nmpc.horizon: ",
            f"1000000 sampling times of 0.1 s; at most {limits.MAX_HORIZON_STEPS}")


@pytest.mark.parametrize("bound", ["1000000000000", "9" * 400])
def test_execute_refuses_a_replay_beyond_the_limit(tmp_path, bound):
    run = patrol_run(tmp_path, f"G[0,{bound}] !obs")
    text = run.read_text()
    result = tubeplan("execute", PATROL, run, "-o", tmp_path / "report.json")
    at = position(text, text.index('"G[0,'))
    refused(result, f"{run}:{at}: formula: ", f"at most {limits.MAX_REPLAY_SECONDS} s")
    assert not (tmp_path / "report.json").exists()


def test_execute_refuses_too_many_cycles(tmp_path):
    result = tubeplan("execute", PATROL, patrol_run(tmp_path), "--cycles", "100000000")
    refused(result, "--cycles: ", f"at most {limits.MAX_REPLAY_SECONDS} s")


# ---------------------------------------------------------------------------------------------
# item 18: deep inputs and other tracebacks


@pytest.mark.parametrize("depth", [200, 490, pytest.param(100_000, marks=pytest.mark.slow)])
def test_deep_formulas_are_refused_by_synth_and_evaluate(tmp_path, paper_file, depth):
    text = "F " * depth + "goal1"
    refused(tubeplan("synth", paper_file, "--formula", text), "formula syntax error at column 201: ",
            "nested more than 100 levels deep")
    run = tmp_path / "run.json"
    assert tubeplan("synth", paper_file, "-o", run).exit_code == 0
    refused(tubeplan("evaluate", run, "--formula", text), "formula syntax error at column 201: ",
            "nested more than 100 levels deep")


def test_a_formula_at_the_depth_limit_is_evaluated(tmp_path, paper_file):
    run = tmp_path / "run.json"
    assert tubeplan("synth", paper_file, "-o", run).exit_code == 0
    result = tubeplan("evaluate", run, "--formula", "F " * 99 + "goal1")
    assert (result.exit_code, result.stdout) == (0, "satisfied\n")


def test_a_deep_specification_is_located_in_the_mission(tmp_path):
    path = mission_file(tmp_path, good_with('specification: "G !obs & F[0,20] goal"',
                                            'specification: "' + "! " * 490 + 'goal"'))
    line = next(i for i, text in enumerate(path.read_text().splitlines(), 1) if text.startswith("specification"))
    column = len('specification: "') + 201
    result = tubeplan("check", path)
    refused(result, f"{path}:{line}:{column}: specification: ",
            "nested more than 100 levels deep")


def test_a_deep_expression_is_located_in_the_mission(tmp_path):
    expr = "-(" * 490 + "ux" + ")" * 490
    path = mission_file(tmp_path, good_with("- ux - 0.1*vx", "- " + expr))
    result = tubeplan("check", path)
    refused(result, f"{path}:13:{7 + 200}: dynamics.f[0]: ", "nested more than 100 levels deep")


def test_deep_yaml_is_refused(tmp_path):
    path = mission_file(tmp_path, "description: " + "[" * 490 + "]" * 490 + "\n")
    result = tubeplan("check", path)
    refused(result, f"{path}:1:{13 + 100}: ", f"nested more than {limits.MAX_NESTING} levels deep")


def test_deep_yaml_through_aliases_is_refused(tmp_path):
    # each anchor nests 90 levels and ends in the previous one: few nodes, deep once expanded
    lines = ["a0: &a0 x"] + [f"a{k}: &a{k} " + "[" * 90 + f"*a{k - 1}" + "]" * 90 for k in range(1, 12)]
    path = mission_file(tmp_path, "\n".join(lines) + "\n")
    result = tubeplan("check", path)
    refused(result, f"{path}:", "nested more than 100 levels deep")


def test_recursive_yaml_alias_is_refused(tmp_path):
    path = mission_file(tmp_path, "tubeplan: 1\nname: &x [*x]\n")
    result = tubeplan("check", path)
    refused(result, f"{path}:2:11: ", "recursive alias *x")


@pytest.mark.parametrize("char", ["\x00", "\x1b"])
def test_control_characters_are_located(tmp_path, char):
    path = mission_file(tmp_path, good_with("name: small", f"name: sm{char}all"))
    result = tubeplan("check", path)
    refused(result, f"{path}:3:9: ", f"invalid YAML: the character {char!r} is not allowed")


@pytest.mark.parametrize("digits", [310, 400, 1000])
def test_integers_beyond_the_largest_float_are_located(tmp_path, digits):
    path = mission_file(tmp_path, good_with("radius: 0.1", "radius: 1" + "0" * (digits - 1)))
    result = tubeplan("check", path)
    refused(result, f"{path}:6:11: robot.radius: ", f"an integer of {digits} digits is out of range")


@pytest.mark.parametrize("command", ["execute", "run"])
def test_a_negative_seed_is_a_usage_error(tmp_path, command):
    args = [PATROL, patrol_run(tmp_path)] if command == "execute" else [PATROL, "--out", tmp_path / "out"]
    result = tubeplan(command, *args, "--seed", "-5")
    assert result.exit_code == 2
    assert "Invalid value for '--seed'" in result.stderr


@pytest.mark.parametrize("f0", ["ux - 0.1*sqrt(vx^2+vy^2)", "x^(+ux)"])
def test_nan_in_f_is_reported_like_infinity(tmp_path, f0):
    path = mission_file(tmp_path, good_with("- ux - 0.1*vx", f"- {f0}"))
    result = tubeplan("check", path, seconds=60)
    assert result.exit_code == 1, result.output
    assert "[jacobian-not-finite]" in result.stdout


def test_deep_json_is_refused(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    refused(tubeplan("synth", path, "--formula", "F p"), f"{path}:1:101: ",
            f"nested more than {limits.MAX_NESTING} levels deep")
    refused(tubeplan("evaluate", path, "--formula", "F p"), f"{path}:1:101: ", "nested more than 100 levels deep")


def test_json_strings_with_brackets_do_not_count_as_nesting(paper_file):
    data = json.loads(paper_file.read_text())
    data["mission"]["name"] = "[" * 500 + '\\"{'
    paper_file.write_text(json.dumps(data))
    assert tubeplan("synth", paper_file, "-q").exit_code == 0


def test_mission_not_utf8_is_located(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_bytes(b"tubeplan: 1\nname: caf\xe9\n")
    refused(tubeplan("check", path), f"{path}:2:10: ", "not UTF-8 text (invalid continuation byte at byte 21)")
    refused(tubeplan("check", "-", stdin=path.read_bytes()), "<stdin>:2:10: ", "not UTF-8 text")


def test_wts_not_utf8_is_located(tmp_path):
    path = tmp_path / "wts.json"
    path.write_bytes('{"format": "tubeplan-wts/1", "name": "caf\xe9"}'.encode("latin-1"))
    refused(tubeplan("synth", path, "--formula", "F a"), f"{path}:1:42: ",
            "not UTF-8 text (invalid continuation byte at byte 41)")
    refused(tubeplan("synth", "-", "--formula", "F a", stdin=path.read_bytes()), "<stdin>:1:42: ", "not UTF-8 text")


def test_a_run_file_without_a_run_is_located(tmp_path):
    run = patrol_run(tmp_path, satisfiable=False)
    text = run.read_text()
    at = position(text, text.index("false"))
    refused(tubeplan("evaluate", run), f"{run}:{at}: satisfiable: ", "the run file holds no run")
    refused(tubeplan("execute", PATROL, run), f"{run}:{at}: satisfiable: ", "the run file holds no run")


@pytest.mark.slow
def test_a_run_state_that_is_no_region_is_located(tmp_path):
    run = patrol_run(tmp_path, first="R1")
    text = run.read_text()
    at = position(text, text.index('"R1"'))
    refused(tubeplan("execute", PATROL, run), f"{run}:{at}: prefix[0].state: ",
            "run state 'R1' is not a region of mission 'patrol'")


def test_a_time_that_cannot_be_written_exactly_is_located(tmp_path):
    text = ('{"format": "tubeplan-wts/1", "states": [{"id": "a", "labels": ["p"]}, {"id": "b", "labels": []}], '
            '"initial": ["a"], "transitions": [{"source": "a", "target": "b", "duration": 0.1234567890123}, '
            '{"source": "b", "target": "a", "duration": 100000.1}]}')
    path = tmp_path / "wts.json"
    path.write_text(text)
    result = tubeplan("synth", path, "--formula", "G F p", "-o", tmp_path / "run.json")
    refused(result, f"{path}:{position(text, text.index('100000.1'))}: transitions[1].duration: ",
            "100000.2234567890123 cannot be written as a JSON number without rounding")
    assert not (tmp_path / "run.json").exists()


def test_the_messages_of_formula_limits_name_the_limit():
    with pytest.raises(Exception, match=re.escape("more than 3 operators")):
        parse("a & b & c", max_size=3)
    assert parse("a & b", max_size=3) == parse("a & b")


def test_json_numbers_beyond_the_largest_float_are_located(tmp_path):
    text = ('{"format": "tubeplan-wts/1", "states": [{"id": "a", "labels": ["p"], "center": [1e400]}], '
            '"initial": ["a"], "transitions": [{"source": "a", "target": "a", "duration": 1, '
            '"stats": {"x": ' + "1" * 400 + '.5}}]}')
    path = tmp_path / "wts.json"
    path.write_text(text)
    refused(tubeplan("synth", path, "--formula", "G p"), f"{path}:{position(text, text.index('1e400'))}: "
            "states[0].center[0]: ", "is out of range")
    path.write_text(text.replace("[1e400]", "[1]"))
    assert tubeplan("synth", path, "--formula", "G p", "-q").exit_code == 0
