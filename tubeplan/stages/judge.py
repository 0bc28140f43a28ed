"""The verdicts on a replay: the formula on its timed run and on its trajectory, the tube, and the guarantee.

Two readings of the formula are given, each with the reference evaluator
(:mod:`tubeplan.logic.evaluator`) on a lasso the replay realises (:mod:`tubeplan.stages.replay`):

* **timed run**: the times at which each leg ended during the real execution; this is the
  verdict (docs/mitl.md). A region the robot touched between two arrivals is a visit the run
  does not record, and fails it.
* **trajectory**: the densely sampled real trajectory, a region to avoid counting as soon as the
  robot's ball touches it.

Beside them the **tube** verdict (the real trajectory stayed inside the tube around the nominal),
the **robust** verdict (the planned timed word is what the robot does for every admissible
disturbance) and the **guarantee** built on it. A replay that stopped early violates, with its
reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from tubeplan.control.criterion import NominalCriterion
from tubeplan.control.dynamics import region_clearance
from tubeplan.control.tube import Premise
from tubeplan.core.decimals import format_number
from tubeplan.core.tolerances import GEOMETRY_TOL
from tubeplan.logic.evaluator import evaluate
from tubeplan.model.mission import Mission
from tubeplan.model.mitl import Formula, format_formula
from tubeplan.model.run import Run
from tubeplan.stages.margins import ReplayMargins, largest_deviations, replay_margins
from tubeplan.stages.replay import Replay, realised_run, trajectory_run

__all__ = ["VerdictRecord", "Verdicts", "schedule", "robust_verdict", "Guarantee", "guarantee", "Judgement",
           "judge_replay"]


@dataclass(frozen=True)
class VerdictRecord:
    """One verdict of an execution: whether it holds, and if not the failing conjunct and why."""

    satisfied: bool
    failing: Optional[str] = None
    explanation: Optional[str] = None

    def to_dict(self) -> dict:
        out: dict = {"satisfied": self.satisfied}
        if self.failing is not None:
            out["failing"] = self.failing
        if self.explanation is not None:
            out["explanation"] = self.explanation
        return out


@dataclass(frozen=True)
class Verdicts:
    """The three verdicts on a replay: the formula on the timed run and on the sampled trajectory, the tube."""

    timed_run: VerdictRecord
    trajectory: VerdictRecord
    tube: VerdictRecord

    @property
    def satisfied(self) -> bool:
        """The formula on the timed run (its semantics, docs/mitl.md) and the tube; the sampled
        trajectory's reading is reported beside them, and does not decide."""
        return self.timed_run.satisfied and self.tube.satisfied

    def items(self) -> list:
        return [("timed_run", self.timed_run), ("trajectory", self.trajectory), ("tube", self.tube)]

    def to_dict(self) -> dict:
        return {key: v.to_dict() for key, v in self.items()}


def _verdict(formula: Formula, run: Optional[Run], failure: Optional[str]) -> VerdictRecord:
    """The verdict of ``formula`` on a run the replay realised (none, or no run: the replay stopped, ``failure``)."""
    if run is None or not run.satisfiable:
        return VerdictRecord(False, explanation=failure or "the replay did not complete")
    v = evaluate(formula, run)
    if v.satisfied:
        return VerdictRecord(True)
    return VerdictRecord(False, format_formula(v.failing) if v.failing is not None else None, v.explanation)


def _tube_verdict(deviations: tuple, tube) -> VerdictRecord:
    """Whether the real trajectory stayed inside the tube around the nominal one, everywhere."""
    dev_e, dev_v = deviations
    tol = GEOMETRY_TOL
    if dev_e <= tube.e_radius + tol and dev_v <= tube.v_radius + tol:
        return VerdictRecord(True)
    which = []
    if dev_e > tube.e_radius + tol:
        which.append(f"position deviation {dev_e:.4g} > e_radius {tube.e_radius:.4g}")
    if dev_v > tube.v_radius + tol:
        which.append(f"velocity deviation {dev_v:.4g} > v_radius {tube.v_radius:.4g}")
    return VerdictRecord(False, explanation="left the tube: " + "; ".join(which))


def schedule(replay: Replay) -> list:
    """The legs whose real arrival differs from the plan's: ``(segment, planned end, real end)``."""
    late = []
    for seg in replay.segments:
        end = seg.exact_end
        if end is not None and end != seg.planned_end:
            late.append((seg, seg.planned_end, end))
    return late


def robust_verdict(replay: Replay, mission: Mission, tube, formula: Formula, realised: Optional[Run] = None,
                   criterion: Optional[NominalCriterion] = None) -> dict:
    """Whether the planned timed word is what the robot does for every admissible disturbance.

    The argument of docs/method.md ("Plans that hold"): every leg meets the acceptance criterion
    of :mod:`tubeplan.control.criterion` on its nominal, the one ``abstract`` accepts transitions by (its
    ball grown by the tube clear of every other region and inside the workspace along the
    continuous path, its velocity and input inside their tightened boxes, its end inside the
    target; the closed loop also checked that each docked move ends at rest at the target's
    centre within the tube's entry margin), which does not depend on the disturbance; so for every
    admissible disturbance the real robot stays in the tube, touches no other region, and its ball
    lies inside each target when the leg ends. Each leg ends at its planned time (the executor
    holds the robot at the target until then), so the timed run is the planned one, whatever the
    disturbance, and the verdict is the formula's on it. Needed as well: ``nominal_reset`` off
    (otherwise the nominal, and the times, depend on the disturbance).
    """
    if not replay.complete or not replay.segments:
        return {"satisfied": False, "explanation": replay.failure or "the replay did not complete"}
    problems = []
    criterion = criterion if criterion is not None else NominalCriterion(mission, tube)
    for seg in replay.segments if not mission.nmpc.nominal_reset else ():
        r = seg.result
        _, why = criterion.check(r.t, r.nominal, r.nominal_inputs, criterion.others(seg.source, seg.target))
        end = seg.exact_end
        why = why or criterion.end(r.nominal[-1], seg.target, format_number(end) if end is not None else "?")
        if why:
            problems.append(f"{seg.source} -> {seg.target}: {why}")
            break
    for seg, planned, real in schedule(replay):
        problems.append(f"{seg.source} -> {seg.target} arrives at {format_number(real)} s, planned at "
                        f"{format_number(planned)} s: the plan was made for other transitions (run abstract "
                        "and synth again)")
        break
    run = realised if realised is not None else realised_run(replay, mission)
    if run.satisfiable:
        v = evaluate(formula, run)
        if not v.satisfied:
            why = f": {v.explanation}" if v.explanation else ""
            problems.append(f"the timed run does not satisfy the formula{why}")
    if problems:
        return {"satisfied": False, "explanation": "; ".join(problems)}
    return {"satisfied": True}


@dataclass(frozen=True)
class Guarantee:
    """For which disturbances a verdict holds, and what that rests on (docs/formats.md, ``guarantee``).

    ``scope`` is every admissible disturbance or the simulated one only (with each of the
    ``reasons``); ``robust`` is :func:`robust_verdict`'s record; ``premises`` are the tube's own and
    the plan's, each proven or assumed.
    """

    scope: str
    disturbance_bound: float
    certificate: Optional[str]
    robust: dict
    premises: tuple
    reasons: tuple = ()

    def to_dict(self) -> dict:
        return {"scope": self.scope, "disturbance_bound": self.disturbance_bound, "certificate": self.certificate,
                "robust": self.robust, "premises": [p.to_dict() for p in self.premises],
                "reasons": list(self.reasons)}


def guarantee(mission: Mission, tube, verdicts: Verdicts, robust: dict, replay: Optional[Replay] = None) -> Guarantee:
    """For which disturbances the verdict holds: every admissible one, or the simulated one only.

    Every admissible disturbance when the tube is certified, ``nominal_reset`` is off (so the
    nominal trajectory and the arrival times do not depend on the disturbance) and
    :func:`robust_verdict` holds. Otherwise the simulated disturbance only, with each reason.
    """
    d = mission.dynamics.disturbance_bound
    reasons = []
    if not tube.certified:
        why = "; ".join(tube.problems) or "no certificate"
        reasons.append(f"the tube is not certified ({why})")
    if mission.nmpc.nominal_reset:
        reasons.append("nmpc.nominal_reset is true: the nominal trajectory, and with it every arrival time, depends "
                       "on the disturbance (set nmpc.nominal_reset: false)")
    if not robust["satisfied"]:
        reasons.append(robust["explanation"])
    premises = (*tube.premises, *_plan_premises(mission, tube, replay),
                Premise(f"the real disturbance has norm at most d~ = {d:g} at all times", False,
                        "an assumption about the robot's environment (dynamics.disturbance_bound)"))
    scope = "all admissible disturbances" if not reasons else "the simulated disturbance only"
    return Guarantee(scope, d, tube.certificate, robust, premises, tuple(reasons))


def _plan_premises(mission: Mission, tube, replay: Optional[Replay]) -> list:
    """The premises of the plan's guarantee beyond the tube's own (docs/method.md, "Plans that hold")."""
    out = []
    segments = replay.segments if replay is not None else ()
    offsets = [(s.result.entry_offset, s.result.entry_budget) for s in segments
               if s.result.entry_offset is not None and s.result.entry_budget is not None]
    if mission.nmpc.nominal_reset:
        out.append(Premise("the transitions of the plan compose", False,
                           "nmpc.nominal_reset: the nominal is reset to the measured state, no docking"))
    elif tube.metric is None or not tube.entry_margin:
        out.append(Premise("the transitions of the plan compose: each starts inside the tube around its nominal, "
                           "which starts at rest at the source's centre", False,
                           "the tube has no certified decay rate to absorb the docking's residual "
                           "(only the LMI tube has one)"))
    else:
        worst = max(offsets, key=lambda ob: ob[0] / ob[1] if ob[1] else math.inf, default=None)
        figure = "" if worst is None else f"; largest residual {worst[0]:.3g} of its budget {worst[1]:.3g}"
        out.append(Premise("the transitions of the plan compose: each starts inside the tube around its nominal, "
                           "which starts at rest at the source's centre", True,
                           "every transition's nominal is docked at rest at its target's centre, within "
                           f"(c_in - c)(1 - exp(-lambda D)) in the tube's metric, c_in = {1 + tube.entry_margin:g} c"
                           + figure))
    out.append(Premise("the nominal's path between its samples keeps the clearances measured at them, up to the "
                       "bound on its motion", True,
                       "interval enclosures of f and its derivatives over workspace x velocity box x input box "
                       "bound |chi''| and |v''|; the path then lies within sup|chi''| dt^2 / 8 of its chords"))
    out.append(Premise("the ancillary feedback u = u_bar + K delta acts continuously in time", False,
                       "an assumption about the controller's implementation: the certificate is for continuous "
                       "feedback, and the simulation applies it at every RK4 stage "
                       f"({mission.nmpc.sampling_time:g} s / substeps)"))
    out.append(Premise("the nominal trajectory is the RK4 solution of the nominal dynamics", False,
                       "the nominal is defined by the integrator both planning and execution use; its distance "
                       "from the exact solution (RK4's error) is not bounded"))
    return out


@dataclass(frozen=True)
class Judgement:
    """The verdicts on one replay and its margins."""

    realised: Optional[Run]
    verdicts: Verdicts
    margins: ReplayMargins
    robust: dict = field(default_factory=dict)

    @property
    def satisfied(self) -> bool:
        return self.verdicts.satisfied


def _touched_between_arrivals(replay: Replay, mission: Mission) -> Optional[str]:
    """Where the real robot's ball touched a region other than a leg's source and target, or None.

    A timed run records the regions a robot arrives at; one it touched on the way is a visit the
    run does not record (the WTS's transitions touch no other region, so the closed loop rejects
    such a leg; a replay built by hand may hold one).
    """
    n, r = mission.n, mission.robot.radius
    centers = np.array([g.center for g in mission.regions], float).reshape(-1, n)
    radii = np.array([g.radius for g in mission.regions], float)
    for seg in replay.segments:
        others = [j for j, g in enumerate(mission.regions) if g.id not in (seg.source, seg.target)]
        if not others:
            continue
        gaps = region_clearance(seg.result.real[:, :n], centers[others], radii[others], r)
        if gaps.min() < -GEOMETRY_TOL:
            i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
            hit = mission.regions[others[int(j)]].id
            return (f"{seg.source} -> {seg.target}: the robot touched region {hit} on the way, at "
                    f"t = {float(seg.result.t[int(i)]):.2f} s (by {-float(gaps.min()):.3g}), a visit the timed run "
                    "does not record")
    return None


def judge_replay(replay: Replay, mission: Mission, tube, formula: Formula,
                 criterion: Optional[NominalCriterion] = None, *, robustness: bool = True) -> Judgement:
    """Judge a replay: the formula on the realised timed run and on the sampled trajectory, the tube.

    Works on the trajectories alone, so it applies as well to a trajectory built by hand; ``criterion``
    is the context's acceptance criterion, built here when not given. ``robustness``: compute the
    time robustness of the formula and its windows (else they are None).
    """
    timed = realised_run(replay, mission)
    dense = trajectory_run(replay, mission, formula)
    realised = timed if timed.satisfiable else None
    deviations = largest_deviations(replay, mission.n)
    touched = _touched_between_arrivals(replay, mission)
    timed_verdict = _verdict(formula, realised, replay.failure)
    if touched is not None and timed_verdict.satisfied:  # the run would not record a region the robot was in
        timed_verdict = VerdictRecord(False, explanation=touched)
    verdicts = Verdicts(timed_verdict, _verdict(formula, dense, replay.failure), _tube_verdict(deviations, tube))
    margins = replay_margins(replay, mission, tube, formula, realised, deviations, robustness=robustness)
    robust = robust_verdict(replay, mission, tube, formula, realised, criterion)
    return Judgement(realised, verdicts, margins, robust)
