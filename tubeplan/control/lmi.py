"""A tube from a quadratic incremental Lyapunov function, certified by LMIs.

The error between the real and the nominal robot, ``delta = (chi - chi_bar, v - v_bar)``, obeys

    delta' = [v - v_bar ; f(chi, v, u) - f(chi_bar, v_bar, u_bar) + d]

and with the ancillary feedback ``u = u_bar + K delta`` (``K`` is n x 2n) the mean-value form of
the difference of ``f`` gives ``delta' = (A + B K) delta + E d`` with

    A = [[0, I], [F_chi, F_v]],   B = [[0], [F_u]],   E = [[0], [I]],

where ``(F_chi, F_v, F_u)`` is an average of the Jacobians of ``f`` along the segment between the
nominal and the real point. When both points lie in the convex domain (workspace x velocity box x
input box), that average lies in the convex hull of the Jacobians over the domain, hence in every
box of entry intervals that encloses them (:mod:`tubeplan.control.enclosure`), hence in the convex hull of
that box's vertices. The conditions below are affine in ``(A, B)`` for fixed ``M`` and ``K``, so it
is enough that they hold at every vertex.

Certificate. ``M > 0``, ``K`` and a rate ``lambda > 0`` with

    (A_i + B_i K)^T M + M (A_i + B_i K) + 2 lambda M <= 0   at every vertex i,
    E^T M E <= I.

Then ``V = delta^T M delta`` satisfies ``V' <= -2 lambda V + 2 sqrt(V) |M^(1/2) E d|`` and
``|M^(1/2) E d| <= |d| <= d~``, so ``d sqrt(V)/dt <= -lambda sqrt(V) + d~``: the ellipsoid
``V <= c^2`` with ``c = d~ / lambda`` is robustly invariant. Its projections give the position and
velocity radii, ``c sqrt(lambda_max(W_ee))`` and ``c sqrt(lambda_max(W_vv))`` with ``W = M^-1``,
and input ``j`` moves by at most ``c sqrt(K_j W K_j^T)`` from the nominal: its tightening.

Synthesis. With ``W = M^-1`` and ``Y = K W`` the vertex conditions become the LMIs
``A_i W + B_i Y + (A_i W + B_i Y)^T + 2 lambda W <= 0`` and ``W >= E E^T``; the tightening of input
``j`` relative to its half-range ``b_j`` is at most ``sqrt(s)`` when
``[[s (b_j / c)^2, Y_j], [Y_j^T, W]] >= 0``. The radii count too, relative to the room they have
(``e_bound`` for the position, ``v_bound`` for the velocity): ``W_ee <= s (e_bound / c)^2 I`` and
``W_vv <= s (v_bound / c)^2 I``; without them a system with no drift, such as ``f = u``, would buy
an arbitrarily small input tightening with an arbitrarily large tube. For each ``lambda`` one SDP
(cvxpy, Clarabel) minimises ``s``, the square of the worst relative tightening; it is built once,
with ``lambda`` and the ``(bound / c)^2`` as parameters. On the paper's dynamics the input terms
decide: the tightening falls as ``lambda`` grows, towards a floor that only unbounded gains reach,
so ``lambda`` is scanned upward in quarter octaves and the first ``lambda`` where doubling it would
improve the worst relative tightening by less than :data:`KNEE` is taken (or the best before the
worst starts to grow). ``max_gain`` adds ``W >= w I`` and
``|Y|_2 <= g w``, which imply ``K^T K = W^-1 Y^T Y W^-1 <= g^2 I``.

When the box has more than ``max_vertices`` vertices, the uncertainty is written as
``A + B K = A_0 + B_0 K + H Delta (G_1 + G_2 K)`` with ``Delta`` diagonal, ``|Delta_kk| <= 1``, one
entry per uncertain Jacobian entry, and the S-procedure with a diagonal multiplier ``S > 0`` gives
the sufficient LMI ``[[A_0 W + B_0 Y + (.)^T + 2 lambda W + H S H^T, (G_1 W + G_2 Y)^T],
[G_1 W + G_2 Y, -S]] <= 0`` (norm-bounded uncertainty; more conservative, polynomial size).

Nothing is trusted from the solver. The certificate is rebuilt from its numbers: ``M`` is rescaled
so that ``lambda_max(E^T M E) = 1`` exactly (the conditions are homogeneous in ``M``), the rate is
taken slightly below the one solved for, and every condition is checked again in floating point
with a margin that covers the eigenvalue solver's error and the Jacobian entries treated as
constant (widths below :data:`POINT_WIDTH`). A ``lambda`` whose check fails is not used.

Cache. :func:`synthesize_cached` keeps a vertex-form certificate on disk; reading it back,
:func:`restore` checks it again with the same code as a fresh solver answer, so a cached tube is as
certified as a computed one and equal to it to the last bit.
"""
from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import itertools
import json
import logging
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from tubeplan.core.cachedir import cache_root
from tubeplan.core.tempfiles import remove_stale, write_atomic

__all__ = [
    "KNEE",
    "MAX_VERTICES",
    "LmiCertificate",
    "LmiResult",
    "synthesize",
    "synthesize_cached",
    "restore",
    "vertex_residual",
    "closed_loop_matrices",
]

#: Take the first rate at which doubling it improves the worst relative input tightening by less
#: than this fraction: beyond it the gains grow much faster than the tightening falls.
KNEE = 0.02
#: Above this many vertices the norm-bounded S-procedure form is used instead.
MAX_VERTICES = 256
#: Largest magnitude of a Jacobian entry the LMIs are solved for.
MAX_JACOBIAN = 1e8
#: Jacobian entries narrower than this (relative to 1 + |midpoint|) are taken at their midpoint;
#: the check of the certificate covers the width they leave out.
POINT_WIDTH = 1e-9
#: The rate certified is the one solved for divided by this, so the check has slack.
RATE_SLACK = 1.001
#: Rates scanned: quarter octaves from RATE_MIN up to RATE_MAX.
RATE_MIN, RATE_MAX = 1e-3, 1e4
#: The format of the certificates kept on disk by :func:`synthesize_cached`.
CACHE_FORMAT = 1
#: At most this many certificates are kept on disk (a few kilobytes each); the oldest go first.
CACHE_ENTRIES = 512

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LmiCertificate:
    """A verified incremental Lyapunov certificate and the tube it gives.

    ``K`` (n x 2n), ``M`` (2n x 2n) are tuples of rows; ``rate`` is lambda, ``level`` is
    ``c = d~ / lambda``; ``residual`` is the largest eigenvalue of the checked conditions (with the
    margin added), negative for a valid certificate.
    """

    K: tuple
    M: tuple
    rate: float
    level: float
    tightening: tuple
    e_radius: float
    v_radius: float
    gain_norm: float
    method: str  # "vertices" or "norm-bounded"
    vertices: int
    residual: float

    def to_dict(self) -> dict:
        return {"K": [list(r) for r in self.K], "M": [list(r) for r in self.M], "lambda": self.rate,
                "c": self.level, "tightening": list(self.tightening), "e_radius": self.e_radius,
                "v_radius": self.v_radius, "gain_norm": self.gain_norm, "method": self.method,
                "vertices": self.vertices, "residual": self.residual}


@dataclass(frozen=True)
class LmiResult:
    """The outcome of :func:`synthesize`: a certificate, or why there is none."""

    success: bool
    certificate: Optional[LmiCertificate]
    reason: str
    #: (lambda, worst relative tightening) of every rate tried; inf where the SDP had no solution
    scan: tuple = ()
    solves: int = 0
    seconds: float = 0.0
    #: the worst relative tightening of the certificate (inputs and radii, see synthesize), or inf
    worst: float = math.inf


def closed_loop_matrices(J: np.ndarray, n: int) -> tuple:
    """``(A, B)`` of the error dynamics for a Jacobian ``J = [F_chi F_v F_u]`` (n x 3n)."""
    A = np.block([[np.zeros((n, n)), np.eye(n)], [J[:, :n], J[:, n:2 * n]]])
    B = np.vstack([np.zeros((n, n)), J[:, 2 * n:]])
    return A, B


def _split(lo: np.ndarray, hi: np.ndarray) -> tuple:
    """Midpoint and the entries that vary (``(i, j)`` with width above POINT_WIDTH)."""
    mid = (lo + hi) / 2.0
    varying = [(i, j) for i in range(lo.shape[0]) for j in range(lo.shape[1])
               if hi[i, j] - lo[i, j] > POINT_WIDTH * (1.0 + abs(mid[i, j]))]
    return mid, varying


def _vertices(lo: np.ndarray, hi: np.ndarray, varying: list) -> list:
    mid = (lo + hi) / 2.0
    out = []
    for bits in itertools.product((0, 1), repeat=len(varying)):
        J = mid.copy()
        for b, (i, j) in zip(bits, varying):
            J[i, j] = hi[i, j] if b else lo[i, j]
        out.append(J)
    return out


def _neglected(lo, hi, varying, K) -> float:
    """A bound on ``|Delta A + Delta B K|_2`` for the entries taken at their midpoint."""
    n = lo.shape[0]
    half = (hi - lo) / 2.0
    for i, j in varying:
        half[i, j] = 0.0
    R = half[:, :2 * n] + half[:, 2 * n:] @ np.abs(K)
    return float(np.linalg.norm(R)) * (1 + 1e-12)


def _eig_margin(L: np.ndarray) -> float:
    """Slack for the floating-point eigenvalues of ``L``: well above eigvalsh's backward error."""
    return 1e-10 * max(1.0, float(np.abs(L).sum()))


def vertex_residual(lo, hi, K, M, rate) -> float:
    """The largest eigenvalue over the vertices of ``(A+BK)^T M + M (A+BK) + 2 rate M``, plus margins.

    Non-positive means the vertex conditions hold for every Jacobian in the box ``[lo, hi]``
    (entries narrower than POINT_WIDTH covered by the margin).
    """
    lo, hi, K, M = (np.asarray(x, float) for x in (lo, hi, K, M))
    n = lo.shape[0]
    _, varying = _split(lo, hi)
    extra = 2.0 * float(np.linalg.norm(M, 2)) * _neglected(lo, hi, varying, K)
    worst = -math.inf
    for J in _vertices(lo, hi, varying):
        A, B = closed_loop_matrices(J, n)
        Acl = A + B @ K
        L = Acl.T @ M + M @ Acl + 2.0 * rate * M
        worst = max(worst, float(np.linalg.eigvalsh(L).max()) + extra + _eig_margin(L))
    return worst


def _verified(lo, hi, b, d, K, M, rate, e_bound, v_bound, max_gain, residual) -> Optional[tuple]:
    """``(worst, K, M, residual, tightening, level, rate)`` of a checked certificate, or None.

    Checks ``M > 0``, ``lambda_max(E^T M E) <= 1``, the LMI condition (``residual``: the
    norm-bounded form's, or None for the vertex conditions, computed here) and the gain bound, then
    derives the tube: the level ``c = d / rate``, each input's tightening and the two radii, and the
    worst of them relative to its room.
    """
    n = lo.shape[0]
    E = np.vstack([np.zeros((n, n)), np.eye(n)])
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(M)) and rate > 0):
        return None
    if np.linalg.eigvalsh(M).min() <= 0 or float(np.linalg.eigvalsh(E.T @ M @ E).max()) > 1.0 + 1e-12:
        return None
    if residual is None:
        residual = vertex_residual(lo, hi, K, M, rate)
    if not residual <= 0:
        return None
    if max_gain is not None and np.linalg.norm(K, 2) > max_gain * (1 + 1e-6):
        return None
    level = d / rate
    Wf = np.linalg.inv(M)
    tight = np.array([level * math.sqrt(max(float(K[j] @ Wf @ K[j]), 0.0)) for j in range(n)])
    e_r = level * math.sqrt(max(float(np.linalg.eigvalsh(Wf[:n, :n]).max()), 0.0))
    v_r = level * math.sqrt(max(float(np.linalg.eigvalsh(Wf[n:, n:]).max()), 0.0))
    worst = max(float(np.max(tight / b)), e_r / e_bound, v_r / v_bound)
    return worst, K, M, residual, tight, level, rate


class _Problem:
    """The SDP for one enclosure, compiled once; ``solve(rate)`` sets the parameters and solves."""

    def __init__(self, lo, hi, half_range, d, max_gain, max_vertices, e_bound, v_bound):
        import cvxpy as cp

        self.cp = cp
        self.lo, self.hi = lo, hi
        n = lo.shape[0]
        self.n, self.b, self.d, self.max_gain = n, half_range, d, max_gain
        self.e_bound, self.v_bound = e_bound, v_bound
        mid, varying = _split(lo, hi)
        self.varying = varying
        self.vertices = 2 ** len(varying)
        self.method = "vertices" if self.vertices <= max_vertices else "norm-bounded"
        E = np.vstack([np.zeros((n, n)), np.eye(n)])
        self.E = E
        W = cp.Variable((2 * n, 2 * n), symmetric=True)
        Y = cp.Variable((n, 2 * n))
        s = cp.Variable(nonneg=True)
        self.rate = cp.Parameter(nonneg=True)
        self.beta = cp.Parameter(n, nonneg=True)
        self.beta_e = cp.Parameter(nonneg=True)
        self.beta_v = cp.Parameter(nonneg=True)
        cons = [W - E @ E.T >> 0]
        if math.isfinite(e_bound):
            cons.append(s * self.beta_e * np.eye(n) - W[:n, :n] >> 0)
        if math.isfinite(v_bound):
            cons.append(s * self.beta_v * np.eye(n) - W[n:, n:] >> 0)
        if self.method == "vertices":
            for J in _vertices(lo, hi, varying):
                A, B = closed_loop_matrices(J, n)
                S = A @ W + B @ Y
                cons.append(-(S + S.T) - 2 * self.rate * W >> 0)
            self.S = None
        else:
            A0, B0 = closed_loop_matrices(mid, n)
            m = len(varying)
            H = np.zeros((2 * n, m))
            G1 = np.zeros((m, 2 * n))
            G2 = np.zeros((m, n))
            for k, (i, j) in enumerate(varying):
                H[n + i, k] = (hi[i, j] - lo[i, j]) / 2.0
                if j < 2 * n:
                    G1[k, j] = 1.0
                else:
                    G2[k, j - 2 * n] = 1.0
            self.H, self.G1, self.G2, self.A0, self.B0 = H, G1, G2, A0, B0
            sdiag = cp.Variable(m, nonneg=True)
            S0 = A0 @ W + B0 @ Y
            GW = G1 @ W + G2 @ Y
            top = S0 + S0.T + 2 * self.rate * W + H @ cp.diag(sdiag) @ H.T
            block = cp.bmat([[top, GW.T], [GW, -cp.diag(sdiag)]])
            cons.append(-(block + block.T) / 2 >> 0)
            self.S = sdiag
        for j in range(n):
            corner = cp.reshape(s * self.beta[j], (1, 1), order="C")
            cons.append(cp.bmat([[corner, Y[j:j + 1, :]], [Y[j:j + 1, :].T, W]]) >> 0)
        if max_gain is not None:
            w = cp.Variable(nonneg=True)
            cons += [W - w * np.eye(2 * n) >> 0, cp.sigma_max(Y) <= max_gain * w]
        self.W, self.Y, self.s = W, Y, s
        self.problem = cp.Problem(cp.Minimize(s), cons)

    def solve(self, rate: float) -> Optional[tuple]:
        """``(worst relative tightening, K, M, residual)`` certified at ``rate / RATE_SLACK``, or None."""
        cp = self.cp
        self.rate.value = rate
        self.beta.value = (self.b * rate / self.d) ** 2
        self.beta_e.value = (self.e_bound * rate / self.d) ** 2 if math.isfinite(self.e_bound) else 0.0
        self.beta_v.value = (self.v_bound * rate / self.d) ** 2 if math.isfinite(self.v_bound) else 0.0
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.problem.solve(solver=cp.CLARABEL)
        except (cp.error.SolverError, ArithmeticError, ValueError):
            return None
        except BaseException as exc:  # a panic of the solver's Rust core derives from BaseException
            if isinstance(exc, (KeyboardInterrupt, SystemExit, GeneratorExit)):
                raise
            return None
        if self.problem.status not in ("optimal", "optimal_inaccurate") or self.W.value is None:
            return None
        return self._certify(rate / RATE_SLACK)

    def _certify(self, rate: float) -> Optional[tuple]:
        E = self.E
        W_value = self.W.value
        if W_value is None:
            return None
        W = (W_value + W_value.T) / 2.0
        if not np.all(np.isfinite(W)) or np.linalg.eigvalsh(W).min() <= 0:
            return None
        K = self.Y.value @ np.linalg.inv(W)
        M = np.linalg.inv(W)
        M = (M + M.T) / 2.0
        mu = float(np.linalg.eigvalsh(E.T @ M @ E).max())
        if not mu > 0:
            return None
        M = M / mu  # homogeneous conditions: now lambda_max(E^T M E) = 1 (up to rounding, checked below)
        if float(np.linalg.eigvalsh(E.T @ M @ E).max()) > 1.0 + 1e-12:
            M = M / (1.0 + 1e-12)
        if self.method == "vertices":
            return _verified(self.lo, self.hi, self.b, self.d, K, M, rate, self.e_bound, self.v_bound,
                             self.max_gain, None)
        if np.linalg.eigvalsh(M).min() <= 0:
            return None
        return _verified(self.lo, self.hi, self.b, self.d, K, M, rate, self.e_bound, self.v_bound, self.max_gain,
                         self._norm_bounded_residual(K, M, mu, rate))

    def _norm_bounded_residual(self, K, M, mu, rate) -> float:
        """The S-procedure condition rebuilt from the final ``W = M^-1`` and a rescaled multiplier."""
        W = np.linalg.inv(M)
        Y = K @ W
        assert self.S is not None, "the norm-bounded form has its multipliers"
        S = np.maximum(np.asarray(self.S.value, float), 0.0) * mu
        S0 = self.A0 @ W + self.B0 @ Y
        GW = self.G1 @ W + self.G2 @ Y
        top = S0 + S0.T + 2 * rate * W + self.H @ np.diag(S) @ self.H.T
        block = np.block([[top, GW.T], [GW, -np.diag(S)]])
        block = (block + block.T) / 2.0
        # the entries taken at their midpoint perturb A_cl by at most rho: (.)W + W(.)^T by 2 |W| rho
        _, varying = _split(self.lo, self.hi)
        extra = 2.0 * float(np.linalg.norm(W, 2)) * _neglected(self.lo, self.hi, varying, K)
        # block <= 0 is equivalent to the condition on W (Schur) only with S > 0: require it
        if S.size and S.min() <= 0:
            return math.inf
        # in W coordinates; W (.) W congruence keeps the sign of the condition on M
        return float(np.linalg.eigvalsh(block).max()) + extra + _eig_margin(block)


def synthesize(lo, hi, half_range, disturbance_bound: float, *, e_bound: float = math.inf,
               v_bound: float = math.inf, max_gain: Optional[float] = None,
               max_vertices: int = MAX_VERTICES) -> LmiResult:
    """Find and verify the certificate that leaves the largest tightened sets.

    Parameters
    ----------
    lo, hi : (n, 3n) arrays
        Interval bounds on the Jacobian ``[df/dchi, df/dv, df/du]`` over the domain; finite.
    half_range : (n,) array
        Half the width of each input's box: the tightening of input ``j`` is judged against it.
    disturbance_bound : float
        ``d~`` with ``|d| <= d~``.
    e_bound, v_bound : float
        The room for the position and velocity radii; the worst relative tightening counts
        ``e_radius / e_bound`` and ``v_radius / v_bound`` beside the inputs'. Infinite: ignored.
    max_gain : float, optional
        An upper bound on ``|K|_2``.
    """
    started = time.perf_counter()
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    b = np.asarray(half_range, float)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return LmiResult(False, None, "the Jacobian enclosure is unbounded", seconds=time.perf_counter() - started)
    largest = float(max(np.abs(lo).max(initial=0.0), np.abs(hi).max(initial=0.0)))
    if largest > MAX_JACOBIAN:
        return LmiResult(False, None, f"a Jacobian entry reaches {largest:.3g}, beyond the {MAX_JACOBIAN:g} up to "
                         "which the SDP solver's answers can be checked in double precision (rescale the "
                         "model's units or coefficients)", seconds=time.perf_counter() - started)
    if not disturbance_bound > 0:
        return LmiResult(False, None, "the LMI tube needs a positive disturbance bound",
                         seconds=time.perf_counter() - started)
    problem = _Problem(lo, hi, b, float(disturbance_bound), max_gain, max_vertices, float(e_bound), float(v_bound))
    rates = RATE_MIN * 2.0 ** (np.arange(int(math.log2(RATE_MAX / RATE_MIN) * 4) + 1) / 4.0)
    values: dict = {}
    solved: dict = {}
    best, since_best, misses = None, 0, 0
    for i in range(len(rates)):
        out = problem.solve(float(rates[i]))
        values[i] = math.inf if out is None else out[0]
        if out is None:
            misses += 1
            if solved and misses >= 8:  # past the rates this system can be certified at
                break
            continue
        solved[i], misses = out, 0
        if best is None or out[0] < values[best]:
            best, since_best = i, 0
        else:
            since_best += 1
            if since_best >= 8:  # two octaves of growth past the best: the knee lies behind
                break
    chosen = None
    for i in sorted(solved):  # the first rate whose doubling improves the worst by less than KNEE
        ahead = values.get(i + 4, math.inf)
        if math.isfinite(ahead) and values[i] - ahead < KNEE * values[i]:
            chosen = i
            break
    if chosen is None and best is not None:
        chosen = best
    scan = tuple((float(rates[i]), values[i]) for i in sorted(values) if i < len(rates))
    elapsed = time.perf_counter() - started
    if chosen is None:
        why = (f"no rate lambda in [{RATE_MIN:g}, {RATE_MAX:g}] gives a verified certificate: the LMIs have no "
               f"solution on this enclosure ({problem.vertices} vertices, {problem.method} form)")
        return LmiResult(False, None, why, scan, len(values), elapsed)
    return _result(solved[chosen], problem.method, problem.vertices, scan, len(values), elapsed)


def _result(verified: tuple, method: str, vertices: int, scan: tuple, solves: int, seconds: float) -> LmiResult:
    """The certified :class:`LmiResult` of a checked certificate (see :func:`_verified`)."""
    worst, K, M, residual, tight, level, rate = verified
    W = np.linalg.inv(M)
    n = K.shape[0]
    cert = LmiCertificate(
        K=_rows(K), M=_rows(M), rate=float(rate), level=float(level), tightening=tuple(float(x) for x in tight),
        e_radius=float(level * math.sqrt(np.linalg.eigvalsh(W[:n, :n]).max())),
        v_radius=float(level * math.sqrt(np.linalg.eigvalsh(W[n:, n:]).max())),
        gain_norm=float(np.linalg.norm(K, 2)), method=method, vertices=vertices,
        residual=float(residual))
    return LmiResult(True, cert, "certified", scan, solves, seconds, float(worst))


def restore(lo, hi, half_range, disturbance_bound: float, K, M, rate: float, *, e_bound: float = math.inf,
            v_bound: float = math.inf, max_gain: Optional[float] = None, max_vertices: int = MAX_VERTICES,
            scan: tuple = (), solves: int = 0) -> Optional[LmiResult]:
    """The result of a vertex-form certificate ``(K, M, rate)`` found before, checked as a fresh one is.

    Every condition is checked again on ``[lo, hi]`` and the tube derived again from ``K``, ``M``
    and ``rate`` by the code that checks a fresh solution, so the result is the one
    :func:`synthesize` gave for the same numbers, and nothing of it is taken on trust. ``scan`` and
    ``solves`` only report how it was found. None when a condition fails or the box needs the
    norm-bounded form.
    """
    started = time.perf_counter()
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    K, M = np.asarray(K, float), np.asarray(M, float)
    n = lo.shape[0]
    if K.shape != (n, 2 * n) or M.shape != (2 * n, 2 * n) or not np.array_equal(M, M.T):
        return None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return None
    vertices = 2 ** len(_split(lo, hi)[1])
    if vertices > max_vertices:
        return None
    verified = _verified(lo, hi, np.asarray(half_range, float), float(disturbance_bound), K, M, float(rate),
                         float(e_bound), float(v_bound), max_gain, None)
    if verified is None:
        return None
    return _result(verified, "vertices", vertices, tuple(scan), int(solves), time.perf_counter() - started)


def synthesize_cached(lo, hi, half_range, disturbance_bound: float, *, e_bound: float = math.inf,
                      v_bound: float = math.inf, max_gain: Optional[float] = None,
                      max_vertices: int = MAX_VERTICES, folder: Optional[Path] = None) -> LmiResult:
    """:func:`synthesize`, with each vertex-form certificate kept on disk and checked again when read.

    The scan of rates solves dozens of SDPs (about a second and a half for the paper's dynamics,
    most of a ``tubeplan check``); the certificate it finds is written to
    ``folder/<key>.json`` (default: ``lmi`` in the user's cache, which ``TUBEPLAN_CACHE``
    moves), keyed by a hash of every input, the scan's constants and the versions of tubeplan,
    cvxpy, Clarabel and numpy. A later call with the same inputs reads ``K``, ``M`` and the rate
    and hands them to :func:`restore`, which checks every condition again and derives the tube
    again: the same result as the scan's, without the scan. An entry that cannot be read, does not
    match its key or checksum, or fails a check is computed again and replaced. A cache that cannot
    be written is left alone.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    inputs = {"lo": lo.tolist(), "hi": hi.tolist(), "half_range": [float(x) for x in half_range],
              "disturbance_bound": float(disturbance_bound), "e_bound": _finite_or_text(e_bound),
              "v_bound": _finite_or_text(v_bound), "max_gain": max_gain, "max_vertices": max_vertices,
              "constants": [KNEE, POINT_WIDTH, RATE_SLACK, RATE_MIN, RATE_MAX], "versions": _versions()}
    try:
        key = hashlib.sha256(json.dumps(inputs, sort_keys=True, allow_nan=False).encode()).hexdigest()[:32]
    except (TypeError, ValueError):  # not finite or not a number: no key, no cache
        return synthesize(lo, hi, half_range, disturbance_bound, e_bound=e_bound, v_bound=v_bound,
                          max_gain=max_gain, max_vertices=max_vertices)
    path = (folder if folder is not None else cache_root() / "lmi") / f"{key}.json"
    entry = _read_entry(path, key)
    if entry is not None:
        found = restore(lo, hi, half_range, disturbance_bound, entry["K"], entry["M"], entry["rate"],
                        e_bound=e_bound, v_bound=v_bound, max_gain=max_gain, max_vertices=max_vertices,
                        scan=entry["scan"], solves=entry["solves"])
        if found is not None:
            return found
        log.info("the cached LMI certificate %s fails its check; computing it again", path)
    result = synthesize(lo, hi, half_range, disturbance_bound, e_bound=e_bound, v_bound=v_bound,
                        max_gain=max_gain, max_vertices=max_vertices)
    if result.success and result.certificate is not None and result.certificate.method == "vertices":
        _write_entry(path, key, result)
    return result


def _finite_or_text(x: float):
    return float(x) if math.isfinite(x) else repr(float(x))


@functools.cache
def _versions() -> dict:
    """The versions that enter the cache key, looked up once per process (the advice solves many)."""
    versions: dict[str, Optional[str]] = {}
    for name in ("tubeplan", "cvxpy", "clarabel", "numpy"):
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _checksum(entry: dict) -> str:
    body = {k: v for k, v in entry.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def _read_entry(path: Path, key: str) -> Optional[dict]:
    """The entry at ``path`` when it is whole, of this format and key, with the right checksum; else None."""
    try:
        entry = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        log.info("the cached LMI certificate %s cannot be read (%s); computing it again", path, exc)
        return None
    fields = {"format", "key", "K", "M", "rate", "scan", "solves", "checksum"}
    if not isinstance(entry, dict) or set(entry) != fields or entry["format"] != CACHE_FORMAT \
            or entry["key"] != key or entry["checksum"] != _checksum(entry):
        log.info("the cached LMI certificate %s is not a whole entry for these inputs; computing it again", path)
        return None
    try:
        scan = tuple((float(r), math.inf if v is None else float(v)) for r, v in entry["scan"])
        matrices = [np.array(entry[name], dtype=float) for name in ("K", "M")]
        rate, solves = float(entry["rate"]), int(entry["solves"])
    except (TypeError, ValueError):
        return None
    if any(m.ndim != 2 for m in matrices) or isinstance(entry["rate"], bool):
        return None
    return {"K": matrices[0], "M": matrices[1], "rate": rate, "scan": scan, "solves": solves}


def _write_entry(path: Path, key: str, result: LmiResult) -> None:
    cert = result.certificate
    assert cert is not None
    entry = {"format": CACHE_FORMAT, "key": key, "K": [list(r) for r in cert.K], "M": [list(r) for r in cert.M],
             "rate": cert.rate, "scan": [[r, v if math.isfinite(v) else None] for r, v in result.scan],
             "solves": result.solves}
    entry["checksum"] = _checksum(entry)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale(path.parent)
        write_atomic(path, json.dumps(entry) + "\n")
        _trim(path.parent)
    except OSError as exc:
        log.info("the LMI certificate is not cached (%s)", exc)


def _trim(folder: Path) -> None:
    """Remove the oldest entries of ``folder`` beyond :data:`CACHE_ENTRIES`."""
    entries = []
    for item in folder.iterdir():
        if item.suffix == ".json" and not item.name.startswith("."):
            try:
                entries.append((item.stat().st_mtime, item))
            except OSError:
                pass  # removed meanwhile
    for _, item in sorted(entries)[:max(len(entries) - CACHE_ENTRIES, 0)]:
        try:
            item.unlink()
        except OSError:
            pass


def _rows(a: np.ndarray) -> tuple:
    return tuple(tuple(float(x) for x in row) for row in np.atleast_2d(a))
