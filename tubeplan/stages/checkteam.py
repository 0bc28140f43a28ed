"""The feasibility check of a team mission (``tubeplan check`` on a file with ``robots:``).

:func:`check_team_mission` runs the one-robot checks of :mod:`tubeplan.stages.check` in two parts:
once per robot type (:meth:`~tubeplan.model.team.TeamMission.types`) what the type's robots
share (the tube, the disturbance, the tightened sets, the regions' gaps and holdability), on the
mission of the type's first robot; and once per robot what is its own (its start's holdability,
its formula's labels, deadlines and time margin), with its type's tube. Every finding names the
team file's key paths (``robots[1].initial.position``, ``specification.r2``). The team findings
follow: two robots whose starting balls, grown by their tubes, meet (an error), and the team
formula. The JSON report is ``tubeplan-check-team/1`` (docs/formats.md).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Union

from tubeplan.control.lemma1 import estimate_bounds
from tubeplan.control.tube import compute_tube, tightened_sets
from tubeplan.core.errors import MissionError, printable
from tubeplan.model import mitl
from tubeplan.model.mission import Mission
from tubeplan.model.team import TEAM_KEY, TeamMission, TeamRobot
from tubeplan.model.teamfile import load_any_mission
from tubeplan.stages.check import check_brief, check_holdability, check_loaded, check_task, check_type, refuse_unused
from tubeplan.stages.checkreport import CheckReport, FindingAdder, Verdict, vec

__all__ = ["TeamCheckReport", "check_team_mission", "check_any_file"]

_SEVERITIES = ("error", "warning", "info")


def _counts(findings) -> dict:
    return {s: sum(f.severity == s for f in findings) for s in _SEVERITIES}


@dataclass
class TeamCheckReport(Verdict):
    """Everything ``check`` found about a team: a report per robot type, one per robot, the team's findings."""

    mission: TeamMission
    #: ``(type, report)``: the findings the type's robots share, with its tube and tightened sets
    types: list = field(default_factory=list)
    #: ``(robot, report)``: each robot's own findings, with its type's tube
    robots: list = field(default_factory=list)
    #: the findings about the team: the robots' starts, the team formula
    findings: list = field(default_factory=list)

    def all_findings(self) -> list:
        """Every finding: the types', the robots' and the team's."""
        return [f for _, r in self.types + self.robots for f in r.findings] + self.findings


    def to_dict(self) -> dict:
        t = self.mission
        return {
            "format": "tubeplan-check-team/1",
            "mission": {"name": t.name, "source": t.source, "sha256": t.sha256, "n": t.robots[0].mission.n,
                        "regions": len(t.regions), "robots": list(t.ids), "team_specification": t.team_specification},
            "feasible": self.feasible,
            "types": [{"name": kind.name, "robots": list(kind.robots), "feasible": not r.errors,
                       "tube": r.tube.to_dict(), "tightened": r.sets.to_dict(),
                       "sampled_bounds": r.to_dict()["sampled_bounds"],
                       "holdability": [h.to_dict() for h in r.holds],
                       "advice": None if r.advice is None else r.advice.to_dict(),
                       "findings": [f.to_dict() for f in r.findings], "counts": _counts(r.findings)}
                      for kind, r in self.types],
            "robots": [{"id": robot.id, "type": t.type_of(robot.id).name, "feasible": not r.errors,
                        "radius": robot.mission.robot.radius,
                        "initial_position": list(robot.mission.robot.initial_position),
                        "initial_region": robot.mission.initial_region, "specification": robot.mission.specification,
                        "holdability": [h.to_dict() for h in r.holds],
                        "findings": [f.to_dict() for f in r.findings], "counts": _counts(r.findings)}
                       for robot, r in self.robots],
            "team": {"findings": [f.to_dict() for f in self.findings], "counts": _counts(self.findings)},
            "counts": _counts(self.all_findings()),
        }

    def render(self) -> str:
        """The report for people: the team, then each type's findings and each robot's, the team's, a verdict."""
        t = self.mission
        source = t.source or "mission"
        lines = [f"team mission {t.name} ({t.source or 'text'}): n = {t.robots[0].mission.n}, {len(t.regions)} "
                 f"regions, {len(t.robots)} robots of {len(self.types)} type(s)"]
        if t.team_specification is not None:
            lines.append(f"  team specification: {t.team_specification}")
        for kind, report in self.types:
            tube = report.tube
            lines += ["", f"{kind}: tube {tube.mode}, e_radius {tube.e_radius:.4g}, "
                      f"{'certified' if tube.certified else 'not certified'}"]
            lines += _finding_lines(report.findings, source)
        for robot, report in self.robots:
            m = robot.mission
            lines += ["", f"robot {robot.id} ({t.type_of(robot.id)}): radius {m.robot.radius:g}, starts in "
                      f"{m.initial_region}", f"  specification: {m.specification}"]
            lines += _finding_lines(report.findings, source)
        lines += ["", "team"] + _finding_lines(self.findings, source)
        n_err, n_warn = len(self.errors), len(self.warnings)
        lines.append("")
        lines.append(f"infeasible: {n_err} error(s), {n_warn} warning(s)" if n_err
                     else f"ok: no errors, {n_warn} warning(s)")
        return "\n".join(printable(line) for line in lines) + "\n"


def _finding_lines(findings, source: str) -> list:
    """One line (or paragraph) per finding, errors first, as the one-robot report writes them."""
    lines = []
    for severity in _SEVERITIES:
        for f in findings:
            if f.severity != severity:
                continue
            first, *rest = f.message.split("\n")
            located = MissionError(first, file=source if f.line is not None else None, path=f.path, line=f.line,
                                   column=f.column or None)
            lines.append(f"  {severity}: {located} [{f.code}]")
            lines.extend("      " + r for r in rest)
    return lines


def check_any_file(path, allow_unused_propositions: bool = True) -> Union[CheckReport, TeamCheckReport]:
    """``tubeplan check`` of the mission at ``path``: a team's :func:`check_team_mission`, else one robot's check.

    ``allow_unused_propositions`` as :func:`tubeplan.stages.check.check_file`; a team's robots'
    formulas are held to it as one robot's is.
    """
    mission = load_any_mission(path)
    if isinstance(mission, Mission):
        return check_loaded(mission, allow_unused_propositions)
    refuse_unused(mission, allow_unused_propositions)
    return check_team_mission(mission)


def check_team_mission(team: TeamMission) -> TeamCheckReport:
    """Check every robot type and robot of ``team``, and the team's starts and formula.

    Parameters
    ----------
    team : TeamMission
        A team read by :func:`tubeplan.model.teamfile.load_team_mission`.

    Returns
    -------
    TeamCheckReport
        The reports of the types (with their tubes) and of the robots, and the team's findings;
        ``exit_status`` is that of ``tubeplan check`` and ``to_dict()`` its JSON report.
    """
    out = TeamCheckReport(team)
    by_type: dict[str, CheckReport] = {}
    for kind in team.types():
        first = team.robot(kind.name)
        report = _type_report(first)
        by_type[kind.name] = report
        out.types.append((kind, report))
    for robot in team.robots:
        shared = by_type[team.type_of(robot.id).name]
        report = CheckReport(robot.mission, shared.tube, shared.sets, shared.sampled)
        add = FindingAdder.of(report, robot.file_path)
        check_brief(add, robot.mission)
        check_holdability(add, robot.mission, report, regions=False)
        _check_start_avoided(add, robot)
        check_task(add, robot.mission)
        out.robots.append((robot, report))
    add = FindingAdder(out.findings, team)
    _check_starts(add, team, by_type)
    _check_team_formula(add, team)
    return out


def _type_report(first: TeamRobot) -> CheckReport:
    """The findings the robots of a type share, made on the mission of its ``first`` robot."""
    m = first.mission
    sampled = estimate_bounds(m)
    tube = compute_tube(m, estimate=sampled)
    report = CheckReport(m, tube, tightened_sets(m, tube), sampled)
    add = FindingAdder.of(report, first.file_path)
    check_type(add, m, report)
    check_holdability(add, m, report, start=False)
    return report


def _check_start_avoided(add: FindingAdder, robot: TeamRobot) -> None:
    """A robot starting in a region whose label its formula only ever negates (``G !obs``): a warning."""
    m = robot.mission
    region = m.region(m.initial_region)
    avoided = sorted(region.labels & mitl.avoided_propositions(m.formula()))
    if avoided:
        add.warning("start-in-avoided-region", f"robot {robot.id} starts in region {printable(region.id)}, which "
                    f"carries {', '.join(avoided)}: labels its formula only ever negates, so it may be violated "
                    "from the start", "robot.initial.position")


def _check_starts(add: FindingAdder, team: TeamMission, by_type: dict) -> None:
    """Two robots whose starting balls, each grown by its tube's position radius, meet: an error."""
    def grown(robot: TeamRobot) -> tuple:
        e = by_type[team.type_of(robot.id).name].tube.e_radius
        return robot.mission.robot.radius + (e if math.isfinite(e) else 0.0), math.isfinite(e)

    least = math.inf
    for a, b in itertools.combinations(team.robots, 2):
        (ra, fa), (rb, fb) = grown(a), grown(b)
        distance = math.dist(a.mission.robot.initial_position, b.mission.robot.initial_position)
        least = min(least, distance - ra - rb)
        if distance <= ra + rb:
            tubes = "radii and tube radii" if fa and fb else "radii (and the finite tube radii)"
            add.error("start-overlap", f"robots {a.id} and {b.id} start too close: their starts "
                      f"{vec(a.mission.robot.initial_position)} and {vec(b.mission.robot.initial_position)} are "
                      f"{distance:.4g} apart, not more than the sum {ra + rb:.4g} of their {tubes}, so their "
                      "balls may meet before either moves", f"robots[{b.index}].initial.position")
    if len(team.robots) > 1 and least > 0:
        add.info("starts-apart", f"the robots' starting balls, grown by their tubes, lie apart: the least gap "
                 f"between two is {least:.4g}", "robots")


def _check_team_formula(add: FindingAdder, team: TeamMission) -> None:
    """What the team formula asks of which robots (the reader has checked its propositions)."""
    formula = team.team_formula()
    if formula is None:
        add.info("team-formula", "no team formula: each robot has only its own", "specification")
        return
    named = sorted({mitl.split_qualified(p)[0] for p in mitl.propositions(formula)}, key=team.ids.index)
    add.info("team-formula", f"team formula {team.team_specification}: over robots {', '.join(named) or 'none'} "
             f"({len(mitl.propositions(formula))} qualified propositions)", f"specification.{TEAM_KEY}")

