"""The finite-horizon optimal control problem (18) of the paper, built once and solved many times.

The FHOCP steers the *nominal* system ``chi' = v, v' = f(chi, v, u)`` towards the centre ``chi_d`` of
a target region. It is discretised by multiple shooting with one RK4 step of length ``h`` per
interval; the cost (18a) becomes ``sum_k h (|xi_k|_Q^2 + |u_k - u_ref|_R^2) + |xi_N|_P^2`` with
``xi = (chi - chi_d, v)``, i.e. the error state of (19) written in absolute coordinates (the same
problem after a shift of the variables). Constraints (18c): the tightened workspace box, velocity box
and input box on every stage, and each region marked as an obstacle of the problem (the caller marks
the regions other than source and target, see :func:`tubeplan.closedloop.pair_obstacles`) as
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
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import casadi as ca
import numpy as np

__all__ = [
    "OcpData",
    "FhocpResult",
    "FhocpSolver",
    "rk4_step",
    "discrete_lqr",
    "terminal_weight",
    "IPOPT_OPTIONS",
    "SOLVERS",
    "BufferedFunction",
    "deferred_sigint",
]

log = logging.getLogger(__name__)

SOLVERS = ("auto", "ipopt", "fatrop")

#: IPOPT options chosen for many small, warm-started solves of one problem structure:
#: exact Hessians (few iterations on these small problems), adaptive barrier updates, a warm start
#: from the shifted previous primal-dual solution with small push-offs, and no output.
IPOPT_OPTIONS = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-6,
    "acceptable_tol": 1e-4,
    "acceptable_iter": 5,
    "constr_viol_tol": 1e-6,
    "max_iter": 200,
    "mu_strategy": "adaptive",
    "linear_solver": "mumps",
    "hessian_approximation": "exact",
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-6,
    "warm_start_bound_frac": 1e-6,
    "warm_start_slack_bound_push": 1e-6,
    "warm_start_slack_bound_frac": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
}

INACTIVE = 1e4
#: C compiler flags of the compiled solver: -O1 compiles in half the time of -O2 (about 5 s against
#: 9 s for the 12-region benchmark problem) and solves as fast.
JIT_FLAGS = ("-O1",)

#: IPOPT's linear solver MUMPS keeps global state: threads of one process solve with IPOPT one at a time.
_IPOPT_LOCK = threading.Lock()

FATROP_OPTIONS = {"print_level": 0, "max_iter": 200, "tol": 1e-6, "mu_init": 1e-1}


@dataclass(frozen=True)
class OcpData:
    """Everything the FHOCP solver needs, as plain numbers and one CasADi function.

    ``f`` maps ``(chi, v, u)`` to ``v'`` (each of length ``n``). The bounds are the *tightened*
    sets: ``position_bounds`` already shrunk by ``r + e_radius``, ``velocity_bounds`` by
    ``v_radius``, ``input_bounds`` by ``k (e_radius + v_radius)``. Region ``j`` acts, when active,
    as the obstacle ``|chi - centers[j]| >= radii[j] + margin`` with ``margin = r + e_radius``.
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
    solver: str = "auto"
    compile: bool = True
    slots: Optional[int] = None  # obstacle constraints per stage (None: one per region)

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
    """One FHOCP solve: status, the optimal nominal plan, and how the solve went."""

    success: bool
    status: str
    x: np.ndarray  # (N+1, 2n) nominal states chi, v
    u: np.ndarray  # (N, n) nominal inputs
    cost: float
    slack: float  # terminal slack (0 for the hard terminal set)
    iterations: int
    solve_ms: float
    solver: str
    fallback: bool = False  # True when the fast solver failed and IPOPT solved instead
    max_violation: float = 0.0


def rk4_step(f: ca.Function, n: int, h: float, substeps: int = 1) -> ca.Function:
    """``Phi(x, u)``: RK4 over ``h`` (in ``substeps`` steps) of ``chi' = v, v' = f(chi, v, u)``."""
    x = ca.SX.sym("x", 2 * n)
    u = ca.SX.sym("u", n)

    def g(z):
        return ca.vertcat(z[n:], f(z[:n], z[n:], u))

    dt = h / substeps
    z = x
    for _ in range(substeps):
        k1 = g(z)
        k2 = g(z + dt / 2 * k1)
        k3 = g(z + dt / 2 * k2)
        k4 = g(z + dt * k3)
        z = z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("Phi", [x, u], [z], ["x", "u"], ["x_next"])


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
# the NLP


@dataclass
class _Layout:
    """Where each stage's variables sit in the decision vector (stage-wise, for structure detection)."""

    x: list
    u: list
    slack: Optional[int]
    nw: int


def _build_nlp(d: OcpData):
    """The NLP of (18) in stage-wise order: w = (x_0, u_0, x_1, u_1, ..., x_N[, s]).

    Constraints are ordered per stage (initial condition, then for each stage the gap-closing RK4
    equation followed by that stage's path constraints), as structure-exploiting solvers need.
    The soft terminal slack ``s`` enters as an extra input of the last stage carried to an extra
    terminal state, so that every constraint touches one stage only.
    """
    n, nx, N = d.n, d.nx, d.N
    soft = d.terminal == "soft"
    Phi = rk4_step(d.f, n, d.h)
    p = ca.SX.sym("p", d.n_params)
    x0p = p[:nx]
    xd = ca.vertcat(p[nx:nx + n], ca.DM.zeros(n))
    uref = p[nx + n:nx + 2 * n]
    Pm = ca.reshape(p[nx + 2 * n:nx + 2 * n + nx * nx], nx, nx)
    M = d.n_slots
    off = nx + 2 * n + nx * nx
    centers = ca.reshape(p[off:off + M * n], n, M)  # one column per region
    rad2 = p[off + M * n:off + M * n + M]  # (radius + margin)^2
    Q, R = ca.DM(d.Q), ca.DM(d.R)

    xs = [ca.SX.sym(f"x{k}", nx) for k in range(N + 1)]
    us = [ca.SX.sym(f"u{k}", n + (1 if soft and k == N - 1 else 0)) for k in range(N)]
    sN = ca.SX.sym("sN", 1) if soft else None

    w, lbw, ubw = [], [], []
    pos_lo, pos_hi = (np.asarray(b, float) for b in d.position_bounds)
    vel_lo, vel_hi = (np.asarray(b, float) for b in d.velocity_bounds)
    in_lo, in_hi = (np.asarray(b, float) for b in d.input_bounds)
    big = np.inf
    g, lbg, ubg = [], [], []
    J = 0
    xidx, uidx, offset = [], [], 0

    def obstacle_rows(xk):
        return [rad2[j] - ca.sumsqr(xk[:n] - centers[:, j]) for j in range(M)]

    for k in range(N + 1):
        xk = xs[k]
        w.append(xk)
        xidx.append(offset)
        offset += nx
        if k == 0:  # the initial state is fixed by the constraint below, not by bounds
            lbw += [-big] * nx
            ubw += [big] * nx
        else:
            lbw += list(pos_lo) + list(vel_lo)
            ubw += list(pos_hi) + list(vel_hi)
        if k == N:
            if soft:
                w.append(sN)
                lbw.append(0.0)
                ubw.append(big)
            break
        uk = us[k]
        w.append(uk)
        uidx.append(offset)
        offset += uk.numel()
        lbw += list(in_lo)
        ubw += list(in_hi)
        if soft and k == N - 1:
            lbw.append(0.0)
            ubw.append(big)
        # stage k constraints: initial condition (k = 0), dynamics, path constraints of x_k
        if k == 0:
            g.append(xk - x0p)
            lbg += [0.0] * nx
            ubg += [0.0] * nx
        dyn = xs[k + 1] - Phi(xk, uk[:n])
        if soft and k == N - 1:
            dyn = ca.vertcat(dyn, sN - uk[n])
        g.append(dyn)
        lbg += [0.0] * dyn.numel()
        ubg += [0.0] * dyn.numel()
        if k > 0 and M:
            rows = obstacle_rows(xk)
            g += rows
            lbg += [-big] * len(rows)
            ubg += [0.0] * len(rows)
        xi = xk - xd
        du = uk[:n] - uref
        J += d.h * (ca.bilin(Q, xi, xi) + ca.bilin(R, du, du))
    # terminal stage: obstacles and the terminal set
    xi = xs[N] - xd
    term = ca.bilin(Pm, xi, xi)
    J += term
    if M:
        rows = obstacle_rows(xs[N])
        g += rows
        lbg += [-big] * len(rows)
        ubg += [0.0] * len(rows)
    if soft:
        g.append(term - sN)
        J += d.terminal_penalty * sN
    else:
        g.append(term)
    lbg.append(-big)
    ubg.append(d.epsilon ** 2)
    nlp = {"x": ca.vertcat(*w), "p": p, "f": J, "g": ca.vertcat(*g)}
    layout = _Layout(xidx, uidx, offset if soft else None, offset + (1 if soft else 0))
    bounds = (np.array(lbw), np.array(ubw), np.array(lbg), np.array(ubg))
    return nlp, layout, bounds


def _cache_dir() -> Path:
    base = os.environ.get("TUBEPLAN_CACHE") or os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    return Path(os.path.abspath(base)) / "tubeplan" / f"casadi-{ca.__version__}"


class deferred_sigint:
    """Context manager: a Ctrl-C (SIGINT) arriving inside is held back until the block ends.

    CasADi checks for interrupts inside its calls; a KeyboardInterrupt raised there leaves the call
    returning a result with an exception set (``SystemError``). Within the block, in the main
    thread, SIGINT only records that it came; on leaving, the previous handler is back and gets the
    signal (by default: ``KeyboardInterrupt`` raised here, outside CasADi). Elsewhere, and where
    SIGINT is ignored, the block changes nothing.
    """

    __slots__ = ("_previous", "_pending")

    def __enter__(self):
        self._previous = None
        self._pending = False
        if threading.current_thread() is not threading.main_thread():
            return self
        previous = signal.getsignal(signal.SIGINT)
        if callable(previous):
            signal.signal(signal.SIGINT, self._hold)
            self._previous = previous
        return self

    def _hold(self, signum, frame):
        self._pending = True

    def __exit__(self, exc_type, exc, tb):
        previous = self._previous
        if previous is None:
            return False
        signal.signal(signal.SIGINT, previous)
        if self._pending:
            previous(signal.SIGINT, None)  # default_int_handler raises KeyboardInterrupt
        return False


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
    """A compiled solver saved by :meth:`FhocpSolver._compiled_fatrop`, or None.

    Loading reads the solver and the library it links to; it writes nothing (the solver was built
    with fixed file names, so CasADi reserves no temporary source file for it).
    """
    if not path.exists():
        return None
    try:
        return ca.Function.load(str(path))
    except (RuntimeError, OSError):
        log.info("ignoring unreadable compiled solver %s", path)
        return None


def _have_compiler() -> bool:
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

    Temporaries of dead processes (see :mod:`tubeplan.tempfiles`), a problem folder without its
    solver whose lock nobody holds (a compile that never finished), and the empty ``jit_tmp*.c``
    files that earlier versions left behind when loading.
    """
    from tubeplan.tempfiles import UNNAMED_AGE, remove_stale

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


class BufferedFunction:
    """A CasADi function evaluated through persistent numpy buffers (no per-call conversion)."""

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self._buf, self._eval = fn.buffer()
        self.inputs = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self.inputs):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self._buf.set_res(i, memoryview(a))
        self.index_in = {name: i for i, name in enumerate(fn.name_in())}
        self.index_out = {name: i for i, name in enumerate(fn.name_out())}

    def __call__(self, **kwargs) -> dict:
        for name, value in kwargs.items():
            self.inputs[self.index_in[name]][:] = value
        with deferred_sigint():
            self._eval()
        return {name: self.outputs[i] for name, i in self.index_out.items()}

    def stats(self) -> dict:
        """Statistics of the last evaluation through the buffer (its own memory)."""
        return self._buf.stats()


class FhocpSolver:
    """The FHOCP (18) for one mission, built once, solved at every step of every pair.

    ``solve(x0, target, u_ref, P, obstacles, warm)`` returns an :class:`FhocpResult`. With ``solver``
    ``auto`` or ``fatrop`` the structure-exploiting interior-point solver fatrop (bundled with
    CasADi) is used first, its problem functions compiled to C when a C compiler exists (the compiled
    solver is cached on disk, keyed by a hash of the problem); when it fails, IPOPT (robust, built on
    first need) solves the same problem from the same start and the result says ``fallback``.

    Measured on closed loops of this problem (2 shared cores; median time per solve): IPOPT built
    once with parameters, warm start and the options above, about 4.6 ms; fatrop uncompiled 1.7 ms;
    fatrop compiled 0.9-1.0 ms, with about one fallback per thousand solves; ``sqpmethod`` with
    ``qrqp`` 7.3 ms and 29 % failures on a recorded sequence of these problems. Hence fatrop,
    compiled when possible, with IPOPT behind it.
    """

    def __init__(self, data: OcpData, cache_dir: Optional[Path] = None):
        self.data = data
        nlp, self.layout, (self.lbw, self.ubw, self.lbg, self.ubg) = _build_nlp(data)
        self._nlp = nlp
        # index arrays of the stage variables in w, and the obstacle geometry of every region, once
        self._x_at = np.asarray(self.layout.x)[:, None] + np.arange(data.nx)
        self._u_at = np.asarray(self.layout.u)[:, None] + np.arange(data.n)
        self._centers = np.asarray(data.centers, float).reshape(-1, data.n)
        self._rad2 = (np.asarray(data.radii, float) + data.margin) ** 2
        self._ipopt = None
        self._fast = None
        self.compiled = False
        self.cache_dir = Path(cache_dir) if cache_dir is not None else _cache_dir()
        if data.solver in ("auto", "fatrop"):
            self._fast = self._make_fatrop(nlp)
        if self._fast is None:
            self._ipopt = self._make_ipopt(nlp)

    # -- construction ------------------------------------------------------------------------
    def _make_ipopt(self, nlp):
        opts = {"print_time": False, "expand": True, "ipopt": dict(IPOPT_OPTIONS), "error_on_fail": False}
        return ca.nlpsol("fhocp_ipopt", "ipopt", nlp, opts)

    def _fatrop_options(self) -> dict:
        return {"print_time": False, "expand": True, "structure_detection": "auto",
                "equality": [bool(a == b) for a, b in zip(self.lbg, self.ubg)],
                "fatrop": dict(FATROP_OPTIONS), "error_on_fail": False}

    def _make_fatrop(self, nlp):
        opts = self._fatrop_options()
        if self.data.compile and _have_compiler():
            solver = self._compiled_fatrop(nlp, opts)
            if solver is not None:
                self.compiled = True
                return BufferedFunction(solver)
        try:
            return BufferedFunction(ca.nlpsol("fhocp_fatrop", "fatrop", nlp, opts))
        except RuntimeError as exc:  # structure not recognised: IPOPT only
            log.info("fatrop unavailable for this problem (%s); using IPOPT", exc)
            return None

    def _compiled_fatrop(self, nlp, opts):
        """fatrop with its problem functions compiled to C, from the disk cache when present.

        The compiled library ``libfhocp.so`` and the serialised solver ``solver.casadi`` (which
        links to the library by its absolute path) live in one folder per problem,
        ``<store>/fhocp-fatrop-<hash>/`` (see :func:`_solver_store`); a lock file makes concurrent
        processes compile a problem once, and loading only reads the folder. The compile runs in a
        child process; no path ever reaches a shell unless it is made of plain characters.
        """
        fn = ca.Function("fhocp_nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]], ["x", "p"], ["f", "g"])
        serialized = fn.serialize()
        text = serialized + repr(sorted(opts.items())) + repr(JIT_FLAGS) + _LAYOUT + ca.__version__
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
                   jit_options={"flags": list(JIT_FLAGS), "cleanup": False, "verbose": False,
                                "temp_suffix": False, "name": "libfhocp"})
        try:
            store.mkdir(parents=True, exist_ok=True)
            _remove_stale(store)
            with open(store / f"fhocp-fatrop-{key}.lock", "a") as lock:
                _lock(lock)
                loaded = _load_solver(saved)  # compiled by another process meanwhile
                if loaded is not None:
                    return loaded
                shutil.rmtree(folder, ignore_errors=True)
                folder.mkdir()
                try:
                    self._compile_in_child(serialized, jit, folder, saved)
                except BaseException:
                    shutil.rmtree(folder, ignore_errors=True)
                    raise
        except (RuntimeError, OSError) as exc:
            log.warning("warning: compiling the FHOCP failed (%s); using the uncompiled solver", exc)
            return None
        return _load_solver(saved)

    @staticmethod
    def _compile_in_child(serialized: str, options: dict, folder: Path, saved: Path) -> None:
        from tubeplan.tempfiles import temporary_path

        output = temporary_path(saved)
        request = {"parent": os.getpid(), "name": "fhocp_fatrop", "nlp": serialized, "options": options,
                   "output": output.name}
        # the child imports the CasADi this process uses, wherever it was found
        here = os.path.dirname(os.path.dirname(os.path.abspath(ca.__file__)))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p))
        child = subprocess.run([sys.executable, "-c", _COMPILE], input=json.dumps(request), cwd=folder, env=env,
                               capture_output=True, text=True)
        if child.returncode != 0 or not output.exists():
            lines = (child.stderr or "").strip().splitlines() or [f"exit status {child.returncode}"]
            raise RuntimeError(lines[-1])
        for junk in ("fhocp_jit.c", "libfhocp.o"):
            (folder / junk).unlink(missing_ok=True)
        os.replace(output, saved)

    # -- solving -----------------------------------------------------------------------------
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
        if len(idx) > d.n_slots:
            raise ValueError(f"{len(idx)} obstacles for {d.n_slots} constraint slots")
        centers = np.zeros((d.n_slots, d.n))
        rad2 = np.full(d.n_slots, -INACTIVE)
        if len(idx):
            centers[:len(idx)] = self._centers[idx]
            rad2[:len(idx)] = self._rad2[idx]
        return np.concatenate([np.asarray(x0, float).ravel(), np.asarray(target, float).ravel(),
                               np.asarray(u_ref, float).ravel(), np.asarray(P, float).ravel(order="F"),
                               centers.ravel(), rad2])

    def initial_guess(self, x0, u_ref) -> np.ndarray:
        """A cold start: the robot stays at ``x0`` with the holding input."""
        w = np.zeros(self.layout.nw)
        w[self._x_at] = x0
        w[self._u_at] = u_ref
        return w

    def shifted(self, result: FhocpResult, x0) -> np.ndarray:
        """A warm start: the previous plan shifted by one stage, its last input repeated."""
        d = self.data
        xs = np.vstack([result.x[1:], result.x[-1:]])
        xs[0] = x0
        us = np.vstack([result.u[1:], result.u[-1:]])
        w = np.zeros(self.layout.nw)
        w[self._x_at] = xs
        w[self._u_at] = us
        if self.layout.slack is not None:
            w[self.layout.slack] = result.slack
            w[self.layout.u[-1] + d.n] = result.slack
        return w

    def _unpack(self, w) -> tuple:
        x, u = w[self._x_at], w[self._u_at]
        s = float(w[self.layout.slack]) if self.layout.slack is not None else 0.0
        return x, u, max(s, 0.0)

    def _violation(self, w, g) -> float:
        vg = np.maximum(self.lbg - g, 0) + np.maximum(g - self.ubg, 0)
        vx = np.maximum(self.lbw - w, 0) + np.maximum(w - self.ubw, 0)
        return float(max(vg.max(initial=0.0), vx.max(initial=0.0)))

    def _run(self, solver, w0, p, lam) -> tuple:
        args = {"x0": w0, "p": p, "lbx": self.lbw, "ubx": self.ubw, "lbg": self.lbg, "ubg": self.ubg}
        t0 = time.perf_counter()
        if isinstance(solver, BufferedFunction):
            out = solver(**args)
            stats = solver.stats()
        else:
            if lam is not None:
                args["lam_g0"], args["lam_x0"] = lam
            with _IPOPT_LOCK, deferred_sigint():
                raw = solver(**args)
            out = {k: np.array(v).ravel() for k, v in raw.items()}
            stats = solver.stats()
        ms = (time.perf_counter() - t0) * 1e3
        w = np.array(out["x"], float).ravel()
        g = np.array(out["g"], float).ravel()
        finite = bool(np.all(np.isfinite(w)))
        viol = self._violation(w, g) if finite else float("inf")
        # a claimed success far from feasibility is a failure (some solvers report convergence
        # with a large primal residual)
        ok = bool(stats.get("success", False)) and finite and viol <= 1e-5
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", -1))
        lam_out = (np.array(out["lam_g"], float).ravel(), np.array(out["lam_x"], float).ravel())
        return ok, status, w, float(np.asarray(out["f"]).ravel()[0]), iters, ms, viol, lam_out

    def solve(self, x0, target, u_ref, P, obstacles, warm: Optional[np.ndarray] = None,
              lam: Optional[tuple] = None) -> tuple:
        """Solve once; return ``(FhocpResult, duals)`` (duals warm-start IPOPT the next time).

        ``obstacles`` says which regions are obstacles of this problem (mask or indices, see
        :meth:`params`); the others do not influence the solution.
        """
        p = self.params(x0, target, u_ref, P, obstacles)
        w0 = self.initial_guess(np.asarray(x0, float), u_ref) if warm is None else warm
        fallback = False
        total_ms, total_it = 0.0, 0
        name = "fatrop" if self._fast is not None else "ipopt"
        if self._fast is not None:
            ok, status, w, cost, iters, ms, viol, lam_out = self._run(self._fast, w0, p, None)
            total_ms += ms
            total_it += max(iters, 0)
            if not ok:
                fallback = True
                name = "ipopt"
                log.debug("fatrop failed (%s); falling back to IPOPT", status)
        if self._fast is None or fallback:
            if self._ipopt is None:
                self._ipopt = self._make_ipopt(self._nlp)
            ok, status, w, cost, iters, ms, viol, lam_out = self._run(self._ipopt, w0, p, lam if not fallback else None)
            total_ms += ms
            total_it += max(iters, 0)
        x, u, s = self._unpack(w)
        res = FhocpResult(ok, status, x, u, cost, s, total_it, total_ms, name, fallback,
                          viol if np.isfinite(viol) else float("inf"))
        return res, lam_out
