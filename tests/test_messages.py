"""Messages a newcomer meets: each says what went wrong, where, and what would help."""
from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli

ROOT = Path(__file__).resolve().parent.parent
PATROL = ROOT / "missions" / "patrol.yaml"


def invoke(*args, stdin=None):
    result = CliRunner().invoke(cli, [str(a) for a in args], input=stdin)
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    return result


@pytest.mark.parametrize("command, made", [(["synth"], "tubeplan abstract MISSION"),
                                           (["evaluate"], "tubeplan synth WTS")])
def test_a_mission_given_where_a_json_file_is_read_is_named_as_such(command, made):
    result = invoke(*command, PATROL)
    assert result.exit_code == 2
    assert result.stderr.startswith(f"error: {PATROL}:1:1: not valid JSON")
    assert "this looks like a mission file (YAML)" in result.stderr and made in result.stderr


def test_an_empty_standard_input_points_at_the_command_before(tmp_path):
    result = invoke("synth", "-", "-o", tmp_path / "run.json", stdin="")
    assert result.exit_code == 2
    assert "standard input is empty, where a WTS file was expected" in result.stderr
    assert "the command before this one in the pipe probably failed" in result.stderr
    empty = tmp_path / "run.json"
    empty.write_text("")
    result = invoke("evaluate", empty)
    assert result.exit_code == 2 and f"{empty}:1:1: the file is empty, where a run file was expected" in result.stderr


def test_a_deadline_no_motion_can_meet_is_found_by_check_before_abstract():
    path = ROOT / "missions" / "unreachable.yaml"
    result = invoke("check", path)
    assert result.exit_code == 1
    [line] = [s for s in result.stdout.splitlines() if "[deadline-unreachable]" in s]
    text = path.read_text().splitlines()
    row = next(i for i, s in enumerate(text, 1) if s.startswith("specification:"))
    assert line.startswith(f"error: {path}:{row}:{text[row - 1].index('goal') + 1}: specification: F[0,1.5] goal: "
                           "no run can be in a goal region before 1.65 s")


def test_the_least_travel_time_is_that_of_full_acceleration_then_cruise():
    from tubeplan.stages.check import _least_travel_time

    # from rest, a = 2, v_max = 4: 2 s and 4 m to reach v_max, then cruise
    assert _least_travel_time(4.0, 0.0, 4.0, 2.0) == pytest.approx(2.0)
    assert _least_travel_time(12.0, 0.0, 4.0, 2.0) == pytest.approx(4.0)
    assert _least_travel_time(1.0, 0.0, 4.0, 2.0) == pytest.approx(1.0)  # d = a t^2 / 2
    assert _least_travel_time(3.0, 1.0, 4.0, 2.0) == pytest.approx((13 ** 0.5 - 1) / 2)  # t + t^2 = 3
    assert _least_travel_time(0.0, 0.0, 4.0, 2.0) == 0.0


def test_synth_names_the_earliest_arrival_a_deadline_misses(tmp_path):
    import json

    wts = {"format": "tubeplan-wts/1", "initial": ["home"],
           "states": [{"id": "home", "labels": []}, {"id": "mid", "labels": []}, {"id": "rack", "labels": ["pick"]}],
           "transitions": [{"source": "home", "target": "mid", "duration": 2.5},
                           {"source": "mid", "target": "rack", "duration": 2.4},
                           {"source": "rack", "target": "home", "duration": 3}]}
    path = tmp_path / "w.json"
    path.write_text(json.dumps(wts))
    result = invoke("synth", path, "--formula", "F[0,2] pick & G F pick")
    assert result.exit_code == 1
    assert "F[0,2] pick: no run reaches a pick state between 0 s and 2 s: the earliest any run arrives at one " \
           "is 4.9 s" in result.output


@pytest.mark.slow  # the tube advice scans input boxes: about 15 s
def test_dynamics_no_tube_holds_for_are_located_at_f_with_the_part_of_the_box(tmp_path):
    text = PATROL.read_text()
    f_line = next(s for s in text.splitlines() if "ux - 0.5*vx" in s or "- ux" in s)
    assert "ux" in f_line
    path = tmp_path / "m.yaml"
    path.write_text(text.replace(f_line, f_line.replace("ux", "ux*cos(y)", 1)))
    result = invoke("check", path)
    assert result.exit_code == 1
    lines = result.stdout.splitlines()
    [k] = [i for i, s in enumerate(lines) if "[tube-not-certified]" in s]
    assert re.match(rf"error: {re.escape(str(path))}:\d+:\d+: dynamics.f: ", lines[k])
    gain = lines[k + 1]
    assert "the input gain d(vx')/d(ux) ranges over" in gain and "reaches 0 on the box, where y in" in gain
    # cos(y) <= 0 exactly for |y| >= pi/2: the slices reported contain that part and little more
    parts = [tuple(map(float, p.split(", "))) for p in re.findall(r"\[(-?[\d.]+, -?[\d.]+)\]", gain.split("where")[1])]
    assert any(a <= -1.6 and b >= -math.pi / 2 - 0.1 for a, b in parts) and any(a <= math.pi / 2 + 0.1 for a, b in parts)
    assert all(not (a > -1.5 and b < 1.5) for a, b in parts)
    assert "still none" not in result.stdout


@pytest.mark.parametrize("change, at, words", [
    (("  velocity: [vx, vy]", "   velocity: [vx, vy]"), ":4: ", "this line is indented to column 4, which matches no key"),
    (("  velocity: [vx, vy]", "\tvelocity: [vx, vy]"), ":1: ", "a tab: YAML indents with spaces only"),
    (("disturbance_bound: 0.075", "disturbance_bound 0.075"), ":3: ", "a line without ':' where a key was expected"),
    (("velocity: [vx, vy]", "velocity: [vx, vy"), ":8: ", "a list in brackets is not closed here (opened at line"),
    (("name: patrol", "name: patrol: two"), ":13: ", "a ':' followed by a space inside a value: put the value in"),
])
def test_yaml_errors_say_what_is_wrong_and_the_likely_fix(tmp_path, change, at, words):
    path = tmp_path / "m.yaml"
    text = PATROL.read_text()
    assert change[0] in text
    path.write_text(text.replace(change[0], change[1], 1))
    result = invoke("check", path)
    assert result.exit_code == 2
    first = result.stderr.splitlines()[0]
    assert re.match(rf"error: {re.escape(str(path))}:\d+{at}invalid YAML: ", first), first
    assert words in first
    assert "<block" not in result.stderr and "token" not in result.stderr


@pytest.mark.slow  # two abstracts in fresh processes, one compiling the solver
def test_without_a_c_compiler_abstract_says_so_once(tmp_path):
    import os
    import subprocess
    import sys

    mission = tmp_path / "m.yaml"
    mission.write_text((ROOT / "tests" / "fixtures" / "five.yaml").read_text())
    empty = tmp_path / "bin"
    empty.mkdir()
    env = dict(os.environ, PATH=str(empty), TUBEPLAN_CACHE=str(tmp_path / "cache"))
    args = [sys.executable, "-m", "tubeplan", "abstract", str(mission), "--pairs", "A:C,C:A", "--workers", "2",
            "-o", str(tmp_path / "w.json")]
    result = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stderr.count("no C compiler (gcc or cc) on PATH") == 1
    assert "apt-get install gcc" in result.stderr
    with_compiler = subprocess.run(args, env=dict(env, PATH=os.environ["PATH"]), capture_output=True, text=True,
                                   timeout=300)
    assert with_compiler.returncode == 0 and "no C compiler" not in with_compiler.stderr


def test_the_earliest_arrival_is_the_shortest_path_to_a_labelled_state():
    import random
    from fractions import Fraction

    import networkx as nx

    from tubeplan.model.wts import WTS, State, Transition, earliest_arrival

    rng = random.Random(7)
    for _ in range(200):
        n = rng.randint(1, 8)
        states = tuple(State(f"s{i}", frozenset(["p"]) if rng.random() < 0.25 else frozenset()) for i in range(n))
        pairs = {(rng.randrange(n), rng.randrange(n)) for _ in range(rng.randint(0, 3 * n))}
        transitions = tuple(Transition(f"s{a}", f"s{b}", Fraction(rng.randint(1, 30), 10), {})
                            for a, b in sorted(pairs) if a != b)
        initial = tuple(sorted({f"s{rng.randrange(n)}" for _ in range(rng.randint(1, 2))}))
        wts = WTS(states=states, initial=initial, transitions=transitions)
        graph = nx.DiGraph()
        graph.add_nodes_from(s.id for s in states)
        graph.add_weighted_edges_from((t.source, t.target, t.duration) for t in transitions)
        lengths = nx.multi_source_dijkstra_path_length(graph, set(initial))
        targets = [lengths[s.id] for s in states if "p" in s.labels and s.id in lengths]
        assert earliest_arrival(wts, "p") == (min(targets) if targets else None)
