"""Reading a team mission file (``robots:``, docs/mission.md "Teams of robots") into a TeamMission.

A team file is read as a one-robot file is (:mod:`tubeplan.model.missionfile`: one YAML reading,
every error located ``FILE:LINE:COL: key.path: message``), and each robot's mission is built by the
same code as a one-robot mission, from the shared keys with the robot's own ``dynamics``,
``constraints``, ``tube`` and ``nmpc`` in their place, its ``radius`` and ``initial``, and its own
formula ``specification.<id>``; its errors name the team file's keys (``robots[1].radius``).

Rules of the team file:

- ``robots`` is a non-empty list; a mission has ``robot:`` or ``robots:``, never both;
- a robot's ``id`` is written as a proposition is (lower-case letters, digits and ``_``, not
  starting with a digit, no formula keyword), since it qualifies propositions (``r1.home``); ids
  are unique and none is ``team``;
- ``initial_region`` is not a key of a team (each robot starts in the region that holds it);
- ``specification`` maps every robot id to its formula, and ``team`` to an optional team formula
  whose propositions are all qualified, ``robot.label``, by a robot of the team and a label some
  region carries.
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
from pathlib import Path
from typing import Optional, Union

from tubeplan.core.errors import SpecSyntaxError
from tubeplan.model import mitl
from tubeplan.model.mission import Mission
from tubeplan.model.missionfile import (
    Reader,
    Shapes,
    build_mission,
    check_version,
    is_team,
    read_source,
    single_mission,
)
from tubeplan.model.team import OVERRIDABLE, TEAM_KEY, TeamMission, TeamRobot, file_path, mission_path

__all__ = ["load_team_mission", "load_team_mission_text", "load_any_mission", "load_any_mission_text"]

_TEAM_REQUIRED = ("tubeplan", "workspace", "robots", "regions", "specification")
_TEAM_OPTIONAL = ("name", "description", "bounds", "abstraction", "planning") + OVERRIDABLE
_ROBOT_REQUIRED = ("id", "radius", "initial")


def load_team_mission(path: Union[str, Path]) -> TeamMission:
    """Read and validate the team mission file at ``path`` (``-`` reads stdin).

    Parameters
    ----------
    path : str or pathlib.Path
        The team mission file (docs/mission.md, "Teams of robots"); ``-`` reads standard input.

    Returns
    -------
    TeamMission
        The validated team: the shared workspace and regions, every robot with its own mission,
        and the team formula's text.

    Raises
    ------
    MissionError
        A file that cannot be read or does not follow the format (a one-robot mission among them:
        :func:`tubeplan.load_mission` reads it), located by file, key path, line and column.
    """
    text, stem, file = read_source(path)
    return load_team_mission_text(text, stem, file=file)


def load_team_mission_text(text: str, name: str = "mission", file: Optional[str] = None) -> TeamMission:
    """Validate the team mission ``text``; ``name`` is the default mission name, ``file`` the path shown in errors."""
    reader = Reader(text, file)
    if not is_team(reader.data):
        Shapes(reader).fail_key("", "missing required top-level key 'robots': this is a one-robot mission, which "
                   "tubeplan.load_mission reads")
    return _team(reader, text, name)


def load_any_mission(path: Union[str, Path]) -> Union[Mission, TeamMission]:
    """The mission at ``path`` (``-`` reads stdin): a :class:`TeamMission` with ``robots:``, else a :class:`Mission`."""
    text, stem, file = read_source(path)
    return load_any_mission_text(text, stem, file=file)


def load_any_mission_text(text: str, name: str = "mission", file: Optional[str] = None) -> Union[Mission, TeamMission]:
    """:func:`load_any_mission` of the mission ``text``."""
    reader = Reader(text, file)
    if is_team(reader.data) and "robot" not in reader.data:
        return _team(reader, text, name)
    return single_mission(reader, text, name)


def _team(reader: Reader, text: str, name: str) -> TeamMission:
    v = Shapes(reader)
    data = reader.data
    if "robot" in data:
        v.fail_key("robot", "a mission has either robot: (one robot) or robots: (a team), not both")
    data = v.mapping(data, "", _TEAM_REQUIRED, _TEAM_OPTIONAL)
    check_version(v, data)
    items = v.sequence(data["robots"], "robots", "a non-empty list of robots", nonempty=True)
    ids: dict = {}
    for i, item in enumerate(items):
        path = f"robots[{i}]"
        v.mapping(item, path, _ROBOT_REQUIRED, OVERRIDABLE)
        rid = v.identifier(item["id"], f"{path}.id")
        if not mitl.is_proposition(rid):
            v.fail(f"{path}.id", "a robot id is written as a proposition (it qualifies them, r1.home): lower-case "
                   f"letters, digits and _, not starting with a digit, not a formula keyword; got {v.show(rid)}")
        if rid == TEAM_KEY:
            v.fail(f"{path}.id", f"{TEAM_KEY!r} cannot be a robot id: specification.{TEAM_KEY} is the team formula")
        if rid in ids:
            v.fail(f"{path}.id", f"duplicate robot id {rid!r} (also robots[{ids[rid]}])")
        ids[rid] = i
        for key in ("dynamics", "constraints", "nmpc"):
            if key not in data and key not in item:
                v.fail_key(path, f"missing required key {key!r}: give it at the top level, for every robot, "
                           "or in this robot")
    spec = _specification(v, data["specification"], tuple(ids))

    team_name = v.string(data["name"], "name") if "name" in data else name
    shared = {k: value for k, value in data.items() if k not in ("robots", "specification")}
    robots = []
    for (rid, i), item in zip(ids.items(), items):
        overrides = tuple(k for k in OVERRIDABLE if k in item)
        own = dict(shared, **{k: item[k] for k in overrides})
        own["robot"] = {k: item[k] for k in ("radius", "initial")}
        own["specification"] = spec[rid]
        located, starts = {}, {}
        for path, at in reader.values.items():
            single = mission_path(path, rid, i, overrides)
            if single is not None:
                located[single] = at
                if path in reader.scalars:
                    starts[single] = reader.text_start(path)
        rename = functools.partial(_file_path, robot_id=rid, index=i, overrides=overrides)
        mission = build_mission(Shapes(reader, rename), own, team_name, text, located, starts)
        robots.append(TeamRobot(rid, i, dataclasses.replace(mission, name=f"{team_name}.{rid}"), overrides))

    first = robots[0].mission
    team_text = spec.get(TEAM_KEY)
    if team_text is not None:
        _check_team_formula(v, team_text, tuple(ids), first.regions)
    return TeamMission(
        name=team_name, description=first.description, source=first.source,
        sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(), workspace=first.workspace,
        regions=first.regions, robots=tuple(robots), team_specification=team_text,
        warnings=tuple(dataclasses.replace(w, path=r.file_path(w.path)) for r in robots for w in r.mission.warnings),
        locations=dict(reader.values), text_starts={path: reader.text_start(path) for path in reader.scalars},
    )


def _file_path(path: str, *, robot_id: str, index: int, overrides: tuple) -> str:
    return file_path(path, robot_id, index, overrides)


def _specification(v: Shapes, value, ids: tuple) -> dict:
    """``specification``: a formula's text for every robot id, and the team formula's under ``team`` (optional)."""
    if isinstance(value, str):
        v.fail("specification", "a team mission gives each robot its own formula: a mapping from robot id to "
               f"formula ({ids[0]}: \"...\"), with an optional {TEAM_KEY}: formula over qualified propositions")
    v.mapping(value, "specification", (), ids + (TEAM_KEY,))
    for rid in ids:
        if rid not in value:
            v.fail_key("specification", f"missing the formula of robot {rid!r}: every robot has its own")
    out = {rid: value[rid] for rid in ids}
    if value.get(TEAM_KEY) is not None:
        out[TEAM_KEY] = v.string(value[TEAM_KEY], f"specification.{TEAM_KEY}")
    return out


def _check_team_formula(v: Shapes, text: str, ids: tuple, regions) -> None:
    """The team formula parses with qualified propositions, each of a robot of the team and a carried label."""
    path = f"specification.{TEAM_KEY}"
    try:
        formula = mitl.parse(text, qualified=True)
    except SpecSyntaxError as exc:
        raise v.text_error(path, exc.column, f"formula syntax error: {exc.message}", exc.caret) from None
    carried = sorted(frozenset().union(*(r.labels for r in regions)))
    for prop in sorted(mitl.propositions(formula)):
        robot, label = mitl.split_qualified(prop)
        column = mitl.proposition_column(text, prop) or 1
        caret = SpecSyntaxError("", text=text, column=column).caret
        if robot not in ids:
            close = difflib.get_close_matches(robot, ids, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise v.text_error(path, column, f"{prop!r} names no robot of the team: {robot!r} is not one of "
                               f"{', '.join(ids)}{hint}", caret)
        if label not in carried:
            close = difflib.get_close_matches(label, carried, n=1)
            hint = f"; did you mean {robot}.{close[0]}?" if close else ""
            raise v.text_error(path, column, f"{prop!r}: no region carries the label {label!r} (labels in use: "
                               f"{', '.join(carried) or 'none'}){hint}", caret)
