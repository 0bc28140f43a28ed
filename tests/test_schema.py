"""The JSON Schemas: the mission schema agrees with the loader, the output schemas with the writers."""
from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from tubeplan.cli.commands import cli
from tubeplan.core.errors import MissionError
from tubeplan.model import missionfile
from tubeplan.model.mission import SOLVERS
from tubeplan.model.missionfile import load_mission, load_mission_text
from tubeplan.model.schema import SCHEMAS, schema_text
from tubeplan.model.team import OVERRIDABLE
from tubeplan.model.teamfile import load_any_mission

jsonschema = pytest.importorskip("jsonschema")

REPO = Path(__file__).resolve().parent.parent
FIXTURES = Path(__file__).parent / "fixtures"
BAD = FIXTURES / "missions" / "bad"

GOOD_MISSIONS = sorted((REPO / "missions").glob("*.yaml")) + sorted((FIXTURES / "missions" / "good").glob("*.yaml")) + [
    FIXTURES / "five.yaml", FIXTURES / "corridor.yaml"]

# Bad fixtures the schema can tell from good ones by their shape alone. wrong_length.yaml is not
# among them: its robot.initial.position has 3 entries where dynamics.position names 2, and the
# number of coordinates n is chosen by each file, which a JSON Schema cannot refer to.
STRUCTURALLY_BAD = ["unknown_key", "unknown_top_key", "wrong_type", "missing_required_key"]


def schema(name):
    return json.loads(schema_text(name))


def validator(name):
    return jsonschema.Draft202012Validator(schema(name))


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_schema_is_a_valid_draft_2020_12_schema(name):
    document = schema(name)
    assert document["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(document)


@pytest.mark.parametrize("path", GOOD_MISSIONS, ids=lambda p: p.name)
def test_good_missions_satisfy_the_mission_schema(path):
    load_any_mission(path)
    errors = [e.message for e in validator("mission").iter_errors(yaml.safe_load(path.read_text(encoding="utf-8")))]
    assert errors == []


@pytest.mark.parametrize("name", STRUCTURALLY_BAD)
def test_structurally_bad_missions_are_refused_by_schema_and_loader(name):
    path = BAD / f"{name}.yaml"
    assert not validator("mission").is_valid(yaml.safe_load(path.read_text(encoding="utf-8")))
    with pytest.raises(MissionError):
        load_mission(path)


def test_the_template_satisfies_the_mission_schema():
    from tubeplan.cli.init import TEMPLATE

    assert validator("mission").is_valid(yaml.safe_load(TEMPLATE))


@pytest.mark.parametrize("tube, valid", [
    ({"mode": "auto", "max_gain": 50}, True),
    ({"mode": "lmi", "max_gain": None}, True),
    ({"mode": "lemma", "k": "auto", "rho": 0.5}, True),
    ({"mode": "given", "k": 3.5, "e_radius": 0.1, "v_radius": 0.2}, True),
    ({}, True),
    ({"max_gain": 10}, True),
    ({"k": 2}, False),  # mode auto takes no k
    ({"mode": "lmi", "rho": "auto"}, False),
    ({"mode": "lemma", "max_gain": 10}, False),
    ({"mode": "given", "k": 3.5, "e_radius": 0.1}, False),
    ({"mode": "given", "k": "auto", "e_radius": 0.1, "v_radius": 0.2}, False),
    ({"mode": "given", "k": 1, "e_radius": 0.1, "v_radius": 0.2, "rho": 1}, False),
    ({"mode": "tight"}, False),
])
def test_tube_settings_agree_with_the_loader(tube, valid):
    text = (FIXTURES / "missions" / "good" / "small.yaml").read_text(encoding="utf-8") + "tube: " + json.dumps(tube) + "\n"
    assert validator("mission").is_valid(yaml.safe_load(text)) is valid
    if valid:
        load_mission_text(text)
    else:
        with pytest.raises(MissionError):
            load_mission_text(text)


@pytest.mark.parametrize("key, value, valid", [
    ("solver", "fatrop", True), ("solver", "ipopt", True), ("solver", "casadi", False),
    ("P", "auto", True), ("Q", "auto", False), ("terminal", "hard", True), ("terminal", "firm", False),
    ("terminal_epsilon", "1e-1", True),  # YAML 1.1 reads 1e-1 as a string; tubeplan as the number
])
def test_nmpc_choices_agree_with_the_loader(key, value, valid):
    data = yaml.safe_load((FIXTURES / "missions" / "good" / "small.yaml").read_text(encoding="utf-8"))
    data["nmpc"][key] = value
    text = yaml.safe_dump(data)
    assert validator("mission").is_valid(data) is valid
    if valid:
        load_mission_text(text)
    else:
        with pytest.raises(MissionError):
            load_mission_text(text)


# -- every key the loader knows is in the schema, and no other -------------------------------


def _names(node, constants):
    """The key names of a tuple literal, or of the module-level tuple constant it names."""
    if isinstance(node, ast.Name):
        node = constants[node.id]
    assert isinstance(node, (ast.Tuple, ast.List)), ast.dump(node)
    return [ast.literal_eval(element) for element in node.elts]


def _path(node):
    """A key path literal, with list indices shown as ``[]``: ``f"regions[{i}]"`` is ``regions[]``."""
    if isinstance(node, ast.Constant):
        return node.value
    assert isinstance(node, ast.JoinedStr), ast.dump(node)
    text = "".join(part.value if isinstance(part, ast.Constant) else "{}" for part in node.values)
    return re.sub(r"\[\{\}\]", "[]", text)


def loader_keys() -> dict:
    """Key path -> (required keys, optional keys), read from the ``mapping(...)`` calls of the loader.

    A call whose path is a parameter of its function (``box(value, path, n)``) stands for each call
    of that function with a literal path (``v.box(..., "workspace", n)``); a local variable stands
    for what it is set to (``path = f"regions[{i}]"``).
    """
    tree = ast.parse(Path(missionfile.__file__).read_text(encoding="utf-8"))
    constants = {target.id: node.value for node in tree.body if isinstance(node, ast.Assign)
                 for target in node.targets if isinstance(target, ast.Name)}

    def calls(name):
        return [node for node in ast.walk(tree)
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == name]

    def argument(call, index, keyword):
        if len(call.args) > index:
            return call.args[index]
        for kw in call.keywords:
            if kw.arg == keyword:
                return kw.value
        return None

    keys = {}
    mappings = set(calls("mapping"))  # once: ast.walk over the whole module is not cheap
    for function in ast.walk(tree):
        if not isinstance(function, ast.FunctionDef) or function.name == "mapping":
            continue
        for call in (c for c in ast.walk(function) if c in mappings):
            required, optional = argument(call, 2, "required"), argument(call, 3, "optional")
            entry = (_names(required, constants) if required is not None else [],
                     _names(optional, constants) if optional is not None else [])
            path = argument(call, 1, "path")
            parameters = [a.arg for a in function.args.args]
            if isinstance(path, ast.Name) and path.id in parameters:  # a helper's: the paths it is called with
                paths = [_path(argument(c, parameters.index(path.id) - 1, path.id)) for c in calls(function.name)]
            elif isinstance(path, ast.Name):  # a local variable: what it is set to
                paths = [_path(node.value) for node in ast.walk(function) if isinstance(node, ast.Assign)
                         and any(isinstance(t, ast.Name) and t.id == path.id for t in node.targets)]
            else:
                paths = [_path(path)]
            for p in paths:
                assert p not in keys, f"two mapping() calls for {p!r}"
                keys[p] = entry
    return keys


def schema_keys(document) -> dict:
    """Key path -> (required keys, all keys) of every object of the schema; asserts each is closed."""
    defs = document.get("$defs", {})
    found = {}

    def resolve(node):
        while isinstance(node, dict) and "$ref" in node:
            ref = node["$ref"]
            node = defs[ref.removeprefix("#/$defs/")] if ref.startswith("#/$defs/") else \
                document["properties"][ref.removeprefix("#/properties/")]
        return node

    def walk(node, path):
        node = resolve(node)
        if not isinstance(node, dict):
            return
        if node.get("type") == "object" or "properties" in node:
            assert node.get("additionalProperties") is False, f"{path or 'the top level'} is not closed"
            assert path not in found, f"two object schemas for {path!r}"
            found[path] = (sorted(node.get("required", [])), sorted(node["properties"]))
            for key, child in node["properties"].items():
                walk(child, f"{path}.{key}" if path else key)
        if "items" in node:
            walk(node["items"], f"{path}[]")
        for alternative in node.get("anyOf", []) + node.get("oneOf", []):
            walk(alternative, path)

    walk(document, "")
    return found


def test_the_mission_schema_names_exactly_the_keys_the_loader_accepts():
    loader = loader_keys()
    # the paths the loader reads mappings at: a new one must be added here, and to the schema
    assert set(loader) == {"", "dynamics", "workspace", "robot", "robot.initial", "constraints",
                           "constraints.velocity", "constraints.input", "bounds", "tube", "regions[]",
                           "nmpc", "abstraction", "planning"}
    expected = {path: (sorted(required), sorted(required + optional)) for path, (required, optional) in loader.items()}
    # a team: robots instead of robot, each robot's keys, and the shared keys it may override
    from tubeplan.model import teamfile

    expected[""] = (sorted(set(teamfile._TEAM_REQUIRED) & set(loader[""][0])),
                    sorted(set(expected[""][1]) | set(teamfile._TEAM_REQUIRED)))
    expected["robots[]"] = (sorted(teamfile._ROBOT_REQUIRED), sorted(teamfile._ROBOT_REQUIRED + OVERRIDABLE))
    for path in list(expected):
        if path == "robot.initial" or path.split(".")[0] in OVERRIDABLE:
            expected["robots[]." + path.removeprefix("robot.")] = expected[path]
    assert schema_keys(schema("mission")) == expected


TEAM = """\
tubeplan: 1
workspace: {lower: [-4, -2], upper: [4, 2]}
robots:
  - {id: r1, radius: 0.15, initial: {position: [-3, 0]}}
  - {id: r2, radius: 0.15, initial: {position: [3, 0]}, tube: {mode: lmi}}
dynamics: {position: [x, y], velocity: [vx, vy], input: [ux, uy], f: [ux, uy], disturbance_bound: 0.01}
constraints: {velocity: {lower: [-1, -1], upper: [1, 1]}, input: {lower: [-1, -1], upper: [1, 1]}}
nmpc: {sampling_time: 0.1, horizon: 1.0}
regions:
  - {id: w, center: [-3, 0], radius: 0.5, labels: [west]}
  - {id: e, center: [3, 0], radius: 0.5, labels: [east]}
specification: {r1: "F east", r2: "F west", team: "F (r1.east & r2.west)"}
"""


@pytest.mark.parametrize("change, valid", [
    (lambda d: d, True),
    (lambda d: d.update(robot=d["robots"][0]), False),  # robot and robots
    (lambda d: d.update(robots=[]), False),
    (lambda d: d["robots"][0].update(id="R1"), False),  # not written as a proposition
    (lambda d: d["robots"][0].update(id="team"), False),
    (lambda d: d["robots"][0].update(colour="red"), False),
    (lambda d: d.update(specification="F east"), False),  # one formula for a team
    (lambda d: d.update(initial_region="w"), False),
    (lambda d: d["robots"][1].update(nmpc={"sampling_time": 0.1}), False),  # an override is checked as the shared key
])
def test_the_mission_schema_takes_a_team_as_the_loader_does(change, valid):
    data = yaml.safe_load(TEAM)
    change(data)
    assert validator("mission").is_valid(data) == valid
    text = yaml.safe_dump(data)
    if valid:
        load_team(text)
    else:
        with pytest.raises(MissionError):
            load_team(text)


def load_team(text):
    from tubeplan.model.teamfile import load_team_mission_text

    return load_team_mission_text(text, file="team.yaml")


def test_the_schema_refuses_a_single_mission_with_a_formula_mapping():
    data = yaml.safe_load((REPO / "missions" / "crossing.yaml").read_text(encoding="utf-8"))
    assert validator("mission").is_valid(data)
    data["specification"] = {"r1": "F goal"}
    assert not validator("mission").is_valid(data)


def test_the_mission_schema_choices_are_the_loaders():
    properties = schema("mission")["properties"]
    tube = next(alt for alt in properties["tube"]["anyOf"] if alt.get("type") == "object")
    assert tube["properties"]["mode"]["enum"] == ["auto", "lmi", "lemma", "given"]
    assert tuple(properties["nmpc"]["properties"]["solver"]["enum"]) == SOLVERS


def test_the_mission_schema_tells_editors_how_to_use_it():
    assert "# yaml-language-server: $schema=mission.schema.json" in schema("mission")["description"]


# -- the output schemas against real files ---------------------------------------------------


@pytest.mark.slow
def test_the_files_of_a_run_satisfy_their_schemas(tmp_path):
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["run", "-q", str(REPO / "missions" / "patrol.yaml"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    for name, file in (("wts", "wts.json"), ("run", "run.json"), ("report", "report.json")):
        errors = [e.message for e in validator(name).iter_errors(json.loads((out / file).read_text(encoding="utf-8")))]
        assert errors == [], file


def test_the_run_schema_takes_a_run_with_no_accepting_lasso_and_needs_the_lasso_otherwise():
    v = validator("run")
    assert v.is_valid({"format": "tubeplan-run/1", "satisfiable": False, "reason": "F[0,1] goal: too soon"})
    assert not v.is_valid({"format": "tubeplan-run/1", "satisfiable": True})
    assert v.is_valid({"format": "tubeplan-run/1", "satisfiable": True, "prefix": [],
                       "cycle": [{"state": "a", "time": 0, "labels": ["a"]}], "period": 2.5})


# -- the command -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_schema_command_prints_each_schema(name):
    result = CliRunner().invoke(cli, ["schema", name])
    assert result.exit_code == 0
    assert json.loads(result.stdout) == schema(name)


def test_schema_command_refuses_an_unknown_name():
    result = CliRunner().invoke(cli, ["schema", "mision"])
    assert result.exit_code == 2
    assert result.stdout == ""
    assert result.stderr == "error: unknown schema 'mision'; known: mission, wts, run, report\n"
