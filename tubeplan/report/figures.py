"""Which figures an execution has, what each shows, and the report's entry for each (name, file, kind, span).

The report's ``figures`` and the HTML page list the figures by these entries; :mod:`tubeplan.report.plots`
draws them. The plane figures (``PLANE_FIGURES``) draw the first two position coordinates, and are
left out when the position has only one.
"""
from __future__ import annotations

from typing import Optional

from tubeplan.report.style import replay_span
from tubeplan.report.timeline import timeline_end
from tubeplan.stages.execute import Execution, ReportFigure

__all__ = ["FIGURE_KINDS", "PLANE_FIGURES", "LINE_FIGURES", "TRIAL_FIGURES", "drawn_figures", "figure_span",
           "figure_entry"]

#: The figures drawn in the plane of the first two position coordinates.
PLANE_FIGURES = ("workspace", "tube")
#: The figures drawn only for a one-coordinate position.
LINE_FIGURES = ("position",)
#: The figures drawn only when there are Monte Carlo trials.
TRIAL_FIGURES = ("trials",)
#: What each figure shows, for the report's list of figures: ``(kind, caption)``.
FIGURE_KINDS = {
    "workspace": ("plane", "the workspace, the regions, the tube along the whole path, the real and nominal paths"),
    "errors": ("time-series", "position errors to the current target, real and nominal"),
    "velocities": ("time-series", "velocities, real and nominal, with their bounds and tightened bounds"),
    "inputs": ("time-series", "inputs applied and nominal inputs, with their bounds and tightened bounds"),
    "tube": ("plane+time-series", "a zoom on the tube where the real robot strays furthest, and the deviation "
                                  "over time"),
    "timeline": ("timeline", "the replayed steps against every timed operator of the formula, with the time "
                             "robustness of each window met"),
    "position": ("time-series", "the position over time against the regions"),
    "trials": ("monte-carlo", "the Monte Carlo trials: tube measure and clearance per trial"),
}


def drawn_figures(ex: Execution) -> list:
    """The names of the figures that apply to ``ex``, in the order they are written."""
    n = ex.context.mission.n
    trials = ex.trials is not None and bool(ex.trials.runs)
    return [name for name in FIGURE_KINDS
            if not (name in PLANE_FIGURES and n < 2) and not (name in LINE_FIGURES and n != 1)
            and not (name in TRIAL_FIGURES and not trials)]


def figure_span(ex: Execution, name: str) -> Optional[list]:
    """The time span ``[first, last]`` (s) that figure ``name`` covers, or None for one without time."""
    kind = FIGURE_KINDS[name][0]
    if kind == "monte-carlo":
        return None
    if kind == "timeline":
        return [0.0, round(timeline_end(ex), 6)]
    return [round(x, 6) for x in replay_span(ex)]


def figure_entry(ex: Execution, name: str, path) -> ReportFigure:
    """The report's entry for figure ``name`` written at ``path`` (None: drawn for the page only)."""
    kind, caption = FIGURE_KINDS[name]
    return ReportFigure(name, None if path is None else str(path), kind, figure_span(ex, name), caption)
