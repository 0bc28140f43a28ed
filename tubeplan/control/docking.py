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
integrator (RK4 with ``substeps`` steps per ``h``, :func:`tubeplan.control.dynamics.rk4_step`), so that
the simulated nominal reproduces the plan. A plan is admissible when it keeps the tightened input
and velocity boxes (with the loop's margins) and the position within ``radius`` of the centre.
Lengths are screened on the dynamics linearised at rest at the centre, where the least-norm
docking is a matrix product (computed once per target); the shortest lengths it admits are
tried on the nonlinear dynamics, and the first admissible plan is taken: short, though not always
the shortest possible docking. Each plan is checked by the closed loop like every other interval,
never assumed.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import casadi as ca
import numpy as np

from tubeplan.control.dynamics import rk4_step
from tubeplan.core.casadi_calls import BufferedFunction, deferred_sigint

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
        self._linear: dict = {}  # (goal, holding input) -> per length, the least-norm map and the state maps

    def _linearisation(self, goal: np.ndarray, uref: np.ndarray) -> list:
        """Per length ``N``: ``(G, S, T)`` of the step linearised at rest at ``goal``: the least-norm inputs
        ``U = G e0`` that bring the error ``e0`` to zero in ``N`` steps, and the predicted states
        ``X = S e0 + T U`` (rows of stages), for screening lengths cheaply."""
        key = (goal.tobytes(), uref.tobytes())
        found = self._linear.get(key)
        if found is not None:
            return found
        n, nx = self.n, 2 * self.n
        out = self._step(x=goal, u=uref)
        A = out["A"].reshape(nx, nx, order="F").copy()
        B = out["B"].reshape(nx, n, order="F").copy()
        powers = [np.eye(nx)]
        for _ in range(self.N):
            powers.append(A @ powers[-1])
        maps: list = [None]
        for N in range(1, self.N + 1):
            reach = np.hstack([powers[N - 1 - j] @ B for j in range(N)])  # x_N = A^N e0 + reach U
            G = -np.linalg.pinv(reach) @ powers[N]
            S = np.vstack([powers[k] for k in range(1, N + 1)])
            T = np.zeros((N * nx, N * n))
            for k in range(1, N + 1):
                for j in range(k):
                    T[(k - 1) * nx:k * nx, j * n:(j + 1) * n] = powers[k - 1 - j] @ B
            exact = np.allclose(reach @ G, -powers[N], atol=1e-9)
            maps.append((G, S, T, exact))
        if len(self._linear) < 256:
            self._linear[key] = maps
        return maps

    def _linear_admissible(self, maps: list, N: int, e0: np.ndarray, uref: np.ndarray,
                           radius: float) -> Optional[np.ndarray]:
        """The inputs of the linearised least-norm docking in ``N`` steps when it keeps the boxes, else None."""
        G, S, T, exact = maps[N]
        if not exact:
            return None
        n = self.n
        dU = G @ e0
        U = uref[None, :] + dU.reshape(N, n)
        X = (S @ e0 + T @ dU).reshape(N, 2 * n)
        u_lo, u_hi = self.inp
        v_lo, v_hi = self.vel
        if np.any(U < u_lo) or np.any(U > u_hi) or np.any(X[:, n:] < v_lo) or np.any(X[:, n:] > v_hi) \
                or np.any(np.linalg.norm(X[:, :n], axis=1) > radius):
            return None
        return U

    def _rollout(self, x0: np.ndarray, U: np.ndarray) -> tuple:
        n = self.n
        xs, As, Bs = [x0], [], []
        for k in range(len(U)):
            out = self._step(x=xs[-1], u=U[k])
            xs.append(out["next"].copy())
            As.append(out["A"].reshape(2 * n, 2 * n, order="F").copy())
            Bs.append(out["B"].reshape(2 * n, n, order="F").copy())
        return np.array(xs), As, Bs

    def _solve(self, x0: np.ndarray, goal: np.ndarray, uref: np.ndarray, steps: int,
               guess: Optional[np.ndarray] = None) -> Optional[DockPlan]:
        """Gauss-Newton on the end state in exactly ``steps`` steps, from ``guess`` (default: the holding
        input); None if it fails."""
        n = self.n
        U = np.tile(uref, (steps, 1)) if guess is None else np.array(guess, float)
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

        ``radius`` bounds the distance of every docking position from the centre. Lengths are
        screened on the dynamics linearised at rest at the centre (the least-norm docking of the
        linearisation, a few matrix products), shortest first; the first that the nonlinear
        Gauss-Newton, started from the linear solution, turns into an admissible plan is taken,
        after at most three tries. Returns ``(None, tries)`` when none does.
        """
        x0, centre, uref = (np.asarray(a, float).ravel() for a in (x0, centre, uref))
        goal = np.concatenate([centre, np.zeros(self.n)])

        maps = self._linearisation(goal, uref)
        e0 = x0 - goal
        tried = 0
        for steps in range(self.first, self.N + 1):
            guess = self._linear_admissible(maps, steps, e0, uref, radius)
            if guess is None:
                continue
            tried += 1
            with deferred_sigint():
                found = self._solve(x0, goal, uref, steps, guess)
            if found is not None and self._admissible(found, centre, radius):
                return found, tried
            if tried >= 3:
                break
        return None, tried
