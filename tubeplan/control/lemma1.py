"""Lemma 1 of the paper: its radii, the gains that minimise the input tightening, and the bounds L and J_lower.

Lemma 1 (the paper's eq. k_rho and cosntants_alpha): the ancillary feedback
``u = u_bar - k (e - e_bar) - k (v - v_bar)`` keeps the position error within
``e_radius = d~ / sqrt(min(alpha1, alpha2))`` and the velocity error within ``v_radius = 2 e_radius``
when ``rho > L/2`` and ``k > ((1 + 2 rho) L + 5/4) / J``, with ``alpha1 = 1 - L/(2 rho)`` and
``alpha2 = k J - (1 + 2 rho) L - 5/4``. ``L`` bounds the Lipschitz constants of ``f`` in ``chi`` and
``v``; ``J`` is the bound ``J_lower`` of Assumption 3.

``k: auto`` / ``rho: auto`` pick the gains that leave the largest tightened input set, i.e. that
minimise the input tightening ``k (e_radius + v_radius) = 3 d~ k / sqrt(min(alpha1, alpha2))``. For a
fixed ``rho`` this is smallest at ``k = (c + alpha1) / J`` with ``c = (1 + 2 rho) L + 5/4`` (where
``alpha2 = alpha1``; below it the ``alpha2`` branch decreases until ``k = 2c/J > (c + alpha1)/J``, above
it the ``alpha1`` branch grows with ``k``), which leaves the one-dimensional problem
``min over rho > L/2 of (c + alpha1) / sqrt(alpha1)``, solved by a grid scan and golden-section
refinement.

Lemma 1's bounds come from the interval enclosure when the mission does not state them:
``L >= | |df/dchi| |_2`` and ``| |df/dv| |_2`` with the entrywise largest magnitudes, and
``J_lower <= lambda_min(sym df/du)`` from the larger of Gershgorin's and Weyl's bounds on the
interval matrix. A stated bound is a premise proven only when the enclosure confirms it. When the
enclosure is unbounded, the bounds are estimated from the Jacobians of ``f`` sampled on a grid plus
random points (fixed seed); the tube then says so and is not certified.
"""
from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from typing import Optional

import casadi
import numpy as np

from tubeplan.control.enclosure import Enclosure
from tubeplan.core.casadi_calls import deferred_sigint
from tubeplan.model.mission import Mission

__all__ = [
    "JacobianBounds",
    "lemma1_alphas",
    "lemma1_radii",
    "lemma1_k_min",
    "optimal_gains",
    "best_k_for_rho",
    "best_rho_for_k",
    "sample_points",
    "estimate_bounds",
    "enclosure_bounds",
]

SAMPLE_SEED = 20190101
RANDOM_SAMPLES = 2000
GRID_BUDGET = 20000


@dataclass(frozen=True)
class JacobianBounds:
    """Sampled extremes of the Jacobians of f: ``L = max(L_chi, L_v)`` and ``J_lower``."""

    L_chi: float
    L_v: float
    J_lower: float
    samples: int
    J_argmin: tuple = ()  # (chi, v, u) where the smallest eigenvalue was seen
    nonfinite_at: tuple = ()  # (chi, v, u) of a sample where f or a Jacobian is not finite, if any

    @property
    def L(self) -> float:
        return max(self.L_chi, self.L_v)


# ------------------------------------------------------------------------------------------------
# Lemma 1 by formula


def lemma1_alphas(L: float, J: float, k: float, rho: float) -> tuple[float, float]:
    """``(alpha1, alpha2)`` of Lemma 1."""
    return 1.0 - L / (2.0 * rho), k * J - (1.0 + 2.0 * rho) * L - 1.25


def lemma1_k_min(L: float, J: float, rho: float) -> float:
    """The bound ``((1 + 2 rho) L + 5/4) / J`` that ``k`` must exceed."""
    return ((1.0 + 2.0 * rho) * L + 1.25) / J


def lemma1_radii(d: float, alpha1: float, alpha2: float) -> tuple[float, float]:
    """``(e_radius, v_radius)``; infinite when the alphas are not both positive."""
    a = min(alpha1, alpha2)
    if not a > 0:
        return math.inf, math.inf
    e = d / math.sqrt(a)
    return e, 2.0 * e


def best_k_for_rho(L: float, J: float, rho: float) -> float:
    """The ``k`` minimising the input tightening for a fixed admissible ``rho`` (``alpha2 = alpha1``)."""
    alpha1 = 1.0 - L / (2.0 * rho)
    return ((1.0 + 2.0 * rho) * L + 1.25 + alpha1) / J


def _tightening_at_rho(L: float, J: float, rho: float) -> float:
    """``(k (e + v)) / (3 d~)`` at the best k for ``rho``: ``(c + alpha1) / (J sqrt(alpha1))``."""
    alpha1 = 1.0 - L / (2.0 * rho)
    if alpha1 <= 0:
        return math.inf
    return ((1.0 + 2.0 * rho) * L + 1.25 + alpha1) / (J * math.sqrt(alpha1))


def _golden(fun, lo: float, hi: float, tol: float = 1e-12, iterations: int = 200) -> float:
    """Minimiser of a unimodal ``fun`` on ``[lo, hi]`` by golden-section search."""
    inv = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - inv * (b - a), a + inv * (b - a)
    fc, fd = fun(c), fun(d)
    for _ in range(iterations):
        if b - a <= tol * (1.0 + abs(a) + abs(b)):
            break
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - inv * (b - a)
            fc = fun(c)
        else:
            a, c, fc = c, d, fd
            d = a + inv * (b - a)
            fd = fun(d)
    return (a + b) / 2.0


def optimal_gains(L: float, J: float) -> tuple[float, float]:
    """``(k, rho)`` minimising ``k (e_radius + v_radius)`` over Lemma 1's open feasible set (J > 0).

    The search runs over ``s = log(rho - L/2)``: a scan of a wide grid brackets the minimum, then a
    golden-section search refines it. With ``L = 0`` every ``rho`` gives the same tube and ``rho = 1``
    is returned.
    """
    if L == 0:
        return best_k_for_rho(0.0, J, 1.0), 1.0
    half = L / 2.0

    def objective(s):
        return _tightening_at_rho(L, J, half + math.exp(s))

    grid = np.linspace(math.log(half) - 25.0, math.log(half) + 25.0, 2001)
    values = [objective(s) for s in grid]
    i = int(np.argmin(values))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    s = _golden(objective, lo, hi)
    rho = half + math.exp(s)
    return best_k_for_rho(L, J, rho), rho


def best_rho_for_k(L: float, J: float, k: float) -> Optional[float]:
    """The admissible ``rho`` maximising ``min(alpha1, alpha2)`` for a fixed ``k``; None if none exists."""
    if L == 0:
        return 1.0 if k * J - 1.25 > 0 else None
    half = L / 2.0
    rho_max = (k * J - 1.25 - L) / (2.0 * L)  # alpha2 > 0  <=>  rho < rho_max
    if rho_max <= half:
        return None
    # alpha1 increases and alpha2 decreases in rho: bisect on alpha1 - alpha2
    lo, hi = half, rho_max
    for _ in range(200):
        mid = (lo + hi) / 2.0
        a1, a2 = lemma1_alphas(L, J, k, mid)
        if a1 < a2:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2.0


# ------------------------------------------------------------------------------------------------
# Estimating L and J_lower


@functools.lru_cache(maxsize=16)
@deferred_sigint()
def _jacobian_map(dynamics, count: int):
    f = dynamics.f_function()
    n = dynamics.n
    chi, v, u = casadi.SX.sym("chi", n), casadi.SX.sym("v", n), casadi.SX.sym("u", n)
    out = f(chi, v, u)
    jac = casadi.Function("f_jacobians", [chi, v, u], [casadi.jacobian(out, chi), casadi.jacobian(out, v),
                                                      casadi.jacobian(out, u), out])
    return jac.map(count)


def sample_points(mission: Mission, random_samples: int = RANDOM_SAMPLES, grid_budget: int = GRID_BUDGET):
    """Deterministic samples of workspace x velocity box x input box: a grid plus seeded random points.

    Returns an array of shape ``(3n, N)`` (rows: chi, v, u).
    """
    boxes = [mission.workspace, mission.velocity, mission.input]
    lower = np.concatenate([b.lower for b in boxes])
    upper = np.concatenate([b.upper for b in boxes])
    dim = lower.size
    levels = max(2, int(math.floor(grid_budget ** (1.0 / dim))))
    if levels > 2 and levels % 2 == 0:
        levels -= 1  # odd: the grid contains each box's centre (e.g. u = 0, where J is often smallest)
    axes = [np.linspace(lo, hi, levels) for lo, hi in zip(lower, upper)]
    grid = np.array(list(itertools.product(*axes))).T
    rng = np.random.default_rng(SAMPLE_SEED)
    rand = lower[:, None] + (upper - lower)[:, None] * rng.random((dim, random_samples))
    return np.hstack([grid, rand])


@deferred_sigint()
def estimate_bounds(mission: Mission, random_samples: int = RANDOM_SAMPLES,
                    grid_budget: int = GRID_BUDGET) -> JacobianBounds:
    """Sampled ``L_chi = max ||df/dchi||_2``, ``L_v = max ||df/dv||_2``, ``J_lower = min lambda_min(sym df/du)``."""
    n = mission.n
    points = sample_points(mission, random_samples, grid_budget)
    count = points.shape[1]
    jchi, jv, ju, values = _jacobian_map(mission.dynamics, count)(points[:n], points[n:2 * n], points[2 * n:])

    def stack(m):  # casadi stacks the n x n blocks side by side: (n, n*count) -> (count, n, n)
        return np.asarray(m).reshape(n, count, n).transpose(1, 0, 2)

    a_chi, a_v, a_u = stack(jchi), stack(jv), stack(ju)

    def at(j):
        return tuple(tuple(float(x) for x in points[a:a + n, j]) for a in (0, n, 2 * n))

    # decided on the entries, before any norm: the SVD and eigvalsh of a matrix with a NaN fail
    finite = (np.isfinite(a_chi).all((1, 2)) & np.isfinite(a_v).all((1, 2)) & np.isfinite(a_u).all((1, 2))
              & np.isfinite(np.asarray(values)).all(0))
    if not finite.all():
        # f or its Jacobian not finite somewhere (inf or NaN) means no finite bound holds on the whole domain
        return JacobianBounds(math.inf, math.inf, -math.inf, count, nonfinite_at=at(int(np.argmin(finite))))
    norm_chi = np.linalg.norm(a_chi, ord=2, axis=(1, 2))
    norm_v = np.linalg.norm(a_v, ord=2, axis=(1, 2))
    lam = np.linalg.eigvalsh((a_u + a_u.transpose(0, 2, 1)) / 2.0)[:, 0]
    j = int(np.argmin(lam))
    return JacobianBounds(float(norm_chi.max()), float(norm_v.max()), float(lam.min()), count, at(j))


# ------------------------------------------------------------------------------------------------
# L and J_lower proven by the enclosure


def enclosure_bounds(enc: Enclosure) -> tuple:
    """``(L, J_lower)`` proven by the enclosure (``inf`` / ``-inf`` when it is unbounded).

    ``L = max(| |F_chi| |_2, | |F_v| |_2)`` with entrywise largest magnitudes (the spectral norm is
    monotone on non-negative matrices). ``J_lower`` is the larger of Gershgorin's bound
    ``min_i (S_ii - sum_{j != i} |S_ij|)`` and Weyl's ``lambda_min(mid S) - | rad S |_2`` on the
    symmetric part ``S`` of ``F_u``; both hold for every matrix of the interval box.
    """
    lo, hi = np.asarray(enc.lo, float), np.asarray(enc.hi, float)
    n = lo.shape[0]
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return math.inf, -math.inf
    big = np.maximum(np.abs(lo), np.abs(hi))
    L = max(_norm_upper(big[:, :n]), _norm_upper(big[:, n:2 * n]))
    F_lo, F_hi = lo[:, 2 * n:], hi[:, 2 * n:]
    F_mag = np.maximum(np.abs(F_lo), np.abs(F_hi))
    gersh = math.inf
    for i in range(n):  # S_ii = F_ii exactly; |S_ij| <= (|F_ij| + |F_ji|) / 2
        off = sum((F_mag[i, j] + F_mag[j, i]) / 2 for j in range(n) if j != i)
        bound = float(F_lo[i, i] - off)
        gersh = min(gersh, bound if off == 0 else math.nextafter(bound * (1 + 1e-15) if bound < 0 else
                                                                 bound * (1 - 1e-15), -math.inf))
    s_lo, s_hi = (F_lo + F_lo.T) / 2, (F_hi + F_hi.T) / 2
    weyl = float(np.linalg.eigvalsh((s_lo + s_hi) / 2).min() - np.linalg.norm((s_hi - s_lo) / 2, 2))
    weyl -= 1e-12 * (1 + abs(weyl))  # the rounding of the eigenvalues and the norm
    return L, max(gersh, weyl)


def _norm_upper(a: np.ndarray) -> float:
    """An upper bound on the spectral norm of a non-negative matrix: exact when it is diagonal."""
    if not a.any():
        return 0.0
    if np.count_nonzero(a - np.diag(np.diag(a))) == 0:
        return float(np.abs(np.diag(a)).max())
    return float(np.linalg.norm(a, 2)) * (1 + 1e-12)
