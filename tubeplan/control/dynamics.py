"""The robot's dynamics as check, the closed loop and execute share them: RK4, holding inputs, clearances.

The robot is ``chi' = v, v' = f(chi, v, u) (+ d)`` with ``f`` from the mission
(:meth:`tubeplan.model.mission.Dynamics.f_function`). This module holds the one RK4 integrator (used for
the FHOCP's discretisation, the terminal weight's linearisation and the closed loop's interval),
the input that holds the robot at rest at a point, and the geometry of the robot's ball against
regions and the workspace: its clearance, and the one test of it lying inside a region.
"""
from __future__ import annotations

import functools
import itertools
import math
from typing import Callable, Union

import casadi as ca
import numpy as np

from tubeplan.core.casadi_calls import deferred_sigint
from tubeplan.core.tolerances import GEOMETRY_TOL
from tubeplan.model.mission import Box, Dynamics, Mission

__all__ = [
    "rk4",
    "rk4_step",
    "holding_input",
    "HOLD_TOLERANCE",
    "region_clearance",
    "workspace_clearance",
    "ball_inside",
    "inside_by_clearance",
]

#: A point is holdable when the least ||f(c, 0, u)||_2 over the input set is below this.
HOLD_TOLERANCE = 1e-6


# ---------------------------------------------------------------------------------------------
# integration


def rk4(rhs: Callable, z, t, dt: float, steps: int) -> list:
    """The classical RK4 integration of ``z' = rhs(z, t)`` over ``steps`` steps of length ``dt``.

    Parameters
    ----------
    rhs : callable
        ``rhs(z, t)``, on CasADi expressions or numpy arrays.
    z : CasADi expression or array
        The state at time ``t``.
    t : float or CasADi expression
        The start time (passed on to ``rhs``; an autonomous ``rhs`` may ignore it).
    dt : float
        The step length.
    steps : int
        The number of steps.

    Returns
    -------
    list
        The ``steps + 1`` states at ``t, t + dt, ..., t + steps dt``.
    """
    states = [z]
    for i in range(steps):
        ti = t + i * dt
        k1 = rhs(z, ti)
        k2 = rhs(z + dt / 2 * k1, ti + dt / 2)
        k3 = rhs(z + dt / 2 * k2, ti + dt / 2)
        k4 = rhs(z + dt * k3, ti + dt)
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        states.append(z)
    return states


@deferred_sigint()
def rk4_step(f: ca.Function, n: int, h: float, substeps: int = 1) -> ca.Function:
    """``Phi(x, u)``: RK4 over ``h`` (in ``substeps`` steps) of ``chi' = v, v' = f(chi, v, u)``.

    Parameters
    ----------
    f : casadi.Function
        ``f(chi, v, u)``, each of length ``n``.
    n : int
        The number of position coordinates.
    h : float
        The time the step covers.
    substeps : int
        RK4 steps within ``h``.

    Returns
    -------
    casadi.Function
        ``Phi(x, u) -> x_next`` with ``x = (chi, v)``, the input held over ``h``.
    """
    x = ca.SX.sym("x", 2 * n)
    u = ca.SX.sym("u", n)

    def g(z, t):
        return ca.vertcat(z[n:], f(z[:n], z[n:], u))

    z = rk4(g, x, 0.0, h / substeps, substeps)[-1]
    return ca.Function("Phi", [x, u], [z], ["x", "u"], ["x_next"])


# ---------------------------------------------------------------------------------------------
# holding the robot at rest


@functools.lru_cache(maxsize=16)
@deferred_sigint()
def _hold_solver(dynamics: Dynamics):
    n = dynamics.n
    u = ca.SX.sym("u", n)
    chi = ca.SX.sym("chi", n)
    acc = dynamics.f_function()(chi, ca.DM.zeros(n), u)
    options: dict[str, Union[bool, int, float, str]] = {
        "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-14, "ipopt.max_iter": 200}
    solver = ca.nlpsol("hold", "ipopt", {"x": u, "p": chi, "f": ca.sumsqr(acc)}, options)
    return solver, ca.Function("hold_acc", [chi, u], [acc])


def holding_input(mission: Mission, point, box: Box) -> tuple[float, tuple, tuple]:
    """The least ``||f(point, 0, u)||_2`` over ``u`` in ``box``, its ``u`` and ``f(point, 0, u)``.

    A nonconvex least-squares problem: IPOPT starts from the box centre and from points halfway to
    each corner of the box, and the best local solution is kept. The point is holdable when the
    residual is below :data:`HOLD_TOLERANCE`.

    Parameters
    ----------
    mission : Mission
        Gives the dynamics ``f``.
    point : sequence of float
        The position to hold the robot at.
    box : Box
        The admissible inputs.

    Returns
    -------
    tuple
        ``(residual, u, f(point, 0, u))``; ``residual`` is ``inf`` where ``f`` is undefined.
    """
    solver, acc = _hold_solver(mission.dynamics)
    lower, upper = np.array(box.lower), np.array(box.upper)
    centre = (lower + upper) / 2
    with deferred_sigint():  # the call and the conversion of its DM result
        a = np.array(acc(list(point), centre)).ravel()
    if not np.isfinite(a).all():  # f is undefined here (e.g. log of a negative number): nothing to solve
        return math.inf, tuple(float(x) for x in centre), tuple(float(x) for x in a)
    starts = [centre] + [centre + 0.5 * (np.array(c) - centre) for c in itertools.product(*zip(lower, upper))]
    best = None
    for start in starts[: 1 + 2 ** min(mission.n, 3)]:
        with deferred_sigint():  # a Ctrl-C inside IPOPT, or converting its results, surfaces after it
            sol = solver(x0=start, p=list(point), lbx=lower, ubx=upper)
            u = np.clip(np.array(sol["x"]).ravel(), lower, upper)
            a = np.array(acc(list(point), u)).ravel()
        residual = math.hypot(*map(float, a))  # no overflow to inf for huge but finite f
        if best is None or residual < best[0]:
            best = (residual, tuple(float(x) for x in u), tuple(float(x) for x in a))
        if residual < HOLD_TOLERANCE * 1e-3:
            break
    assert best is not None  # there is at least one start, the centre
    return best


# ---------------------------------------------------------------------------------------------
# the robot's ball against regions and the workspace


def region_clearance(chi: np.ndarray, centers: np.ndarray, radii: np.ndarray, robot_radius: float) -> np.ndarray:
    """The gap between the robot's ball at each position and each region; negative where they overlap.

    Parameters
    ----------
    chi : ndarray, shape (samples, n)
        Positions of the robot.
    centers : ndarray, shape (regions, n)
    radii : ndarray, shape (regions,)
    robot_radius : float

    Returns
    -------
    ndarray, shape (samples, regions)
        ``|chi - c_j| - radius_j - robot_radius``.
    """
    dist = np.linalg.norm(chi[:, None, :] - centers[None, :, :], axis=2)
    return dist - radii[None, :] - robot_radius


def workspace_clearance(chi: np.ndarray, lower, upper, robot_radius: float) -> np.ndarray:
    """How far the robot's ball at each position keeps inside the workspace box (negative: out).

    Parameters
    ----------
    chi : ndarray, shape (samples, n)
        Positions of the robot.
    lower, upper : array_like, shape (n,)
        The workspace box.
    robot_radius : float

    Returns
    -------
    ndarray, shape (samples,)
    """
    return np.min(np.minimum(chi - lower, upper - chi), axis=1) - robot_radius


def ball_inside(chi: np.ndarray, centers: np.ndarray, radii: np.ndarray, robot_radius: float) -> np.ndarray:
    """Whether the robot's ball at each position lies inside each region (within ``GEOMETRY_TOL``).

    The one test of containment of the closed loop (dwell, arrival) and of execute's verdicts; a
    ball of negative ``robot_radius`` (a region shrunk by a tube) is allowed.

    Parameters
    ----------
    chi : ndarray, shape (samples, n)
        Positions of the robot.
    centers : ndarray, shape (regions, n)
    radii : ndarray, shape (regions,)
    robot_radius : float

    Returns
    -------
    ndarray of bool, shape (samples, regions)
        ``|chi - c_j| + robot_radius <= radius_j + GEOMETRY_TOL``.
    """
    return inside_by_clearance(region_clearance(chi, centers, radii, robot_radius), robot_radius)


def inside_by_clearance(clearance: np.ndarray, robot_radius: float) -> np.ndarray:
    """:func:`ball_inside` from the :func:`region_clearance` of the same ball, so a caller that has
    the clearance does not measure the distances again."""
    return clearance + 2 * robot_radius <= GEOMETRY_TOL
