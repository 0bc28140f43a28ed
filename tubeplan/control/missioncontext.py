"""What the closed loop needs of one mission, built once: the FHOCP and its backend, holding inputs, terminal weights.

:func:`build_context` poses the FHOCP on the tightened sets of the mission's tube and builds its
backend, the inputs that hold the robot at rest at each region's centre, the terminal weight of each
target, the docking problem and the acceptance criterion, all in one :class:`MissionContext` that
every pair of the mission reuses. The context also gives the obstacles of a pair's FHOCP (the
regions near the segment between source and target, :func:`pair_obstacles`) and the closed loop
over one sampling interval (:func:`interval_expressions`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Optional

import casadi as ca
import numpy as np

from tubeplan.control.backends import FhocpBackend, build_backend
from tubeplan.control.criterion import NominalCriterion
from tubeplan.control.docking import DockingProblem
from tubeplan.control.dynamics import holding_input, rk4
from tubeplan.control.fhocp import OcpData, terminal_weight
from tubeplan.control.motionbounds import (
    motion_bounds,
)
from tubeplan.control.tube import Tube, compute_tube, tightened_sets
from tubeplan.core.casadi_calls import BufferedFunction, deferred_sigint
from tubeplan.core.errors import InfeasibleError, InputError
from tubeplan.core.tolerances import FHOCP_MARGIN, steps_within
from tubeplan.model.mission import Mission
from tubeplan.model.settings import BACKENDS, LoopSettings

__all__ = ["MissionContext", "build_context", "pair_obstacles", "interval_expressions"]


def _segment_distance(p, a, b) -> float:
    ab = b - a
    denom = float(ab @ ab)
    s = 0.0 if denom == 0 else min(1.0, max(0.0, float((p - a) @ ab) / denom))
    return float(np.linalg.norm(p - (a + s * ab)))


def pair_obstacles(mission: Mission, tube: Tube, source_id: str, target_id: str,
                   corridor: float = LoopSettings.corridor) -> tuple:
    """The regions that are obstacles of the FHOCP of the pair ``source -> target``.

    Every region other than source and target whose ball grown by ``r + e_radius`` comes within
    ``corridor`` times the source-target distance of the segment joining their centres. Regions
    farther away are left out of the optimisation, so that a pair's result depends only on the
    geometry near it (and the per-pair cache stays valid when a far region is edited); the real
    trajectory is still checked against *every* other region, and a transition that touches one is
    rejected.

    Parameters
    ----------
    mission, tube : Mission, Tube
    source_id, target_id : str
        The pair.
    corridor : float
        :attr:`LoopSettings.corridor`.

    Returns
    -------
    tuple of str
        Region ids, in mission order.
    """
    a = np.asarray(mission.region(source_id).center, float)
    b = np.asarray(mission.region(target_id).center, float)
    width = corridor * float(np.linalg.norm(b - a))
    margin = mission.robot.radius + tube.e_radius
    return tuple(r.id for r in mission.regions if r.id not in (source_id, target_id)
                 and _segment_distance(np.asarray(r.center, float), a, b) - r.radius - margin <= width)


@dataclass
class MissionContext:
    """What the closed loop needs for one mission, built once per process and reused for every pair.

    Holds the FHOCP backend (with its memory), so it is not shared between threads, and the
    :class:`LoopSettings` every loop of this context follows (its solver backend resolved).
    """

    mission: Mission
    tube: Tube
    ocp: OcpData
    solver: FhocpBackend
    settings: LoopSettings
    hold: dict  # region id -> (holding input, residual)
    P: dict  # region id -> terminal weight
    P_label: str
    criterion: Optional[NominalCriterion] = None  # the acceptance criterion on the nominal
    docking: Optional[DockingProblem] = None  # how a move ends at rest at the centre (None: nominal_reset)
    steps_fn: dict = field(default_factory=dict)  # "mission" / "none" -> BufferedFunction; "f_samples"
    custom_step: Optional[tuple] = None  # (a caller's disturbance function, its BufferedFunction)

    @property
    def h(self) -> float:
        return self.mission.nmpc.sampling_time

    @property
    def step(self) -> Fraction:
        """The sampling time as an exact decimal: every time of the loop is a whole number of it."""
        return self.mission.nmpc.step

    @property
    def substeps(self) -> int:
        return self.settings.substeps

    def finish_compile(self) -> bool:
        """Wait for the solver's compile under way, if any, and use it; whether the solver is compiled."""
        finish = getattr(self.solver, "finish_compile", None)
        return finish() if finish is not None else bool(self.solver.compiled)

    def terminal_radius(self, target: str) -> float:
        """``eps / sqrt(lambda_min(P))``: the radius of Algorithm 1's test."""
        lam = float(np.linalg.eigvalsh(self.P[target]).min())
        return self.mission.nmpc.terminal_epsilon / math.sqrt(lam)

    def obstacle_mask(self, source_id: str, target_id: str) -> np.ndarray:
        """Per region, whether it is an obstacle of the pair's FHOCP (:func:`pair_obstacles`)."""
        ids = set(pair_obstacles(self.mission, self.tube, source_id, target_id, self.settings.corridor))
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


@deferred_sigint()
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


@deferred_sigint()
def interval_expressions(ctx: MissionContext, z, ub, t0, dist) -> tuple:
    """The closed loop over one sampling interval as CasADi expressions ``(Z, U)``.

    RK4 (:func:`tubeplan.control.dynamics.rk4`) with ``ctx.substeps`` steps on ``z = (chi, v, chi_bar,
    v_bar)``: the real system gets ``u = clip(u_bar + K delta)`` and ``dist(t, z, u)``, the nominal
    system ``u_bar``. ``U`` is the input at the start of each substep; inside the RK4 stages the
    feedback is evaluated at the stage's state. The closed loop, the replay and the adversary's
    optimisation all use these expressions.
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

    Z = rk4(rhs, z, t0, ctx.h / ctx.substeps, ctx.substeps)
    U = [control(zz) for zz in Z[:-1]]
    return ca.horzcat(*Z), ca.horzcat(*U)


def build_context(mission: Mission, tube: Optional[Tube] = None, *, settings: Optional[LoopSettings] = None,
                  solver: Optional[str] = None, compile: Optional[bool] = None,
                  background_compile: bool = False) -> MissionContext:
    """Build the FHOCP backend, holding inputs and terminal weights of ``mission`` once.

    Parameters
    ----------
    mission : Mission
    tube : Tube, optional
        Computed from the mission when not given.
    settings : LoopSettings, optional
        The loop's policy (default: ``LoopSettings()``); a backend of None becomes the mission's
        ``nmpc.solver``.
    solver, compile : optional
        Shorthands that override ``settings.solver.backend`` and ``settings.solver.compile``.
    background_compile : bool
        When the compiled solver is not in the cache yet, compile it while the loops solve
        uncompiled (:class:`~tubeplan.control.backends.FatropBackend`); :meth:`MissionContext.finish_compile`
        waits for it. The results are the same either way.

    Returns
    -------
    MissionContext

    Raises
    ------
    InfeasibleError
        When a tightened set is empty (no FHOCP can be posed).
    InputError
        For an unknown solver name.
    """
    if solver is not None and solver not in BACKENDS:
        raise InputError(f"the FHOCP solver must be one of {', '.join(BACKENDS)}, got {solver!r}")
    settings = settings if settings is not None else LoopSettings()
    overrides = {k: v for k, v in (("backend", solver), ("compile", compile)) if v is not None}
    if overrides:
        settings = settings.with_solver(**overrides)
    settings = settings.resolved(mission.nmpc.solver)
    tube = tube if tube is not None else compute_tube(mission)
    sets = tightened_sets(mission, tube)
    empty = [name for name, is_empty in sets.empty.items() if is_empty]
    if empty or not tube.finite:
        raise InfeasibleError(f"the tightened {', '.join(empty) or 'sets'} of the FHOCP "
                              f"{'is' if len(empty) == 1 else 'are'} empty; no transition can be computed")
    nm = mission.nmpc
    n = mission.n
    f = mission.dynamics.f_function()
    Q, R = np.array(nm.Q, float), np.array(nm.R, float)
    motion = motion_bounds(mission)
    h = nm.sampling_time
    # The FHOCP constrains its nodes only; the nominal's path between them may bend outwards by
    # sup|chi''| h^2 / 8 (positions) and sup|v''| h^2 / 8 (velocities), and its chord may cut a
    # grown obstacle by up to (h |v| / 2)^2 in squared distance (the chord term of the FHOCP's
    # obstacle rows). These margins, and FHOCP_MARGIN above the solver's tolerance, keep the
    # nominal away from the limits the closed loop checks on the continuous path (Loop.certify).
    bend = motion.accel * h * h / 8 if motion.finite else 0.0
    v_bend = np.array([j * h * h / 8 for j in motion.jerk]) if motion.finite else np.zeros(n)
    p_margin = bend + FHOCP_MARGIN
    v_margin = v_bend + FHOCP_MARGIN
    ocp = OcpData(
        n=n, f=f, h=h, N=nm.steps, Q=Q, R=R,
        position_bounds=(np.asarray(sets.workspace.lower) + p_margin, np.asarray(sets.workspace.upper) - p_margin),
        velocity_bounds=(np.asarray(sets.velocity.lower) + v_margin, np.asarray(sets.velocity.upper) - v_margin),
        input_bounds=(np.asarray(sets.input.lower) + FHOCP_MARGIN, np.asarray(sets.input.upper) - FHOCP_MARGIN),
        centers=np.array([r.center for r in mission.regions], float).reshape(-1, n),
        radii=np.array([r.radius for r in mission.regions], float),
        margin=sets.obstacle_margin + p_margin, epsilon=nm.terminal_epsilon, terminal=nm.terminal,
        terminal_penalty=settings.terminal_penalty, slots=settings.obstacle_slots, chord=True)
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
    backend = build_backend(ocp, settings.solver, background=background_compile)
    docking = None
    if not nm.nominal_reset:
        docking = DockingProblem(f, n, h, settings.substeps, steps_within(settings.dock_horizon, h),
                                 ocp.velocity_bounds, ocp.input_bounds)
    criterion = NominalCriterion(mission, tube, sets=sets, motion=motion)
    return MissionContext(mission, tube, ocp, backend, settings, hold, P, label, criterion, docking)
