"""The tolerances of tubeplan's geometric and time tests, each defined once, and the grid roundings using them.

``GEOMETRY_TOL`` is the room a containment or clearance test on the state (positions, velocities and
the distances made of them) leaves for the rounding of the integrated states: a clearance of
``-GEOMETRY_TOL`` still counts as clear, a ball sticking out of a region by less still counts as
inside. ``TIME_TOL`` is the same for times, in seconds or in sampling steps: a duration that far
from the sampling grid counts as on it.

``SOLVER_TOL`` is the one tolerance of the solvers that a check of the nominal admits: its velocity
and input may exceed their tightened bounds by this much. The FHOCP and the docking keep
``FHOCP_MARGIN`` (a hundred times more) inside those bounds, so that the tolerance never decides.
"""
from __future__ import annotations

import math

__all__ = ["GEOMETRY_TOL", "TIME_TOL", "SOLVER_TOL", "FHOCP_MARGIN", "steps_within", "steps_covering"]

GEOMETRY_TOL = 1e-9
TIME_TOL = 1e-9
SOLVER_TOL = 1e-6
FHOCP_MARGIN = 1e-4


def steps_within(duration: float, h: float) -> int:
    """The most whole sampling steps of length ``h`` that fit in ``duration`` (a limit on the loop).

    Parameters
    ----------
    duration : float
        A time span in seconds.
    h : float
        The sampling time.

    Returns
    -------
    int
        ``floor(duration / h)``, counting a ratio within ``TIME_TOL`` below an integer as that integer.
    """
    return int(math.floor(duration / h + TIME_TOL))


def steps_covering(duration: float, h: float) -> int:
    """The fewest whole sampling steps of length ``h`` that cover ``duration`` (a dwell's length).

    Parameters
    ----------
    duration : float
        A time span in seconds.
    h : float
        The sampling time.

    Returns
    -------
    int
        ``ceil(duration / h)``, counting a ratio within ``TIME_TOL`` above an integer as that integer.
    """
    return int(math.ceil(duration / h - TIME_TOL))
