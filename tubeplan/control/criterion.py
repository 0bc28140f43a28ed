"""The one acceptance criterion of a transition: what its nominal must meet for every disturbance.

``abstract`` accepts a transition, and ``execute``'s robust verdict accepts a replayed leg, by the
same test, on the same nominal trajectory (which does not depend on the disturbance):

- along the nominal's *continuous* path, its ball grown by the tube (``r + e_radius``) keeps clear
  of every region other than the leg's source and target and inside the workspace; the samples
  are joined by the bounds of :mod:`tubeplan.control.motionbounds`;
- its velocity keeps to the tightened velocity box along the path, and its input to the
  tightened input box, both within :data:`~tubeplan.core.tolerances.SOLVER_TOL`;
- the path stays where those motion bounds hold (workspace x velocity box), shown from each
  sample by a Taylor bound (:meth:`NominalCriterion.check`);
- at the end, the ball grown by the tube lies inside the target, and (for docked moves) the
  nominal rests at the target's centre within the tube's entry margin.

If the tube is certified, the real state stays within the tube around the nominal, so the real
ball then touches no other region, stays in the workspace, keeps to the velocity box, gets an
unclipped feedback, and ends inside the target, whatever the admissible disturbance
(docs/method.md, "Plans that hold"). Each failure names the region, the time, the amount and
what to change.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import casadi as ca
import numpy as np

from tubeplan.control.motionbounds import (
    MotionBounds,
    motion_bounds,
    path_box_clearance,
    path_region_clearance,
    velocity_box_excess,
)
from tubeplan.control.tube import TightenedSets, Tube, tightened_sets
from tubeplan.core.casadi_calls import BufferedFunction, deferred_sigint
from tubeplan.core.tolerances import GEOMETRY_TOL, SOLVER_TOL
from tubeplan.model.mission import Mission

__all__ = ["NominalCriterion", "NominalMeasure"]


@dataclass(frozen=True)
class NominalMeasure:
    """The extremes of one stretch of nominal path: clearances (negative: violated), excesses (positive: violated)."""

    clearance: float = math.inf  # least, to the other regions, of the ball grown by the tube
    workspace: float = math.inf  # least, to the workspace's boundary, of the grown ball
    velocity_excess: float = -math.inf  # largest, over the tightened velocity box
    input_excess: float = -math.inf  # largest, over the tightened input box


class NominalCriterion:
    """The acceptance criterion of a mission's transitions, built once (per closed-loop context or replay).

    Parameters
    ----------
    mission, tube : Mission, Tube
    sets : TightenedSets, optional
        The tube's tightened sets (computed when not given).
    motion : MotionBounds, optional
        The bounds on the motion between samples (computed when not given). Without finite
        bounds, the samples alone are checked (the guarantee's premises say so).
    """

    def __init__(self, mission: Mission, tube: Tube, *, sets: Optional[TightenedSets] = None,
                 motion: Optional[MotionBounds] = None):
        self.mission, self.tube = mission, tube
        self.n = n = mission.n
        sets = sets if sets is not None else tightened_sets(mission, tube)
        self.motion = motion if motion is not None else motion_bounds(mission)
        self.finite = self.motion.finite
        self.accel = float(self.motion.accel) if self.finite else 0.0
        self.jerk = np.asarray(self.motion.jerk, float) if self.finite else np.zeros(n)
        self.grown = mission.robot.radius + tube.e_radius
        self.ws = (np.array(mission.workspace.lower, float), np.array(mission.workspace.upper, float))
        self.vel = (np.array(mission.velocity.lower, float), np.array(mission.velocity.upper, float))
        self.vel_t = (np.array(sets.velocity.lower, float), np.array(sets.velocity.upper, float))
        self.in_t = (np.array(sets.input.lower, float), np.array(sets.input.upper, float))
        self.centers = np.array([g.center for g in mission.regions], float).reshape(-1, n)
        self.radii = np.array([g.radius for g in mission.regions], float)
        self.index = {g.id: j for j, g in enumerate(mission.regions)}
        with deferred_sigint():
            self._f = mission.dynamics.f_function()
        self._mapped: dict = {}  # samples -> f mapped over them (BufferedFunction)

    def others(self, source: str, target: str) -> np.ndarray:
        """The indices of the regions a leg ``source -> target`` must keep clear of."""
        return np.array([j for g, j in self.index.items() if g not in (source, target)], int)

    def _accelerations(self, chi: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``f`` at each sample (rows), through a buffered function mapped over that many samples."""
        count = len(chi)
        fn = self._mapped.get(count)
        if fn is None:
            with deferred_sigint():
                mapped = self._f.map(count)
                x, w, q = (ca.SX.sym(name, self.n, count) for name in ("chi", "v", "u"))
                fn = BufferedFunction(ca.Function("f_samples", [x, w, q], [mapped(x, w, q)],
                                                  ["chi", "v", "u"], ["f"]))
            if len(self._mapped) < 64:
                self._mapped[count] = fn
        out = fn(chi=chi.T.ravel(order="F"), v=v.T.ravel(order="F"), u=u.T.ravel(order="F"))
        return out["f"].reshape(count, self.n).copy()

    def _stays_in_domain(self, chi: np.ndarray, v: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """Per substep, whether the path from its first sample stays in workspace x velocity box.

        While it does, ``chi(t)`` lies within ``accel s^2 / 2`` of ``chi + v s`` and ``v_j(t)``
        within ``jerk_j s^2 / 2`` of ``v_j + f_j s`` (``s <= dt`` the time since the sample, ``u``
        constant). Where those boxes lie strictly inside the domain the path cannot leave it within
        the substep: at a first exit it would still be inside them.
        """
        if not self.finite or len(chi) == 0:
            return np.ones(len(chi), bool)
        acc = self._accelerations(chi, v, u)
        p2, v2 = self.accel * dt * dt / 2, self.jerk * dt * dt / 2
        p_lo, p_hi = chi + np.minimum(0.0, v * dt) - p2, chi + np.maximum(0.0, v * dt) + p2
        v_lo, v_hi = v + np.minimum(0.0, acc * dt) - v2, v + np.maximum(0.0, acc * dt) + v2
        return np.all((p_lo > self.ws[0]) & (p_hi < self.ws[1]) & (v_lo > self.vel[0]) & (v_hi < self.vel[1]),
                      axis=1)

    def check(self, t: np.ndarray, nominal: np.ndarray, u: np.ndarray, others: np.ndarray) -> tuple:
        """The criterion on a stretch of nominal path: ``(NominalMeasure, why it fails or None)``.

        Parameters
        ----------
        t : ndarray, shape (K + 1,)
            Sample times, evenly spaced (the closed loop's substeps).
        nominal : ndarray, shape (K + 1, 2n)
            The nominal states ``(chi, v)`` at those times.
        u : ndarray, shape (K, n)
            The nominal input over each substep.
        others : ndarray of int
            The regions to keep clear of (:meth:`others`).
        """
        n = self.n
        if len(t) < 2:
            return NominalMeasure(), None
        dt = float(t[-1] - t[0]) / (len(t) - 1)
        chi, v = nominal[:, :n], nominal[:, n:]
        gaps = path_region_clearance(chi, dt, self.accel, self.centers[others], self.radii[others], self.grown)
        ws = path_box_clearance(chi, dt, self.accel, self.ws[0], self.ws[1]) - self.grown
        vex = velocity_box_excess(v, dt, self.jerk, *self.vel_t)
        lo, hi = self.in_t
        uex = np.max(np.maximum(u - hi, lo - u), axis=1) if len(u) else np.full(0, -math.inf)
        inside = self._stays_in_domain(chi[:-1], v[:-1], u, dt)
        measure = NominalMeasure(float(gaps.min()) if gaps.size else math.inf, float(ws.min()),
                                 float(vex.max()), float(uex.max()) if uex.size else -math.inf)
        grown = f"r + e = {self.grown:.4g}"

        def at(i: int) -> str:
            return f"t = {float(t[i]) + dt / 2:.2f} s"

        if measure.clearance < -GEOMETRY_TOL:
            row, col = (int(x) for x in np.unravel_index(int(np.argmin(gaps)), gaps.shape))
            hit = self.mission.regions[int(others[col])].id
            return measure, (
                f"the nominal path, its ball grown by the tube ({grown}), comes {-measure.clearance:.3g} into region "
                f"{hit} at {at(row)}: for some admissible disturbance the robot would touch it; give the route "
                f"more room (move {hit} or shrink it), or lower nmpc.sampling_time")
        if measure.workspace < -GEOMETRY_TOL:
            return measure, (
                f"the nominal path, its ball grown by the tube ({grown}), leaves the workspace by "
                f"{-measure.workspace:.3g} at {at(int(np.argmin(ws)))}: move the regions near the boundary "
                "inwards, or enlarge the workspace")
        if not inside.all():
            return measure, (
                f"the nominal comes so close to the edge of the workspace or velocity box at "
                f"{at(int(np.argmin(inside)))} that the bounds on its motion between samples may not hold there: "
                "raise constraints.velocity, or keep the regions further from the workspace's boundary")
        if measure.velocity_excess > SOLVER_TOL:
            return measure, (
                f"the nominal velocity leaves the tightened velocity box by {measure.velocity_excess:.3g} at "
                f"{at(int(np.argmax(vex)))} (allowed: the solver's tolerance {SOLVER_TOL:g}): raise "
                "constraints.velocity, or lower nmpc.sampling_time")
        if measure.input_excess > SOLVER_TOL:
            return measure, (
                f"the nominal input leaves the tightened input box by {measure.input_excess:.3g} at "
                f"{at(int(np.argmax(uex)))} (allowed: the solver's tolerance {SOLVER_TOL:g}): raise "
                "constraints.input, or lower dynamics.disturbance_bound")
        return measure, None

    def entry_budget(self, duration: float) -> Optional[float]:
        """How far (in the tube's metric) a move's nominal may end from rest at its target's centre.

        The next move's nominal starts at rest at that centre. A real robot within the tube's level
        ``c_in`` of this move's nominal at its start is, after ``duration``, within
        ``c + (c_in - c) exp(-lambda duration)`` of it (the decay of the incremental Lyapunov
        function), so within ``c_in`` of the next nominal when the offset is at most
        ``(c_in - c)(1 - exp(-lambda duration))``. None without an LMI certificate's rate.
        """
        tube = self.tube
        if tube.metric is None or tube.level is None or not tube.rate or not tube.entry_margin:
            return None
        c_in = float(tube.level)
        c = c_in / (1 + tube.entry_margin)
        return (c_in - c) * (1 - math.exp(-float(tube.rate) * duration))

    def entry_offset(self, nominal_end: np.ndarray, target: str) -> float:
        """The offset of a nominal end state from rest at ``target``'s centre, in the tube's metric
        (the max norm without one)."""
        rest = np.concatenate([self.centers[self.index[target]], np.zeros(self.n)])
        o = np.asarray(nominal_end, float) - rest
        if self.tube.metric is not None:
            return float(math.sqrt(max(0.0, float(o @ np.asarray(self.tube.metric, float) @ o))))
        return float(np.max(np.abs(o)))

    def end(self, nominal_end: np.ndarray, target: str, when: str) -> Optional[str]:
        """Why a leg's end fails: the nominal's ball grown by the tube not inside ``target``."""
        j = self.index[target]
        gap = self.radii[j] - self.grown - float(np.linalg.norm(nominal_end[:self.n] - self.centers[j]))
        if gap < -GEOMETRY_TOL:
            return (f"the nominal ends at t = {when} s {-gap:.3g} too far from the centre of {target} for the "
                    f"robot's ball grown by the tube (r + e = {self.grown:.4g}) to lie inside it: enlarge "
                    f"{target} or lower nmpc.terminal_epsilon")
        return None
