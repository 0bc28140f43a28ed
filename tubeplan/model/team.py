"""The team mission's data types: robots that share a workspace and regions, each with its own mission.

A :class:`TeamMission` is what :mod:`tubeplan.model.teamfile` reads from a mission file with
``robots:`` (docs/mission.md, "Teams of robots"). Each :class:`TeamRobot` holds a whole one-robot
:class:`~tubeplan.model.mission.Mission` (the shared keys with the robot's own overrides, its
radius, its start and its own formula), so that every stage of one robot runs on it unchanged;
that mission's key paths are those of a one-robot file (``robot.radius``, ``specification``) and
its positions point into the team file, where :meth:`TeamRobot.file_path` finds the key it
stands for (``robots[1].radius``, ``specification.r2``).

Robots with equal dynamics, constraints, bounds, radius, tube and NMPC settings are one
:class:`RobotType`: they share the tube and the abstraction of the regions.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from tubeplan.model import mitl
from tubeplan.model.mission import Box, Located, Mission

__all__ = ["OVERRIDABLE", "TEAM_KEY", "TeamRobot", "RobotType", "TeamMission", "file_path", "mission_path"]

#: The keys a robot of a team may give itself, overriding the shared ones.
OVERRIDABLE = ("dynamics", "constraints", "tube", "nmpc")
#: The key of ``specification`` that holds the team formula (never a robot id).
TEAM_KEY = "team"


def _head(path: str) -> str:
    """The top-level key of the key path ``path``."""
    return path.split(".", 1)[0].split("[", 1)[0]


@dataclass(frozen=True)
class TeamRobot:
    """One robot of a team: its id, its place in ``robots:``, its own mission and the keys it overrides."""

    id: str
    index: int
    mission: Mission
    overrides: tuple = ()

    def file_path(self, path: str) -> str:
        """The key path of the team file that the key path ``path`` of :attr:`mission` stands for."""
        return file_path(path, self.id, self.index, self.overrides)

    def mission_path(self, path: str) -> Optional[str]:
        """The key path of :attr:`mission` for the team file's key path ``path`` (None: not this robot's)."""
        return mission_path(path, self.id, self.index, self.overrides)


def file_path(path: str, robot_id: str, index: int, overrides) -> str:
    """The team file's key path that ``path`` of the mission of robot ``robot_id`` (``robots[index]``) stands for.

    ``overrides``: the keys the robot gives itself (:data:`OVERRIDABLE`).
    """
    head = _head(path)
    if head == "robot":
        return f"robots[{index}]{path[len('robot'):]}"
    if head in overrides:
        return f"robots[{index}].{path}"
    if head == "specification":
        return f"specification.{robot_id}{path[len('specification'):]}"
    return path


def mission_path(path: str, robot_id: str, index: int, overrides) -> Optional[str]:
    """The inverse of :func:`file_path`: the robot's mission's key path for the team file's ``path``, or None."""
    own = f"robots[{index}]"
    if path == own or path.startswith(own + "."):
        rest = path[len(own) + 1:]
        if not rest:
            return "robot"
        head = _head(rest)
        if head in overrides:
            return rest
        return None if head == "id" else f"robot.{rest}"
    spec = f"specification.{robot_id}"
    if path == spec or path.startswith(spec + "."):
        return "specification" + path[len(spec):]
    head = _head(path)
    if head in ("robots", "specification") or head in overrides:
        return None
    return path


@dataclass(frozen=True)
class RobotType:
    """Robots that share one tube and one abstraction; named after the first of them in the file."""

    name: str
    robots: tuple

    def __str__(self) -> str:
        return f"type {self.name} (robots {', '.join(self.robots)})"


def _type_key(mission: Mission) -> tuple:
    """What decides a robot's tube and abstraction besides the shared workspace and regions."""
    return (mission.robot.radius, mission.dynamics, mission.velocity, mission.input, mission.bounds, mission.tube,
            mission.nmpc)


@dataclass(frozen=True)
class TeamMission(Located):
    """A team mission: shared workspace and regions, the robots in file order, the team formula's text."""

    name: str
    description: str
    source: str
    sha256: str
    workspace: Box
    regions: tuple
    robots: tuple
    #: the text of ``specification.team``, None without one
    team_specification: Optional[str] = None
    warnings: tuple = ()
    #: key path -> (line, column), 1-based, of the node in the file (as :attr:`Mission.locations`).
    locations: dict = field(default_factory=dict, compare=False, hash=False, repr=False)
    #: key path of a scalar -> (line, column) of the first character of its text.
    text_starts: dict = field(default_factory=dict, compare=False, hash=False, repr=False)

    @property
    def ids(self) -> tuple:
        """The robots' ids in file order."""
        return tuple(r.id for r in self.robots)

    def robot(self, robot_id: str) -> TeamRobot:
        """The robot called ``robot_id`` (``KeyError`` if there is none)."""
        for robot in self.robots:
            if robot.id == robot_id:
                return robot
        raise KeyError(robot_id)

    def team_formula(self) -> Optional[mitl.Formula]:
        """The parsed team formula over qualified propositions ``robot.label``, None without one."""
        if self.team_specification is None:
            return None
        return mitl.parse(self.team_specification, qualified=True)

    def types(self) -> tuple:
        """The robot types in the order of their first robot in the file, each with its robots' ids."""
        groups: dict = {}
        for robot in self.robots:
            groups.setdefault(_type_key(robot.mission), []).append(robot.id)
        return tuple(RobotType(ids[0], tuple(ids)) for ids in groups.values())

    def type_of(self, robot_id: str) -> RobotType:
        """The type of the robot called ``robot_id``."""
        for kind in self.types():
            if robot_id in kind.robots:
                return kind
        raise KeyError(robot_id)
