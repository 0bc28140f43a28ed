"""The separation between robots' timed paths: least distances of their balls, with and without tubes, and conflicts.

A robot's timed path (:class:`TimedPath`) is a list of samples ``(t_k, x_k)`` and, per interval
between samples, a bound ``stray_k`` on how far the continuous path leaves the chord
``x_k -> x_{k+1}``; before its first sample and after its last the robot rests there (as one
waiting at a region's centre does). ``||x''|| <= accel`` gives ``accel h^2 / 8``
(:func:`~tubeplan.control.motionbounds.chord_deviation`), ``||x'|| <= speed`` gives ``speed h / 2``
(``x - chord = (1 - s/h)(x - x_k) + (s/h)(x - x_{k+1})`` has norm at most ``2 speed s (h - s) / h``),
and a piecewise-linear path has ``stray = 0``.

Two paths are compared on the union of their sample times, where both are chords: on each merged
interval their difference moves at constant velocity, with its closest approach in closed form
(:func:`closest_approach`), and the true distance is within the two strays of it. So the least
distance over a window lies in ``[lower, upper]``: ``lower`` the least chord distance less the
strays, ``upper`` the least of the same plus the strays and the distances at the merged times
(where a robot at its own sample does not stray). For piecewise-linear paths the two agree to
rounding, and are attained at the time given.

A ball has its radius ``r``; its tube adds ``e(t)``, given per sample and between samples taken to
lie between its end values (true of a constant tube and of a monotonically decaying one). The
clearance is ``d - r_i - r_j`` without tubes and ``d - r_i - r_j - e_i - e_j`` with them
(:func:`pair_separation`, :func:`team_separation`); a *conflict* is a time interval on which the
with-tube lower bound is negative (:func:`pair_conflicts`, :func:`team_conflicts`,
:func:`first_conflict`). Every bound has an allowance of ``16 (n + 4)`` units of roundoff of the
magnitudes involved moved outwards, as in :mod:`~tubeplan.control.motionbounds`; times are taken
as the nearest floats. A team is pruned by boxes: the window is cut into blocks, each path's
chords in a block boxed and grown by its largest stray, and a pair is checked in full only where
its boxes come close enough to matter (the box bound is never above the fine one, so the prune
changes no result).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from itertools import combinations
from typing import NamedTuple, Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike

from tubeplan.control.motionbounds import MotionBounds, chord_deviation
from tubeplan.core.tolerances import GEOMETRY_TOL

__all__ = ["TimedPath", "timed_path", "trajectory_path", "closest_approach", "Clearance", "PairSeparation",
           "TeamClearance", "TeamSeparation", "Conflict", "pair_separation", "team_separation", "pair_conflicts",
           "team_conflicts", "first_conflict"]

_INF = math.inf
_EPS = float(np.finfo(float).eps)
#: samples of a robot per block of the team prune
BLOCK_SAMPLES = 32


def _up(x):
    return np.nextafter(x, _INF)


def _down(x):
    return np.nextafter(x, -_INF)


def _allowance(n: int, scale):
    """The rounding allowance of a distance computed from numbers of magnitude ``scale``."""
    return 16 * (n + 4) * _EPS * np.asarray(scale, dtype=float)



@dataclass(frozen=True, eq=False)
class TimedPath:
    """A robot's sampled path with a bound on its strays between samples, its radius and its tube.

    ``t`` (K,) are strictly increasing times, ``x`` (K, n) the positions, ``stray`` (K - 1,) on each
    interval a bound on ``||x(t) - chord(t)||_2`` (0: linear; ``inf``: no claim), ``tube`` (K,) the
    tube's radius at each sample, ``robot`` the robot's id. Build one with :func:`timed_path`.
    """

    t: np.ndarray
    x: np.ndarray
    stray: np.ndarray
    radius: float
    tube: np.ndarray
    robot: str = ""

    @property
    def n(self) -> int:
        """The dimension of the positions."""
        return int(self.x.shape[1])

    @property
    def linear(self) -> bool:
        """Whether the path is piecewise linear (every stray 0)."""
        return not np.any(self.stray)


def _per_interval(value: ArrayLike, count: int, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    v = np.full(count, float(v)) if v.ndim == 0 else v
    if v.shape != (count,):
        raise ValueError(f"{what} must be a number or one per interval ({count}), got shape {v.shape}")
    if np.any(np.isnan(v)) or np.any(v < 0):
        raise ValueError(f"{what} must be non-negative (inf for no bound), got {value!r}")
    return v


def timed_path(t: ArrayLike, x: ArrayLike, *, radius: float = 0.0, tube: ArrayLike = 0.0,
               speed: Optional[ArrayLike] = None, accel: Optional[ArrayLike] = None,
               stray: Optional[ArrayLike] = None, motion: Optional[MotionBounds] = None,
               robot: str = "") -> TimedPath:
    """A robot's timed path from its samples and what bounds its motion between them.

    With none of ``speed``, ``accel``, ``stray`` and ``motion`` the path is piecewise linear;
    with several, each gives a sound stray and the least is kept.

    Parameters
    ----------
    t : array_like, shape (K,)
        Strictly increasing times (floats or exact fractions), ``K >= 1``.
    x : array_like, shape (K,) or (K, n)
        Positions (a 1-dimensional path may be given flat).
    radius : float
        The robot's radius.
    tube : float or array_like, shape (K,)
        The tube's radius, constant or per sample.
    speed : float or array_like, shape (K - 1,), optional
        A bound on ``||x'||_2`` (overall or per interval): stray ``speed h / 2``. Samples further
        apart than it allows are refused.
    accel : float or array_like, shape (K - 1,), optional
        A bound on ``||x''||_2``: stray ``accel h^2 / 8``.
    stray : float or array_like, shape (K - 1,), optional
        The strays themselves.
    motion : MotionBounds, optional
        A mission's motion bounds: ``accel`` and the speed ``||v_max||_2`` of its velocity box
        (valid while the path stays in the workspace and the velocity box).
    robot : str
        The robot's id.

    Returns
    -------
    TimedPath
    """
    times = np.asarray(t, dtype=float)
    if times.ndim != 1 or len(times) < 1:
        raise ValueError(f"t must be a non-empty list of times, got shape {times.shape}")
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError("t must be finite and strictly increasing")
    pos = np.asarray(x, dtype=float)
    pos = pos[:, None] if pos.ndim == 1 else pos
    if pos.ndim != 2 or pos.shape[0] != len(times) or pos.shape[1] < 1 or not np.all(np.isfinite(pos)):
        raise ValueError(f"x must be finite, of shape ({len(times)}, n), got {pos.shape}")
    radius = float(radius)
    if not (math.isfinite(radius) and radius >= 0):
        raise ValueError(f"radius must be a non-negative number, got {radius!r}")
    e = np.asarray(tube, dtype=float)
    e = np.full(len(times), float(e)) if e.ndim == 0 else e
    if e.shape != times.shape or not np.all(np.isfinite(e)) or np.any(e < 0):
        raise ValueError(f"tube must be a non-negative number or one per sample ({len(times)})")
    count = len(times) - 1
    h = np.diff(times)
    bounds = [np.zeros(count)] if speed is None and accel is None and stray is None and motion is None else []
    if motion is not None:
        accel = motion.accel if accel is None else np.minimum(_per_interval(accel, count, "accel"), motion.accel)
        v = float(_up(math.sqrt(sum(float(_up(m * m)) for m in motion.v_max))))
        speed = v if speed is None else np.minimum(_per_interval(speed, count, "speed"), v)
    if speed is not None:
        s = _per_interval(speed, count, "speed")
        chord = np.linalg.norm(np.diff(pos, axis=0), axis=1)
        too_fast = chord > _up(s * h) * (1 + 8 * _EPS)
        if np.any(too_fast):
            k = int(np.argmax(too_fast))
            raise ValueError(f"speed: the samples at t = {times[k]:g} and {times[k + 1]:g} are {chord[k]:g} apart, "
                             f"more than the speed bound {s[k]:g} allows")
        with np.errstate(over="ignore", invalid="ignore"):
            bounds.append(np.where(s > 0, _up(_up(s * h) / 2), 0.0))
    if accel is not None:
        a = _per_interval(accel, count, "accel")
        out = np.empty(count)
        for width in np.unique(h):  # one call per distinct spacing (closed-loop samples are uniform)
            for value in np.unique(a[h == width]):
                out[(h == width) & (a == value)] = chord_deviation(value, float(width))
        bounds.append(out)
    if stray is not None:
        bounds.append(_per_interval(stray, count, "stray"))
    return TimedPath(times, pos, np.minimum.reduce(bounds), radius, e, robot)


def trajectory_path(legs: Sequence[tuple], *, radius: float = 0.0, robot: str = "") -> TimedPath:
    """A robot's path through a plan, from its legs' nominal trajectories (the WTS's ``trajectory``).

    Parameters
    ----------
    legs : sequence of (start, Trajectory)
        In time order, each leg's start time (exact or float) and its trajectory (times from 0).
        Between legs the robot rests where the last one ended. Each leg's strays are its
        ``path_deviation`` (None: ``inf``, no claim); where a leg starts at the previous one's end
        time its first sample replaces that last one (with the larger tube), and a jump between
        the two (the docking's residual) is added to the stray of the interval before.
    radius : float
    robot : str

    Returns
    -------
    TimedPath
    """
    t: list = []
    x: list = []
    e: list = []
    stray: list = []
    for start, traj in legs:
        times = np.array([float(Fraction(start) + Fraction(s)) for s in traj.times])
        pos = np.asarray(traj.position, dtype=float).reshape(len(times), -1)
        if t:
            if times[0] < t[-1]:
                raise ValueError(f"the leg starting at {float(start):g} begins before the previous one ends")
            jump = float(np.linalg.norm(pos[0] - x[-1]))
            jump = float(_up(jump)) if jump else 0.0
            if times[0] == t[-1]:
                del t[-1], x[-1]
                stray[-1] = float(_up(stray[-1] + jump)) if jump else stray[-1]
            else:
                stray.append(jump)
        deviation = _INF if traj.path_deviation is None else float(traj.path_deviation)
        tube = np.broadcast_to(np.asarray(traj.tube_radius, dtype=float), times.shape)
        if len(e) == len(t) + 1:  # the joined sample lies in both legs' tubes: the larger holds for both
            tube = np.concatenate(([max(e.pop(), tube[0])], tube[1:]))
        t.extend(times)
        x.extend(pos)
        e.extend(tube)
        stray.extend([deviation] * (len(times) - 1))
    return timed_path(t, x, radius=radius, tube=e, stray=stray if len(t) > 1 else None, robot=robot)


def closest_approach(dp: ArrayLike, dv: ArrayLike, duration: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The closest approach of two points moving at constant velocities: ``min |dp + dv s|`` over ``[0, duration]``.

    Parameters
    ----------
    dp : array_like, shape (..., n)
        The relative position at ``s = 0``.
    dv : array_like, shape (..., n)
        The relative velocity.
    duration : float or array_like, shape (...)
        The length of the time interval (non-negative, finite).

    Returns
    -------
    distance, s : ndarray, shape (...)
        The least distance and the first time ``s`` at which it is attained (``s = 0`` for points
        whose relative velocity is 0).
    """
    dp, dv = np.asarray(dp, dtype=float), np.asarray(dv, dtype=float)
    duration = np.asarray(duration, dtype=float)
    if np.any(~np.isfinite(duration)) or np.any(duration < 0):
        raise ValueError("duration must be finite and non-negative")
    w = dv * duration[..., None]
    distance, s, _ = _segment_approach(dp, dp + w)
    return distance, s * duration


def _segment_approach(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``min |p + (q - p) s|`` over ``s`` in ``[0, 1]``, its least ``s``, and the unclipped minimiser."""
    w = q - p
    ww = np.einsum("...k,...k->...", w, w)
    pw = np.einsum("...k,...k->...", p, w)
    with np.errstate(divide="ignore", invalid="ignore"):
        free = np.where(ww > 0, -pw / ww, 0.0)
    s = np.clip(free, 0.0, 1.0)
    point = np.where((s >= 1.0)[..., None], q, p + s[..., None] * w)
    return np.sqrt(np.einsum("...k,...k->...", point, point)), s, free



class _Bounds(NamedTuple):
    """On a grid of ``M + 1`` nodes: per merged interval and per node, the strays and the tube's least and
    largest (a node's stray is 0 at the path's own samples and where it rests)."""

    stray: np.ndarray
    e_lo: np.ndarray
    e_hi: np.ndarray
    node_stray: np.ndarray
    node_e_lo: np.ndarray
    node_e_hi: np.ndarray

    def plus(self, other: _Bounds) -> _Bounds:
        """Both paths' bounds, summed."""
        return _Bounds(*(x + y for x, y in zip(self, other)))


def _on_grid(p: TimedPath, T: np.ndarray) -> tuple[np.ndarray, _Bounds]:
    """A path read on a grid ``T``: its chord positions at the nodes and its bounds."""
    K, last = len(p.t), len(p.t) - 1
    P = np.column_stack([np.interp(T, p.t, p.x[:, c]) for c in range(p.n)])
    j = np.searchsorted(p.t, T, side="right") - 1         # the last sample at or before each node
    jc = np.clip(j, 0, last)
    node_e = p.tube[jc]                                    # at a sample, and at rest before or after
    if K == 1:
        return P, _Bounds(np.zeros(len(T) - 1), node_e[:-1], node_e[:-1], np.zeros(len(T)), node_e, node_e)
    inside = (j[:-1] >= 0) & (j[:-1] < last)               # a merged interval within a sample interval
    kc = np.clip(j, 0, last - 1)
    e0, e1 = p.tube[kc], p.tube[kc + 1]
    lo, hi = np.minimum(e0, e1), np.maximum(e0, e1)
    between = (j >= 0) & (j < last) & (p.t[jc] != T)       # a node strictly inside a sample interval
    stray = p.stray[kc]
    return P, _Bounds(np.where(inside, stray[:-1], 0.0), np.where(inside, lo[:-1], node_e[:-1]),
                      np.where(inside, hi[:-1], node_e[:-1]), np.where(between, stray, 0.0),
                      np.where(between, lo, node_e), np.where(between, hi, node_e))


def _grid(a: TimedPath, b: TimedPath, lo: float, hi: float) -> np.ndarray:
    """The union of both paths' sample times strictly inside ``(lo, hi)``, with ``lo`` and ``hi``."""
    inner = [p.t[np.searchsorted(p.t, lo, side="right"):np.searchsorted(p.t, hi, side="left")] for p in (a, b)]
    middle = np.union1d(*inner)
    return np.concatenate(([lo], middle, [hi])) if hi > lo else np.array([lo])


class _Profile(NamedTuple):
    """A pair on its merged grid ``T``: the relative chord ``p -> q`` on each interval, its least norm ``d``
    and when, the distances at the nodes, both robots' bounds summed, and the rounding allowances."""

    T: np.ndarray
    p: np.ndarray
    q: np.ndarray
    d: np.ndarray
    when: np.ndarray
    node_d: np.ndarray
    radii: float
    bounds: _Bounds
    slack: np.ndarray
    node_slack: np.ndarray


def _profile(a: TimedPath, b: TimedPath, lo: float, hi: float) -> _Profile:
    if a.n != b.n:
        raise ValueError(f"the paths have positions of different dimensions ({a.n} and {b.n})")
    T = _grid(a, b, lo, hi)
    (Pa, ba), (Pb, bb) = _on_grid(a, T), _on_grid(b, T)
    rel = Pa - Pb
    p, q = rel[:-1], rel[1:]
    d, s, _ = _segment_approach(p, q)
    when = np.where(s >= 1.0, T[1:], T[:-1] + s * (T[1:] - T[:-1]))
    radii = a.radius + b.radius
    both = ba.plus(bb)
    magnitude = sum(np.abs(Pa[:, c]) + np.abs(Pb[:, c]) for c in range(a.n)) + radii
    with np.errstate(invalid="ignore", over="ignore"):
        slack = _allowance(a.n, np.maximum(magnitude[:-1], magnitude[1:]) + both.stray + both.e_hi)
        node_slack = _allowance(a.n, magnitude + both.node_stray + both.node_e_hi)
    return _Profile(T, p, q, d, when, np.sqrt(np.einsum("ik,ik->i", rel, rel)), radii, both, slack, node_slack)



@dataclass(frozen=True)
class Clearance:
    """The least of a clearance over a window, enclosed: ``lower <= min <= upper`` (``-inf``: no claim).

    ``time`` is where the lower bound is least, the chords' closest approach (for piecewise-linear
    paths, where the least is attained).
    """

    lower: float
    upper: float
    time: float


@dataclass(frozen=True)
class PairSeparation:
    """Two robots' least separation over a window: the ``distance`` between their positions, the
    clearance of their balls ``free`` (``d - r_i - r_j``) and of their balls grown by their tubes
    ``tubed`` (``d - r_i - r_j - e_i - e_j``)."""

    distance: Clearance
    free: Clearance
    tubed: Clearance


def _least(lower: np.ndarray, upper: np.ndarray, when: np.ndarray, node_lower: np.ndarray,
           node_upper: np.ndarray, T: np.ndarray, floor: float = -_INF) -> Clearance:
    """The least of the lower bounds (rounded down, no less than ``floor``) and of the upper ones (rounded up)."""
    with np.errstate(invalid="ignore"):
        lows = np.concatenate((lower, node_lower))
        times = np.concatenate((when, T))
        i = int(np.argmin(lows))
        upper_least = min(upper.min(initial=_INF), node_upper.min())
        return Clearance(max(float(_down(lows[i])), floor), float(_up(upper_least)), float(times[i]))


def _separation(f: _Profile) -> PairSeparation:
    """Distance and clearances of a profile; the allowance covers the rounding of each entry."""
    with np.errstate(invalid="ignore", over="ignore"):
        g = f.bounds
        lower, node_lower = f.d - g.stray - f.slack, f.node_d - g.node_stray - f.node_slack
        upper, node_upper = f.d + g.stray + f.slack, f.node_d + g.node_stray + f.node_slack
        distance = _least(lower, upper, f.when, node_lower, node_upper, f.T, floor=0.0)
        r = f.radii
        free = _least(lower - r, upper - r, f.when, node_lower - r, node_upper - r, f.T, floor=-r)
        tubed = _least(lower - r - g.e_hi, upper - r - g.e_lo, f.when, node_lower - r - g.node_e_hi,
                       node_upper - r - g.node_e_lo, f.T)
    return PairSeparation(distance, free, tubed)


def _window(paths: Sequence[TimedPath], window: Optional[tuple]) -> tuple[float, float]:
    if window is None:
        return min(float(p.t[0]) for p in paths), max(float(p.t[-1]) for p in paths)
    lo, hi = float(window[0]), float(window[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"window must be two finite times, the first no later, got {window!r}")
    return lo, hi


def pair_separation(a: TimedPath, b: TimedPath, window: Optional[tuple] = None) -> PairSeparation:
    """The least distance and clearances of two robots over a time window.

    Parameters
    ----------
    a, b : TimedPath
    window : (float, float), optional
        The times to consider (default: from the first sample of either to the last; outside its
        samples a robot rests at its first or last one).

    Returns
    -------
    PairSeparation
    """
    lo, hi = _window((a, b), window)
    return _separation(_profile(a, b, lo, hi))


def _merge(parts: list) -> PairSeparation:
    def best(cs):
        low = min(cs, key=lambda c: c.lower)
        return Clearance(low.lower, min(c.upper for c in cs), low.time)
    return PairSeparation(*(best([getattr(s, k) for s in parts]) for k in ("distance", "free", "tubed")))



@dataclass(frozen=True, eq=False)
class _Blocks:
    """Per robot and block of time, the box of its chords, its largest stray and tube."""

    edges: np.ndarray   # (B + 1,)
    lo: np.ndarray      # (N, B, n)
    hi: np.ndarray
    stray: np.ndarray   # (N, B)
    e_hi: np.ndarray
    radius: np.ndarray  # (N,)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per pair and block, lower bounds on the free and the with-tube clearance, ``(N, N, B)`` each."""
        gap = np.maximum(0.0, np.maximum(self.lo[:, None] - self.hi[None, :], self.lo[None, :] - self.hi[:, None]))
        dist = np.linalg.norm(gap, axis=-1)
        magnitude = np.maximum(np.abs(self.lo), np.abs(self.hi)).sum(axis=-1)
        r = self.radius[:, None] + self.radius[None, :]
        with np.errstate(invalid="ignore", over="ignore"):
            stray = self.stray[:, None] + self.stray[None, :]
            e = self.e_hi[:, None] + self.e_hi[None, :]
            scale = magnitude[:, None] + magnitude[None, :] + stray + e + r[..., None]
            slack = 2 * _allowance(self.lo.shape[-1], scale)
            free = _down(dist - stray - r[..., None] - slack)
            return free, _down(free - e - slack)


def _blocks(paths: Sequence[TimedPath], lo: float, hi: float) -> _Blocks:
    count = max(1, min(4096, max(len(p.t) for p in paths) // BLOCK_SAMPLES))
    edges = np.linspace(lo, hi, count + 1)
    boxes_lo, boxes_hi, strays, tubes = [], [], [], []
    for p in paths:
        T = np.union1d(p.t[(p.t > lo) & (p.t < hi)], edges)
        P, g = _on_grid(p, T)
        starts = np.searchsorted(T[:-1], edges[:-1], side="left")
        boxes_lo.append(np.minimum.reduceat(np.minimum(P[:-1], P[1:]), starts, axis=0))
        boxes_hi.append(np.maximum.reduceat(np.maximum(P[:-1], P[1:]), starts, axis=0))
        strays.append(np.maximum.reduceat(g.stray, starts))
        tubes.append(np.maximum.reduceat(g.e_hi, starts))
    return _Blocks(edges, np.array(boxes_lo), np.array(boxes_hi), np.array(strays), np.array(tubes),
                   np.array([p.radius for p in paths]))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The maximal runs ``[i, j)`` of True in ``mask``."""
    padded = np.concatenate(([False], mask, [False]))
    change = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(change[::2].tolist(), change[1::2].tolist()))


@dataclass(frozen=True)
class TeamClearance:
    """A team's least clearance: the pair (indices ``i < j`` and robot ids) whose lower bound is least,
    that bound and where, and the least upper bound over all pairs."""

    pair: tuple[int, int]
    robots: tuple[str, str]
    lower: float
    upper: float
    time: float


@dataclass(frozen=True)
class TeamSeparation:
    """A team's least separation: without tubes (``free``) and with them (``tubed``), each with its pair.

    ``pairs`` maps each pair checked in full to its :class:`PairSeparation` (a pruned pair is left
    out: it cannot hold the least).
    """

    free: TeamClearance
    tubed: TeamClearance
    pairs: dict


def _check_team(paths: Sequence[TimedPath]) -> None:
    if len(paths) < 2:
        raise ValueError(f"a team needs at least two paths, got {len(paths)}")
    if len({p.n for p in paths}) != 1:
        raise ValueError("the paths have positions of different dimensions")


def team_separation(paths: Sequence[TimedPath], window: Optional[tuple] = None, *,
                    prune: bool = True) -> TeamSeparation:
    """The least clearance between any two robots of a team, with and without tubes.

    Parameters
    ----------
    paths : sequence of TimedPath
        At least two, of one dimension.
    window : (float, float), optional
        Default: from the first sample of any robot to the last.
    prune : bool
        Check in full only the blocks of time where a pair's boxes may come closer than the least
        found so far (the result is the same either way).

    Returns
    -------
    TeamSeparation
    """
    _check_team(paths)
    lo, hi = _window(paths, window)
    pairs = list(combinations(range(len(paths)), 2))
    done: dict = {}
    if not prune or hi <= lo:
        done = {(i, j): pair_separation(paths[i], paths[j], (lo, hi)) for i, j in pairs}
    else:
        blocks = _blocks(paths, lo, hi)
        free_lb, tubed_lb = blocks.bounds()
        pairs.sort(key=lambda ij: float(tubed_lb[ij].min()))
        best_free = best_tubed = _INF
        for i, j in pairs:
            need = (free_lb[i, j] < best_free) | (tubed_lb[i, j] < best_tubed)
            parts = [pair_separation(paths[i], paths[j], (float(blocks.edges[s]), float(blocks.edges[e])))
                     for s, e in _runs(need)]
            if parts:
                done[i, j] = sep = _merge(parts)
                best_free, best_tubed = min(best_free, sep.free.upper), min(best_tubed, sep.tubed.upper)

    def team(kind: str) -> TeamClearance:
        i, j = min(done, key=lambda ij: getattr(done[ij], kind).lower)
        c = getattr(done[i, j], kind)
        return TeamClearance((i, j), (paths[i].robot, paths[j].robot), c.lower,
                             min(getattr(s, kind).upper for s in done.values()), c.time)

    return TeamSeparation(team("free"), team("tubed"), done)



@dataclass(frozen=True)
class Conflict:
    """A time interval ``[start, end]`` on which two robots' balls grown by their tubes may overlap.

    ``pair`` are the robots' indices (``i < j``), ``robots`` their ids; outside a pair's conflicts
    its with-tube clearance is proven at least ``-tolerance``; ``clearance`` is the least lower
    bound in the interval, at ``time``.
    """

    pair: tuple[int, int]
    robots: tuple[str, str]
    start: float
    end: float
    clearance: float
    time: float


def _conflicts(f: _Profile, tolerance: float) -> list[tuple[float, float, float, float]]:
    """The maximal time intervals of a profile where the with-tube lower bound is below ``-tolerance``."""
    with np.errstate(invalid="ignore", over="ignore"):
        g = f.bounds
        reach = f.radii + g.e_hi + g.stray + f.slack - tolerance  # conflict where the chord distance < reach
        lower = f.d - reach
        node_lower = f.node_d - f.radii - g.node_e_hi - g.node_stray - f.node_slack
    flagged = np.flatnonzero(lower < 0)
    if len(f.T) == 1:
        return [(f.T[0], f.T[0], float(node_lower[0]), f.T[0])] if node_lower[0] < -tolerance else []
    if not len(flagged):
        return []
    p, q = f.p[flagged], f.q[flagged]
    _, s, free = _segment_approach(p, q)
    w = q - p
    ww = np.einsum("ik,ik->i", w, w)
    perp = np.linalg.norm(p + free[:, None] * w, axis=1)
    rho = reach[flagged]
    with np.errstate(divide="ignore", invalid="ignore"):
        half = np.where(ww > 0, np.sqrt(np.maximum(rho * rho - perp * perp, 0.0) / ww), _INF)
    pad = 16 * _EPS * (1 + np.abs(free) + np.where(np.isfinite(half), half, 0.0))
    s0, s1 = np.clip(free - half - pad, 0.0, 1.0), np.clip(free + half + pad, 0.0, 1.0)
    empty = s0 > s1
    s0, s1 = np.where(empty, s, s0), np.where(empty, s, s1)
    t0, t1 = f.T[flagged], f.T[flagged + 1]
    start = np.where(s0 <= 0, t0, t0 + s0 * (t1 - t0))
    end = np.where(s1 >= 1, t1, t0 + s1 * (t1 - t0))
    joined = np.zeros(len(flagged), bool)
    joined[1:] = (flagged[1:] == flagged[:-1] + 1) & (s1[:-1] >= 1) & (s0[1:] <= 0)
    group = np.cumsum(~joined) - 1
    out = []
    for label in range(int(group[-1]) + 1):
        members = np.flatnonzero(group == label)
        k = members[int(np.argmin(lower[flagged[members]]))]
        out.append((float(start[members[0]]), float(end[members[-1]]), float(lower[flagged[k]]) - tolerance,
                    float(f.when[flagged[k]])))
    return out


def pair_conflicts(a: TimedPath, b: TimedPath, window: Optional[tuple] = None,
                   tolerance: float = GEOMETRY_TOL) -> list[tuple[float, float, float, float]]:
    """Every maximal time interval on which two robots' with-tube clearance may be below ``-tolerance``.

    Its ends are where the chords come within reach, from the closed form.

    Parameters
    ----------
    a, b : TimedPath
    window : (float, float), optional
    tolerance : float
        A lower bound of ``-tolerance`` still counts as clear (default: the room
        :data:`~tubeplan.core.tolerances.GEOMETRY_TOL` every clearance test leaves for rounding;
        0 for the strict test).

    Returns
    -------
    list of (start, end, clearance, time)
        In time order: each interval, the least lower bound of the with-tube clearance in it and
        where that is.
    """
    lo, hi = _window((a, b), window)
    return _conflicts(_profile(a, b, lo, hi), float(tolerance))


def team_conflicts(paths: Sequence[TimedPath], window: Optional[tuple] = None,
                   tolerance: float = GEOMETRY_TOL, *, first: bool = False) -> list[Conflict]:
    """The first conflict of every pair of robots that has one, earliest first.

    Parameters
    ----------
    paths : sequence of TimedPath
    window : (float, float), optional
    tolerance : float
        As in :func:`pair_conflicts`.
    first : bool
        Only the earliest conflict of the team (ties: the lower pair); pairs are not checked past it.

    Returns
    -------
    list of Conflict
        Sorted by start, then by pair.
    """
    _check_team(paths)
    lo, hi = _window(paths, window)
    tolerance = float(tolerance)
    pairs = list(combinations(range(len(paths)), 2))
    found: list[Conflict] = []
    if hi <= lo:
        spans = {ij: [(lo, hi)] for ij in pairs}
    else:
        blocks = _blocks(paths, lo, hi)
        _, tubed_lb = blocks.bounds()
        edges = blocks.edges
        spans = {(i, j): [(float(edges[s]), float(edges[e])) for s, e in _runs(tubed_lb[i, j] < -tolerance)]
                 for i, j in pairs}
    horizon = _INF
    for i, j in pairs:
        for start, end in spans[i, j]:
            if start > horizon:
                break
            hits = _conflicts(_profile(paths[i], paths[j], start, end), tolerance)
            if hits:
                t0, t1, c, t = hits[0]
                found.append(Conflict((i, j), (paths[i].robot, paths[j].robot), t0, t1, c, t))
                if first:
                    horizon = min(horizon, t0)
                break
    found.sort(key=lambda c: (c.start, c.pair))
    return found[:1] if first else found


def first_conflict(paths: Sequence[TimedPath], window: Optional[tuple] = None,
                   tolerance: float = GEOMETRY_TOL) -> Optional[Conflict]:
    """The earliest conflict of a team, or None when every pair is clear (:func:`team_conflicts` with ``first``)."""
    found = team_conflicts(paths, window, tolerance, first=True)
    return found[0] if found else None
