"""The closed loop of one transition: tube-based NMPC on the uncertain system, its end, and its criterion.

At every sampling time ``t_k`` the FHOCP (18) is solved for the nominal system from the nominal
state (with ``nominal_reset``, 18b, the nominal state is first reset to the measured one, so that
``e_bar = e`` at ``t_k``). Over ``[t_k, t_k + h)`` the first nominal input ``u_bar`` drives the
nominal system and the real system gets ``u = u_bar + kappa`` with the tube's ancillary feedback
``kappa = K delta``, ``delta = (chi - chi_bar, v - v_bar)`` (for Lemma 1 and given tubes
``K = -k [I I]``, the paper's ``-k (e - e_bar) - k (v - v_bar)``), clipped to the input box; both are
integrated together (RK4, ``substeps`` steps per ``h``) with the disturbance acting on the real one.

How a move ends (:class:`Arrival`): without ``nominal_reset`` (the default), at every sampling time
at which the nominal lies where its ball grown by the tube is inside the target, the loop tries to
dock the nominal at rest at the target's centre (:mod:`tubeplan.control.docking`); once a docking plan is
found the nominal follows it open loop, and the move ends when the nominal is at rest at the
centre. So every move ends in one known nominal state per region, and the next one starts there:
transitions compose (docs/method.md). With ``nominal_reset`` a move ends at Algorithm 1's test,
``|chi_bar - chi_d| <= eps / sqrt(lambda_min(P))`` and ``|v_bar| <= eps / sqrt(lambda_min(P))``.
The transition time is the number of elapsed steps times ``h``, an exact decimal on the sampling
grid. A dwell (:class:`Hold`) ends after a given number of steps, the ball inside the region
throughout; from rest at the centre the nominal is held there open loop.

The FHOCP of a pair treats as obstacles the regions near the segment between source and target
(:func:`~tubeplan.control.missioncontext.pair_obstacles`). A transition is accepted only when its
nominal meets the acceptance criterion of :mod:`tubeplan.control.criterion` (the one execute's
robust verdict applies: the continuous path's grown ball clear of every other region and inside the
workspace, velocity and input inside their tightened boxes, the end inside the target and docked
within the tube's entry margin), and the simulated real trajectory is certified at every substep
(:meth:`Loop.certify`): inside the tube around the nominal
(:meth:`~tubeplan.control.tube.Tube.ratio` at most 1), clear of every other region (obstacle of the
FHOCP or not), inside the workspace and the velocity box, and at the end wholly inside the target.
Otherwise it is rejected with the reason.

A failed FHOCP solve is replaced by the tail of the last successful plan (:class:`PlanTail`,
counted); after ``max_consecutive_failures`` failures in a row, or when the plan's tail runs out,
or past ``max_transition_time``, the pair is rejected.

The loop is a step function: :meth:`Loop.step` maps one frozen :class:`LoopState` to the next;
every policy comes from the :class:`~tubeplan.model.settings.LoopSettings` of the
:class:`~tubeplan.control.missioncontext.MissionContext`. The loop's values are in
:mod:`tubeplan.control.loopstate`.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Optional, Union

import casadi as ca
import numpy as np

from tubeplan.control.dynamics import ball_inside, region_clearance
from tubeplan.control.loopstate import Arrival, Hold, Interval, LoopState, Margins, PlanTail, SolveLog
from tubeplan.control.missioncontext import MissionContext
from tubeplan.core.decimals import format_number
from tubeplan.core.tolerances import GEOMETRY_TOL, steps_covering, steps_within
from tubeplan.model.mission import Region

__all__ = ["TransitionResult", "Loop", "simulate_transition", "simulate_dwell"]


@dataclass(frozen=True)
class TransitionResult:
    """The outcome of one closed-loop transition (or dwell) with its trajectories.

    ``t`` has one entry per substep; ``real`` and ``nominal`` are ``(len(t), 2n)`` arrays of
    ``(chi, v)``; ``inputs`` is ``(len(t) - 1, n)``, the input applied to the real system over each
    substep. At a sampling time ``nominal`` holds the nominal state reached at the end of the
    previous interval, before the reset of (18b). ``duration`` is the transition time on the sampling grid
    (``None`` if rejected).
    """

    source: str
    target: str
    accepted: bool
    reason: str
    duration: Optional[Fraction]
    steps: int
    t: np.ndarray
    real: np.ndarray
    nominal: np.ndarray
    inputs: np.ndarray
    nominal_inputs: np.ndarray
    solving: SolveLog  # how the FHOCP solves went
    margins: Margins  # the extremes of the certified quantities along the loop
    ended_inside_target: bool
    start: tuple = ()
    settled: Optional[int] = None  # the step at which the docking began (0 for a dwell held open loop)
    dock_steps: int = 0  # the sampling steps of the docking at rest at the target's centre
    entry_offset: Optional[float] = None  # how far the nominal ends from rest at the centre (tube metric)
    entry_budget: Optional[float] = None  # how far it may (None: no LMI rate to bound it)

    def stats(self) -> dict:
        """Per-pair statistics as plain JSON numbers (what the WTS keeps under ``stats``)."""
        def r(x, digits=6):
            return None if x is None or not math.isfinite(x) else round(float(x), digits)

        log, mg = self.solving, self.margins
        return {
            "solves": log.solves, "failures": log.failures, "solver_fallbacks": log.fallbacks,
            "tail_steps": log.tail_steps,
            "median_solve_ms": r(log.median_solve_ms, 4), "max_solve_ms": r(log.max_solve_ms, 4),
            "median_iterations": r(float(np.median(log.iterations)) if log.iterations else 0.0, 1),
            "max_terminal_slack": r(log.max_slack),
            "max_e_deviation": r(mg.max_e_deviation), "max_v_deviation": r(mg.max_v_deviation),
            "max_tube_ratio": r(mg.max_tube_ratio),
            "min_obstacle_clearance": r(mg.min_obstacle_clearance),
            "min_workspace_clearance": r(mg.min_workspace_clearance),
            "ended_inside_target": self.ended_inside_target,
        }


# ---------------------------------------------------------------------------------------------
# the loop


class _At:
    """``at t = T s`` for the end of the ``k``-th interval, formatted only if a message uses it."""

    __slots__ = ("k", "step")

    def __init__(self, k: int, step):
        self.k, self.step = k, step

    def __format__(self, spec: str) -> str:
        return f"at t = {format_number(self.k * self.step)} s"


class Loop:
    """The closed loop of one move or dwell ``source -> target``: :meth:`step` advances a :class:`LoopState`.

    Built by :func:`simulate_transition` and :func:`simulate_dwell`; holds what does not change
    along the loop (target, terminal weight, obstacles, the interval function, the tests).

    Without ``nominal_reset`` a move runs the NMPC until the nominal can be docked at rest at the
    target's centre (:mod:`tubeplan.control.docking`), tried at every sampling time at which the nominal
    lies where its ball grown by the tube is inside the target; the move ends when it is docked
    (so Algorithm 1's test holds then, exactly at its centre), and, when ``hold_until`` asks for it,
    the nominal is held there until that step. The inputs of both are applied open loop
    (:attr:`LoopState.script`). A dwell from rest at the centre holds it there open loop. With
    ``nominal_reset`` a move ends at Algorithm 1's test, as in the paper.

    Parameters
    ----------
    ctx : MissionContext
        The mission, its FHOCP backend and the :class:`LoopSettings` the loop follows.
    source_id, target_id : str
        The pair (the same region for a dwell).
    goal : Arrival or Hold
        When the loop ends.
    t0 : float
        The absolute time at the start.
    disturbance : str, casadi.Function or None
        As for :func:`simulate_transition`.
    fallback : PlanTail, optional
        What to do after a failed solve (default: ``PlanTail(ctx.settings.max_consecutive_failures)``).
    hold_until : int, optional
        The step the move must end at (a plan's timing): a move that docks earlier holds the
        nominal at rest at the centre until then.
    """

    def __init__(self, ctx: MissionContext, source_id: str, target_id: str, goal, t0: float = 0.0,
                 disturbance: Union[str, ca.Function, None] = "mission", fallback: Optional[PlanTail] = None,
                 hold_until: Optional[int] = None):
        m = ctx.mission
        self.ctx, self.source, self.target, self.goal, self.t0 = ctx, source_id, target_id, goal, t0
        self.stay = source_id == target_id  # a dwell: the ball must stay inside the region throughout
        self.hold_until = hold_until
        self.n = m.n
        self.region = m.region(target_id)
        self.chi_d = np.asarray(self.region.center, float)
        self.rest = np.concatenate([self.chi_d, np.zeros(self.n)])
        self.u_ref = ctx.hold[target_id][0]
        self.P = ctx.P[target_id]
        self.active = ctx.obstacle_mask(source_id, target_id)
        self.interval = ctx.step_function(disturbance)
        self.fallback = fallback if fallback is not None else PlanTail(ctx.settings.max_consecutive_failures)
        # the real robot must keep clear of every other region, obstacle of the FHOCP or not
        self.others: tuple[Region, ...] = tuple(g for g in m.regions if g.id not in (source_id, target_id))
        self.other_centers = np.array([g.center for g in self.others], float).reshape(-1, self.n)
        self.other_radii = np.array([g.radius for g in self.others], float)
        self.ws = (np.array(m.workspace.lower, float), np.array(m.workspace.upper, float))
        self.vel = (np.array(m.velocity.lower, float), np.array(m.velocity.upper, float))
        # the checks of every substep, prepared once: one pass of a few array operations per interval
        self._vel_lo, self._vel_hi = self.vel[0] - GEOMETRY_TOL, self.vel[1] + GEOMETRY_TOL
        tube = ctx.tube
        self._metric: Optional[np.ndarray] = None  # the LMI tube's M, with its level c as c^2
        self._level2 = 1.0
        if tube.metric is not None and tube.level is not None:
            self._metric, self._level2 = np.asarray(tube.metric, float), float(tube.level) ** 2
        self._ratio_limit = 1.0 + ctx.settings.fill_tolerance
        # the acceptance criterion on the nominal (without nominal_reset: with it, the nominal is the real state)
        self.criterion = ctx.criterion if not m.nmpc.nominal_reset else None
        self._others = ctx.criterion.others(source_id, target_id) if ctx.criterion is not None else np.zeros(0, int)
        self._dt = ctx.h / ctx.substeps
        self._grown = m.robot.radius + tube.e_radius
        # where the docking keeps the nominal: its grown ball inside the target
        self._inner = self.region.radius - self._grown - GEOMETRY_TOL

    # -- the state ----------------------------------------------------------------------------
    def start(self, start_state, nominal_start=None) -> LoopState:
        """The state at ``t0``: the real state ``start_state``, the nominal one ``nominal_start`` (or the same).

        A dwell whose nominal starts at rest at the centre holds it there open loop.
        """
        z = self._vector(start_state)
        reset = self.ctx.mission.nmpc.nominal_reset
        zbar = z.copy() if nominal_start is None or reset else self._vector(nominal_start)
        if isinstance(self.goal, Hold) and self.at_rest(zbar):
            return LoopState(0, z, zbar, script=(self.u_ref,) * self.goal.steps, settled=0)
        return LoopState(0, z, zbar)

    def at_rest(self, zbar: np.ndarray) -> bool:
        """Whether the nominal state is at rest at the target's centre (a canonical start), open loop holding it."""
        return bool(self.ctx.docking is not None and np.max(np.abs(zbar - self.rest)) <= 1e-12)

    def _vector(self, state) -> np.ndarray:
        z = np.asarray(state, float).ravel()
        if z.size != 2 * self.n:
            raise ValueError(f"start state must have {2 * self.n} entries, got {z.size}")
        return z

    def run(self, state: LoopState) -> LoopState:
        """Step ``state`` until the loop stops."""
        while state.running:
            state = self.step(state)
        return state

    @np.errstate(over="ignore", invalid="ignore")  # a real state that overflows is a divergence, found below
    def step(self, state: LoopState) -> LoopState:
        """One sampling time: the end test, an FHOCP solve (or the plan's tail, or the script), one interval."""
        ctx, n = self.ctx, self.n
        h = ctx.h
        t_k = self.t0 + state.k * h
        reset = ctx.mission.nmpc.nominal_reset
        zbar = state.z.copy() if reset else state.zbar
        if state.script is not None:
            if not state.script:
                return state.stop(True)
            return self._advance(state, zbar, np.asarray(state.script[0], float), state.plan, state.plan_age,
                                 state.consecutive, state.solving, state.script[1:])
        docking = ctx.docking is not None and isinstance(self.goal, Arrival)
        if not docking and self.goal.reached(state.k, zbar, self.chi_d, n):
            return state.stop(True)
        if docking and self.may_dock(state.k, zbar):
            docked = self._dock(state, zbar)
            if docked is not None:
                script, steps = docked
                return self.step(dataclasses.replace(state, script=script, settled=state.k, dock_steps=steps,
                                                     dock_tries=state.dock_tries + 1))
            state = dataclasses.replace(state, dock_tries=state.dock_tries + 1)  # the NMPC runs on; dock later
        overdue = self.goal.overdue(state.k)
        if overdue:
            if state.dock_tries:
                overdue = (f"not docked at rest at the centre of {self.target} after max_transition_time = "
                           f"{self.goal.max_time:g} s: the nominal came near it, but no docking within "
                           f"{ctx.settings.dock_horizon:g} s kept the tightened input and velocity boxes "
                           f"({state.dock_tries} tries); give {self.target} more room or the inputs more authority")
            elif ctx.docking is not None:
                overdue = (f"not docked at rest at the centre of {self.target} after max_transition_time = "
                           f"{self.goal.max_time:g} s (the nominal never came within {self._inner:.3g} of the centre)")
            return state.stop(False, overdue)
        res = ctx.solver.solve(zbar, self.chi_d, self.u_ref, self.P, ctx.nearest_obstacles(self.active, zbar[:n]),
                               state.warm)
        choice = self.fallback.choose(state, res, t_k - self.t0)
        solving = state.solving.record(res, choice.tail)
        if choice.reason is not None:
            return dataclasses.replace(state, solving=solving, accepted=False, reason=choice.reason)
        plan = choice.plan
        assert plan is not None  # a choice without a reason to stop has a plan to follow
        return self._advance(state, zbar, plan.u[choice.age], plan, choice.age, choice.consecutive, solving, None)

    def may_dock(self, k: int, zbar: np.ndarray) -> bool:
        """Whether to try docking at step ``k``: the nominal has moved and lies where its ball grown by
        the tube is inside the target (docking keeps it there)."""
        return bool(k > 0 and np.linalg.norm(zbar[:self.n] - self.chi_d) <= self._inner)

    def _dock(self, state: LoopState, zbar: np.ndarray) -> Optional[tuple]:
        """``(script, docking steps)``: the docking inputs from ``zbar``, then the holding input until
        ``hold_until``; None when no docking within the horizon exists."""
        docking = self.ctx.docking
        assert docking is not None  # only called without nominal_reset
        plan, _ = docking.plan(zbar, self.chi_d, self.u_ref, self._inner)
        if plan is None:
            return None
        script = tuple(np.asarray(u, float) for u in plan.u)
        if self.hold_until is not None:
            script += (self.u_ref,) * max(0, self.hold_until - state.k - len(script))
        return script, plan.steps

    def _advance(self, state: LoopState, zbar: np.ndarray, u_bar: np.ndarray, plan, age: int, consecutive: int,
                 solving: SolveLog, script: Optional[tuple]) -> LoopState:
        """One interval under the nominal input ``u_bar``, its certificate, the next state."""
        ctx, n = self.ctx, self.n
        t_k = self.t0 + state.k * ctx.h
        reset = ctx.mission.nmpc.nominal_reset
        out = self.interval(z=np.concatenate([state.z, zbar]), u_bar=u_bar, t0=t_k)
        Z = out["Z"].reshape(-1, 4 * n)  # column-major (4n x S+1) -> rows are substeps
        interval = Interval(t_k, Z[:, :2 * n].copy(), Z[:, 2 * n:].copy(), out["U"].reshape(-1, n).copy(),
                            np.asarray(u_bar, float).copy())
        margins, gaps = self.measure(interval, state.margins)
        margins, nominal_reason = self.measure_nominal(interval, margins)
        k = state.k + 1
        z, zbar_next = interval.real[-1].copy(), interval.nominal[-1].copy()
        reason = self.certify(interval, margins, gaps, k) or nominal_reason
        warm = None
        if reason is None and script is None and plan is not None:
            warm = ctx.solver.shift(plan, z if reset else zbar_next)
        return dataclasses.replace(
            state, k=k, z=z, zbar=zbar_next, plan=plan, plan_age=age, consecutive=consecutive, warm=warm,
            solving=solving, margins=margins, intervals=state.intervals + (interval,),
            accepted=None if reason is None else False, reason=reason or "", script=script)

    # -- the certificate ------------------------------------------------------------------------
    def measure(self, interval: Interval, margins: Margins) -> tuple:
        """``margins`` extended by ``interval``, and the interval's clearances to the other regions."""
        n, r = self.n, self.ctx.mission.robot.radius
        real = interval.real
        chi = real[:, :n]
        delta = real - interval.nominal
        square = delta * delta
        # max |.| over the substeps as sqrt(max |.|^2): the same numbers as the norms, fewer passes
        e_dev = math.sqrt(float(square[:, :n].sum(axis=1).max()))
        v_dev = math.sqrt(float(square[:, n:].sum(axis=1).max()))
        if self._metric is not None:
            ratio = float(np.einsum("ij,jk,ik->i", delta, self._metric, delta).max()) / self._level2
        else:
            ratio = float(self.ctx.tube.box_ratio(e_dev, v_dev))
        gaps = region_clearance(chi, self.other_centers, self.other_radii, r)
        clear_obs = margins.min_obstacle_clearance
        if self.others:
            clear_obs = min(clear_obs, float(gaps.min()))
        lo, hi = self.ws
        clear_ws = float(np.minimum(chi - lo, hi - chi).min()) - r
        return dataclasses.replace(
            margins, max_e_deviation=max(margins.max_e_deviation, e_dev),
            max_v_deviation=max(margins.max_v_deviation, v_dev), max_tube_ratio=max(margins.max_tube_ratio, ratio),
            min_obstacle_clearance=clear_obs,
            min_workspace_clearance=min(margins.min_workspace_clearance, clear_ws)), gaps

    def measure_nominal(self, interval: Interval, margins: Margins) -> tuple:
        """The acceptance criterion on one interval's nominal (:mod:`tubeplan.control.criterion`):
        ``margins`` extended, and why it fails (None: it holds, or there is no criterion)."""
        if self.criterion is None:
            return margins, None
        S = self.ctx.substeps
        t = interval.t_k + np.arange(S + 1) * self._dt
        measure, reason = self.criterion.check(t, interval.nominal, np.tile(interval.u_bar, (S, 1)), self._others)
        return dataclasses.replace(
            margins, min_nominal_clearance=min(margins.min_nominal_clearance, measure.clearance),
            min_nominal_workspace=min(margins.min_nominal_workspace, measure.workspace),
            max_velocity_excess=max(margins.max_velocity_excess, measure.velocity_excess),
            max_input_excess=max(margins.max_input_excess, measure.input_excess)), reason

    def certify(self, interval: Interval, margins: Margins, gaps: np.ndarray, k: int) -> Optional[str]:
        """Why the loop cannot be certified after ``interval`` (the ``k``-th), or None when it can.

        Checked on the real trajectory at every substep: finite states, inside the tube, clear of
        every other region and of the workspace's boundary, inside the velocity box, and for a
        dwell inside the region.
        """
        n, tube = self.n, self.ctx.tube
        real = interval.real
        when = _At(k, self.ctx.step)
        if not np.isfinite(real[-1]).all():
            return f"the simulation diverged {when}"
        if margins.max_tube_ratio > self._ratio_limit:
            return (f"left the tube {when}: position deviation {margins.max_e_deviation:.4g} "
                    f"(radius {tube.e_radius:.4g}), velocity deviation {margins.max_v_deviation:.4g} "
                    f"(radius {tube.v_radius:.4g}), tube ratio {margins.max_tube_ratio:.4g} > 1")
        if margins.min_obstacle_clearance < -GEOMETRY_TOL:
            hit = self.others[int(np.argmin(gaps.min(axis=0)))]
            regions = self.ctx.mission.regions
            outside = "" if self.active[regions.index(hit)] else " (outside the FHOCP's obstacle corridor)"
            return f"touched region {hit.id}{outside} {when} (clearance {margins.min_obstacle_clearance:.4g})"
        if margins.min_workspace_clearance < -GEOMETRY_TOL:
            return f"left the workspace {when} (clearance {margins.min_workspace_clearance:.4g})"
        v = real[:, n:]
        if (v < self._vel_lo).any() or (v > self._vel_hi).any():
            return f"left the velocity box {when}"
        if self.stay and not np.all(self._inside(real[:, :n])):
            return f"could not stay inside {self.target} ({when})"
        return None

    def _inside(self, chi: np.ndarray) -> np.ndarray:
        radius = np.array([self.region.radius])
        return ball_inside(chi, self.chi_d[None, :], radius, self.ctx.mission.robot.radius)[:, 0]

    # -- the result -----------------------------------------------------------------------------
    @np.errstate(over="ignore", invalid="ignore")
    def result(self, state: LoopState, start_state) -> TransitionResult:
        """The :class:`TransitionResult` of a stopped loop: trajectories, the final check, statistics."""
        n, h, S = self.n, self.ctx.h, self.ctx.substeps
        ivs = state.intervals
        start_real = ivs[0].real[0] if ivs else state.z
        start_nom = ivs[0].nominal[0] if ivs else state.zbar
        ts = [self.t0] + [iv.t_k + i * h / S for iv in ivs for i in range(1, S + 1)]
        real = np.vstack([start_real[None, :], *(iv.real[1:] for iv in ivs)])
        nominal = np.vstack([start_nom[None, :], *(iv.nominal[1:] for iv in ivs)])
        inputs = np.vstack([iv.inputs for iv in ivs]) if ivs else np.zeros((0, n))
        nominal_inputs = np.repeat(np.reshape([iv.u_bar for iv in ivs], (-1, n)), S, axis=0)
        end = real[-1, :n]
        inside_end = bool(self._inside(end[None, :])[0])
        accepted, reason = bool(state.accepted), state.reason
        when = format_number(state.k * self.ctx.step)
        if accepted and not inside_end:
            accepted = False
            reason = (f"Algorithm 1's test held at t = {when} s but the robot's ball is "
                      f"not wholly inside {self.target} (distance {np.linalg.norm(end - self.chi_d):.4g} + r "
                      f"{self.ctx.mission.robot.radius:g} > radius {self.region.radius:g})")
        offset, budget = None, None
        if accepted and self.criterion is not None:
            reason = self.criterion.end(nominal[-1], self.target, when) or reason
            accepted = reason == state.reason
            if accepted and self.ctx.docking is not None:
                offset = self.criterion.entry_offset(state.zbar, self.target)
                budget = self.criterion.entry_budget(state.k * self.ctx.h)
                if budget is not None and offset > budget:
                    accepted = False
                    reason = (f"the nominal ends {offset:.3g} (in the tube's metric) from rest at the centre of "
                              f"{self.target}, more than the tube's entry margin allows ({budget:.3g}): the next "
                              "transition could not start inside the tube")
        if accepted:
            reason = "accepted"
        log_, mg = state.solving, state.margins
        return TransitionResult(
            source=self.source, target=self.target, accepted=accepted, reason=reason,
            duration=state.k * self.ctx.step if accepted else None, steps=state.k, t=np.array(ts), real=real,
            nominal=nominal, inputs=inputs, nominal_inputs=nominal_inputs, solving=log_, margins=mg,
            ended_inside_target=inside_end, start=tuple(float(x) for x in np.asarray(start_state, float).ravel()),
            settled=state.settled, dock_steps=state.dock_steps, entry_offset=offset, entry_budget=budget)


def simulate_transition(ctx: MissionContext, start_state, source_id: str, target_id: str,
                        t0: float = 0.0, disturbance: Union[str, ca.Function, None] = "mission",
                        *, nominal_start=None, hold_until: Optional[int] = None) -> TransitionResult:
    """Run the tube-based NMPC from ``start_state = (chi, v)`` in ``source_id`` to ``target_id``.

    Parameters
    ----------
    ctx : MissionContext
    start_state : array_like, shape (2n,)
        The real state at ``t0``.
    source_id, target_id : str
        The pair.
    t0 : float
        The absolute time at the start (the disturbance may depend on it).
    disturbance : str, casadi.Function or None
        ``"mission"`` (the mission's d), ``"none"``, or a CasADi function ``d(t, chi, v, u)`` or
        ``d(t, z, u)`` with ``z = (chi, v, chi_bar, v_bar)``.
    nominal_start : array_like, optional
        Where the nominal system starts (default: at the real state). A replay of several
        transitions without ``nominal_reset`` passes the previous nominal end state, so that the
        nominal trajectory, and with it Algorithm 1's arrival times, does not depend on the
        disturbance. Without ``nominal_reset`` a move of a plan starts its nominal at rest at the
        source's centre, where every docked move ends (docs/method.md).
    hold_until : int, optional
        The sampling step at which the move must end (a plan's timing): after docking, the nominal
        is held at rest at the target's centre until then.

    Returns
    -------
    TransitionResult
        Accepted with its duration, or rejected with the reason.
    """
    nm = ctx.mission.nmpc
    goal = Arrival(ctx.terminal_radius(target_id), steps_within(nm.max_transition_time, ctx.h), nm.max_transition_time)
    loop = Loop(ctx, source_id, target_id, goal, t0, disturbance, hold_until=hold_until)
    return loop.result(loop.run(loop.start(start_state, nominal_start)), start_state)


def simulate_dwell(ctx: MissionContext, start_state, region_id: str, duration: float, t0: float = 0.0,
                   disturbance: Union[str, ca.Function, None] = "mission", *, nominal_start=None) -> TransitionResult:
    """Hold the robot in ``region_id`` for ``duration`` (rounded up to the sampling grid).

    The loop steers towards the region's centre for exactly that many sampling steps, and the ball
    must stay inside the region throughout. Parameters as for :func:`simulate_transition`.

    Returns
    -------
    TransitionResult
        Accepted with the rounded duration, or rejected with the reason.
    """
    steps = max(1, steps_covering(duration, ctx.h))
    goal = Hold(steps)
    loop = Loop(ctx, region_id, region_id, goal, t0, disturbance)
    state = loop.start(start_state, nominal_start)
    if ctx.docking is not None and state.script is None:
        # a nominal not at rest at the centre (the robot's initial state): docked there, then held
        nm = ctx.mission.nmpc
        arrive = Arrival(ctx.terminal_radius(region_id), steps, nm.max_transition_time)
        loop = Loop(ctx, region_id, region_id, arrive, t0, disturbance, hold_until=steps)
        result = loop.result(loop.run(loop.start(start_state, nominal_start)), start_state)
        if result.accepted and result.steps > steps:
            return dataclasses.replace(result, accepted=False, duration=None, reason=(
                f"from this start the nominal needs {format_number(result.steps * ctx.step)} s to come to rest at "
                f"the centre of {region_id}, longer than the stay ({format_number(steps * ctx.step)} s)"))
        if not result.accepted and result.reason.startswith("not settled"):
            return dataclasses.replace(result, reason=(
                f"from this start the nominal cannot come to rest at the centre of {region_id} within the stay "
                f"({format_number(steps * ctx.step)} s)"))
        return result
    return loop.result(loop.run(state), start_state)
