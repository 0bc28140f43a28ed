"""The check report: its findings and holding attempts, as JSON and as text, and the summary of its errors.

:func:`tubeplan.stages.check.check_mission` fills a :class:`CheckReport` through a
:class:`FindingAdder`, which locates each finding in the mission file; ``tubeplan check`` prints
:meth:`CheckReport.render` or writes :meth:`CheckReport.to_dict`, and ``abstract`` and ``run``
refuse an infeasible mission with :func:`check_errors_summary`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

from tubeplan.control.lemma1 import JacobianBounds
from tubeplan.control.tube import TightenedSets, Tube, TubeAdvice
from tubeplan.core.decimals import finite_or_none, format_vector
from tubeplan.core.errors import MissionError, printable
from tubeplan.model.mission import Located, Mission

__all__ = ["Finding", "Hold", "Verdict", "CheckReport", "FindingAdder", "check_errors_summary"]


@dataclass(frozen=True)
class Finding:
    """One diagnostic: ``severity`` is ``error``, ``warning`` or ``info``; ``code`` is stable for scripts."""

    severity: str
    code: str
    message: str
    path: str = ""
    line: Optional[int] = None
    column: Optional[int] = None

    def to_dict(self) -> dict:
        return {"severity": self.severity, "code": self.code, "message": self.message, "path": self.path,
                "line": self.line, "column": self.column}


@dataclass(frozen=True)
class Hold:
    """The best attempt to hold the robot at rest at ``point``."""

    name: str
    point: tuple
    holdable: bool
    residual: float  # least ||f(point, 0, u)||_2 over the input set
    input: tuple  # the minimising u
    acceleration: tuple  # f(point, 0, input): what remains
    input_set: str  # "tightened" or "full"

    def to_dict(self) -> dict:
        return {"name": self.name, "point": list(self.point), "holdable": self.holdable,
                "residual": finite_or_none(self.residual), "input": [finite_or_none(x) for x in self.input],
                "acceleration": [finite_or_none(x) for x in self.acceleration], "input_set": self.input_set}


class Verdict:
    """A report's errors, warnings, feasibility and exit status, from its findings (:meth:`all_findings`)."""

    def all_findings(self) -> list:
        raise NotImplementedError

    @property
    def errors(self) -> list:
        return [f for f in self.all_findings() if f.severity == "error"]

    @property
    def warnings(self) -> list:
        return [f for f in self.all_findings() if f.severity == "warning"]

    @property
    def feasible(self) -> bool:
        return not self.errors

    @property
    def exit_status(self) -> int:
        """0 without errors (warnings allowed), 1 with errors (README.md)."""
        return 0 if self.feasible else 1


@dataclass
class CheckReport(Verdict):
    """Everything ``check`` found about a mission."""

    mission: Mission
    tube: Tube
    sets: TightenedSets
    sampled: JacobianBounds
    holds: list = field(default_factory=list)
    findings: list = field(default_factory=list)
    advice: Optional[TubeAdvice] = None

    def all_findings(self) -> list:
        return self.findings

    def to_dict(self) -> dict:
        m = self.mission
        return {
            "format": "tubeplan-check/1",
            "mission": {"name": m.name, "source": m.source, "sha256": m.sha256, "n": m.n,
                        "regions": len(m.regions), "initial_region": m.initial_region,
                        "specification": m.specification},
            "feasible": self.feasible,
            "tube": self.tube.to_dict(),
            "tightened": self.sets.to_dict(),
            "sampled_bounds": {"L_chi": finite_or_none(self.sampled.L_chi), "L_v": finite_or_none(self.sampled.L_v),
                               "L": finite_or_none(self.sampled.L), "J_lower": finite_or_none(self.sampled.J_lower),
                               "samples": self.sampled.samples},
            "holdability": [h.to_dict() for h in self.holds],
            "advice": None if self.advice is None else self.advice.to_dict(),
            "findings": [f.to_dict() for f in self.findings],
            "counts": {s: sum(f.severity == s for f in self.findings) for s in ("error", "warning", "info")},
        }

    def render(self) -> str:
        """The report for people: a brief, then one line (or paragraph) per finding, then a verdict."""
        m = self.mission
        # every entry is one line: the user text in it (names, ids, file names) is escaped
        lines = [f"mission {m.name} ({m.source or 'text'}): n = {m.n}, {len(m.regions)} regions, "
                 f"starts in {m.initial_region}",
                 f"  specification: {m.specification}", ""]
        for severity in ("error", "warning", "info"):
            for f in self.findings:
                if f.severity != severity:
                    continue
                first, *rest = f.message.split("\n")
                located = MissionError(first, file=(m.source or "mission") if f.line is not None else None,
                                       path=f.path, line=f.line, column=f.column or None)
                lines.append(f"{severity}: {located} [{f.code}]")
                lines.extend("    " + r for r in rest)
        n_err, n_warn = len(self.errors), len(self.warnings)
        lines.append("")
        if n_err:
            lines.append(f"infeasible: {n_err} error(s), {n_warn} warning(s)")
        else:
            lines.append(f"ok: no errors, {n_warn} warning(s)")
        return "\n".join(printable(line) for line in lines) + "\n"


def vec(x) -> str:
    """A vector as the findings write it: four significant digits."""
    return format_vector(x, 4)


class FindingAdder:
    """Adds findings to a list, each located at its path in a mission file (or a given place).

    ``located`` is the mission whose key paths the findings name; ``rename`` gives the key path of
    the file that one stands for (a team robot's ``robot.radius`` is ``robots[1].radius``).
    """

    def __init__(self, findings: list, located: Located, rename: Callable[[str], str] = str):
        self.findings = findings
        self.located = located
        self.rename = rename

    @classmethod
    def of(cls, report: CheckReport, rename: Callable[[str], str] = str) -> "FindingAdder":
        """The adder of the findings of ``report``, located in its mission."""
        return cls(report.findings, report.mission, rename)

    def finding(self, severity, code, message, path="", text_column=None, at=None):
        line, column = at or (self.located.location(path) if path else (None, None))
        if text_column is not None:  # a column inside the text of the scalar at ``path``
            line, column = self.located.text_location(path, text_column)
        self.findings.append(Finding(severity, code, message, self.rename(path) if path else path, line, column))

    def error(self, code, message, path=""):
        self.finding("error", code, message, path)

    def warning(self, code, message, path=""):
        self.finding("warning", code, message, path)

    def info(self, code, message, path=""):
        self.finding("info", code, message, path)


def check_errors_summary(report) -> str:
    """Why ``check`` refuses a mission, in one line: the number of errors and the first one."""
    first = report.errors[0]
    where = f"{first.path}: " if first.path else ""
    return f"{len(report.errors)} error(s) make the mission infeasible; first: {where}{first.message}"
