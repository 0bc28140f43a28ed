"""Docking: how a move ends, with the nominal robot at rest exactly at the target's centre.

Algorithm 1 ends a move when the nominal state enters the terminal set around the target, and the
state it enters at depends on where the move began. For transitions to compose, every move must
begin from one known nominal state per region, so that the nominal trajectory of a transition, and
with it its duration, is the same whichever transition came before (docs/method.md, "Plans that
hold"). Docking closes that gap: once the nominal's ball grown by the tube lies inside
the target (the closed loop tries at every sampling time from then on), an input sequence of a few
sampling steps is found that takes the nominal system from where it is to rest at the target's
centre ``(c, 0)``; the nominal then follows it open loop. The nominal system has no disturbance,
so it lands where the plan says, up to the rounding of the Newton iteration (the residual left is
measured after the simulation and must fit in the tube's entry margin).

The plan solves ``x_N(u_0, ..., u_{N-1}) = (c, 0)`` for the inputs by Gauss-Newton steps of least
norm (the least change of the inputs from the holding input), with the closed loop's own nominal
integrator (RK4 with ``substeps`` steps per ``h``, :func:`tubeplan.dynamics.rk4_step`), so that
the simulated nominal reproduces the plan. A plan is admissible when it keeps the tightened input
and velocity boxes (with the loop's margins) and the position within ``radius`` of the centre;
the first admissible length from one step up is taken: short, though not always the shortest
possible docking.
Each plan is checked by the closed loop like every other interval, never assumed.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import casadi as ca
import numpy as np

from tubeplan.casadi_calls import BufferedFunction, deferred_sigint
from tubeplan.dynamics import rk4_step

__all__ = ["DockPlan", "DockingProblem", "DOCK_TOL", "DOCK_ITERATIONS"]

#: The end residual (max norm of the state error) at which the Newton iteration stops.
DOCK_TOL = 1e-13
#: Newton steps tried for one length before it is given up.
DOCK_ITERATIONS = 12


@dataclass(frozen=True)
class DockPlan:
    """A docking plan: ``u`` (steps, n), the predicted nominal states ``x`` (steps + 1, 2n)."""

    u: np.ndarray
    x: np.ndarray
    residual: float

    @property
    def steps(self) -> int:
        return len(self.u)


class DockingProblem:
    """The docking of one mission, built once per closed-loop context and reused for every move.

    Parameters
    ----------
    f : casadi.Function
        The nominal dynamics ``f(chi, v, u)``.
    n : int
        Position coordinates.
    h : float
        The sampling time.
    substeps : int
        RK4 steps per ``h`` (the closed loop's).
    horizon : int
        The most sampling steps a docking may take.
    velocity_bounds, input_bounds : tuple of arrays
        The boxes the nominal must keep to (tightened, with the loop's margins).
    """

    @deferred_sigint()
    def __init__(self, f: ca.Function, n: int, h: float, substeps: int, horizon: int,
                 velocity_bounds: tuple, input_bounds: tuple):
        self.n, self.N = n, int(horizon)
        Phi = rk4_step(f, n, h, substeps)
        x, u = ca.SX.sym("x", 2 * n), ca.SX.sym("u", n)
        nxt = Phi(x, u)
        A, B = ca.densify(ca.jacobian(nxt, x)), ca.densify(ca.jacobian(nxt, u))
        self._step = BufferedFunction(ca.Function("dock_step", [x, u], [nxt, A, B], ["x", "u"], ["next", "A", "B"]))
        self.vel = tuple(np.asarray(b, float) for b in velocity_bounds)
        # x_N = goal is 2n equations in N n inputs: fewer than two steps cannot meet it, but by chance
        self.first = min(2, self.N)
        self.inp = tuple(np.asarray(b, float) for b in input_bounds)

    def _rollout(self, x0: np.ndarray, U: np.ndarray) -> tuple:
        n = self.n
        xs, As, Bs = [x0], [], []
        for k in range(len(U)):
            out = self._step(x=xs[-1], u=U[k])
            xs.append(out["next"].copy())
            As.append(out["A"].reshape(2 * n, 2 * n, order="F").copy())
            Bs.append(out["B"].reshape(2 * n, n, order="F").copy())
        return np.array(xs), As, Bs

    def _solve(self, x0: np.ndarray, goal: np.ndarray, uref: np.ndarray, steps: int) -> Optional[DockPlan]:
        """Gauss-Newton on the end state in exactly ``steps`` steps, from the holding input; None if it fails."""
        n = self.n
        U = np.tile(uref, (steps, 1))
        previous = np.inf
        for _ in range(DOCK_ITERATIONS):
            xs, As, Bs = self._rollout(x0, U)
            r = xs[-1] - goal
            if not np.all(np.isfinite(r)):
                return None
            residual = float(np.max(np.abs(r)))
            if residual <= DOCK_TOL:
                return DockPlan(U, xs, residual)
            if residual > 0.5 * previous:  # Newton's convergence is fast where a solution is near: none is
                return None
            previous = residual
            J = np.zeros((2 * n, steps * n))
            S = np.eye(2 * n)
            for k in range(steps - 1, -1, -1):
                J[:, k * n:(k + 1) * n] = S @ Bs[k]
                S = S @ As[k]
            dU, *_ = np.linalg.lstsq(J, -r, rcond=None)
            U = U + dU.reshape(steps, n)
        xs, _, _ = self._rollout(x0, U)
        residual = float(np.max(np.abs(xs[-1] - goal)))
        return DockPlan(U, xs, residual) if residual <= 1e3 * DOCK_TOL else None

    def _admissible(self, plan: DockPlan, centre: np.ndarray, radius: float) -> bool:
        n = self.n
        u_lo, u_hi = self.inp
        v_lo, v_hi = self.vel
        v = plan.x[1:, n:]
        far = np.linalg.norm(plan.x[1:, :n] - centre[None, :], axis=1)
        return bool(np.all(plan.u >= u_lo) and np.all(plan.u <= u_hi) and np.all(v >= v_lo) and np.all(v <= v_hi)
                    and np.all(far <= radius))

    def plan(self, x0, centre, uref, radius: float) -> tuple:
        """A short docking plan from ``x0`` to rest at ``centre``, and how many lengths were tried.

        ``radius`` bounds the distance of every docking position from the centre. The horizon, its
        half, its quarter, ... are probed first, so that a state that cannot dock yet costs a few
        attempts; once one is admissible, the lengths from one step up are tried and the first
        admissible is taken. Returns ``(None, tried)`` when no probe gives an admissible plan.
        """
        x0, centre, uref = (np.asarray(a, float).ravel() for a in (x0, centre, uref))
        goal = np.concatenate([centre, np.zeros(self.n)])

        def attempt(steps: int) -> Optional[DockPlan]:
            with deferred_sigint():
                found = self._solve(x0, goal, uref, steps)
            return found if found is not None and self._admissible(found, centre, radius) else None

        tried = 0
        best = None
        probe = self.N
        while probe >= 1 and best is None:  # admissible lengths make an interval: a long docking may stray
            best = attempt(probe)              # from the centre, a short one needs large inputs
            tried += 1
            if best is None:
                probe //= 2
        if best is None:
            return None, tried
        for steps in range(self.first, probe):  # the first admissible length from the fewest that can reach
            found = attempt(steps)
            tried += 1
            if found is not None:
                return found, tried
        return best, tried
