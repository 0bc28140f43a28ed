"""The validation framework: one wording for YAML and JSON files apart from their vocabulary, and
locators that point where a user would look (the key or the value, a missing key at its mapping)."""
from __future__ import annotations

import json
from fractions import Fraction

import pytest

from tubeplan.core.errors import FormatError, InputError, MissionError
from tubeplan.model.formats import _Offsets, load_wts
from tubeplan.model.missionfile import Reader as _Reader
from tubeplan.model.missionfile import load_mission_text
from tubeplan.model.validation import JSON, YAML, Positions, Validator

# one document, written in each format, with the same values at the same key paths
YAML_TEXT = """\
robot:
  radius: fast
  initial: {position: [0, 0]}
regions:
  - id: a
    labels: [Goal]
"""
JSON_TEXT = """\
{
  "robot": {
    "radius": "fast",
    "initial": {"position": [0, 0]}
  },
  "regions": [
    {"id": "a", "labels": ["Goal"]}
  ]
}
"""


def yaml_validator() -> tuple:
    reader = _Reader(YAML_TEXT, "m.yaml")
    return Validator(YAML, reader), reader.data


def json_validator() -> tuple:
    data = json.loads(JSON_TEXT, parse_int=Fraction, parse_float=Fraction)
    return Validator(JSON, _Offsets("w.json", JSON_TEXT)), data


def refusal(validator, check) -> str:
    with pytest.raises(InputError) as info:
        check(*validator)
    return str(info.value)


# check, the YAML file's message, the JSON file's
CHECKS = [
    (lambda v, d: v.real(d["robot"]["radius"], "robot.radius"),
     "m.yaml:2:11: robot.radius: must be a number, got a string 'fast'",
     "w.json:3:15: robot.radius: must be a number, got a string"),
    (lambda v, d: v.mapping(d["robot"], "robot", ("radius",)),  # an unknown key: at the key
     "m.yaml:3:3: robot.initial: unknown key 'initial' in robot (allowed: radius)",
     "w.json:4:5: robot.initial: unknown key 'initial' in robot (allowed: radius)"),
    (lambda v, d: v.require(d["robot"], "speed", "robot"),  # missing: at the key naming the mapping
     "m.yaml:1:1: robot: missing required key 'speed'",
     "w.json:2:3: robot: missing required key 'speed'"),
    (lambda v, d: v.mapping(d["regions"][0], "regions[0]", ("id", "labels", "radius")),  # at the mapping itself
     "m.yaml:5:5: regions[0]: missing required key 'radius'",
     "w.json:7:5: regions[0]: missing required key 'radius'"),
    (lambda v, d: v.require(d, "tubeplan", ""),
     "m.yaml:1:1: missing required top-level key 'tubeplan'",
     "w.json:1:1: missing required key 'tubeplan'"),
    (lambda v, d: v.mapping(d["regions"], "regions"),
     "m.yaml:5:3: regions: must be a mapping (key: value), got a list",
     "w.json:6:14: regions: must be an object, got a list"),
    (lambda v, d: v.labels(d["regions"][0]["labels"], "regions[0].labels"),
     "m.yaml:6:14: regions[0].labels[0]: must be a proposition: lower-case letters, digits and _, not starting "
     "with a digit, not a formula keyword; got 'Goal'",
     "w.json:7:28: regions[0].labels[0]: must be a proposition: lower-case letters, digits and _, not starting "
     "with a digit, not a formula keyword; got 'Goal'"),
    (lambda v, d: v.vector(d["robot"]["initial"]["position"], "robot.initial.position", 3),
     "m.yaml:3:23: robot.initial.position: must have 3 entries (one per coordinate), got 2",
     "w.json:4:29: robot.initial.position: must have 3 entries (one per coordinate), got 2"),
    (lambda v, d: v.fail("robot.speed.max", "too fast"),  # a path the file lacks: its nearest enclosing value
     "m.yaml:2:3: robot.speed.max: too fast",
     "w.json:2:12: robot.speed.max: too fast"),
]


@pytest.mark.parametrize("check, yaml_message, json_message", CHECKS)
def test_one_check_reads_alike_in_both_formats_and_points_where_a_user_looks(check, yaml_message, json_message):
    assert refusal(yaml_validator(), check) == yaml_message
    assert refusal(json_validator(), check) == json_message


def test_the_errors_are_each_formats_own():
    check = CHECKS[0][0]
    with pytest.raises(MissionError) as mission:
        check(*yaml_validator())
    with pytest.raises(FormatError):
        check(*json_validator())
    assert (mission.value.path, mission.value.line, mission.value.column) == ("robot.radius", 2, 11)


@pytest.mark.parametrize("check, yaml_value, json_value", [
    (lambda v, x: v.real(x, "a", positive=True), -0.5, Fraction("-0.5")),
    (lambda v, x: v.number(x, "a", nonnegative=True), -2, Fraction(-2)),
    (lambda v, x: v.identifier(x, "a"), "", ""),
    (lambda v, x: v.choice(x, "a", ("soft", "hard")), "firm", "firm"),
    (lambda v, x: v.labels(x, "a"), ["ok", "not ok"], ["ok", "not ok"]),
    (lambda v, x: v.mapping(x, "a", ("radius", "initial")), {"radus": 1, "initial": 2},
     {"radus": Fraction(1), "initial": Fraction(2)}),
    (lambda v, x: v.sequence(x, "a", "a non-empty list of regions", nonempty=True), [], []),
])
def test_a_check_that_needs_no_vocabulary_is_worded_the_same(check, yaml_value, json_value):
    yaml = refusal((Validator(YAML, Positions("f")), yaml_value), check)
    assert yaml == refusal((Validator(JSON, Positions("f")), json_value), check)
    assert yaml.startswith("f: a")


def test_the_vocabularies_differ_only_in_their_words():
    def both(check, yaml_value, json_value):
        return (refusal((Validator(YAML, Positions(None)), yaml_value), check),
                refusal((Validator(JSON, Positions(None)), json_value), check))

    assert both(lambda v, x: v.boolean(x, "a"), "yes", "yes") == (
        "a: must be true or false, got a string 'yes'", "a: must be a boolean, got a string")
    assert both(lambda v, x: v.string(x, "a"), 3, Fraction(3)) == (
        "a: must be a string, got an integer 3", "a: must be a string, got a number")
    assert both(lambda v, x: v.real(x, "a"), 10**400, Fraction(10**400)) == (
        "a: an integer of 401 digits is out of range (beyond the largest number, about 1.8e308)",
        "a: is out of range (beyond the largest number, about 1.8e308)")


def test_yaml_numbers_written_without_a_dot_are_numbers_json_ones_are_exact():
    assert Validator(YAML, Positions(None)).real("1e-3", "a") == 0.001
    assert Validator(JSON, Positions(None)).number(Fraction("0.1"), "a") == Fraction(1, 10)


def test_the_readers_locate_through_their_locators(tmp_path):
    from helpers import GOOD

    text = GOOD.read_text(encoding="utf-8")
    line = next(i for i, row in enumerate(text.splitlines(), 1) if "radius: 0.1" in row)
    with pytest.raises(MissionError) as info:
        load_mission_text(text.replace("radius: 0.1", "radus: 0.1", 1), file="m.yaml")
    column = text.splitlines()[line - 1].index("radius") + 1
    assert (info.value.path, info.value.line, info.value.column) == ("robot.radus", line, column)

    wts = {"format": "tubeplan-wts/1", "initial": ["a"], "transitions": [],
           "states": [{"id": "a", "labels": []}, {"id": "b"}]}
    path = tmp_path / "w.json"
    path.write_text(json.dumps(wts, indent=1), encoding="utf-8")
    lines = path.read_text(encoding="utf-8").splitlines()
    at = max(i for i, row in enumerate(lines, 1) if row.strip() == "{")  # the object of states[1]
    with pytest.raises(FormatError, match=rf"^{path}:{at}:{lines[at - 1].index('{') + 1}: states\[1\]: "
                                          r"missing required key 'labels'$"):
        load_wts(path)
