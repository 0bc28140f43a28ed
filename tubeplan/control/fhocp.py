"""The finite-horizon optimal control problem (18) of the paper and its transcription into one parametric NLP.

The FHOCP steers the *nominal* system ``chi' = v, v' = f(chi, v, u)`` towards the centre ``chi_d`` of
a target region. It is discretised by multiple shooting with one RK4 step of length ``h`` per
interval; the cost (18a) becomes ``sum_k h (|xi_k|_Q^2 + |u_k - u_ref|_R^2) + |xi_N|_P^2`` with
``xi = (chi - chi_d, v)``, i.e. the error state of (19) written in absolute coordinates (the same
problem after a shift of the variables). Constraints (18c): the tightened workspace box, velocity box
and input box on every stage, and each region marked as an obstacle of the problem (the caller marks
the regions other than source and target, see :func:`tubeplan.control.missioncontext.pair_obstacles`) as
``|chi - c_j|^2 >= (radius_j + margin)^2``. The terminal set (18d) ``|xi_N|_P <= epsilon`` is hard,
or soft (default) through a penalised slack, since far from the target the hard set is infeasible for
a short horizon (docs/method.md).

``u_ref`` is the input that holds the robot at rest at ``chi_d`` (``f(chi_d, 0, u_ref) = 0``). The
paper penalises ``|u|_R``; with dynamics that need a non-zero input to stand still this moves the
optimum away from the target, so the stage cost penalises the deviation from the holding input. When
the holding input is zero (as for ``f = u``) the two are identical.

The problem is built once per mission with everything that changes between solves as parameters
(initial state, target centre, holding input, terminal weight ``P``, region centres and grown
radii; which regions are obstacles is set through the constraint bounds), so one solver serves every
step of every pair, and editing a region's geometry does not change the compiled problem.

Three pieces, kept apart: :class:`OcpData` is the problem (numbers and the dynamics, no solver
policy); :class:`FhocpNlp` its transcription into one parametric NLP with the packing of guesses and
solutions; a backend of :mod:`tubeplan.control.backends` solves it from a state with a warm start and
shifts a solution into the next warm start.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Optional

import casadi as ca
import numpy as np

from tubeplan.control.dynamics import rk4_step
from tubeplan.core.casadi_calls import deferred_sigint

__all__ = [
    "OcpData",
    "FhocpNlp",
    "FhocpResult",
    "WarmStart",
    "discrete_lqr",
    "terminal_weight",
    "INACTIVE",
]

#: The squared radius of an unused obstacle slot is ``-INACTIVE``: its constraint can never bind.
INACTIVE = 1e4


@dataclass(frozen=True)
class OcpData:
    """The FHOCP as plain numbers and one CasADi function: what is solved, not how.

    ``f`` maps ``(chi, v, u)`` to ``v'`` (each of length ``n``). The bounds are the *tightened*
    sets: ``position_bounds`` already shrunk by ``r + e_radius``, ``velocity_bounds`` by
    ``v_radius``, ``input_bounds`` by ``k (e_radius + v_radius)``. Region ``j`` acts, when active,
    as the obstacle ``|chi - centers[j]| >= radii[j] + margin`` with ``margin = r + e_radius``;
    ``slots`` obstacle constraints per stage (None: one per region) take the active ones.
    """

    n: int
    f: ca.Function
    h: float
    N: int
    Q: np.ndarray
    R: np.ndarray
    position_bounds: tuple
    velocity_bounds: tuple
    input_bounds: tuple
    centers: np.ndarray
    radii: np.ndarray
    margin: float
    epsilon: float
    terminal: str = "soft"
    terminal_penalty: float = 1e3
    slots: Optional[int] = None
    #: obstacle rows of the chord: ``|chi_k - c|^2 >= (radius + margin)^2 + (h |v_k| / 2)^2``, so that
    #: the segment to the next node (about ``h |v_k|`` long) clears the grown obstacle too
    chord: bool = False

    @property
    def nx(self) -> int:
        return 2 * self.n

    @property
    def regions(self) -> int:
        return len(self.radii)

    @property
    def n_slots(self) -> int:
        return self.regions if self.slots is None else min(self.slots, self.regions)

    @property
    def n_params(self) -> int:
        return self.nx + 2 * self.n + self.nx * self.nx + self.n_slots * (self.n + 1)


@dataclass(frozen=True)
class FhocpResult:
    """One FHOCP solve: status, the optimal nominal plan, its duals, and how the solve went.

    ``lam_g`` and ``lam_x`` are the multipliers of the constraints and of the variable bounds
    (they warm-start IPOPT's next solve, see :meth:`FhocpNlp.shift`). ``fallback`` says that the
    first solver of a :class:`~tubeplan.control.backends.Fallback` failed and the second one solved
    instead (``solver`` names the one that gave this result); ``iterations`` and ``solve_ms`` add up
    both.
    """

    success: bool
    status: str
    x: np.ndarray  # (N+1, 2n) nominal states chi, v
    u: np.ndarray  # (N, n) nominal inputs
    cost: float
    slack: float  # terminal slack (0 for the hard terminal set)
    iterations: int
    solve_ms: float
    solver: str
    fallback: bool = False
    max_violation: float = 0.0
    lam_g: Optional[np.ndarray] = None
    lam_x: Optional[np.ndarray] = None


@dataclass(frozen=True)
class WarmStart:
    """Where a solve starts: a primal guess ``w`` and, for the solvers that use them, the duals."""

    w: np.ndarray
    lam_g: Optional[np.ndarray] = None
    lam_x: Optional[np.ndarray] = None

    def primal(self) -> "WarmStart":
        """The same start without the duals (for a solver that did not produce them)."""
        return WarmStart(self.w)


# ---------------------------------------------------------------------------------------------
# discrete LQR (the terminal weight P: auto)


def discrete_lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, *, tol: float = 1e-12,
                 max_iter: int = 100) -> np.ndarray:
    """Stabilising solution of the discrete algebraic Riccati equation (structure-preserving doubling).

    Returns ``P`` with ``P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA``. Raises ``ValueError`` when the
    iteration does not converge (the pair (A, B) is not stabilisable).
    """
    Ak = np.array(A, float)
    Gk = B @ np.linalg.solve(R, B.T)
    Hk = np.array(Q, float)
    eye = np.eye(len(A))
    with np.errstate(over="ignore", invalid="ignore"):
        return _doubling(Ak, Gk, Hk, eye, tol, max_iter)


def _doubling(Ak, Gk, Hk, eye, tol, max_iter):
    for _ in range(max_iter):
        W = np.linalg.inv(eye + Gk @ Hk)
        A1 = Ak @ W @ Ak
        G1 = Gk + Ak @ W @ Gk @ Ak.T
        H1 = Hk + Ak.T @ Hk @ W @ Ak
        done = np.linalg.norm(H1 - Hk, 1) <= tol * max(1.0, np.linalg.norm(H1, 1))
        Ak, Gk, Hk = A1, G1, H1
        if not np.all(np.isfinite(Hk)):
            break
        if done:
            P = (Hk + Hk.T) / 2
            if np.min(np.linalg.eigvalsh(P)) <= 0:
                break
            return P
    raise ValueError("the discrete Riccati equation has no stabilising solution (not stabilisable?)")


@deferred_sigint()
def terminal_weight(f: ca.Function, n: int, h: float, Q: np.ndarray, R: np.ndarray, target,
                    u_ref) -> np.ndarray:
    """``P: auto``: the LQR cost-to-go of the RK4 discretisation linearised at rest at ``target``.

    With the stage cost ``h (|xi|_Q^2 + |u|_R^2)`` of the discretised (18a), this ``P`` makes the
    finite-horizon cost equal the infinite-horizon one for the linearisation (the terminal cost of the
    quasi-infinite horizon scheme); it tends to the continuous Riccati solution as ``h -> 0``.
    """
    Phi = rk4_step(f, n, h)
    x = ca.SX.sym("x", 2 * n)
    u = ca.SX.sym("u", n)
    jac = ca.Function("linearisation", [x, u], [ca.jacobian(Phi(x, u), x), ca.jacobian(Phi(x, u), u)])
    x_eq = np.concatenate([np.asarray(target, float), np.zeros(n)])
    A, B = (np.array(m) for m in jac(x_eq, np.asarray(u_ref, float)))
    return discrete_lqr(A, B, h * np.asarray(Q, float), h * np.asarray(R, float))


# ---------------------------------------------------------------------------------------------
# the transcription


@dataclass
class _Layout:
    """Where each stage's variables sit in the decision vector (stage-wise, for structure detection)."""

    x: list
    u: list
    slack: Optional[int]
    nw: int


class _Parameters(NamedTuple):
    """The symbolic parameters of the NLP, split into their meanings."""

    p: ca.SX
    x0: ca.SX  # the initial state
    xd: ca.SX  # the target state (chi_d, 0)
    uref: ca.SX  # the holding input at the target
    P: ca.SX  # the terminal weight (nx x nx)
    centers: ca.SX  # one column per obstacle slot
    rad2: ca.SX  # (radius + margin)^2 per slot


class _Rows:
    """Constraint rows with their bounds, appended in order."""

    def __init__(self):
        self.g, self.lbg, self.ubg = [], [], []

    def equal(self, expr) -> None:
        self.g.append(expr)
        self.lbg += [0.0] * expr.numel()
        self.ubg += [0.0] * expr.numel()

    def at_most(self, exprs: list, upper: float) -> None:
        self.g += exprs
        self.lbg += [-np.inf] * len(exprs)
        self.ubg += [upper] * len(exprs)


def _parameters(d: OcpData) -> _Parameters:
    n, nx, M = d.n, d.nx, d.n_slots
    p = ca.SX.sym("p", d.n_params)
    off = nx + 2 * n + nx * nx
    return _Parameters(
        p=p, x0=p[:nx], xd=ca.vertcat(p[nx:nx + n], ca.DM.zeros(n)), uref=p[nx + n:nx + 2 * n],
        P=ca.reshape(p[nx + 2 * n:off], nx, nx),
        centers=ca.reshape(p[off:off + M * n], n, M),
        rad2=p[off + M * n:off + M * n + M])


def _variables(d: OcpData) -> tuple:
    """The stage variables ``x_0..x_N``, ``u_0..u_{N-1}`` and the soft terminal slack (or None).

    The slack enters as an extra input of the last stage carried to an extra terminal variable, so
    that every constraint touches one stage only.
    """
    soft = d.terminal == "soft"
    xs = [ca.SX.sym(f"x{k}", d.nx) for k in range(d.N + 1)]
    us = [ca.SX.sym(f"u{k}", d.n + (1 if soft and k == d.N - 1 else 0)) for k in range(d.N)]
    return xs, us, ca.SX.sym("sN", 1) if soft else None


def _stage_order(xs: list, us: list, sN) -> tuple:
    """``w = (x_0, u_0, x_1, u_1, ..., x_N[, s])`` and the layout of its stages."""
    w, xidx, uidx, offset = [], [], [], 0
    for k, xk in enumerate(xs):
        w.append(xk)
        xidx.append(offset)
        offset += xk.numel()
        if k < len(us):
            w.append(us[k])
            uidx.append(offset)
            offset += us[k].numel()
    if sN is not None:
        w.append(sN)
    return w, _Layout(xidx, uidx, offset if sN is not None else None, offset + (1 if sN is not None else 0))


def _variable_bounds(d: OcpData) -> tuple:
    """Bounds of ``w``: free ``x_0`` (fixed by a constraint), the tightened boxes, a nonnegative slack."""
    soft = d.terminal == "soft"
    pos_lo, pos_hi = (np.asarray(b, float) for b in d.position_bounds)
    vel_lo, vel_hi = (np.asarray(b, float) for b in d.velocity_bounds)
    in_lo, in_hi = (np.asarray(b, float) for b in d.input_bounds)
    lbw, ubw = [], []
    for k in range(d.N + 1):
        if k == 0:
            lbw += [-np.inf] * d.nx
            ubw += [np.inf] * d.nx
        else:
            lbw += list(pos_lo) + list(vel_lo)
            ubw += list(pos_hi) + list(vel_hi)
        if k == d.N:
            break
        lbw += list(in_lo)
        ubw += list(in_hi)
        if soft and k == d.N - 1:  # the slack carried by the last input
            lbw.append(0.0)
            ubw.append(np.inf)
    if soft:
        lbw.append(0.0)
        ubw.append(np.inf)
    return np.array(lbw), np.array(ubw)


def _constraints(d: OcpData, par: _Parameters, xs: list, us: list, sN, terminal_cost) -> _Rows:
    """The rows of g: the initial condition, per stage the gap-closing RK4 equation followed by that
    stage's obstacles, the terminal stage's obstacles, and last the terminal set (18d)."""
    n, N = d.n, d.N
    Phi = rk4_step(d.f, n, d.h)

    def obstacles(xk):
        reach = (d.h / 2) ** 2 * ca.sumsqr(xk[n:]) if d.chord else 0
        return [par.rad2[j] + reach - ca.sumsqr(xk[:n] - par.centers[:, j]) for j in range(d.n_slots)]

    rows = _Rows()
    rows.equal(xs[0] - par.x0)
    for k in range(N):
        dyn = xs[k + 1] - Phi(xs[k], us[k][:n])
        if sN is not None and k == N - 1:
            dyn = ca.vertcat(dyn, sN - us[k][n])
        rows.equal(dyn)
        if k > 0:
            rows.at_most(obstacles(xs[k]), 0.0)
    rows.at_most(obstacles(xs[N]), 0.0)
    rows.at_most([terminal_cost - sN if sN is not None else terminal_cost], d.epsilon ** 2)
    return rows


def _cost(d: OcpData, par: _Parameters, xs: list, us: list, sN, terminal_cost):
    """(18a) discretised: ``sum_k h (|xi_k|_Q^2 + |u_k - u_ref|_R^2) + |xi_N|_P^2`` (+ the slack's penalty)."""
    Q, R = ca.DM(d.Q), ca.DM(d.R)
    J = 0
    for k in range(d.N):
        xi = xs[k] - par.xd
        du = us[k][:d.n] - par.uref
        J += d.h * (ca.bilin(Q, xi, xi) + ca.bilin(R, du, du))
    J += terminal_cost
    if sN is not None:
        J += d.terminal_penalty * sN
    return J


class FhocpNlp:
    """The NLP of (18) in stage-wise order, ``w = (x_0, u_0, x_1, u_1, ..., x_N[, s])``, and its packing.

    Constraints are ordered per stage (initial condition, then for each stage the gap-closing RK4
    equation followed by that stage's path constraints), as structure-exploiting solvers need.
    Built once per problem; :meth:`params`, :meth:`cold_start`, :meth:`shift` and :meth:`unpack`
    translate between the loop's states and plans and the NLP's vectors.
    """

    @deferred_sigint()
    def __init__(self, data: OcpData):
        self.data = data
        par = _parameters(data)
        xs, us, sN = _variables(data)
        xi_N = xs[-1] - par.xd
        terminal_cost = ca.bilin(par.P, xi_N, xi_N)
        rows = _constraints(data, par, xs, us, sN, terminal_cost)
        w, self.layout = _stage_order(xs, us, sN)
        self.nlp = {"x": ca.vertcat(*w), "p": par.p, "f": _cost(data, par, xs, us, sN, terminal_cost),
                    "g": ca.vertcat(*rows.g)}
        self.lbw, self.ubw = _variable_bounds(data)
        self.lbg, self.ubg = np.array(rows.lbg), np.array(rows.ubg)
        # index arrays of the stage variables in w, and the obstacle geometry of every region, once
        self._x_at = np.asarray(self.layout.x)[:, None] + np.arange(data.nx)
        self._u_at = np.asarray(self.layout.u)[:, None] + np.arange(data.n)
        self._centers = np.asarray(data.centers, float).reshape(-1, data.n)
        self._rad2 = (np.asarray(data.radii, float) + data.margin) ** 2
        self._slot_params: dict = {}  # obstacle indices (bytes) -> the slots' part of the parameters

    def params(self, x0, target, u_ref, P, obstacles) -> np.ndarray:
        """The parameter vector of one solve (region geometry from the data, not baked in).

        ``obstacles``: a boolean mask over the regions, or the indices of the regions to constrain
        (at most ``n_slots``). Each obstacle fills one constraint slot; an unused slot gets the
        centre 0 and the squared radius ``-INACTIVE``: its constraint ``-INACTIVE - |chi|^2 <= 0``
        can never bind and does not depend on any region's geometry. (The bounds of g stay fixed:
        switching rows off through infinite bounds made fatrop fail on later solves.)
        """
        d = self.data
        obstacles = np.asarray(obstacles)
        idx = np.flatnonzero(obstacles) if obstacles.dtype == bool else obstacles.astype(int).ravel()
        key = idx.tobytes()
        slots = self._slot_params.get(key)
        if slots is None:  # the same few sets of obstacles come back at every step of a pair: built once
            if len(idx) > d.n_slots:
                raise ValueError(f"{len(idx)} obstacles for {d.n_slots} constraint slots")
            centers = np.zeros((d.n_slots, d.n))
            rad2 = np.full(d.n_slots, -INACTIVE)
            if len(idx):
                centers[:len(idx)] = self._centers[idx]
                rad2[:len(idx)] = self._rad2[idx]
            slots = np.concatenate([centers.ravel(), rad2])
            if len(self._slot_params) < 4096:
                self._slot_params[key] = slots
        return np.concatenate([np.asarray(x0, float).ravel(), np.asarray(target, float).ravel(),
                               np.asarray(u_ref, float).ravel(), np.asarray(P, float).ravel(order="F"), slots])

    def cold_start(self, x0, u_ref) -> WarmStart:
        """A start without a previous plan: the robot stays at ``x0`` with the holding input."""
        w = np.zeros(self.layout.nw)
        w[self._x_at] = np.asarray(x0, float)
        w[self._u_at] = u_ref
        return WarmStart(w)

    def shift(self, result: FhocpResult, x0) -> WarmStart:
        """A warm start: the plan of ``result`` shifted by one stage, its last input repeated, from ``x0``.

        The duals of ``result`` come along unshifted (IPOPT's warm start uses them; fatrop does not).
        """
        xs = np.vstack([result.x[1:], result.x[-1:]])
        xs[0] = x0
        us = np.vstack([result.u[1:], result.u[-1:]])
        w = np.zeros(self.layout.nw)
        w[self._x_at] = xs
        w[self._u_at] = us
        if self.layout.slack is not None:
            w[self.layout.slack] = result.slack
            w[self.layout.u[-1] + self.data.n] = result.slack
        return WarmStart(w, result.lam_g, result.lam_x)

    def unpack(self, w) -> tuple:
        """``(x, u, slack)`` of a decision vector."""
        x, u = w[self._x_at], w[self._u_at]
        s = float(w[self.layout.slack]) if self.layout.slack is not None else 0.0
        return x, u, max(s, 0.0)

    def violation(self, w, g) -> float:
        """The largest violation of a bound or a constraint by ``w`` (with constraint values ``g``)."""
        vg = np.maximum(self.lbg - g, 0) + np.maximum(g - self.ubg, 0)
        vx = np.maximum(self.lbw - w, 0) + np.maximum(w - self.ubw, 0)
        return float(max(vg.max(initial=0.0), vx.max(initial=0.0)))

