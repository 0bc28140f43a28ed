"""The finite-horizon optimal control problem (18) of the paper: its transcription and the solvers behind it.

The FHOCP steers the *nominal* system ``chi' = v, v' = f(chi, v, u)`` towards the centre ``chi_d`` of
a target region. It is discretised by multiple shooting with one RK4 step of length ``h`` per
interval; the cost (18a) becomes ``sum_k h (|xi_k|_Q^2 + |u_k - u_ref|_R^2) + |xi_N|_P^2`` with
``xi = (chi - chi_d, v)``, i.e. the error state of (19) written in absolute coordinates (the same
problem after a shift of the variables). Constraints (18c): the tightened workspace box, velocity box
and input box on every stage, and each region marked as an obstacle of the problem (the caller marks
the regions other than source and target, see :func:`tubeplan.control.closedloop.pair_obstacles`) as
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
solutions; a backend (:class:`FhocpBackend`: :class:`IpoptBackend`, :class:`FatropBackend`, compiled
or not, and the composition :class:`Fallback`) solves it from a state with a warm start and shifts a
solution into the next warm start. :func:`build_backend` makes the backend a
:class:`~tubeplan.model.settings.SolverOptions` names.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import stat
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple, Optional, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from tubeplan.control.dynamics import rk4_step
from tubeplan.core.cachedir import cache_root
from tubeplan.core.casadi_calls import BufferedFunction, deferred_sigint
from tubeplan.model.settings import BACKENDS, FATROP_OPTIONS, IPOPT_OPTIONS, SolverOptions

__all__ = [
    "OcpData",
    "FhocpNlp",
    "FhocpResult",
    "WarmStart",
    "FhocpBackend",
    "IpoptBackend",
    "FatropBackend",
    "Fallback",
    "build_backend",
    "discrete_lqr",
    "terminal_weight",
    "IPOPT_OPTIONS",
    "FATROP_OPTIONS",
    "SOLVERS",
    "INACTIVE",
    "BufferedFunction",
    "deferred_sigint",
]

log = logging.getLogger(__name__)

#: The backend names (``nmpc.solver``).
SOLVERS = BACKENDS

#: The CasADi version, part of every compiled solver's key and folder.
_CASADI_VERSION: str = ca.__version__  # type: ignore[attr-defined]  # missing from casadi's type information

#: The squared radius of an unused obstacle slot is ``-INACTIVE``: its constraint can never bind.
INACTIVE = 1e4

#: IPOPT's linear solver MUMPS keeps global state: threads of one process solve with IPOPT one at a time.
_IPOPT_LOCK = threading.Lock()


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
    first solver of a :class:`Fallback` failed and the second one solved instead (``solver`` names
    the one that gave this result); ``iterations`` and ``solve_ms`` add up both.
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


# ---------------------------------------------------------------------------------------------
# backends


@runtime_checkable
class FhocpBackend(Protocol):
    """What the closed loop needs of an FHOCP solver (built by :func:`build_backend`, or a test's fake).

    ``solve`` solves the FHOCP from the state ``x0`` towards ``target`` with the regions
    ``obstacles`` (mask or indices, see :meth:`FhocpNlp.params`), from ``warm`` (None: a cold
    start) and returns a result, failed or not; ``shift`` makes the warm start of the next solve
    from a result. ``compiled`` says whether the solver runs compiled code.
    """

    name: str
    compiled: bool

    def solve(self, x0, target, u_ref, P, obstacles, warm: Optional[WarmStart] = None) -> FhocpResult: ...

    def shift(self, result: FhocpResult, x0) -> WarmStart: ...


class _NlpBackend:
    """A backend made of one CasADi NLP solver over a :class:`FhocpNlp`."""

    name = ""
    compiled = False

    def __init__(self, nlp: FhocpNlp, options: SolverOptions):
        self.nlp = nlp
        self.options = options

    def solve(self, x0, target, u_ref, P, obstacles, warm: Optional[WarmStart] = None) -> FhocpResult:
        """Solve once from ``x0`` (see :class:`FhocpBackend`)."""
        p = self.nlp.params(x0, target, u_ref, P, obstacles)
        return self.solve_nlp(p, warm if warm is not None else self.nlp.cold_start(x0, u_ref))

    def shift(self, result: FhocpResult, x0) -> WarmStart:
        """The warm start of the next solve (see :meth:`FhocpNlp.shift`)."""
        return self.nlp.shift(result, x0)

    def solve_nlp(self, p: np.ndarray, start: WarmStart) -> FhocpResult:
        """Solve the NLP with parameters ``p`` from ``start``."""
        nlp = self.nlp
        args = {"x0": start.w, "p": p, "lbx": nlp.lbw, "ubx": nlp.ubw, "lbg": nlp.lbg, "ubg": nlp.ubg}
        t0 = time.perf_counter()
        out, stats = self._call(args, start)
        ms = (time.perf_counter() - t0) * 1e3
        w = np.array(out["x"], float).ravel()
        g = np.array(out["g"], float).ravel()
        finite = bool(np.all(np.isfinite(w)))
        viol = nlp.violation(w, g) if finite else float("inf")
        ok = bool(stats.get("success", False)) and finite and viol <= self.options.max_violation
        x, u, s = nlp.unpack(w)
        return FhocpResult(ok, str(stats.get("return_status", "unknown")), x, u, float(np.asarray(out["f"]).ravel()[0]),
                           s, max(int(stats.get("iter_count", -1)), 0), ms, self.name, False,
                           viol if np.isfinite(viol) else float("inf"),
                           np.array(out["lam_g"], float).ravel(), np.array(out["lam_x"], float).ravel())

    def _call(self, args: dict, start: WarmStart) -> tuple:
        raise NotImplementedError


class IpoptBackend(_NlpBackend):
    """IPOPT (robust, exact Hessians), warm-started from the shifted primal-dual solution; built on first use."""

    name = "ipopt"

    def __init__(self, nlp: FhocpNlp, options: SolverOptions, fallback: bool = False):
        super().__init__(nlp, options)
        self.fallback = fallback  # behind fatrop: SolverOptions.fallback_max_iter applies
        self._solver: Optional[ca.Function] = None

    def _call(self, args: dict, start: WarmStart) -> tuple:
        if self._solver is None:
            opts: dict = {"print_time": False, "expand": True, "ipopt": self.options.ipopt_options(self.fallback),
                    "error_on_fail": False}
            with deferred_sigint():
                self._solver = ca.nlpsol("fhocp_ipopt", "ipopt", self.nlp.nlp, opts)
        solver = self._solver
        if start.lam_g is not None:
            args["lam_g0"], args["lam_x0"] = start.lam_g, start.lam_x
        with _IPOPT_LOCK, deferred_sigint():
            raw = solver(**args)
            out = {k: np.array(v).ravel() for k, v in raw.items()}
        return out, solver.stats()


class FatropBackend(_NlpBackend):
    """fatrop, the structure-exploiting interior-point solver bundled with CasADi; compiled to C when it can be.

    With ``options.compile`` and a C compiler, the problem functions are compiled once per problem
    and cached on disk under ``cache_dir`` (keyed by a hash of the problem, the options and the
    compiler flags). Raises ``RuntimeError`` when fatrop does not recognise the problem's structure.
    Duals of a warm start are not used.

    The compile takes seconds. With ``background``, and whenever another process is already
    compiling the same problem, the backend solves with the uncompiled solver meanwhile and
    switches to the compiled one as soon as it is on disk (:attr:`compiled` says which one runs;
    :meth:`finish_compile` waits for it). Both solve with the same arithmetic: on the recorded
    FHOCPs of ``missions/paper-feasible.yaml`` their iterates agree to the last bit, so a pair's
    result does not depend on when the switch happens.
    """

    name = "fatrop"

    def __init__(self, nlp: FhocpNlp, options: SolverOptions, cache_dir: Optional[Path] = None,
                 background: bool = False):
        super().__init__(nlp, options)
        self.cache_dir = Path(cache_dir) if cache_dir is not None else _cache_dir()
        self._pending: Optional[_PendingCompile] = None
        opts = self._solver_options()
        solver = None
        if options.compile and have_compiler():
            solver = self._compiled(opts, background)
        self.compiled = solver is not None
        if solver is None:
            with deferred_sigint():
                solver = ca.nlpsol("fhocp_fatrop", "fatrop", nlp.nlp, opts)
        self._solver = BufferedFunction(solver)

    def _solver_options(self) -> dict:
        return {"print_time": False, "expand": True, "structure_detection": "auto",
                "equality": [bool(a == b) for a, b in zip(self.nlp.lbg, self.nlp.ubg)],
                "fatrop": self.options.fatrop_options(), "error_on_fail": False}

    def _call(self, args: dict, start: WarmStart) -> tuple:
        if self._pending is not None:
            self._adopt(wait=False)
        return self._solver(**args), self._solver.stats()

    def last_stats(self) -> dict:
        """CasADi's statistics of the last solve, fatrop's own (its clock, its iterations) under ``fatrop``."""
        return self._solver.stats()

    def finish_compile(self) -> bool:
        """Wait for a compile under way (this process's or another's) and switch to it; whether compiled."""
        if self._pending is not None:
            self._adopt(wait=True)
        return self.compiled

    def _adopt(self, wait: bool) -> None:
        pending = self._pending
        if pending is None:
            return
        solver = pending.result(wait)
        if solver is None:  # not yet
            return
        self._pending = None
        if solver is not False:
            self._solver = BufferedFunction(solver)
            self.compiled = True

    def _compiled(self, opts: dict, background: bool = False):
        """fatrop with its problem functions compiled to C, from the disk cache when present.

        The compiled library ``libfhocp.so`` and the serialised solver ``solver.casadi`` (which
        links to the library by its absolute path) live in one folder per problem,
        ``<store>/fhocp-fatrop-<hash>/`` (see :func:`_solver_store`); a lock file makes concurrent
        processes compile a problem once, and loading only reads the folder. The compile runs in a
        child process started in that folder (this process never changes its working directory);
        no path ever reaches a shell unless it is made of plain characters.

        None when the solver is not (yet) compiled: then ``self._pending`` watches a compile under
        way, this process's own (``background``) or another process's.
        """
        nlp = self.nlp.nlp
        flags = tuple(self.options.jit_flags)
        with deferred_sigint():
            fn = ca.Function("fhocp_nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]], ["x", "p"], ["f", "g"])
            serialized = fn.serialize()
        text = serialized + repr(sorted(opts.items())) + repr(flags) + _LAYOUT + _CASADI_VERSION
        key = hashlib.sha256(text.encode()).hexdigest()[:24]
        store = _solver_store(self.cache_dir)
        if store is None:
            return None
        folder = store / f"fhocp-fatrop-{key}"
        saved = folder / "solver.casadi"
        loaded = _load_solver(saved)
        if loaded is not None:
            return loaded
        jit = dict(opts, jit=True, compiler="shell", jit_serialize="link", jit_cleanup=False,
                   jit_temp_suffix=False, jit_name="fhocp_jit",
                   jit_options={"flags": list(flags), "cleanup": False, "verbose": False,
                                "temp_suffix": False, "name": "libfhocp"})
        lock_path = store / f"fhocp-fatrop-{key}.lock"
        lock = None
        try:
            store.mkdir(parents=True, exist_ok=True)
            _remove_stale(store)
            lock = open(lock_path, "a")
            if not _lock(lock, block=False) and _FLOCK:  # another process compiles it: solve meanwhile
                lock.close()
                self._pending = _PendingCompile(saved, lock_path)
                return None
            loaded = _load_solver(saved)  # compiled by another process meanwhile
            if loaded is not None:
                lock.close()
                return loaded
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            child = _CompileChild(serialized, jit, folder, saved)
            pending = _PendingCompile(saved, lock_path, lock, child)
            lock = None  # the pending compile holds it now
        except (RuntimeError, OSError) as exc:
            if lock is not None:
                lock.close()
            log.warning("warning: compiling the FHOCP failed (%s); using the uncompiled solver", exc)
            return None
        if background:
            self._pending = pending
            return None
        result = pending.result(wait=True)
        return None if result is False else result


class _PendingCompile:
    """A compiled solver on its way to ``saved``: this process's compile (``child``) or another's.

    :meth:`result` is None while it is not there, the loaded solver once it is, and False when it
    will not come (the compile failed, or the other process gave up). Without waiting it looks at
    most every :data:`COMPILE_POLL` seconds, so that a solve pays a clock read.
    """

    def __init__(self, saved: Path, lock_path: Path, lock=None, child: Optional["_CompileChild"] = None):
        self.saved, self.lock_path, self.lock, self.child = saved, lock_path, lock, child
        self._next = 0.0

    def result(self, wait: bool):
        if not wait:
            now = time.monotonic()
            if now < self._next:
                return None
            self._next = now + COMPILE_POLL
        if self.child is not None:
            return self._own(self.child, self.lock, wait)
        return self._other(wait)

    def _own(self, child: "_CompileChild", lock, wait: bool):
        try:
            if not child.finish(wait):
                return None
        except BaseException:  # Ctrl-C while waiting: no half-built solver stays behind
            child.kill()
            shutil.rmtree(self.saved.parent, ignore_errors=True)
            lock.close()
            raise
        try:
            child.check()
        except (RuntimeError, OSError) as exc:
            shutil.rmtree(self.saved.parent, ignore_errors=True)
            log.warning("warning: compiling the FHOCP failed (%s); using the uncompiled solver", exc)
            return False
        finally:
            lock.close()
        loaded = _load_solver(self.saved)
        return False if loaded is None else loaded

    def _other(self, wait: bool):
        if self.saved.exists():
            loaded = _load_solver(self.saved)
            return False if loaded is None else loaded
        try:
            with open(self.lock_path, "a") as lock:
                if not _lock(lock, block=wait):
                    return None  # still compiling
        except OSError:
            return False
        loaded = _load_solver(self.saved)  # the lock is free: the compile is over, done or not
        return False if loaded is None else loaded


class Fallback:
    """``primary``, and ``secondary`` from the same start (without duals) whenever ``primary`` fails.

    The result of a fallback says so (``fallback``), names the solver that gave it, and counts the
    iterations and time of both. Both backends must share one :class:`FhocpNlp`.

    Parameters
    ----------
    primary, secondary : backend
        Backends with ``solve_nlp`` (:class:`IpoptBackend`, :class:`FatropBackend`, a Fallback).
    """

    def __init__(self, primary, secondary):
        if primary.nlp is not secondary.nlp:
            raise ValueError("the backends of a Fallback must solve the same NLP")
        self.primary, self.secondary = primary, secondary
        self.nlp = primary.nlp

    @property
    def name(self) -> str:
        return self.primary.name

    @property
    def compiled(self) -> bool:
        return self.primary.compiled

    def solve(self, x0, target, u_ref, P, obstacles, warm: Optional[WarmStart] = None) -> FhocpResult:
        """Solve once from ``x0`` (see :class:`FhocpBackend`)."""
        p = self.nlp.params(x0, target, u_ref, P, obstacles)
        return self.solve_nlp(p, warm if warm is not None else self.nlp.cold_start(x0, u_ref))

    def shift(self, result: FhocpResult, x0) -> WarmStart:
        """The warm start of the next solve (see :meth:`FhocpNlp.shift`)."""
        return self.nlp.shift(result, x0)

    def finish_compile(self) -> bool:
        """Wait for the primary's compile under way, if any (see :meth:`FatropBackend.finish_compile`)."""
        finish = getattr(self.primary, "finish_compile", None)
        return finish() if finish is not None else self.compiled

    def solve_nlp(self, p: np.ndarray, start: WarmStart) -> FhocpResult:
        """Solve with ``primary``; if that fails, with ``secondary`` from the same primal start."""
        first = self.primary.solve_nlp(p, start)
        if first.success:
            return first
        log.debug("%s failed (%s); falling back to %s", self.primary.name, first.status, self.secondary.name)
        second = self.secondary.solve_nlp(p, start.primal())
        return replace(second, fallback=True, iterations=first.iterations + second.iterations,
                       solve_ms=first.solve_ms + second.solve_ms)


def build_backend(data: OcpData, options: SolverOptions = SolverOptions(), cache_dir: Optional[Path] = None,
                  *, background: bool = False):
    """The FHOCP backend ``options.backend`` names, built for ``data``.

    ``ipopt``: :class:`IpoptBackend`. ``auto`` and ``fatrop``: ``Fallback(fatrop, ipopt)``, fatrop
    compiled when ``options.compile`` and a C compiler allow; IPOPT alone when fatrop does not
    recognise the problem's structure.

    Measured on closed loops of this problem (2 shared cores; median time per solve): IPOPT built
    once with parameters, warm start and its options, about 4.6 ms; fatrop uncompiled 1.7 ms;
    fatrop compiled 0.9-1.0 ms, with about one fallback per thousand solves; ``sqpmethod`` with
    ``qrqp`` 7.3 ms and 29 % failures on a recorded sequence of these problems. Hence fatrop,
    compiled when possible, with IPOPT behind it.

    Parameters
    ----------
    data : OcpData
        The problem.
    options : SolverOptions
        Which backend (None counts as ``auto``) and its options.
    cache_dir : path, optional
        Where compiled solvers are kept (default: the user's cache, ``TUBEPLAN_CACHE`` moves it).
    background : bool
        Compile (when the solver is not in the cache) while solving uncompiled, see
        :class:`FatropBackend`.

    Returns
    -------
    FhocpBackend
    """
    name = options.backend or "auto"
    if name not in BACKENDS:
        raise ValueError(f"unknown FHOCP backend {name!r} (one of {', '.join(BACKENDS)})")
    nlp = FhocpNlp(data)
    if name == "ipopt":
        return IpoptBackend(nlp, options)
    try:
        fatrop = FatropBackend(nlp, options, cache_dir, background=background)
    except RuntimeError as exc:  # structure not recognised: IPOPT only
        log.info("fatrop unavailable for this problem (%s); using IPOPT", exc)
        return IpoptBackend(nlp, options)
    return Fallback(fatrop, IpoptBackend(nlp, options, fallback=True))


class _CompileChild:
    """The compile of a fatrop solver in a child process whose working directory is ``folder``.

    CasADi writes its generated files to the working directory; the child gets it as the ``cwd`` of
    :class:`subprocess.Popen`, the problem as a serialised CasADi function and the options as JSON
    on its standard input. It runs while this process goes on, and puts the solver in place itself
    (so that processes waiting for it see it at once); :meth:`finish` says (or waits until) it has
    ended, :meth:`check` raises ``RuntimeError`` when it failed.
    """

    def __init__(self, serialized: str, options: dict, folder: Path, saved: Path):
        from tubeplan.core.tempfiles import temporary_path

        self.folder, self.saved = folder, saved
        self.output = temporary_path(saved)
        request = {"parent": os.getpid(), "name": "fhocp_fatrop", "nlp": serialized, "options": options,
                   "output": self.output.name, "final": saved.name}
        # the child imports the CasADi this process uses, wherever it was found
        here = os.path.dirname(os.path.dirname(os.path.abspath(ca.__file__)))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p))
        self.stderr = tempfile.TemporaryFile()
        with tempfile.TemporaryFile() as stdin:  # a file, not a pipe: the request is written at once
            stdin.write(json.dumps(request).encode())
            stdin.seek(0)
            self.proc = subprocess.Popen([sys.executable, "-c", _COMPILE], stdin=stdin, stdout=subprocess.DEVNULL,
                                         stderr=self.stderr, cwd=folder, env=env)

    def finish(self, wait: bool) -> bool:
        """Whether the child has ended (with ``wait``, after waiting for it)."""
        if wait:
            self.proc.wait()
        return self.proc.poll() is not None

    def kill(self) -> None:
        """End the child now."""
        self.proc.kill()
        self.proc.wait()
        self.stderr.close()

    def check(self) -> None:
        """Raise ``RuntimeError`` with the child's last words unless the solver is in place."""
        try:
            if self.proc.returncode != 0 or not self.saved.exists():
                self.stderr.seek(0)
                lines = self.stderr.read().decode(errors="replace").strip().splitlines()
                raise RuntimeError((lines or [f"exit status {self.proc.returncode}"])[-1])
        finally:
            self.stderr.close()


#: Seconds between two looks of a solving backend at a compile under way.
COMPILE_POLL = 0.05


# ---------------------------------------------------------------------------------------------
# the compiled solvers on disk


def _cache_dir() -> Path:
    return cache_root() / f"casadi-{_CASADI_VERSION}"


try:
    import fcntl as _fcntl  # noqa: F401
    _FLOCK = True
except ImportError:  # not POSIX
    _FLOCK = False


def _lock(handle, block: bool = True) -> bool:
    """Take an exclusive lock on an open file; without ``block``, False when another holds it."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock, at worst two processes compile the same problem
        return block  # and nothing is removed as abandoned
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | (0 if block else fcntl.LOCK_NB))
    except BlockingIOError:
        return False
    return True


def _load_solver(path: Path):
    """A compiled solver saved by :meth:`FatropBackend._compiled`, or None.

    Loading reads the solver and the library it links to; it writes nothing (the solver was built
    with fixed file names, so CasADi reserves no temporary source file for it).
    """
    if not path.exists():
        return None
    try:
        with deferred_sigint():
            return ca.Function.load(str(path))
    except (RuntimeError, OSError):
        log.info("ignoring unreadable compiled solver %s", path)
        return None


def have_compiler() -> bool:
    """Whether a C compiler (gcc or cc) is on PATH, to compile the fatrop solver with."""
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


#: Characters of a path a POSIX shell reads as one plain word. CasADi's compiler plugin runs the C
#: compiler through the shell with the absolute paths of its files unquoted, so compiled solvers
#: only ever live in folders whose absolute path consists of these.
_SHELL_SAFE = re.compile(r"[A-Za-z0-9_./+,=@%:-]+")

#: How the compiled solver is built and stored; part of its cache key.
_LAYOUT = "link fhocp_jit libfhocp v2"

#: The compile runs in a child process, in the solver's folder (CasADi writes its files to the
#: working directory; changing the directory of this process would affect every thread). It gets
#: the problem as a serialised CasADi function and the solver options as JSON on stdin.
_COMPILE = r"""
import ctypes, json, os, signal, sys
request = json.load(sys.stdin)
try:  # die with the parent (Linux)
    ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
except (AttributeError, OSError):
    pass
if os.getppid() != request["parent"]:
    sys.exit(3)
import casadi as ca
solver = ca.nlpsol(request["name"], "fatrop", ca.Function.deserialize(request["nlp"]), request["options"])
solver.save(request["output"])
for junk in ("fhocp_jit.c", "libfhocp.o"):
    if os.path.exists(junk):
        os.unlink(junk)
os.replace(request["output"], request["final"])  # in place at once: other processes are waiting for it
"""


def _private_folder(path: Path) -> bool:
    """Create ``path`` (mode 0700) or check that it is a real folder only this user can write."""
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = path.lstat()
    except OSError:
        return False
    return (stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o022)


def _solver_store(cache_dir: Path) -> Optional[Path]:
    """The folder for compiled solvers: the cache folder, or a shell-safe private one.

    When the cache folder's absolute path holds characters a shell would interpret (a space, ``;``,
    quotes...), the compiled libraries go to ``<temp>/tubeplan-<uid>/<hash of the cache path>/``
    instead, checked to be owned and writable by this user only (a library is code that gets run).
    None when no such folder exists (the solver is then not compiled).
    """
    if _SHELL_SAFE.fullmatch(str(cache_dir)):
        return cache_dir
    uid = os.getuid() if hasattr(os, "getuid") else None
    tag = hashlib.sha256(str(cache_dir).encode()).hexdigest()[:16]
    root = Path(os.path.abspath(tempfile.gettempdir())) / f"tubeplan-{uid}"
    store = root / tag / cache_dir.name
    if uid is None or not _SHELL_SAFE.fullmatch(str(store)) or not _private_folder(root):
        log.warning("warning: the solver cache %s has characters a shell would interpret and no safe "
                    "folder was found for compiled solvers; the solver is not compiled", cache_dir)
        return None
    log.info("compiled solvers go to %s (the path of the cache %s has characters a shell would interpret)",
             store, cache_dir)
    return store


def _remove_stale(store: Path) -> None:
    """Remove what runs killed while compiling left in ``store``.

    Temporaries of dead processes (see :mod:`tubeplan.core.tempfiles`), a problem folder without its
    solver whose lock nobody holds (a compile that never finished), and the empty ``jit_tmp*.c``
    files that earlier versions left behind when loading.
    """
    from tubeplan.core.tempfiles import UNNAMED_AGE, remove_stale

    remove_stale(store)
    now = time.time()
    for folder in store.glob("fhocp-fatrop-*"):
        if not folder.is_dir():
            continue
        remove_stale(folder)
        for junk in folder.glob("jit_tmp*.c"):
            try:
                if junk.stat().st_size == 0 and now - junk.stat().st_mtime > UNNAMED_AGE:
                    junk.unlink()
            except OSError:
                pass
        if (folder / "solver.casadi").exists():
            continue
        try:
            with open(store / f"{folder.name}.lock", "a") as lock:
                if _lock(lock, block=False) and not (folder / "solver.casadi").exists():
                    shutil.rmtree(folder, ignore_errors=True)
        except OSError:
            pass


