"""The closed loop of one transition: tube-based NMPC on the uncertain system, and Algorithm 1.

At every sampling time ``t_k`` the FHOCP (18) is solved for the nominal system from the nominal
state (with ``nominal_reset``, 18b, the nominal state is first reset to the measured one, so that
``e_bar = e`` at ``t_k``). Over ``[t_k, t_k + h)`` the first nominal input ``u_bar`` drives the
nominal system and the real system gets ``u = u_bar + kappa`` with the tube's ancillary feedback
``kappa = K delta``, ``delta = (chi - chi_bar, v - v_bar)`` (for Lemma 1 and given tubes
``K = -k [I I]``, the paper's ``-k (e - e_bar) - k (v - v_bar)``), clipped to the input box; both are
integrated together (RK4, ``substeps`` steps per ``h``) with the disturbance acting on the real one.

Algorithm 1 stops at the first sampling time with ``|chi_bar - chi_d| <= eps / sqrt(lambda_min(P))``
and ``|v_bar| <= eps / sqrt(lambda_min(P))``; the transition time is the number of elapsed steps
times ``h``, an exact decimal on the sampling grid.

The FHOCP of a pair treats as obstacles the regions near the segment between source and target
(:func:`pair_obstacles`). A transition is accepted only when it can be certified along the real
trajectory (checked at every substep): the real state stayed inside the tube around the nominal
one (:meth:`~tubeplan.tube.Tube.ratio` at most 1), the robot's ball touched no other region (obstacle of the FHOCP or not) and stayed inside the
workspace, the velocity stayed in its box, and at the end
the ball lies wholly inside the target region. Otherwise it is rejected with the reason.

A failed FHOCP solve is replaced by the tail of the last successful plan (counted); after
``MAX_CONSECUTIVE_FAILURES`` failures in a row, or when the plan's tail runs out, or past
``max_transition_time``, the pair is rejected.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Optional, Union

import casadi as ca
import numpy as np

from tubeplan.errors import InfeasibleError, InputError
from tubeplan.check import holding_input
from tubeplan.fhocp import SOLVERS, BufferedFunction, FhocpSolver, OcpData, terminal_weight
from tubeplan.mission import Mission
from tubeplan.tube import Tube, compute_tube, tightened_sets

__all__ = [
    "MissionContext",
    "TransitionResult",
    "build_context",
    "simulate_transition",
    "simulate_dwell",
    "pair_obstacles",
    "interval_expressions",
    "region_clearance",
    "workspace_clearance",
    "CORRIDOR",
    "OBSTACLE_SLOTS",
    "MAX_CONSECUTIVE_FAILURES",
    "SUBSTEPS",
]

log = logging.getLogger(__name__)

MAX_CONSECUTIVE_FAILURES = 5
SUBSTEPS = 10  # RK4 steps per sampling interval for the real and nominal systems
_TOL = 1e-9
#: Slack of the tube test ``ratio <= 1``: room for the rounding of the RK4 states, nothing more.
_FILL_TOL = 1e-6
#: A region is an obstacle of the FHOCP of a pair when its grown ball comes within
#: ``CORRIDOR * |c_target - c_source|`` of the segment between the two centres (see pair_obstacles).
CORRIDOR = 0.5
#: Obstacle constraints per stage of the FHOCP: at each sampling time the pair's obstacles nearest to
#: the nominal position fill them (regions 2.5 apart and speeds of a few m/s leave at most a handful
#: within reach of a 1-2 s horizon). Fewer rows make every solve cheaper; the real trajectory is
#: still checked against every region.
OBSTACLE_SLOTS = 6


def _segment_distance(p, a, b) -> float:
    ab = b - a
    denom = float(ab @ ab)
    s = 0.0 if denom == 0 else min(1.0, max(0.0, float((p - a) @ ab) / denom))
    return float(np.linalg.norm(p - (a + s * ab)))


def region_clearance(chi: np.ndarray, centers: np.ndarray, radii: np.ndarray, robot_radius: float) -> np.ndarray:
    """``(samples, regions)``: the gap between the robot's ball at each position ``chi`` and each region.

    Negative where the ball overlaps the region. The one definition of clearance used by the closed
    loop, the cache re-check of ``abstract`` and the margins of ``execute``.
    """
    dist = np.linalg.norm(chi[:, None, :] - centers[None, :, :], axis=2)
    return dist - radii[None, :] - robot_radius


def workspace_clearance(chi: np.ndarray, lower, upper, robot_radius: float) -> np.ndarray:
    """Per position ``chi``, how far the robot's ball keeps inside the workspace box (negative: out)."""
    return np.min(np.minimum(chi - lower, upper - chi), axis=1) - robot_radius


def pair_obstacles(mission: Mission, tube: Tube, source_id: str, target_id: str) -> tuple:
    """The regions that are obstacles of the FHOCP of the pair ``source -> target``.

    Every region other than source and target whose ball grown by ``r + e_radius`` comes within
    ``CORRIDOR`` times the source-target distance of the segment joining their centres. Regions
    farther away are left out of the optimisation, so that a pair's result depends only on the
    geometry near it (and the per-pair cache stays valid when a far region is edited); the real
    trajectory is still checked against *every* other region, and a transition that touches one is
    rejected.
    """
    a = np.asarray(mission.region(source_id).center, float)
    b = np.asarray(mission.region(target_id).center, float)
    width = CORRIDOR * float(np.linalg.norm(b - a))
    margin = mission.robot.radius + tube.e_radius
    return tuple(r.id for r in mission.regions if r.id not in (source_id, target_id)
                 and _segment_distance(np.asarray(r.center, float), a, b) - r.radius - margin <= width)


@dataclass(frozen=True)
class TransitionResult:
    """The outcome of one closed-loop transition (or dwell) with its trajectories.

    ``t`` has one entry per substep; ``real`` and ``nominal`` are ``(len(t), 2n)`` arrays of
    ``(chi, v)``; ``inputs`` is ``(len(t) - 1, n)``, the input applied to the real system over each
    substep. At a sampling time ``nominal`` holds the nominal state reached at the end of the
    previous interval, before the reset of (18b). ``duration`` is the transition time on the sampling grid (``None`` if rejected).
    """

    source: str
    target: str
    accepted: bool
    reason: str
    duration: Optional[float]
    steps: int
    t: np.ndarray
    real: np.ndarray
    nominal: np.ndarray
    inputs: np.ndarray
    nominal_inputs: np.ndarray
    solves: int
    failures: int
    fallbacks: int
    tail_steps: int
    solve_ms: tuple
    iterations: tuple
    max_slack: float
    max_e_deviation: float
    max_v_deviation: float
    max_tube_ratio: float
    min_obstacle_clearance: float
    min_workspace_clearance: float
    ended_inside_target: bool
    start: tuple = ()

    @property
    def median_solve_ms(self) -> float:
        return float(np.median(self.solve_ms)) if self.solve_ms else 0.0

    @property
    def max_solve_ms(self) -> float:
        return float(np.max(self.solve_ms)) if self.solve_ms else 0.0

    def stats(self) -> dict:
        """Per-pair statistics as plain JSON numbers (what the WTS keeps under ``stats``)."""
        def r(x, digits=6):
            return None if x is None or not math.isfinite(x) else round(float(x), digits)

        return {
            "solves": self.solves, "failures": self.failures, "solver_fallbacks": self.fallbacks,
            "tail_steps": self.tail_steps,
            "median_solve_ms": r(self.median_solve_ms, 4), "max_solve_ms": r(self.max_solve_ms, 4),
            "median_iterations": r(float(np.median(self.iterations)) if self.iterations else 0.0, 1),
            "max_terminal_slack": r(self.max_slack),
            "max_e_deviation": r(self.max_e_deviation), "max_v_deviation": r(self.max_v_deviation),
            "max_tube_ratio": r(self.max_tube_ratio),
            "min_obstacle_clearance": r(self.min_obstacle_clearance),
            "min_workspace_clearance": r(self.min_workspace_clearance),
            "ended_inside_target": self.ended_inside_target,
        }


@dataclass
class MissionContext:
    """What the closed loop needs for one mission, built once per process and reused for every pair.

    Holds the FHOCP solver (with its memory), so it is not shared between threads.
    """

    mission: Mission
    tube: Tube
    ocp: OcpData
    solver: FhocpSolver
    substeps: int
    hold: dict  # region id -> (holding input, residual)
    P: dict  # region id -> terminal weight
    P_label: str
    steps_fn: dict = field(default_factory=dict)  # "mission" / "none" -> BufferedFunction
    custom_step: Optional[tuple] = None  # (a caller's disturbance function, its BufferedFunction)

    @property
    def h(self) -> float:
        return self.mission.nmpc.sampling_time

    def terminal_radius(self, target: str) -> float:
        """``eps / sqrt(lambda_min(P))``: the radius of Algorithm 1's test."""
        lam = float(np.linalg.eigvalsh(self.P[target]).min())
        return self.mission.nmpc.terminal_epsilon / math.sqrt(lam)

    def obstacle_mask(self, source_id: str, target_id: str) -> np.ndarray:
        """Per region, whether it is an obstacle of the pair's FHOCP (:func:`pair_obstacles`)."""
        ids = set(pair_obstacles(self.mission, self.tube, source_id, target_id))
        return np.array([r.id in ids for r in self.mission.regions])

    def nearest_obstacles(self, mask: np.ndarray, position) -> np.ndarray:
        """The indices of the obstacles (``mask``) that fill the FHOCP's slots at ``position``.

        All of them when they fit; otherwise the nearest to ``position`` (distance to the grown
        ball), ties broken by region order.
        """
        idx = np.flatnonzero(mask)
        slots = self.ocp.n_slots
        if len(idx) <= slots:
            return idx
        gap = (np.linalg.norm(self.ocp.centers[idx] - np.asarray(position, float), axis=1)
               - self.ocp.radii[idx])
        order = np.lexsort((idx, gap))[:slots]
        return np.sort(idx[order])

    def step_function(self, disturbance) -> BufferedFunction:
        """The closed loop over one sampling interval under ``disturbance``, built once.

        The mission's and the zero disturbance are kept by name. A caller's CasADi function (a
        Monte Carlo trial's) takes one slot, held together with the function itself: keyed by
        ``id`` alone, a later trial could be served an earlier trial's step once that function was
        freed and its id reused, and every trial would leave its step function behind.
        """
        if isinstance(disturbance, ca.Function):
            if self.custom_step is None or self.custom_step[0] is not disturbance:
                self.custom_step = (disturbance, BufferedFunction(_interval_function(self, disturbance)))
            return self.custom_step[1]
        key = "none" if disturbance is None else disturbance
        if key not in ("mission", "none"):
            raise ValueError(f"unknown disturbance {disturbance!r}")
        if key not in self.steps_fn:
            d = self.mission.dynamics.disturbance_function() if key == "mission" else None
            self.steps_fn[key] = BufferedFunction(_interval_function(self, d))
        return self.steps_fn[key]


def _interval_function(ctx: MissionContext, d: Optional[ca.Function]) -> ca.Function:
    """``interval(z, u_bar, t0) -> (Z, U)``: real and nominal systems over one sampling interval.

    ``z = (chi, v, chi_bar, v_bar)``; ``Z`` holds ``z`` at the ``substeps + 1`` substep times and
    ``U`` the clipped input applied to the real system over each substep. ``d`` is
    ``d(t, chi, v, u)``, or ``d(t, z, u)`` for a disturbance that also sees the nominal state (an
    adversary's).
    """
    n = ctx.mission.n
    z = ca.SX.sym("z", 4 * n)
    ub = ca.SX.sym("u_bar", n)
    t0 = ca.SX.sym("t0")
    if d is None:
        def dist(t, zz, u):
            return 0
    elif d.n_in() == 3:
        def dist(t, zz, u):
            return d(t, zz, u)
    else:
        def dist(t, zz, u):
            return d(t, zz[:n], zz[n:2 * n], u)
    Z, U = interval_expressions(ctx, z, ub, t0, dist)
    return ca.Function("interval", [z, ub, t0], [Z, U], ["z", "u_bar", "t0"], ["Z", "U"])


def interval_expressions(ctx: MissionContext, z, ub, t0, dist) -> tuple:
    """The closed loop over one sampling interval as CasADi expressions ``(Z, U)``.

    RK4 with ``ctx.substeps`` steps on ``z = (chi, v, chi_bar, v_bar)``: the real system gets
    ``u = clip(u_bar + K delta)`` and ``dist(t, z, u)``, the nominal system ``u_bar``. ``U`` is the
    input at the start of each substep; inside the RK4 stages the feedback is evaluated at the
    stage's state. The one integrator of the closed loop: the replay and the adversary's
    optimisation both use it.
    """
    m = ctx.mission
    n = m.n
    f = m.dynamics.f_function()
    K = ca.DM(np.asarray(ctx.tube.gain, float))
    lo, hi = np.array(m.input.lower, float), np.array(m.input.upper, float)

    def control(zz):
        kappa = ca.mtimes(K, zz[:2 * n] - zz[2 * n:])
        return ca.fmin(ca.fmax(ub + kappa, lo), hi)

    def rhs(zz, t):
        u = control(zz)
        return ca.vertcat(zz[n:2 * n], f(zz[:n], zz[n:2 * n], u) + dist(t, zz, u),
                          zz[3 * n:], f(zz[2 * n:3 * n], zz[3 * n:], ub))

    dt = ctx.h / ctx.substeps
    Z, U = [z], []
    zz = z
    for i in range(ctx.substeps):
        t = t0 + i * dt
        U.append(control(zz))
        k1 = rhs(zz, t)
        k2 = rhs(zz + dt / 2 * k1, t + dt / 2)
        k3 = rhs(zz + dt / 2 * k2, t + dt / 2)
        k4 = rhs(zz + dt * k3, t + dt)
        zz = zz + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Z.append(zz)
    return ca.horzcat(*Z), ca.horzcat(*U)


def build_context(mission: Mission, tube: Optional[Tube] = None, *, solver: Optional[str] = None,
                  compile: bool = True, substeps: int = SUBSTEPS,
                  slots: Optional[int] = OBSTACLE_SLOTS) -> MissionContext:
    """Build the FHOCP solver, holding inputs and terminal weights of ``mission`` once.

    Raises :class:`InfeasibleError` when a tightened set is empty (no FHOCP can be posed).
    """
    tube = tube if tube is not None else compute_tube(mission)
    sets = tightened_sets(mission, tube)
    empty = [name for name, is_empty in sets.empty.items() if is_empty]
    if empty or not tube.finite:
        raise InfeasibleError(f"the tightened {', '.join(empty) or 'sets'} of the FHOCP "
                              f"{'is' if len(empty) == 1 else 'are'} empty; no transition can be computed")
    nm = mission.nmpc
    chosen = solver or nm.solver
    if chosen not in SOLVERS:
        raise InputError(f"the FHOCP solver must be one of {', '.join(SOLVERS)}, got {chosen!r}")
    n = mission.n
    f = mission.dynamics.f_function()
    Q, R = np.array(nm.Q, float), np.array(nm.R, float)
    ocp = OcpData(
        n=n, f=f, h=nm.sampling_time, N=nm.steps, Q=Q, R=R,
        position_bounds=(sets.workspace.lower, sets.workspace.upper),
        velocity_bounds=(sets.velocity.lower, sets.velocity.upper),
        input_bounds=(sets.input.lower, sets.input.upper),
        centers=np.array([r.center for r in mission.regions], float).reshape(-1, n),
        radii=np.array([r.radius for r in mission.regions], float),
        margin=sets.obstacle_margin, epsilon=nm.terminal_epsilon, terminal=nm.terminal,
        solver=chosen, compile=compile, slots=slots)
    hold = {}  # region id -> (input holding the robot at rest at its centre, residual): as `check` finds it
    for r in mission.regions:
        residual, u, _ = holding_input(mission, r.center, sets.input)
        hold[r.id] = (np.asarray(u, float), float(residual))
    P = {}
    if nm.P == "auto":
        label = "auto: discrete LQR cost-to-go of the RK4 linearisation at rest at each target"
        for r in mission.regions:
            try:
                P[r.id] = terminal_weight(f, n, ocp.h, Q, R, r.center, hold[r.id][0])
            except ValueError:
                P[r.id] = np.eye(2 * n)
                label += f"; identity for {r.id} (linearisation not stabilisable)"
    else:
        label = "given"
        for r in mission.regions:
            P[r.id] = np.array(nm.P, float)
    return MissionContext(mission, tube, ocp, FhocpSolver(ocp), substeps, hold, P, label)


# ---------------------------------------------------------------------------------------------
# the loop


def _start_vector(ctx: MissionContext, start_state) -> np.ndarray:
    z = np.asarray(start_state, float).ravel()
    if z.size != 2 * ctx.mission.n:
        raise ValueError(f"start state must have {2 * ctx.mission.n} entries, got {z.size}")
    return z


def simulate_transition(ctx: MissionContext, start_state, source_id: str, target_id: str,
                        t0: float = 0.0, disturbance: Union[str, ca.Function, None] = "mission",
                        *, dwell_steps: Optional[int] = None, nominal_start=None) -> TransitionResult:
    """Run the tube-based NMPC from ``start_state = (chi, v)`` in ``source_id`` to ``target_id``.

    ``nominal_start`` is where the nominal system starts (default: at the real state). A replay of
    several transitions without ``nominal_reset`` passes the previous nominal end state, so that
    the nominal trajectory, and with it Algorithm 1's arrival times, does not depend on the
    disturbance.

    ``disturbance`` is ``"mission"`` (the mission's d), ``"none"``, or a CasADi function
    ``d(t, chi, v, u)`` or ``d(t, z, u)`` with ``z = (chi, v, chi_bar, v_bar)``; ``t0`` is the absolute time at the start (the disturbance may depend on it).
    With ``dwell_steps`` the loop holds at ``target_id`` for exactly that many sampling steps
    instead (a stay self-loop), and the ball must stay inside the region throughout.
    """
    m = ctx.mission
    n = m.n
    nm = m.nmpc
    h = nm.sampling_time
    regions = m.regions
    target = m.region(target_id)
    chi_d = np.asarray(target.center, float)
    u_ref, _ = ctx.hold[target_id]
    P = ctx.P[target_id]
    active = ctx.obstacle_mask(source_id, target_id)
    radius_test = ctx.terminal_radius(target_id)
    step = ctx.step_function(disturbance)
    solver = ctx.solver
    r = m.robot.radius
    e_tube, v_tube = ctx.tube.e_radius, ctx.tube.v_radius
    # the real robot must keep clear of every other region, obstacle of the FHOCP or not
    others = [g for g in regions if g.id not in (source_id, target_id)]
    other_centers = np.array([g.center for g in others], float).reshape(-1, n)
    other_radii = np.array([g.radius for g in others], float)
    ws_lo, ws_hi = np.array(m.workspace.lower, float), np.array(m.workspace.upper, float)
    vel_lo, vel_hi = np.array(m.velocity.lower, float), np.array(m.velocity.upper, float)

    z = _start_vector(ctx, start_state)
    zbar = z.copy() if nominal_start is None or nm.nominal_reset else _start_vector(ctx, nominal_start)
    max_steps = dwell_steps if dwell_steps is not None else int(math.floor(nm.max_transition_time / h + 1e-9))
    ts, reals, noms, ins, nom_ins = [t0], [z.copy()], [zbar.copy()], [], []
    solve_ms, iters = [], []
    failures = consecutive = fallbacks = 0
    tail_steps = 0
    max_slack = 0.0
    dev_e = dev_v = 0.0
    fill = 0.0  # largest Tube.ratio seen: 1 on the tube's boundary
    clear_obs = clear_ws = math.inf
    plan = None  # the last successful FHOCP solution
    plan_age = 0
    warm, lam = None, None
    reason, accepted, steps_done = "", False, 0

    k = 0
    while True:
        t_k = t0 + k * h
        if nm.nominal_reset:
            zbar = z.copy()
        if dwell_steps is None and k > 0:
            if (np.linalg.norm(zbar[:n] - chi_d) <= radius_test + _TOL
                    and np.linalg.norm(zbar[n:]) <= radius_test + _TOL):
                steps_done = k
                accepted = True
                break
        if dwell_steps is not None and k == dwell_steps:
            steps_done = k
            accepted = True
            break
        if k >= max_steps:
            reason = (f"not settled in the target after max_transition_time = {nm.max_transition_time:g} s "
                      f"(Algorithm 1's test never held)")
            break
        res, lam_new = solver.solve(zbar, chi_d, u_ref, P, ctx.nearest_obstacles(active, zbar[:n]), warm, lam)
        solve_ms.append(res.solve_ms)
        iters.append(res.iterations)
        fallbacks += res.fallback
        if res.success:
            plan, plan_age, consecutive = res, 0, 0
            lam = lam_new
            max_slack = max(max_slack, res.slack)
        else:
            failures += 1
            consecutive += 1
            plan_age += 1
            if plan is None or plan_age >= len(plan.u):
                reason = f"FHOCP infeasible at t = {round(t_k - t0, 10):g} s ({res.status}) with no earlier plan to fall back on"
                break
            if consecutive >= MAX_CONSECUTIVE_FAILURES:
                reason = f"FHOCP failed {consecutive} times in a row (last at t = {round(t_k - t0, 10):g} s: {res.status})"
                break
            tail_steps += 1
        u_bar = plan.u[plan_age]
        out = step(z=np.concatenate([z, zbar]), u_bar=u_bar, t0=t_k)
        Z = out["Z"].reshape(-1, 4 * n)  # column-major (4n x S+1) -> rows are substeps
        U = out["U"].reshape(-1, n)
        real, nom = Z[:, :2 * n], Z[:, 2 * n:]
        for i in range(1, len(Z)):
            ts.append(t_k + i * h / ctx.substeps)
        reals.append(real[1:].copy())
        noms.append(nom[1:].copy())
        ins.append(U.copy())
        nom_ins.append(u_bar)  # held over the interval's substeps (repeated below, once)
        dev_e = max(dev_e, float(np.max(np.linalg.norm(real[:, :n] - nom[:, :n], axis=1))))
        dev_v = max(dev_v, float(np.max(np.linalg.norm(real[:, n:] - nom[:, n:], axis=1))))
        fill = max(fill, float(np.max(ctx.tube.ratio(real - nom))))
        gaps = region_clearance(real[:, :n], other_centers, other_radii, r)
        clear_obs = min(clear_obs, float(gaps.min())) if others else clear_obs
        clear_ws = min(clear_ws, float(workspace_clearance(real[:, :n], ws_lo, ws_hi, r).min()))
        z, zbar = real[-1].copy(), nom[-1].copy()
        k += 1
        when = f"at t = {round(k * h, 10):g} s"
        if not np.all(np.isfinite(z)):
            reason = f"the simulation diverged {when}"
            break
        if fill > 1.0 + _FILL_TOL:
            reason = (f"left the tube {when}: position deviation {dev_e:.4g} (radius {e_tube:.4g}), "
                      f"velocity deviation {dev_v:.4g} (radius {v_tube:.4g}), tube ratio {fill:.4g} > 1")
            break
        if clear_obs < -_TOL:
            hit = others[int(np.argmin(gaps.min(axis=0)))]
            outside = "" if active[regions.index(hit)] else " (outside the FHOCP's obstacle corridor)"
            reason = f"touched region {hit.id}{outside} {when} (clearance {clear_obs:.4g})"
            break
        if clear_ws < -_TOL:
            reason = f"left the workspace {when} (clearance {clear_ws:.4g})"
            break
        if np.any(real[:, n:] < vel_lo - _TOL) or np.any(real[:, n:] > vel_hi + _TOL):
            reason = f"left the velocity box {when}"
            break
        if dwell_steps is not None:
            inside = np.linalg.norm(real[:, :n] - chi_d, axis=1) + r <= target.radius + _TOL
            if not np.all(inside):
                reason = f"could not stay inside {target_id} ({when})"
                break
        if warm is not None or res.success:
            base = res if res.success else plan
            warm = solver.shifted(base, z if nm.nominal_reset else zbar)

    real_arr = np.vstack([reals[0][None, :], *reals[1:]])
    nom_arr = np.vstack([noms[0][None, :], *noms[1:]])
    in_arr = np.vstack(ins) if ins else np.zeros((0, n))
    nin_arr = np.repeat(np.reshape(nom_ins, (-1, n)), ctx.substeps, axis=0)
    end = real_arr[-1, :n]
    inside_end = bool(np.linalg.norm(end - chi_d) + r <= target.radius + _TOL)
    if accepted and not inside_end:
        accepted = False
        reason = (f"Algorithm 1's test held at t = {round(steps_done * h, 10):g} s but the robot's ball is "
                  f"not wholly inside {target_id} (distance {np.linalg.norm(end - chi_d):.4g} + r {r:g} "
                  f"> radius {target.radius:g})")
    duration = round(steps_done * h, 10) if accepted else None
    if accepted:
        reason = "accepted"
    return TransitionResult(
        source=source_id, target=target_id, accepted=accepted, reason=reason, duration=duration,
        steps=steps_done if accepted else k, t=np.array(ts), real=real_arr, nominal=nom_arr,
        inputs=in_arr, nominal_inputs=nin_arr, solves=len(solve_ms), failures=failures,
        fallbacks=fallbacks, tail_steps=tail_steps, solve_ms=tuple(solve_ms),
        iterations=tuple(iters), max_slack=max_slack, max_e_deviation=dev_e, max_v_deviation=dev_v,
        max_tube_ratio=fill, min_obstacle_clearance=clear_obs, min_workspace_clearance=clear_ws,
        ended_inside_target=inside_end, start=tuple(float(x) for x in np.asarray(start_state, float).ravel()))


def simulate_dwell(ctx: MissionContext, start_state, region_id: str, duration: float, t0: float = 0.0,
                   disturbance: Union[str, ca.Function, None] = "mission", *, nominal_start=None) -> TransitionResult:
    """Hold the robot in ``region_id`` for ``duration`` (rounded up to the sampling grid)."""
    steps = max(1, int(math.ceil(duration / ctx.h - 1e-9)))
    return simulate_transition(ctx, start_state, region_id, region_id, t0, disturbance, dwell_steps=steps,
                               nominal_start=nominal_start)
