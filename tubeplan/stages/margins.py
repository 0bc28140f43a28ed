"""How far a replay stayed from every limit: clearances, the tube, inputs, velocities, windows, time robustness.

Measured on the replayed real trajectory (docs/formats.md, ``margins``): the least clearance to each
region the formula avoids and to the workspace's boundary, the largest deviation from the nominal
against the tube's radii, the largest input and velocity against their bounds; and, on the
realised timed run, every timed operator's window (:func:`tubeplan.logic.windows.window_slacks`)
and the formula's time robustness.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from tubeplan.control.dynamics import workspace_clearance
from tubeplan.core.decimals import rounded
from tubeplan.logic.timing import robustness_dict, time_robustness
from tubeplan.logic.windows import window_slacks
from tubeplan.model.mission import Mission
from tubeplan.model.mitl import Formula, avoided_propositions
from tubeplan.model.run import Run
from tubeplan.stages.replay import Replay, region_contact

__all__ = ["ReplayMargins", "largest_deviations", "replay_margins"]


def largest_deviations(replay: Replay, n: int) -> tuple:
    """Largest real-vs-nominal deviation in position and velocity, measured on the trajectories."""
    t, real, nominal, _ = replay.trajectory()
    if len(t) == 0:
        return 0.0, 0.0
    return (float(np.linalg.norm(real[:, :n] - nominal[:, :n], axis=1).max()),
            float(np.linalg.norm(real[:, n:] - nominal[:, n:], axis=1).max()))


def _measured(replay: Replay, mission: Mission, tube, formula: Formula, deviations: tuple) -> dict:
    """The measured margins as keyword arguments of :class:`ReplayMargins` (none for an empty replay)."""
    t, real, nominal, inputs = replay.trajectory()
    n = mission.n
    if len(t) == 0:
        return {}
    _, _, clearance = region_contact(mission, real[:, :n])
    avoid = avoided_propositions(formula)
    avoided: dict = {}
    for j, g in enumerate(mission.regions):
        if g.labels & avoid:
            avoided[g.id] = rounded(clearance[:, j].min())
    dev_e, dev_v = deviations
    u_hi = np.maximum(np.abs(mission.input.lower), np.abs(mission.input.upper))
    v_hi = np.maximum(np.abs(mission.velocity.lower), np.abs(mission.velocity.upper))
    u_max = np.abs(inputs).max(axis=0) if len(inputs) else np.zeros(n)
    v_max = np.abs(real[:, n:]).max(axis=0)
    ws_clear = float(workspace_clearance(real[:, :n], np.array(mission.workspace.lower),
                                         np.array(mission.workspace.upper), mission.robot.radius).min())
    return {
        "avoided_region_clearance": avoided,
        "least_avoided_clearance": rounded(min(avoided.values())) if avoided else None,
        "workspace_clearance": rounded(ws_clear),
        "tube": {"max_e_deviation": rounded(dev_e, 6), "e_radius": rounded(tube.e_radius),
                 "max_v_deviation": rounded(dev_v, 6), "v_radius": rounded(tube.v_radius),
                 "e_ratio": rounded(dev_e / tube.e_radius) if tube.e_radius > 0 else None,
                 "v_ratio": rounded(dev_v / tube.v_radius) if tube.v_radius > 0 else None},
        "input": {"max_abs": [rounded(x) for x in u_max], "bound": [rounded(x) for x in u_hi],
                  "ratio": rounded(float(np.max(u_max / u_hi)))},
        "velocity": {"max_abs": [rounded(x) for x in v_max], "bound": [rounded(x) for x in v_hi],
                     "ratio": rounded(float(np.max(v_max / v_hi)))},
    }


@dataclass(frozen=True)
class ReplayMargins:
    """How far a replay stayed from every limit (docs/formats.md, ``margins``).

    ``measured`` is false for a replay with no sample (it stopped at once); the tube's largest
    measure and the windows' slacks (None: the replay did not complete) are there regardless, and
    the formula's time robustness at position 0 (None: the replay did not complete, or for
    ``time_robustness_per_leg`` its search went past its limit).
    """

    measured: bool
    avoided_region_clearance: dict = field(default_factory=dict)
    least_avoided_clearance: Optional[float] = None
    workspace_clearance: Optional[float] = None
    tube: dict = field(default_factory=dict)
    input: dict = field(default_factory=dict)
    velocity: dict = field(default_factory=dict)
    windows: Optional[list] = None
    time_robustness: Optional[dict] = None
    time_robustness_per_leg: Optional[dict] = None

    def to_dict(self) -> dict:
        out: dict = {}
        if self.measured:
            out.update(avoided_region_clearance=self.avoided_region_clearance,
                       least_avoided_clearance=self.least_avoided_clearance,
                       workspace_clearance=self.workspace_clearance, input=self.input, velocity=self.velocity)
        out["tube"] = self.tube
        if self.windows is not None:
            out["windows"] = self.windows
        out["time_robustness"] = self.time_robustness
        out["time_robustness_per_leg"] = self.time_robustness_per_leg
        return out


def replay_margins(replay: Replay, mission: Mission, tube, formula: Formula, realised: Optional[Run],
                   deviations: tuple, *, robustness: bool = True) -> ReplayMargins:
    """The margins of ``replay`` (``deviations``: its :func:`largest_deviations`), with the windows and the time
    robustness of ``formula`` on the realised timed run ``realised`` (None: the replay did not
    complete); ``robustness`` false leaves the time robustness out (None)."""
    measured = _measured(replay, mission, tube, formula, deviations)
    largest = max((s.result.margins.max_tube_ratio for s in replay.segments), default=0.0)
    uniform, per_leg = time_robustness(formula, realised) if realised is not None and robustness else (None, None)
    return ReplayMargins(
        measured=bool(measured), **{k: v for k, v in measured.items() if k != "tube"},
        tube={**measured.get("tube", {}), "max_ratio": rounded(largest, 6)},
        windows=window_slacks(formula, realised, robustness=robustness) if realised is not None else None,
        time_robustness=robustness_dict(uniform), time_robustness_per_leg=robustness_dict(per_leg))
