"""Team missions (``robots:``): reading, robot types, located errors, qualified propositions, ``check``."""
from __future__ import annotations

import json
import math
import re
from fractions import Fraction
from pathlib import Path

import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli
from tubeplan.core.errors import MissionError, SpecSyntaxError
from tubeplan.model import mitl
from tubeplan.model.missionfile import load_mission, load_mission_text
from tubeplan.model.teamfile import load_any_mission_text, load_team_mission, load_team_mission_text
from tubeplan.stages.checkteam import check_team_mission

REPO = Path(__file__).resolve().parent.parent
SWAP = REPO / "missions" / "swap.yaml"

TEAM = """\
tubeplan: 1
name: pair
workspace: {lower: [-4, -2], upper: [4, 2]}
robots:
  - {id: r1, radius: 0.15, initial: {position: [-3, 0]}}
  - {id: r2, radius: 0.15, initial: {position: [3, 0]}}
  - {id: r3, radius: 0.2, initial: {position: [0, 1.4]}}
dynamics:
  position: [x, y]
  velocity: [vx, vy]
  input: [ux, uy]
  f: [ux - 0.5*vx, uy - 0.5*vy]
  disturbance_bound: 0.02
constraints:
  velocity: {lower: [-1, -1], upper: [1, 1]}
  input: {lower: [-1.5, -1.5], upper: [1.5, 1.5]}
nmpc: {sampling_time: 0.1, horizon: 1.0}
regions:
  - {id: w, center: [-3, 0], radius: 0.5, labels: [west]}
  - {id: m, center: [0, 1.4], radius: 0.5, labels: [bay]}
  - {id: e, center: [3, 0], radius: 0.5, labels: [east]}
specification:
  r1: "F east"
  r2: "F west"
  r3: "G F bay"
  team: "F[0,30] (r1.east & r2.west)"
"""


def single_text(robot: str, formula: str) -> str:
    """The one-robot mission that robot ``robot`` of TEAM is."""
    head, _, tail = TEAM.partition("robots:\n")
    line = next(x for x in tail.splitlines() if f"id: {robot}," in x)
    body = re.search(r"radius: [\d.]+, initial: \{position: \[[^]]*\]\}", line).group(0)
    rest = tail[tail.index("dynamics:"):tail.index("specification:")]
    return f"{head}robot: {{{body}}}\n{rest}specification: \"{formula}\"\n"


def error(text: str) -> str:
    with pytest.raises(MissionError) as info:
        load_team_mission_text(text, file="t.yaml")
    return str(info.value).split("\n")[0]


# -- reading -----------------------------------------------------------------------------------


def test_a_team_reads_to_robots_in_file_order_each_with_its_own_mission():
    team = load_team_mission_text(TEAM, file="t.yaml")
    assert team.name == "pair" and team.ids == ("r1", "r2", "r3")
    assert [r.index for r in team.robots] == [0, 1, 2]
    assert team.team_specification == "F[0,30] (r1.east & r2.west)"
    assert team.team_formula() == mitl.Eventually(mitl.Interval(Fraction(0), Fraction(30), True, True),
                                                  mitl.And(mitl.Prop("r1.east"), mitl.Prop("r2.west")))
    r2 = team.robot("r2").mission
    assert r2.robot.initial_position == (3.0, 0.0) and r2.initial_region == "e" and r2.specification == "F west"
    assert r2.name == "pair.r2" and r2.source == "t.yaml"
    assert team.regions == r2.regions and team.workspace == r2.workspace


def test_each_robots_mission_is_the_one_robot_file_it_stands_for():
    team = load_team_mission_text(TEAM, file="t.yaml")
    for robot, formula in (("r1", "F east"), ("r2", "F west"), ("r3", "G F bay")):
        alone = load_mission_text(single_text(robot, formula), file="t.yaml")
        mine = team.robot(robot).mission
        # equal but for what names the file: its name, hash and positions
        assert mine == alone.__class__(**{**alone.__dict__, "name": mine.name, "sha256": mine.sha256})


def test_positions_of_a_robots_mission_point_into_the_team_file():
    team = load_team_mission_text(TEAM, file="t.yaml")
    r3 = team.robot("r3")
    lines = TEAM.splitlines()
    line, column = r3.mission.location("robot.initial.position")
    assert lines[line - 1][column - 1:].startswith("[0, 1.4]")
    line, column = r3.mission.text_location("specification", 3)
    assert lines[line - 1][column - 1:].startswith("F bay")
    assert r3.file_path("robot.initial.position") == "robots[2].initial.position"
    assert r3.file_path("specification") == "specification.r3" and r3.file_path("regions[1]") == "regions[1]"
    assert r3.mission_path("robots[2].radius") == "robot.radius" and r3.mission_path("robots[1].radius") is None


def test_robots_of_equal_settings_are_one_type_and_overrides_split_them():
    team = load_team_mission_text(TEAM)
    assert [(t.name, t.robots) for t in team.types()] == [("r1", ("r1", "r2")), ("r3", ("r3",))]  # r3's radius
    same = TEAM.replace("radius: 0.2, initial", "radius: 0.15, initial")
    assert [t.robots for t in load_team_mission_text(same).types()] == [("r1", "r2", "r3")]
    # an override equal to the shared settings is the same type; a different one is not
    equal = same.replace("{id: r2, radius: 0.15, initial: {position: [3, 0]}}",
                         "{id: r2, radius: 0.15, initial: {position: [3, 0]}, tube: {mode: auto}}")
    assert [t.robots for t in load_team_mission_text(equal).types()] == [("r1", "r2", "r3")]
    for override in ("tube: {mode: lmi}", "nmpc: {sampling_time: 0.1, horizon: 1.2}",
                     "constraints: {velocity: {lower: [-1, -1], upper: [1, 1]}, input: {lower: [-1, -1], upper: [1, 1]}}",
                     "dynamics: {position: [x, y], velocity: [vx, vy], input: [ux, uy], f: [ux, uy], "
                     "disturbance_bound: 0.02}"):
        split = same.replace("{id: r2, radius: 0.15, initial: {position: [3, 0]}}",
                             "{id: r2, radius: 0.15, initial: {position: [3, 0]}, " + override + "}")
        team = load_team_mission_text(split)
        assert [t.robots for t in team.types()] == [("r1", "r3"), ("r2",)], override
        assert team.robot("r2").overrides == (override.split(":")[0],)
        assert str(team.type_of("r2")) == "type r2 (robots r2)"


def test_a_one_robot_file_reads_exactly_as_before():
    for path in sorted((REPO / "missions").glob("*.yaml")):
        if path.name == SWAP.name:
            continue
        text = path.read_text(encoding="utf-8")
        mine = load_any_mission_text(text, path.stem, file=str(path))
        assert mine == load_mission(path)
        assert mine.locations == load_mission(path).locations and mine.text_starts == load_mission(path).text_starts


def test_load_mission_on_a_team_says_what_reads_it():
    with pytest.raises(MissionError) as info:
        load_mission(SWAP)
    assert str(info.value) == (f"{SWAP}:14:1: robots: this is a team mission of 2 robots: tubeplan.load_team_mission "
                               "reads it and `tubeplan check` checks it; abstract, execute and run plan for one robot "
                               "only in this version")
    with pytest.raises(MissionError, match="this is a one-robot mission, which tubeplan.load_mission reads"):
        load_team_mission(REPO / "missions" / "crossing.yaml")


# -- located errors ------------------------------------------------------------------------------

ROBOT1 = "{id: r1, radius: 0.15, initial: {position: [-3, 0]}}"


@pytest.mark.parametrize("old, new, expected", [
    ("robots:\n", "robot: {radius: 0.1, initial: {position: [0, 0]}}\nrobots:\n",
     "t.yaml:4:1: robot: a mission has either robot: (one robot) or robots: (a team), not both"),
    ("robots:\n  - " + ROBOT1 + "\n  - {id: r2, radius: 0.15, initial: {position: [3, 0]}}\n"
     "  - {id: r3, radius: 0.2, initial: {position: [0, 1.4]}}\n", "robots: []\n",
     "t.yaml:4:9: robots: must be a non-empty list of robots, got a list"),
    ("{id: r2,", "{id: r1,", "t.yaml:6:10: robots[1].id: duplicate robot id 'r1' (also robots[0])"),
    ("{id: r2,", "{id: R2,", "t.yaml:6:10: robots[1].id: a robot id is written as a proposition (it qualifies them, "
     "r1.home): lower-case letters, digits and _, not starting with a digit, not a formula keyword; got 'R2'"),
    ("{id: r2,", "{id: r.2,", "t.yaml:6:10: robots[1].id: a robot id is written as a proposition"),
    ("{id: r2,", "{id: team,", "t.yaml:6:10: robots[1].id: 'team' cannot be a robot id: specification.team is the "
     "team formula"),
    ("{id: r2, radius: 0.15,", "{id: r2, radios: 0.15,", "t.yaml:6:14: robots[1].radios: unknown key 'radios' in "
     "robots[1] (allowed: id, radius, initial, dynamics, constraints, tube, nmpc); did you mean 'radius'?"),
    ("{id: r2, radius: 0.15,", "{id: r2, radius: -0.15,", "t.yaml:6:22: robots[1].radius: must be positive, "
     "got -0.15"),
    ("position: [3, 0]", "position: [3, 0, 1]", "t.yaml:6:48: robots[1].initial.position: must have 2 entries"),
    ("position: [3, 0]", "position: [2, 0]", "t.yaml:6:48: robots[1].initial.position: the robot starts in no region"),
    ("{id: r2, radius: 0.15, initial: {position: [3, 0]}}",
     "{id: r2, radius: 0.15, initial: {position: [3, 0]}, nmpc: {sampling_time: 0.1, horizon: 0.15}}",
     "t.yaml:6:93: robots[1].nmpc.horizon: must be a whole number"),
    ("{id: r2, radius: 0.15, initial: {position: [3, 0]}}",
     "{id: r2, radius: 0.15, initial: {position: [3, 0]}, dynamics: {position: [x, y], velocity: [vx, vy], "
     "input: [ux, uy], f: [ux + q, uy], disturbance_bound: 0.02}}",
     "t.yaml:6:132: robots[1].dynamics.f[0]: undeclared name 'q'"),
    ("initial_region", "initial_region", None),
    ("  r2: \"F west\"\n", "", "t.yaml:22:1: specification: missing the formula of robot 'r2': every robot has its own"),
    ("  r2: \"F west\"\n", "  r2: \"F west\"\n  r4: \"F east\"\n", "t.yaml:25:3: specification.r4: unknown key 'r4' "
     "in specification (allowed: r1, r2, r3, team)"),
    ("  r2: \"F west\"\n", "  r2: \"F west &\"\n", "t.yaml:24:16: specification.r2: formula syntax error: expected a "
     "formula after '&'"),
    ("team: \"F[0,30] (r1.east & r2.west)\"", "team: \"F[0,30] (r1.east & west)\"",
     "t.yaml:26:29: specification.team: formula syntax error: proposition 'west' names no robot: a team formula "
     "qualifies every proposition by its robot's id, robot.label (such as r1.west)"),
    ("team: \"F[0,30] (r1.east & r2.west)\"", "team: \"F[0,30] (r1.east & r5.west)\"",
     "t.yaml:26:29: specification.team: 'r5.west' names no robot of the team: 'r5' is not one of r1, r2, r3"),
    ("team: \"F[0,30] (r1.east & r2.west)\"", "team: \"F[0,30] (r1.east & r2.wset)\"",
     "t.yaml:26:29: specification.team: 'r2.wset': no region carries the label 'wset' (labels in use: bay, east, "
     "west); did you mean r2.west?"),
    ("team: \"F[0,30] (r1.east & r2.west)\"", "team: \"F[0,30] (r1.east & r2.west\"",
     "t.yaml:26:36: specification.team: formula syntax error: unbalanced '(' at column 9"),
    ("specification:\n  r1: \"F east\"\n  r2: \"F west\"\n  r3: \"G F bay\"\n  team: \"F[0,30] (r1.east & r2.west)\"\n",
     "specification: \"F east\"\n", "t.yaml:22:16: specification: a team mission gives each robot its own formula"),
    ("nmpc: {sampling_time: 0.1, horizon: 1.0}\n", "", "t.yaml:5:5: robots[0]: missing required key 'nmpc': give it "
     "at the top level, for every robot, or in this robot"),
])
def test_every_error_is_located_at_its_key(old, new, expected):
    if expected is None:  # a team has no initial_region: each robot starts where its ball lies
        message = error(TEAM.replace("regions:\n", "initial_region: w\nregions:\n"))
        assert message.startswith("t.yaml:18:1: initial_region: unknown key 'initial_region' at the top level")
        return
    assert old in TEAM
    message = error(TEAM.replace(old, new, 1))
    assert message.startswith(expected), message
    line, column = map(int, message.split(":")[1:3])
    text = TEAM.replace(old, new, 1).splitlines()[line - 1]
    assert column <= len(text) + 1


def test_a_team_formula_error_has_a_caret_at_the_proposition():
    with pytest.raises(MissionError) as info:
        load_team_mission_text(TEAM.replace("r2.west)", "r9.west)"), file="t.yaml")
    text = str(info.value)
    caret_line = text.splitlines()[-1]
    formula_line = text.splitlines()[-2]
    assert formula_line[caret_line.index("^"):].startswith("r9.west")


# -- qualified propositions in the MITL syntax -------------------------------------------------


def test_qualified_propositions_parse_only_in_a_team_formula():
    assert mitl.parse("F (r1.home & r2.not_x)", qualified=True) == mitl.Eventually(
        mitl.UNBOUNDED, mitl.And(mitl.Prop("r1.home"), mitl.Prop("r2.not_x")))
    with pytest.raises(SpecSyntaxError) as info:
        mitl.parse("F r1.home")
    assert info.value.message == "unknown character '.'" and info.value.column == 5  # as before teams
    with pytest.raises(SpecSyntaxError) as info:
        mitl.parse("F[0,3] r1.home & home", qualified=True)
    assert info.value.column == 18 and "names no robot" in info.value.message
    with pytest.raises(SpecSyntaxError) as info:
        mitl.parse("F (r1.home &", qualified=True)
    assert info.value.message == "expected a formula after '&'"


def test_a_team_formula_prints_and_reads_back():
    for text in ("F[0,30] (r1.east & r2.west)", "G (r1.a -> F[0,5] r2.b)", "r1.a U[1,2] !r2.b"):
        formula = mitl.parse(text, qualified=True)
        assert mitl.parse(mitl.format_formula(formula), qualified=True) == formula
    assert mitl.split_qualified("r1.home") == ("r1", "home")
    assert not mitl.is_qualified_proposition("home") and not mitl.is_qualified_proposition("r1.true")
    assert mitl.proposition_column("F r1.home & home", "home") == 13
    assert mitl.proposition_column("Fgoal", "goal") == 2


# -- check -----------------------------------------------------------------------------------------


def test_check_finds_overlapping_starts_with_the_tubes():
    # r3 starts 0.3 from r1: the sum of the radii 0.15 + 0.2 is 0.35
    text = TEAM.replace("[0, 1.4]}}", "[-2.7, 0]}}").replace("r3: \"G F bay\"", "r3: \"G F west\"")
    report = check_team_mission(load_team_mission_text(text, file="t.yaml"))
    overlaps = [f for f in report.errors if f.code == "start-overlap"]
    assert len(overlaps) == 1 and overlaps[0].path == "robots[2].initial.position"
    assert "robots r1 and r3 start too close" in overlaps[0].message and "0.3 apart" in overlaps[0].message
    assert overlaps[0].line == 7 and report.exit_status == 1
    # apart by more than radii plus tubes: no error, and the least gap is the brute-force one
    report = check_team_mission(load_team_mission_text(TEAM, file="t.yaml"))
    assert report.exit_status == 0, report.render()
    assert not any(f.code == "start-overlap" for f in report.all_findings())
    e = {kind.name: r.tube.e_radius for kind, r in report.types}
    balls = [((-3, 0), 0.15 + e["r1"]), ((3, 0), 0.15 + e["r1"]), ((0, 1.4), 0.2 + e["r3"])]
    least = min(math.dist(a, b) - ra - rb for i, (a, ra) in enumerate(balls) for b, rb in balls[i + 1:])
    apart = next(f for f in report.findings if f.code == "starts-apart")
    assert apart.message.endswith(f"{least:.4g}")


def test_check_runs_the_tube_once_per_type_and_locates_every_finding_in_the_team_file():
    report = check_team_mission(load_team_mission_text(TEAM, file="t.yaml"))
    assert [kind.robots for kind, _ in report.types] == [("r1", "r2"), ("r3",)]
    by_robot = {robot.id: r for robot, r in report.robots}
    assert by_robot["r1"].tube is by_robot["r2"].tube is report.types[0][1].tube
    assert by_robot["r3"].tube is report.types[1][1].tube
    for finding in report.all_findings():
        assert not finding.path.startswith("robot.") and finding.path != "specification", finding
    holds = [f for f in by_robot["r2"].findings if f.code == "holdability"]
    assert holds[0].path == "robots[1].initial.position" and holds[0].line == 6
    data = report.to_dict()
    assert data["format"] == "tubeplan-check-team/1" and data["feasible"] is True
    assert [t["robots"] for t in data["types"]] == [["r1", "r2"], ["r3"]]
    assert [(r["id"], r["type"], r["initial_region"]) for r in data["robots"]] == [("r1", "r1", "w"),
                                                                                   ("r2", "r1", "e"), ("r3", "r3", "m")]
    assert data["counts"]["error"] == 0
    json.dumps(data)


def test_check_warns_of_a_start_in_an_avoided_region():
    text = TEAM.replace("r3: \"G F bay\"", "r3: \"G !bay & F east\"")
    report = check_team_mission(load_team_mission_text(text, file="t.yaml"))
    found = [f for f in report.warnings if f.code == "start-in-avoided-region"]
    assert len(found) == 1 and found[0].path == "robots[2].initial.position"


@pytest.mark.parametrize("as_json", [False, True])
def test_tubeplan_check_passes_the_swap_example(as_json):
    result = CliRunner().invoke(cli, ["check", str(SWAP)] + (["--json"] if as_json else []))
    assert result.exit_code == 0, result.output
    if as_json:
        data = json.loads(result.stdout)
        assert data["format"] == "tubeplan-check-team/1" and data["mission"]["robots"] == ["r1", "r2"]
    else:
        assert result.stdout.startswith("team mission swap (")
        assert "robot r2 (type r1 (robots r1, r2))" in result.stdout and result.stdout.endswith("warning(s)\n")


def test_tubeplan_check_exits_2_on_a_malformed_team_and_1_on_an_infeasible_one(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(SWAP.read_text().replace("{id: r2,", "{id: r1,"))
    result = CliRunner().invoke(cli, ["check", str(bad)])
    assert result.exit_code == 2 and "robots[1].id: duplicate robot id 'r1'" in result.stderr
    close = tmp_path / "close.yaml"
    close.write_text(SWAP.read_text().replace("position: [3, 0]", "position: [-2.8, 0]"))
    result = CliRunner().invoke(cli, ["check", str(close)])
    assert result.exit_code == 1 and "[start-overlap]" in result.stdout


@pytest.mark.parametrize("command", [["abstract"], ["execute", "run.json"], ["run", "--out", "OUT"]])
def test_the_planning_commands_refuse_a_team_with_status_2(command, tmp_path):
    args = [command[0], str(SWAP)] + [str(tmp_path / a) if a in ("run.json", "OUT") else a for a in command[1:]]
    if command[0] == "execute":
        (tmp_path / "run.json").write_text("{}")
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2, result.output
    assert "this is a team mission of 2 robots" in result.stderr and "one robot only in this version" in result.stderr
