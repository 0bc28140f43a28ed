"""Rigorous bounds on how a sampled trajectory moves between its samples.

A check on the samples of a nominal trajectory says nothing about the path between them. The
robot is ``chi' = v, v' = f(chi, v, u)`` with ``u`` constant over each substep of length ``dt``, so
on a substep ``chi`` is twice and ``v`` (almost everywhere) twice differentiable, with
``chi'' = f`` and ``v_j'' = d/dt f_j = sum_k df_j/dchi_k v_k + df_j/dv_k f_k``. Bounds on these
second derivatives (:func:`motion_bounds`, by interval arithmetic over workspace x velocity box x
input box) turn the samples into bounds on the continuous path: a ``C^2`` path ``g`` on
``[0, h]`` with ``|g''| <= M`` leaves its chord by at most ``M h^2 / 8``. (The error
``e = g - chord`` vanishes at both ends, so ``e(t) = -int G(t, s) g''(s) ds`` with the Green's
function ``G >= 0`` of the second derivative and ``int G(t, s) ds = t (h - t) / 2 <= h^2 / 8``;
for a vector path take norms under the integral, so ``||chi''||_2 <= accel`` bounds
``||chi - chord||_2``. Only ``g'`` absolutely continuous with ``g''`` bounded almost everywhere is
needed, which covers ``f`` with ``abs``, ``min`` and ``max``.)

:func:`path_region_clearance`, :func:`path_box_clearance` and :func:`velocity_box_excess` apply
this to the distance to balls, the faces of a box and the velocity box: each measures the chord
exactly (the distance to a segment in closed form; a box clearance along a chord, the minimum of
linear functions, is least at an end) and moves it by the chord deviation.

Premise
-------
The second-derivative bounds hold where the state lies in the domain they were computed on, so
every bound here is for a sub-interval over which the continuous trajectory stays in the
workspace and the velocity box (the nominal trajectory is constrained to them). This module does
not prove that premise; it cannot be had from the bounds it rests on.

Rounding
--------
Every float result is rounded outward: products and sums of non-negative bounds move up by one
ulp (``np.nextafter``; IEEE operations are correctly rounded, so the exact value lies within
half an ulp), differences to box faces move down (or up) by one ulp, and the distance to a
segment, whose formula takes a few dozen operations, has a relative allowance of
``8 (n + 4)`` units of roundoff of the magnitudes involved subtracted. An infinite bound
(no finite enclosure) gives ``-inf`` clearances and ``inf`` excesses: no claim.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from tubeplan.control.enclosure import column_names, enclose
from tubeplan.model.expr import parse_expr

__all__ = [
    "MOTION_BUDGET",
    "MotionBounds",
    "motion_bounds",
    "chord_deviation",
    "path_region_clearance",
    "path_box_clearance",
    "velocity_box_excess",
]

#: Sub-boxes per pass of :func:`tubeplan.control.enclosure.enclose` (the largest ``|f_j|`` sit at corners
#: of the domain on the shipped missions, so a finer subdivision gains nothing there).
MOTION_BUDGET = 1024

_INF = math.inf
_EPS = float(np.finfo(float).eps)


def _up(x):
    return np.nextafter(x, _INF)


def _down(x):
    return np.nextafter(x, -_INF)


@dataclass(frozen=True)
class MotionBounds:
    """Bounds on the second derivatives of position and velocity over a mission's domain.

    Valid for every trajectory of ``chi' = v, v' = f(chi, v, u)`` (no disturbance) while it lies
    in workspace x velocity box with ``u`` constant in the input box.

    Attributes
    ----------
    accel : float
        An upper bound on ``||f(chi, v, u)||_2`` over the domain, so on ``||chi''||_2``.
    jerk : tuple of float
        Per velocity coordinate ``j``, an upper bound on ``|d/dt f_j|``, so on ``|v_j''|``.
    f_max : tuple of float
        Per coordinate ``j``, an upper bound on ``|f_j|``, so on ``|chi_j''|`` and ``|v_j'|``
        (tighter than ``accel`` for :func:`path_box_clearance`).
    v_max : tuple of float
        Per coordinate ``k``, the largest ``|v_k|`` on the velocity box.
    boxes : int
        The sub-boxes evaluated by the interval arithmetic, over all ``f_j`` and passes.
    reasons : tuple of str
        Why a bound is infinite, one line per cause; empty when :attr:`finite`.
    """

    accel: float
    jerk: tuple
    f_max: tuple
    v_max: tuple
    boxes: int
    reasons: tuple = ()

    @property
    def finite(self) -> bool:
        """Whether ``accel`` and every ``jerk`` are finite (else there is no bound to use)."""
        return math.isfinite(self.accel) and all(math.isfinite(j) for j in self.jerk)


def _magnitude(pair) -> float:
    """``max(|lo|, |hi|)``; ``inf`` for a NaN end (no bound)."""
    m = max(abs(float(pair[0])), abs(float(pair[1])))
    return _INF if math.isnan(m) else m


def _bound_product(a: float, b: float) -> float:
    """An upper bound on ``a * b`` for ``a, b >= 0``: 0 if either is exactly 0, else ``inf`` if
    either is (a zero derivative is exact, an infinite one is no bound)."""
    if a == 0.0 or b == 0.0:
        return 0.0
    return float(_up(a * b))


def _bound_sum(terms) -> float:
    total = 0.0
    for term in terms:
        total = float(_up(total + term)) if term else total
    return total


def motion_bounds(mission, budget: int = MOTION_BUDGET) -> MotionBounds:
    """Bound ``||chi''||`` and each ``|v_j''|`` over the mission's domain by interval arithmetic.

    Each ``f_j`` of ``mission.dynamics`` is enclosed with its gradient by
    :func:`tubeplan.control.enclosure.enclose` over workspace x velocity box x input box. Then
    ``f_max_j = max |f_j|``, ``accel = sqrt(sum_j f_max_j^2)`` and ``jerk_j = sum_k
    max|df_j/dchi_k| v_max_k + max|df_j/dv_k| f_max_k`` (``u`` is constant, so its derivatives do
    not enter), all rounded upward. Pure: nothing is cached.

    Parameters
    ----------
    mission : Mission
        Gives the dynamics and the three boxes.
    budget : int
        Sub-boxes per pass of the enclosure.

    Returns
    -------
    MotionBounds
        Infinite entries, with :attr:`MotionBounds.reasons`, where an enclosure is not finite.
    """
    dynamics = mission.dynamics
    names = column_names(dynamics)
    n = dynamics.n
    domain = (mission.workspace, mission.velocity, mission.input)
    lower = [float(x) for b in domain for x in b.lower]
    upper = [float(x) for b in domain for x in b.upper]
    box = dict(zip(names, zip(lower, upper)))
    v_max = tuple(max(abs(float(lo)), abs(float(hi))) for lo, hi in zip(mission.velocity.lower,
                                                                        mission.velocity.upper))
    enclosures = [enclose(parse_expr(text), box, budget) for text in dynamics.f_text]
    reasons = []
    f_max = []
    for j, (text, enc) in enumerate(zip(dynamics.f_text, enclosures)):
        m = _INF if enc.undefined else _magnitude(enc.value)
        if not math.isfinite(m):
            why = enc.reasons.get(None) or "unbounded"
            reasons.append(f"{dynamics.velocity[j]}' = {text}: {why}")
        f_max.append(m)
    jerk = []
    for j, (text, enc) in enumerate(zip(dynamics.f_text, enclosures)):
        terms = []
        for k in range(n):
            for name, rate in ((dynamics.position[k], v_max[k]), (dynamics.velocity[k], f_max[k])):
                g = _magnitude(enc.gradient[name]) if name in enc.gradient else 0.0
                term = _bound_product(g, rate)
                if not math.isfinite(term) and not enc.undefined:
                    why = enc.reasons.get(name) or (f"|{name}'| has no bound" if math.isfinite(g) else "unbounded")
                    reasons.append(f"d({dynamics.velocity[j]}')/d({name}) in {text}: {why}")
                terms.append(term)
        jerk.append(_bound_sum(terms))
    accel = float(_up(math.sqrt(_bound_sum(_bound_product(m, m) for m in f_max))))
    return MotionBounds(accel, tuple(jerk), tuple(f_max), v_max,
                        sum(enc.boxes for enc in enclosures), tuple(reasons))


# ------------------------------------------------------------------------------------------------
# From samples to the continuous path


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number, got {dt!r}")
    return dt


def _check_bound(bound: ArrayLike, what: str, n: int, per_coordinate: bool) -> np.ndarray:
    b = np.asarray(bound, dtype=float)
    if b.ndim > 1 or (b.ndim == 1 and (not per_coordinate or b.shape != (n,))):
        shape = "a number or one per coordinate" if per_coordinate else "a number"
        raise ValueError(f"{what} must be {shape} ({n}), got shape {b.shape}")
    if np.any(np.isnan(b)) or np.any(b < 0):
        raise ValueError(f"{what} must be non-negative (inf for no bound), got {bound!r}")
    return b


def _check_samples(x: ArrayLike, what: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[0] < 1:
        raise ValueError(f"{what} must have shape (samples, n) with at least one sample, got {x.shape}")
    return x


def _check_vector(x: ArrayLike, what: str, n: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {x.shape}")
    return x


def chord_deviation(bound: ArrayLike, dt: float) -> np.ndarray:
    """An upper bound on how far a path with ``|g''| <= bound`` leaves its chord over ``dt``.

    Parameters
    ----------
    bound : float or array_like
        Bounds on the second derivative (``inf``: none).
    dt : float
        The length of the sub-interval.

    Returns
    -------
    ndarray
        ``bound * dt^2 / 8`` rounded upward, of the shape of ``bound``.
    """
    dt = _check_dt(dt)
    b = np.asarray(bound, dtype=float)
    with np.errstate(over="ignore"):
        return _up(_up(_up(b * dt) * dt) / 8.0)


def path_region_clearance(chi: ArrayLike, dt: float, accel: float, centers: ArrayLike, radii: ArrayLike,
                          margin: float) -> np.ndarray:
    """A lower bound on the clearance of the path from each ball over each sub-interval.

    Parameters
    ----------
    chi : array_like, shape (S + 1, n)
        Positions at times ``t_0, t_0 + dt, ...``.
    dt : float
        The spacing of the samples.
    accel : float
        An upper bound on ``||chi''||_2`` (:attr:`MotionBounds.accel`).
    centers : array_like, shape (m, n)
    radii : array_like, shape (m,)
    margin : float
        Subtracted too (the robot's radius, a tube's).

    Returns
    -------
    ndarray, shape (S, m)
        At ``(i, j)``, a number ``<= min over t in [t_i, t_i + dt] of ||chi(t) - centers[j]|| -
        radii[j] - margin``: the distance from the centre to the chord ``chi_i -> chi_{i+1}``
        minus :func:`chord_deviation` of ``accel``.
    """
    chi = _check_samples(chi, "chi")
    n = chi.shape[1]
    dt = _check_dt(dt)
    corr = float(chord_deviation(_check_bound(accel, "accel", n, per_coordinate=False), dt))
    centers = np.asarray(centers, dtype=float).reshape(-1, n)
    radii = np.asarray(radii, dtype=float)
    if radii.shape != (centers.shape[0],):
        raise ValueError(f"radii must have shape ({centers.shape[0]},), got {radii.shape}")
    margin = float(margin)
    a, b = chi[:-1], chi[1:]
    d = b - a                                          # (S, n)
    e = centers[None, :, :] - a[:, None, :]            # (S, m, n)
    dd = np.einsum("sk,sk->s", d, d)
    ed = np.einsum("smk,sk->sm", e, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.where(dd[:, None] > 0, ed / dd[:, None], 0.0), 0.0, 1.0)
    dist = np.linalg.norm(e - t[..., None] * d[:, None, :], axis=2)
    # the rounding of the whole formula: a few dozen operations on numbers no larger than these
    scale = (np.abs(a).sum(axis=1) + np.abs(b).sum(axis=1))[:, None] + 2 * np.abs(centers).sum(axis=1)[None, :]
    with np.errstate(invalid="ignore", over="ignore"):
        scale = scale + np.abs(radii)[None, :] + (abs(margin) + corr)
        slack = _up(8 * (n + 4) * _EPS * scale)
        return _down(dist - radii[None, :] - margin - corr - slack)


def path_box_clearance(chi: ArrayLike, dt: float, accel: ArrayLike, lower: ArrayLike, upper: ArrayLike) -> np.ndarray:
    """A lower bound on how far the path keeps inside the box over each sub-interval.

    Parameters
    ----------
    chi : array_like, shape (S + 1, n)
        Positions at times ``t_0, t_0 + dt, ...``.
    dt : float
        The spacing of the samples.
    accel : float or array_like, shape (n,)
        An upper bound on ``|chi_i''|``, one for all coordinates (:attr:`MotionBounds.accel`) or
        one per coordinate (:attr:`MotionBounds.f_max`).
    lower, upper : array_like, shape (n,)
        The box.

    Returns
    -------
    ndarray, shape (S,)
        A number ``<= min over t in the sub-interval and i of (chi_i(t) - lower_i, upper_i -
        chi_i(t))`` (negative: the path may leave the box).
    """
    chi = _check_samples(chi, "chi")
    n = chi.shape[1]
    corr = chord_deviation(_check_bound(accel, "accel", n, per_coordinate=True), dt)
    lower, upper = _check_vector(lower, "lower", n), _check_vector(upper, "upper", n)
    with np.errstate(invalid="ignore", over="ignore"):
        gap = np.minimum(_down(chi - lower), _down(upper - chi))    # (S + 1, n)
        per_coordinate = _down(np.minimum(gap[:-1], gap[1:]) - corr)
    return per_coordinate.min(axis=1, initial=_INF)


def velocity_box_excess(v: ArrayLike, dt: float, jerk: ArrayLike, lower: ArrayLike, upper: ArrayLike) -> np.ndarray:
    """An upper bound on how far the velocity may leave its box over each sub-interval.

    Parameters
    ----------
    v : array_like, shape (S + 1, n)
        Velocities at times ``t_0, t_0 + dt, ...``.
    dt : float
        The spacing of the samples.
    jerk : float or array_like, shape (n,)
        Upper bounds on ``|v_j''|`` (:attr:`MotionBounds.jerk`).
    lower, upper : array_like, shape (n,)
        The velocity box.

    Returns
    -------
    ndarray, shape (S,)
        A number ``>= max over t in the sub-interval and j of (v_j(t) - upper_j, lower_j -
        v_j(t))``: positive where the velocity may be outside the box.
    """
    v = _check_samples(v, "v")
    n = v.shape[1]
    corr = chord_deviation(_check_bound(jerk, "jerk", n, per_coordinate=True), dt)
    lower, upper = _check_vector(lower, "lower", n), _check_vector(upper, "upper", n)
    with np.errstate(invalid="ignore", over="ignore"):
        excess = np.maximum(_up(v - upper), _up(lower - v))         # (S + 1, n)
        per_coordinate = _up(np.maximum(excess[:-1], excess[1:]) + corr)
    return per_coordinate.max(axis=1, initial=-_INF)
