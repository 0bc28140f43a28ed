"""Rigorous interval enclosures of the Jacobians of the dynamics ``v' = f(chi, v, u)``.

A robust tube is certified by LMIs at the vertices of a box that contains every value the
Jacobian ``df/d(chi, v, u)`` takes on the domain. Sampling cannot give such a box; this module
computes one by interval arithmetic, vectorised over sub-boxes with numpy.

What is enclosed
----------------
The real-number function that the expression denotes, with its numbers and ``pi`` taken as the
doubles CasADi uses (``Num.value`` and ``math.pi``). Every operation returns an interval that
contains the exact real result for all real arguments in its argument intervals; by induction on
the tree (the *inclusion property*), the interval of the whole expression over a box contains
every value of the function on that box. Since a double rounded to nearest from a real lies
between the two doubles that bracket that real, CasADi's own floating-point evaluation of the
same tree lies inside the enclosure too (up to the accuracy of the library functions below).

Rounding
--------
- ``+ - * /`` and ``sqrt`` are correctly rounded in IEEE 754: the exact result lies within one ulp
  of the computed one, so moving the end by one ulp (``np.nextafter``) encloses it. The end is
  moved only when, and only in the direction where, the operation was inexact: the sign of the
  exact rounding error comes from error-free transformations (Knuth's TwoSum; Dekker's product
  with Veltkamp's splitting; the remainder ``a - q b`` of a quotient and ``a - r^2`` of a square
  root, exact by Sterbenz's lemma). So exact results stay exact (``-1 + 1 = 0``, not
  ``-5e-324``, and ``sqrt(x + 1)`` at ``x = -1`` is defined), and an inexact one gets the two
  doubles around it. Where a transformation could overflow or underflow (magnitudes above
  ``2^995``, products below ``2^-900``), both ends move by one ulp regardless.
- Integer powers ``x^k`` are computed by repeated squaring of ``|x|``, each product rounded down
  (lower end) or up (upper end) as above, so they rely only on IEEE multiplication.
- ``exp log sin cos tan tanh atan2`` and ``pow`` with a non-integer exponent come from numpy's
  elementwise functions (glibc's libm, or numpy's SIMD implementations on some CPUs). Their ends
  are widened by :data:`LIBM_ULPS` = 4 ulps each side. This assumes those functions are accurate
  to within a few ulps, as glibc documents for its libm and as numpy's own accuracy tests require
  of its SIMD versions (at most 2 ulps for float64). Ranges are then clipped to what the function
  can take (``exp >= 0``, ``|sin| <= 1``, ``|atan2| <= pi``), which never loses an exact value.
- ``sin``/``cos`` use the endpoints plus every maximum and minimum point ``phase + 2 k pi`` that
  the interval may contain; "may" is decided with a margin of 1e-8 periods, far more than the
  rounding error of locating them for ``|x| <= 1e6`` (beyond that the range is ``[-1, 1]``).
  ``tan`` is monotone between its poles ``pi/2 + k pi``; an interval that may reach one is
  undefined.
- ``atan2(y, x)`` on a box that neither contains the origin nor meets the negative x axis is
  continuous, and the box lies in an open half-plane, so the angle along any segment of it is
  monotone and its extremes are at the four corners. Otherwise the range is ``[-pi, pi]``.

Undefined and unbounded
-----------------------
Each :class:`Interval` entry carries an ``undefined`` flag ("the function may be undefined
somewhere on this sub-box"); undefined entries are always ``[-inf, inf]`` and every operation
propagates the flag, so that an undefined part can never come out finite again (``sin`` or
``tanh`` of an undefined interval is undefined, not ``[-1, 1]``). Undefined are: ``log`` of an
interval reaching 0 or below (not just unbounded below: else ``exp(log(x))`` on ``[0, 1]`` would
come out finite although it is undefined at 0), ``sqrt`` of one reaching below 0, division by an
interval containing 0 (so negative integer powers of it), ``x^p`` with non-integer ``p`` (or an
integer beyond ``2^53``) and ``x`` reaching below 0, or 0 with ``p < 0``, ``tan`` at a pole, and,
conservatively, IEEE NaN results (``inf - inf``, ``0 * inf``). Infinite ends that are not
undefined mean only "no finite bound" (an overflow, or an unbounded domain).

Derivatives
-----------
Forward-mode automatic differentiation over the tree (:func:`evaluate`): each node gets its value
interval and one gradient interval per name it depends on; a name it does not depend on has
derivative exactly 0 and no entry, and a name's derivative with respect to itself is exactly
``[1, 1]``. Sum, product, quotient and chain rules are applied with interval arithmetic, so the
gradient intervals enclose the derivatives at every point of the box. ``abs``, ``min`` and
``max`` are only Lipschitz; at their kinks they use Clarke's generalised gradient (``[-1, 1]``
times the argument's gradient; the componentwise hull of the two arguments' gradients), whose
convex hull keeps the mean-value inclusion ``f(b) - f(a) in J (b - a)`` valid. ``atan2`` jumps
across its branch cut, where no mean-value inclusion holds, so its derivatives there are
undefined. The derivative of ``sqrt`` (and of ``x^p``, ``p < 1``) at 0 and of ``log`` at 0 are
undefined too.

Each gradient entry also records the names it depends on (``d(x^2 + y^2)/dx = 2x`` depends on x
only). :func:`enclose` uses this: it first subdivides the box along every name the expression
uses, then once more for every gradient entry along only the names that entry uses, with the
whole budget, and keeps the intersection of the two enclosures (both contain every true value,
so their intersection does). The subdivision covers the box exactly: adjacent pieces share
their end points, and the outermost ends are the box's own.

:func:`jacobian_enclosure` applies this to each ``f_i`` of a mission's :class:`Dynamics`; a row
whose ``f_i`` may be undefined somewhere on the domain is unbounded in every entry, since no
tube can be certified for it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, NamedTuple, Optional, Union

import numpy as np
from numpy.typing import ArrayLike

from tubeplan.model.expr import CONSTANTS, BinOp, Call, Expr, Name, Neg, Num, free_names, parse_expr

__all__ = [
    "LIBM_ULPS",
    "Interval",
    "exp",
    "log",
    "sqrt",
    "sin",
    "cos",
    "tan",
    "tanh",
    "fabs",
    "fmin",
    "fmax",
    "atan2",
    "power",
    "Dual",
    "evaluate",
    "ExpressionEnclosure",
    "enclose",
    "Enclosure",
    "UnboundedEntry",
    "jacobian_enclosure",
    "entry_name",
    "column_names",
]

#: Ulps by which the ends of a library function's result are widened on each side.
LIBM_ULPS = 4

_INF = math.inf
_TWO_PI = 2.0 * math.pi
#: Margin, in periods, within which an extremum or pole counts as inside an interval.
_PHASE_MARGIN = 1e-8
#: Beyond this magnitude trigonometric ranges are not located: sin and cos give [-1, 1].
_LARGE_ANGLE = 1e6
#: Largest integer exponent computed by repeated squaring.
_MAX_INT_EXPONENT = 2 ** 53


# ------------------------------------------------------------------------------------------------
# Rounding helpers


def _down(a, ulps: int = 1):
    for _ in range(ulps):
        a = np.nextafter(a, -_INF)
    return a


def _up(a, ulps: int = 1):
    for _ in range(ulps):
        a = np.nextafter(a, _INF)
    return a


_SPLITTER = 134217729.0  # 2^27 + 1, Veltkamp's constant for doubles
_EFT_MAX = 2.0 ** 995  # no overflow in splitting
_EFT_MIN = 2.0 ** -900  # no underflow in the partial products


def _sum_error(a, b, s):
    """The exact ``a + b - s`` for ``s = fl(a + b)`` (TwoSum); not finite on overflow."""
    bb = s - a
    return (a - (s - bb)) + (b - bb)


def _split(a):
    c = _SPLITTER * a
    high = c - (c - a)
    return high, a - high


def _product_error(a, b, p):
    """The exact ``a * b - p`` for ``p = fl(a * b)`` (Dekker), when :func:`_product_safe`."""
    ah, al = _split(a)
    bh, bl = _split(b)
    return ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _product_safe(a, b, p):
    small = (np.abs(p) >= _EFT_MIN) | (a == 0) | (b == 0)
    return np.isfinite(p) & (np.abs(a) <= _EFT_MAX) & (np.abs(b) <= _EFT_MAX) & small


def _lower(result, error, safe):
    """A double ``<= result + error`` (the exact value): ``result`` itself unless it rounded up."""
    keep = safe & np.isfinite(error) & (error >= 0)
    return np.where(keep, result, _down(result))


def _upper(result, error, safe):
    """A double ``>= result + error``: ``result`` itself unless it rounded down."""
    keep = safe & np.isfinite(error) & (error <= 0)
    return np.where(keep, result, _up(result))


def _sum_bounds(a, b):
    s = a + b
    error = _sum_error(a, b, s)
    safe = np.isfinite(s)
    return _lower(s, error, safe), _upper(s, error, safe)


def _product_bounds(a, b):
    p = a * b
    error = _product_error(a, b, p)
    safe = _product_safe(a, b, p)
    return _lower(p, error, safe), _upper(p, error, safe)


def _quotient_bounds(a, b):
    q = a / b
    p = q * b
    # sign(a/b - q) = sign(a - q b) sign(b) and a - q b = (a - p) - e exactly, a - p exact
    error = ((a - p) - _product_error(q, b, p)) * np.sign(b)
    safe = (np.isfinite(q) & np.isfinite(p) & (np.abs(q) <= _EFT_MAX) & (np.abs(b) <= _EFT_MAX)
            & ((np.abs(a) >= 2.0 * _EFT_MIN) | (a == 0)))
    return _lower(q, error, safe), _upper(q, error, safe)


def _sqrt_bounds(a):
    r = np.sqrt(a)
    p = r * r
    error = (a - p) - _product_error(r, r, p)  # sign(sqrt(a) - r) = sign(a - r^2)
    safe = np.isfinite(r) & (r <= _EFT_MAX) & ((a >= 2.0 * _EFT_MIN) | (a == 0))
    return np.maximum(_lower(r, error, safe), 0.0), _upper(r, error, safe)


def _quiet(function):
    """Run ``function`` with numpy's floating-point warnings off: infinities and NaNs are handled."""

    def wrapper(*args, **kwargs):
        with np.errstate(all="ignore"):
            return function(*args, **kwargs)

    wrapper.__name__ = function.__name__
    wrapper.__qualname__ = function.__qualname__
    wrapper.__doc__ = function.__doc__
    return wrapper


# ------------------------------------------------------------------------------------------------
# Intervals


@dataclass(frozen=True, eq=False)
class Interval:
    """Intervals ``[lo, hi]``, one per entry of the numpy arrays ``lo`` and ``hi`` (one per sub-box).

    ``undefined`` flags entries on which the function may be undefined; those are always
    ``[-inf, inf]``. Constant parts of an expression are 0-d arrays and broadcast against the
    sub-boxes. The arrays are read-only.
    """

    lo: np.ndarray
    hi: np.ndarray
    undefined: np.ndarray

    def __init__(self, lo: ArrayLike, hi: ArrayLike, undefined: Optional[ArrayLike] = None) -> None:
        """``undefined`` None: defined everywhere; the arguments broadcast against each other."""
        lo = np.array(lo, dtype=float)
        hi = np.array(hi, dtype=float)
        undefined = np.zeros((), dtype=bool) if undefined is None else np.array(undefined, dtype=bool)
        lo, hi, undefined = np.broadcast_arrays(lo, hi, undefined)
        undefined = np.array(undefined | np.isnan(lo) | np.isnan(hi))
        lo = np.array(np.where(undefined, -_INF, lo))
        hi = np.array(np.where(undefined, _INF, hi))
        if np.any(lo > hi):
            raise ValueError("an interval needs lo <= hi")
        for name, array in (("lo", lo), ("hi", hi), ("undefined", undefined)):
            array.flags.writeable = False
            object.__setattr__(self, name, array)

    @classmethod
    def _raw(cls, lo, hi, undefined) -> "Interval":
        """An interval from fresh arrays with the invariants already established (no copies)."""
        self = object.__new__(cls)
        for name, array in (("lo", lo), ("hi", hi), ("undefined", undefined)):
            array = np.asarray(array)
            array.flags.writeable = False
            object.__setattr__(self, name, array)
        return self

    @classmethod
    def point(cls, value) -> "Interval":
        """The degenerate interval ``[value, value]`` (a constant)."""
        return cls(value, value)

    @classmethod
    def unbounded(cls, shape=()) -> "Interval":
        """``[-inf, inf]``, defined (a real number about which nothing is known)."""
        return cls(np.full(shape, -_INF), np.full(shape, _INF))

    @property
    def shape(self) -> tuple:
        return self.lo.shape

    @property
    def finite(self) -> np.ndarray:
        """Entrywise: both ends finite (undefined entries are not)."""
        return np.isfinite(self.lo) & np.isfinite(self.hi)

    @property
    def all_finite(self) -> bool:
        return bool(np.all(self.finite))

    @property
    def width(self) -> np.ndarray:
        return self.hi - self.lo

    @property
    def is_point(self) -> np.ndarray:
        """Entrywise: ``lo == hi`` (a value known exactly)."""
        return (self.lo == self.hi) & ~self.undefined

    def hull(self) -> "Interval":
        """The smallest single interval containing every entry (0-d)."""
        undefined = bool(np.any(self.undefined))
        if undefined or self.lo.size == 0:
            return Interval(-_INF, _INF, undefined)
        return Interval._raw(np.array(self.lo.min()), np.array(self.hi.max()), np.array(False))

    def contains(self, x, atol: float = 0.0) -> np.ndarray:
        """Entrywise: ``lo - atol <= x <= hi + atol`` (False for NaN ``x``)."""
        x = np.asarray(x, dtype=float)
        return (self.lo - atol <= x) & (x <= self.hi + atol)

    def __repr__(self) -> str:
        if self.lo.ndim == 0:
            flag = ", undefined" if self.undefined else ""
            return f"Interval({float(self.lo)!r}, {float(self.hi)!r}{flag})"
        return f"Interval(shape={self.shape}, lo={self.lo!r}, hi={self.hi!r})"

    # -- arithmetic ----------------------------------------------------------------------------

    def __neg__(self) -> "Interval":
        return Interval._raw(-self.hi, -self.lo, self.undefined)

    def __add__(self, other):
        return _add(self, _as_interval(other))

    def __radd__(self, other):
        return _add(_as_interval(other), self)

    def __sub__(self, other):
        return _add(self, -_as_interval(other))

    def __rsub__(self, other):
        return _add(_as_interval(other), -self)

    def __mul__(self, other):
        return _mul(self, _as_interval(other))

    def __rmul__(self, other):
        return _mul(_as_interval(other), self)

    def __truediv__(self, other):
        return _div(self, _as_interval(other))

    def __rtruediv__(self, other):
        return _div(_as_interval(other), self)

    def __pow__(self, other):
        return power(self, other)


def _as_interval(x) -> Interval:
    return x if isinstance(x, Interval) else Interval.point(x)


def _result(lo, hi, *inputs: Interval, undefined=None) -> Interval:
    """The interval ``[lo, hi]`` made undefined where an input is, where ``undefined`` says, or NaN."""
    bad = np.isnan(lo) | np.isnan(hi)
    for x in inputs:
        bad = bad | x.undefined
    if undefined is not None:
        bad = bad | undefined
    lo, hi, bad = np.broadcast_arrays(lo, hi, bad)
    if bad.any():
        lo = np.where(bad, -_INF, lo)
        hi = np.where(bad, _INF, hi)
    return Interval._raw(np.array(lo), np.array(hi), np.array(bad))


@_quiet
def _add(a: Interval, b: Interval) -> Interval:
    return _result(_sum_bounds(a.lo, b.lo)[0], _sum_bounds(a.hi, b.hi)[1], a, b)


def _unit(x: Interval) -> Optional[float]:
    """+1.0 or -1.0 when ``x`` is that scalar point exactly (multiplication by it is exact)."""
    if x.lo.ndim == 0 and not x.undefined and x.lo == x.hi and x.lo in (1.0, -1.0):
        return float(x.lo)
    return None


def _extremes(bounds, a: Interval, b: Interval):
    """The least lower and greatest upper bound of ``bounds`` over the four corners."""
    corners = [bounds(x, y) for x in (a.lo, a.hi) for y in (b.lo, b.hi)]
    lo = np.minimum(np.minimum(corners[0][0], corners[1][0]), np.minimum(corners[2][0], corners[3][0]))
    hi = np.maximum(np.maximum(corners[0][1], corners[1][1]), np.maximum(corners[2][1], corners[3][1]))
    return lo, hi


@_quiet
def _mul(a: Interval, b: Interval) -> Interval:
    for unit, other in ((_unit(a), b), (_unit(b), a)):
        if unit == 1.0:
            return other
        if unit == -1.0:
            return -other
    return _result(*_extremes(_product_bounds, a, b), a, b)


@_quiet
def _div(a: Interval, b: Interval) -> Interval:
    if _unit(b) == 1.0:
        return a
    zero = (b.lo <= 0) & (b.hi >= 0)
    return _result(*_extremes(_quotient_bounds, a, b), a, b, undefined=zero)


# -- powers ----------------------------------------------------------------------------------


def _pow_nonneg(a, k: int, end: int):
    """A lower (``end`` 0) or upper (``end`` 1) bound of ``a^k`` for ``a >= 0``, by repeated squaring.

    Each product is rounded towards that end; as all factors are ``>= 0`` the bounds compose.
    """
    result = None
    base = a
    while True:
        if k & 1:
            result = base if result is None else np.maximum(_product_bounds(result, base)[end], 0.0)
        k >>= 1
        if not k:
            return result
        base = np.maximum(_product_bounds(base, base)[end], 0.0)


def _integer_exponent(e: Interval) -> Optional[int]:
    """``k`` when ``e`` is the scalar constant integer ``k`` (small enough to square), else None."""
    if e.lo.ndim != 0 or e.undefined or e.lo != e.hi or not np.isfinite(e.lo):
        return None
    value = float(e.lo)
    if value != math.floor(value) or abs(value) > _MAX_INT_EXPONENT:
        return None
    return int(value)


@_quiet
def _ipow(x: Interval, k: int) -> Interval:
    """``x^k`` for a constant integer ``k``: even powers are ``>= 0``, negative ones of reciprocals."""
    if k == 0:
        return _result(np.ones_like(x.lo), np.ones_like(x.hi), x)
    if k < 0:  # (1/x)^|k| rather than 1/x^|k|, which would call an underflow to 0 undefined
        return _ipow(_div(_ONE, x), -k)
    if k == 1:
        return x
    if k % 2 == 0:
        mig = np.where(x.lo > 0, x.lo, np.where(x.hi < 0, -x.hi, 0.0))
        mag = np.maximum(np.abs(x.lo), np.abs(x.hi))
        return _result(_pow_nonneg(mig, k, 0), _pow_nonneg(mag, k, 1), x)
    lo = np.where(x.lo >= 0, _pow_nonneg(np.abs(x.lo), k, 0), -_pow_nonneg(np.abs(x.lo), k, 1))
    hi = np.where(x.hi >= 0, _pow_nonneg(np.abs(x.hi), k, 1), -_pow_nonneg(np.abs(x.hi), k, 0))
    return _result(lo, hi, x)


@_quiet
def _rpow(x: Interval, y: Interval) -> Interval:
    """``x^y`` for ``x >= 0`` from the four corners (``x^y`` is monotone in each argument there).

    Undefined where ``x`` reaches below 0, or reaches 0 while ``y`` reaches below 0.
    """
    corners = (np.power(x.lo, y.lo), np.power(x.lo, y.hi), np.power(x.hi, y.lo),
               np.power(x.hi, y.hi))
    lo = np.minimum(np.minimum(corners[0], corners[1]), np.minimum(corners[2], corners[3]))
    hi = np.maximum(np.maximum(corners[0], corners[1]), np.maximum(corners[2], corners[3]))
    lo = np.maximum(_down(lo, LIBM_ULPS), 0.0)
    hi = _up(hi, LIBM_ULPS)
    undefined = (x.lo < 0) | ((x.lo <= 0) & (y.lo < 0))
    return _result(lo, hi, x, y, undefined=undefined)


def power(x, y) -> Interval:
    """``x^y``: by repeated squaring for a constant integer ``y``, else for ``x >= 0`` only."""
    x, y = _as_interval(x), _as_interval(y)
    k = _integer_exponent(y)
    if k is not None:
        return _ipow(x, k)
    return _rpow(x, y)


# -- library functions -----------------------------------------------------------------------


@_quiet
def exp(x) -> Interval:
    """``exp``: increasing, ``>= 0``."""
    x = _as_interval(x)
    return _result(np.maximum(_down(np.exp(x.lo), LIBM_ULPS), 0.0), _up(np.exp(x.hi), LIBM_ULPS), x)


@_quiet
def log(x) -> Interval:
    """``log``: increasing; undefined if ``x`` reaches 0 or below (``log 0`` is not a real number)."""
    x = _as_interval(x)
    lo = _down(np.log(x.lo), LIBM_ULPS)
    hi = _up(np.log(x.hi), LIBM_ULPS)
    return _result(lo, hi, x, undefined=x.lo <= 0)


@_quiet
def sqrt(x) -> Interval:
    """``sqrt``: correctly rounded, so at most one ulp; undefined if ``x`` reaches below 0."""
    x = _as_interval(x)
    return _result(_sqrt_bounds(x.lo)[0], _sqrt_bounds(x.hi)[1], x, undefined=x.lo < 0)


def _may_contain(a, b, phase: float, period: float):
    """Whether ``[a, b]`` may contain a point ``phase + k * period`` (true when within the margin)."""
    ta = (a - phase) / period
    tb = (b - phase) / period
    return np.ceil(ta - _PHASE_MARGIN) <= tb + _PHASE_MARGIN


def _trig(x: Interval, function, max_phase: float, min_phase: float) -> Interval:
    a, b = x.lo, x.hi
    fa, fb = function(a), function(b)
    lo = _down(np.minimum(fa, fb), LIBM_ULPS)
    hi = _up(np.maximum(fa, fb), LIBM_ULPS)
    whole = (~np.isfinite(a) | ~np.isfinite(b) | (b - a >= _TWO_PI) | (np.abs(a) > _LARGE_ANGLE)
             | (np.abs(b) > _LARGE_ANGLE))
    hi = np.where(whole | _may_contain(a, b, max_phase, _TWO_PI), 1.0, np.minimum(hi, 1.0))
    lo = np.where(whole | _may_contain(a, b, min_phase, _TWO_PI), -1.0, np.maximum(lo, -1.0))
    return _result(lo, hi, x)


@_quiet
def sin(x) -> Interval:
    """``sin``: endpoints, plus 1 and -1 when a maximum or minimum point may lie inside."""
    return _trig(_as_interval(x), np.sin, math.pi / 2, -math.pi / 2)


@_quiet
def cos(x) -> Interval:
    """``cos``: endpoints, plus 1 and -1 when a maximum or minimum point may lie inside."""
    return _trig(_as_interval(x), np.cos, 0.0, math.pi)


@_quiet
def tan(x) -> Interval:
    """``tan``: increasing between poles; undefined on an interval that may reach a pole."""
    x = _as_interval(x)
    a, b = x.lo, x.hi
    pole = (~np.isfinite(a) | ~np.isfinite(b) | (b - a >= math.pi) | (np.abs(a) > _LARGE_ANGLE)
            | (np.abs(b) > _LARGE_ANGLE) | _may_contain(a, b, math.pi / 2, math.pi))
    return _result(_down(np.tan(a), LIBM_ULPS), _up(np.tan(b), LIBM_ULPS), x, undefined=pole)


@_quiet
def tanh(x) -> Interval:
    """``tanh``: increasing, within ``[-1, 1]``."""
    x = _as_interval(x)
    lo = np.maximum(_down(np.tanh(x.lo), LIBM_ULPS), -1.0)
    hi = np.minimum(_up(np.tanh(x.hi), LIBM_ULPS), 1.0)
    return _result(lo, hi, x)


def fabs(x) -> Interval:
    """``|x|``, exactly."""
    x = _as_interval(x)
    lo = np.where(x.lo >= 0, x.lo, np.where(x.hi <= 0, -x.hi, 0.0))
    hi = np.maximum(np.abs(x.lo), np.abs(x.hi))
    return _result(lo, hi, x)


def fmin(x, y) -> Interval:
    """``min(x, y)``, exactly."""
    x, y = _as_interval(x), _as_interval(y)
    return _result(np.minimum(x.lo, y.lo), np.minimum(x.hi, y.hi), x, y)


def fmax(x, y) -> Interval:
    """``max(x, y)``, exactly."""
    x, y = _as_interval(x), _as_interval(y)
    return _result(np.maximum(x.lo, y.lo), np.maximum(x.hi, y.hi), x, y)


#: The upper end of ``atan2``'s range, real pi rounded up and widened.
_PI_HI = float(_up(np.float64(math.pi), LIBM_ULPS))


def _atan2_cut(y: Interval, x: Interval):
    """Where the box of ``(y, x)`` contains the origin or meets the negative x axis."""
    y_zero = (y.lo <= 0) & (y.hi >= 0)
    return y_zero & (x.lo <= 0) & ((x.hi >= 0) | (x.lo < 0))


@_quiet
def atan2(y, x) -> Interval:
    """``atan2(y, x)``: extremes at the corners, or ``[-pi, pi]`` at the origin or the cut."""
    y, x = _as_interval(y), _as_interval(x)
    corners = (np.arctan2(y.lo, x.lo), np.arctan2(y.lo, x.hi), np.arctan2(y.hi, x.lo),
               np.arctan2(y.hi, x.hi))
    lo = np.minimum(np.minimum(corners[0], corners[1]), np.minimum(corners[2], corners[3]))
    hi = np.maximum(np.maximum(corners[0], corners[1]), np.maximum(corners[2], corners[3]))
    unbounded = ~(np.isfinite(y.lo) & np.isfinite(y.hi) & np.isfinite(x.lo) & np.isfinite(x.hi))
    whole = _atan2_cut(y, x) | unbounded
    lo = np.where(whole, -_PI_HI, np.maximum(_down(lo, LIBM_ULPS), -_PI_HI))
    hi = np.where(whole, _PI_HI, np.minimum(_up(hi, LIBM_ULPS), _PI_HI))
    return _result(lo, hi, x, y)


def _undefined_where(x: Interval, where) -> Interval:
    return _result(x.lo, x.hi, x, undefined=where)


_ONE = Interval.point(1.0)
_MINUS_ONE = Interval.point(-1.0)
_HALF = Interval.point(0.5)
_ZERO = Interval.point(0.0)


# ------------------------------------------------------------------------------------------------
# Forward-mode interval automatic differentiation


@dataclass(frozen=True, eq=False)
class Dual:
    """A node's value and gradient over the sub-boxes.

    ``grad`` has one interval per name the value depends on (any other derivative is exactly 0);
    ``gdeps[name]`` are the names that gradient entry depends on. ``why`` / ``grad_why[name]`` say,
    in a few words, why the value / an entry is not finite (None when it is).
    """

    value: Interval
    grad: Mapping[str, Interval]
    gdeps: Mapping[str, frozenset]
    why: Optional[str] = None
    grad_why: Mapping[str, str] = field(default_factory=dict)

    @property
    def deps(self) -> frozenset:
        """The names the value depends on."""
        return frozenset(self.grad)


def _first(reasons, fallback: str) -> str:
    return next((r for r in reasons if r), fallback)


def _why(result: Interval, children, message: str) -> Optional[str]:
    """None when ``result`` is finite; else the first child's reason, or ``message`` (this node's)."""
    if result.all_finite:
        return None
    return _first((c.why for c in children), message)


def _chain(terms, message: str):
    """The gradient ``sum_t coef_t * d(child_t)``; ``coef`` None means exactly 1.

    ``terms`` are ``(coef, coef_deps, coef_why, child)``. Returns ``grad, gdeps, grad_why``.
    """
    names: list[str] = []
    for _, _, _, child in terms:
        names.extend(n for n in child.grad if n not in names)
    grad, gdeps, whys = {}, {}, {}
    for name in names:
        total: Optional[Interval] = None
        deps: set[str] = set()
        reasons: list[Optional[str]] = []
        for coef, coef_deps, coef_why, child in terms:
            g = child.grad.get(name)
            if g is None:
                continue
            part = g if coef is None else coef * g
            total = part if total is None else total + part
            deps |= child.gdeps[name]
            reasons.append(child.grad_why.get(name))
            if coef is not None:
                deps |= coef_deps
                reasons.append(coef_why)
        assert total is not None  # the name comes from some term's gradient
        grad[name], gdeps[name] = total, frozenset(deps)
        if not total.all_finite:
            whys[name] = _first(reasons, message)
    return grad, gdeps, whys


def _node(value: Interval, children, terms, value_message: str, grad_message: str) -> Dual:
    grad, gdeps, whys = _chain(terms, grad_message)
    return Dual(value, grad, gdeps, _why(value, children, value_message), whys)


def _term(coef: Interval, children, coef_message: str, child: Dual):
    """A chain-rule term whose coefficient is computed from the values of ``children``."""
    deps = frozenset().union(*(c.deps for c in children))
    return coef, deps, _why(coef, children, coef_message), child


def _unary(node: Call, a: Dual, value: Interval, coef: Interval, value_message: str,
           coef_message: str) -> Dual:
    where = f" (column {node.column})"
    return _node(value, (a,), [_term(coef, (a,), coef_message + where, a)], value_message + where,
                 f"{node.function} overflows{where}")


def _abs(node: Call, a: Dual) -> Dual:
    """``|a|`` with the Clarke gradient: the sign of ``a``, ``[-1, 1]`` where it may be 0."""
    value = fabs(a.value)
    pos, neg = a.value.lo > 0, a.value.hi < 0
    grad, gdeps, whys = {}, {}, {}
    for name, g in a.grad.items():
        m = np.maximum(np.abs(g.lo), np.abs(g.hi))
        lo = np.where(pos, g.lo, np.where(neg, -g.hi, -m))
        hi = np.where(pos, g.hi, np.where(neg, -g.lo, m))
        grad[name] = _result(lo, hi, g, a.value)
        gdeps[name] = a.gdeps[name] | a.deps
        if not grad[name].all_finite:
            whys[name] = _first((a.grad_why.get(name), a.why), f"abs overflows (column {node.column})")
    return Dual(value, grad, gdeps, _why(value, (a,), f"abs (column {node.column})"), whys)


def _minmax(node: Call, a: Dual, b: Dual) -> Dual:
    """``min``/``max`` with the Clarke gradient: the active argument's, or the hull of both's."""
    is_min = node.function == "min"
    value = fmin(a.value, b.value) if is_min else fmax(a.value, b.value)
    if is_min:
        only_a, only_b = a.value.hi < b.value.lo, b.value.hi < a.value.lo
    else:
        only_a, only_b = a.value.lo > b.value.hi, b.value.lo > a.value.hi
    grad, gdeps, whys = {}, {}, {}
    for name in list(a.grad) + [n for n in b.grad if n not in a.grad]:
        ga, gb = a.grad.get(name, _ZERO), b.grad.get(name, _ZERO)
        lo = np.where(only_a, ga.lo, np.where(only_b, gb.lo, np.minimum(ga.lo, gb.lo)))
        hi = np.where(only_a, ga.hi, np.where(only_b, gb.hi, np.maximum(ga.hi, gb.hi)))
        grad[name] = _result(lo, hi, ga, gb, a.value, b.value)
        gdeps[name] = a.gdeps.get(name, frozenset()) | b.gdeps.get(name, frozenset()) | a.deps | b.deps
        if not grad[name].all_finite:
            whys[name] = _first((a.grad_why.get(name), b.grad_why.get(name), a.why, b.why),
                                f"{node.function} overflows (column {node.column})")
    why = _why(value, (a, b), f"{node.function} (column {node.column})")
    return Dual(value, grad, gdeps, why, whys)


def _atan2(node: Call, y: Dual, x: Dual) -> Dual:
    """``atan2(y, x)``: d = (x dy - y dx) / (x^2 + y^2); undefined at the origin and across the cut."""
    where = f" (column {node.column})"
    value = atan2(y.value, x.value)
    whole = _atan2_cut(y.value, x.value)
    r2 = _ipow(x.value, 2) + _ipow(y.value, 2)
    coef_y = _undefined_where(x.value / r2, whole)
    coef_x = _undefined_where(-(y.value / r2), whole)
    message = "atan2 at the origin or across its branch cut (x < 0, y = 0)" + where
    terms = [_term(coef_y, (y, x), message, y), _term(coef_x, (y, x), message, x)]
    return _node(value, (y, x), terms, "atan2" + where, "atan2 overflows" + where)


def _call(node: Call, env) -> Dual:
    args = [_ad(a, env) for a in node.args]
    name = node.function
    if name == "abs":
        return _abs(node, args[0])
    if name in ("min", "max"):
        return _minmax(node, args[0], args[1])
    if name == "atan2":
        return _atan2(node, args[0], args[1])
    a = args[0]
    x = a.value
    if name == "exp":
        v = exp(x)
        return _unary(node, a, v, v, "exp overflows", "exp overflows")
    if name == "log":
        return _unary(node, a, log(x), _ONE / x, "log of an interval reaching 0 or below",
                      "log'(x) = 1/x is unbounded: x reaches 0")
    if name == "sqrt":
        v = sqrt(x)
        return _unary(node, a, v, _HALF / v, "sqrt of an interval reaching below 0",
                      "sqrt'(x) = 1/(2 sqrt(x)) is unbounded: x reaches 0")
    if name == "sin":
        return _unary(node, a, sin(x), cos(x), "sin", "sin' = cos")
    if name == "cos":
        return _unary(node, a, cos(x), -sin(x), "cos", "cos' = -sin")
    if name == "tan":
        v = tan(x)
        return _unary(node, a, v, _ONE + _ipow(v, 2), "tan of an interval that may reach a pole",
                      "tan' = 1 + tan^2 at a pole")
    if name == "tanh":
        v = tanh(x)
        s = _ONE - _ipow(v, 2)  # sech^2, in (0, 1]
        coef = _result(np.maximum(s.lo, 0.0), np.minimum(s.hi, 1.0), s)
        return _unary(node, a, v, coef, "tanh", "tanh'")
    raise ValueError(f"unknown function {name!r}")


def _power(node: BinOp, a: Dual, b: Dual) -> Dual:
    where = f" (column {node.column})"
    x = a.value
    if not b.grad:  # a constant exponent
        e = b.value
        k = _integer_exponent(e)
        if k == 1:
            return a
        if k == 0:
            value = _ipow(x, 0)
            return Dual(value, {}, {}, _why(value, (a,), "x^0" + where))
        if k is not None:
            value = _ipow(x, k)
            coef = Interval.point(float(k)) * _ipow(x, k - 1)
            message = ("negative power of an interval containing 0" if k < 0
                       else "integer power overflows")
        else:
            value = _rpow(x, e)
            coef = e * _rpow(x, e - _ONE)
            message = "non-integer power of an interval reaching below 0 (or 0, exponent < 0)"
        derivative = "derivative of x^p unbounded at x = 0 (p < 1)"
        return _node(value, (a, b), [_term(coef, (a, b), derivative + where, a)], message + where,
                     "power overflows" + where)
    value = _rpow(x, b.value)
    message = "x^y with x reaching 0 or below" + where
    terms = [_term(b.value * _rpow(x, b.value - _ONE), (a, b), message, a),
             _term(value * log(x), (a, b), message, b)]
    return _node(value, (a, b), terms, message, "power overflows" + where)


def _ad(node: Expr, env: Mapping[str, Interval]) -> Dual:
    if isinstance(node, Num):
        return Dual(Interval.point(node.value), {}, {})
    if isinstance(node, Name):
        if node.id in env:
            return Dual(env[node.id], {node.id: _ONE}, {node.id: frozenset()},
                        _why(env[node.id], (), f"{node.id} is unbounded"))
        if node.id in CONSTANTS:
            return Dual(Interval.point(CONSTANTS[node.id]), {}, {})
        raise KeyError(node.id)
    if isinstance(node, Neg):
        a = _ad(node.operand, env)
        return Dual(-a.value, {n: -g for n, g in a.grad.items()}, a.gdeps, a.why, a.grad_why)
    if isinstance(node, Call):
        return _call(node, env)
    a, b = _ad(node.left, env), _ad(node.right, env)
    where = f" (column {node.column})"
    if node.op == "+":
        return _node(a.value + b.value, (a, b), [(None, frozenset(), None, a),
                                                 (None, frozenset(), None, b)],
                     "sum overflows" + where, "sum overflows" + where)
    if node.op == "-":
        return _node(a.value - b.value, (a, b), [(None, frozenset(), None, a),
                                                 (_MINUS_ONE, frozenset(), None, b)],
                     "difference overflows" + where, "difference overflows" + where)
    if node.op == "*":
        terms = [_term(b.value, (b,), "product overflows" + where, a),
                 _term(a.value, (a,), "product overflows" + where, b)]
        return _node(a.value * b.value, (a, b), terms, "product overflows" + where,
                     "product overflows" + where)
    if node.op == "/":
        message = "division by an interval containing 0" + where
        value = a.value / b.value
        inverse = _ONE / b.value
        terms = [_term(inverse, (b,), message, a), _term(-(value * inverse), (a, b), message, b)]
        return _node(value, (a, b), terms, message, "quotient overflows" + where)
    if node.op == "^":
        return _power(node, a, b)
    raise ValueError(f"unknown operator {node.op!r}")


def evaluate(tree: Expr, env: Mapping[str, Interval]) -> Dual:
    """The value and gradient intervals of ``tree`` with each name bound to an :class:`Interval`.

    Gradients are with respect to the names of ``env``; ``pi`` is the double ``math.pi`` unless
    bound. Raises ``KeyError`` for a name neither bound nor a constant.
    """
    with np.errstate(all="ignore"):
        return _ad(tree, env)


# ------------------------------------------------------------------------------------------------
# Enclosures over a box, by uniform subdivision


def _pieces(budget: int, d: int) -> int:
    """The largest ``m >= 1`` with ``m ** d <= budget``."""
    if d == 0:
        return 1
    m = max(1, int(round(budget ** (1.0 / d))))
    while m > 1 and m ** d > budget:
        m -= 1
    while (m + 1) ** d <= budget:
        m += 1
    return m


def _edges(lo: float, hi: float, m: int) -> np.ndarray:
    """``m + 1`` nondecreasing points from exactly ``lo`` to exactly ``hi``."""
    edges = np.linspace(lo, hi, m + 1)
    edges[0], edges[-1] = lo, hi
    return np.maximum.accumulate(edges)


def _splittable(box: Mapping[str, tuple], name: str) -> bool:
    lo, hi = box[name]
    return math.isfinite(lo) and math.isfinite(hi) and hi > lo


def _subdivided(box: Mapping[str, tuple], split, budget: int):
    """The sub-boxes of ``box`` cutting each name of ``split`` into equal pieces: ``(env, count)``.

    Names not split are bound to their whole range (0-d). Adjacent pieces share their ends, so
    the sub-boxes cover the box exactly.
    """
    split = [n for n in split if _splittable(box, n)]
    m = _pieces(budget, len(split))
    env = {name: Interval(*box[name]) for name in box}
    if not split:
        return env, 1
    index = np.indices((m,) * len(split)).reshape(len(split), -1)
    for k, name in enumerate(split):
        edges = _edges(float(box[name][0]), float(box[name][1]), m)
        env[name] = Interval(edges[index[k]], edges[index[k] + 1])
    return env, m ** len(split)


def _count(x: Interval) -> str:
    bad = int(np.count_nonzero(~x.finite))
    total = int(x.lo.size)
    return f"(not finite on {bad} of {total} sub-boxes)" if total > 1 else ""


def _with_count(reason: str, x: Interval) -> str:
    count = _count(x)
    return f"{reason} {count}" if count else reason


@dataclass(frozen=True)
class ExpressionEnclosure:
    """The enclosure of one expression and its gradient over a box.

    ``value`` and each ``gradient[name]`` are ``(lo, hi)`` floats; a name the expression does not
    use has no entry (its derivative is exactly 0). ``undefined`` says the expression may be
    undefined somewhere on the box; then every gradient entry is ``(-inf, inf)``. ``reasons`` gives
    a short reason for the value (key None) and each entry that is not finite. ``boxes`` counts
    the sub-boxes evaluated over all passes.
    """

    value: tuple
    gradient: Mapping[str, tuple]
    undefined: bool
    boxes: int
    reasons: Mapping = field(default_factory=dict)

    @property
    def finite(self) -> bool:
        ends = list(self.value) + [e for pair in self.gradient.values() for e in pair]
        return all(math.isfinite(e) for e in ends)


def _check_box(box: Mapping[str, tuple]) -> dict:
    checked = {}
    for name, pair in box.items():
        lo, hi = (float(e) for e in pair)
        if math.isnan(lo) or math.isnan(hi) or lo > hi:
            raise ValueError(f"the range of {name!r} must have lower <= upper, got [{lo}, {hi}]")
        checked[name] = (lo, hi)
    return checked


def enclose(expression: Union[str, Expr], box: Mapping[str, tuple],
            budget: int = 4096) -> ExpressionEnclosure:
    """Enclose ``expression`` and its gradient over ``box`` (name -> ``(lower, upper)``).

    The names the expression uses are subdivided uniformly into ``m`` pieces each with
    ``m ** (number of names) <= budget``; then each gradient entry is enclosed again with the
    whole budget spent on the names it depends on, and the two enclosures are intersected.
    """
    if not isinstance(budget, (int, np.integer)) or isinstance(budget, bool) or budget < 1:
        raise ValueError(f"budget must be a positive integer, got {budget!r}")
    tree = parse_expr(expression) if isinstance(expression, str) else expression
    box = _check_box(box)
    used = list(free_names(tree))
    missing = [n for n in used if n not in box]
    if missing:
        raise ValueError(f"no range given for {', '.join(map(repr, missing))}")
    with np.errstate(all="ignore"):
        env, boxes = _subdivided(box, used, budget)
        main = _ad(tree, env)
        value = main.value.hull()
        reasons: dict[Optional[str], str] = {}
        if not value.all_finite:
            reasons[None] = _with_count(main.why or "unbounded", main.value)
        undefined = bool(np.any(main.value.undefined))
        if undefined:
            cause = reasons[None]
            gradient = {n: (-_INF, _INF) for n in main.grad}
            reasons.update({n: f"the expression may be undefined: {cause}" for n in main.grad})
            return ExpressionEnclosure((-_INF, _INF), gradient, True, boxes, reasons)
        hulls = {n: g.hull() for n, g in main.grad.items()}
        whys = {n: _with_count(main.grad_why.get(n) or "unbounded", g)
                for n, g in main.grad.items() if not hulls[n].all_finite}
        full = frozenset(n for n in used if _splittable(box, n))
        passes: dict[frozenset[str], list[str]] = {}
        for name, deps in main.gdeps.items():
            deps = frozenset(d for d in deps if d in full)
            if deps and deps != full:
                passes.setdefault(deps, []).append(name)
        for deps, names in passes.items():
            sub_env, count = _subdivided(box, sorted(deps), budget)
            boxes += count
            sub = _ad(tree, sub_env)
            for name in names:  # both enclose every value of the entry: so does their intersection
                g = sub.grad[name]
                h, old = g.hull(), hulls[name]
                hulls[name] = Interval(max(float(h.lo), float(old.lo)), min(float(h.hi), float(old.hi)))
                if hulls[name].all_finite:
                    whys.pop(name, None)
                elif not h.all_finite:
                    whys[name] = _with_count(sub.grad_why.get(name) or "unbounded", g)
        reasons.update(whys)
    gradient = {n: (float(h.lo), float(h.hi)) for n, h in hulls.items()}
    return ExpressionEnclosure((float(value.lo), float(value.hi)), gradient, False, boxes, reasons)


# ------------------------------------------------------------------------------------------------
# The Jacobian of the dynamics


class UnboundedEntry(NamedTuple):
    """A Jacobian entry ``(i, j)`` that is not finite, and why in a few words."""

    i: int
    j: int
    reason: str


@dataclass(frozen=True)
class Enclosure:
    """A box ``lo <= J <= hi`` containing the Jacobian ``J = df/d(chi, v, u)`` on the domain.

    ``lower``/``upper`` is the domain (3n numbers each, order chi, v, u); ``lo``/``hi`` are n rows
    of 3n floats, columns chi (n), v (n), u (n). An entry that is exactly constant on the domain
    (one ``f_i`` does not use, or uses linearly, such as 0 and 1) is the point ``[c, c]``.
    ``values`` are the ``(lo, hi)`` enclosures of the ``f_i``; ``boxes`` the sub-boxes evaluated;
    ``reasons`` ``((i, j), text)`` pairs for entries that are not finite.
    """

    lower: tuple
    upper: tuple
    lo: tuple
    hi: tuple
    boxes: int
    values: tuple = ()
    reasons: tuple = ()

    @property
    def finite(self) -> bool:
        """Whether every entry is finite (then the LMIs at the vertices can certify a tube)."""
        return bool(np.all(np.isfinite(np.array(self.lo))) and np.all(np.isfinite(np.array(self.hi))))

    @property
    def widths(self) -> tuple:
        """``hi - lo`` per entry, as n rows of 3n floats."""
        return tuple(tuple(h - l for l, h in zip(lo_row, hi_row))
                     for lo_row, hi_row in zip(self.lo, self.hi))

    def contains(self, J, atol: float = 0.0) -> bool:
        """Whether the n x 3n matrix ``J`` lies in the box (each entry within ``atol``)."""
        J = np.asarray(J, dtype=float)
        lo, hi = np.array(self.lo, dtype=float), np.array(self.hi, dtype=float)
        if J.shape != lo.shape:
            raise ValueError(f"J must have shape {lo.shape}, got {J.shape}")
        return bool(np.all((lo - atol <= J) & (J <= hi + atol)))

    def unbounded_entries(self) -> tuple:
        """The entries that are not finite, each as ``UnboundedEntry(i, j, reason)``."""
        reasons = dict(self.reasons)
        found = []
        for i, (lo_row, hi_row) in enumerate(zip(self.lo, self.hi)):
            for j, (lo, hi) in enumerate(zip(lo_row, hi_row)):
                if not (math.isfinite(lo) and math.isfinite(hi)):
                    found.append(UnboundedEntry(i, j, reasons.get((i, j), "unbounded")))
        return tuple(found)


def column_names(dynamics) -> tuple:
    """The names of the Jacobian's columns: position, velocity, input."""
    return tuple(dynamics.position) + tuple(dynamics.velocity) + tuple(dynamics.input)


def entry_name(dynamics, i: int, j: int) -> str:
    """Entry ``(i, j)`` for humans, ``d(v2')/d(y)``: ``f_i`` is the derivative of velocity ``i``."""
    return f"d({dynamics.velocity[i]}')/d({column_names(dynamics)[j]})"


def jacobian_enclosure(dynamics, lower, upper, budget: int = 4096) -> Enclosure:
    """Enclose ``df/d(chi, v, u)`` over the box ``lower <= (chi, v, u) <= upper``.

    Each ``f_i`` is enclosed by :func:`enclose` with ``budget`` sub-boxes per pass over the
    variables it uses. A row whose ``f_i`` may be undefined somewhere is unbounded throughout.
    """
    names = column_names(dynamics)
    n = len(dynamics.position)
    if not (len(dynamics.velocity) == len(dynamics.input) == len(dynamics.f_text) == n):
        raise ValueError("position, velocity, input and f must have the same length")
    if len(set(names)) != len(names):
        raise ValueError(f"the coordinate names must be distinct, got {names}")
    lower = tuple(float(e) for e in lower)
    upper = tuple(float(e) for e in upper)
    if len(lower) != 3 * n or len(upper) != 3 * n:
        raise ValueError(f"lower and upper need {3 * n} numbers (chi, v, u), got {len(lower)} and "
                         f"{len(upper)}")
    box = dict(zip(names, zip(lower, upper)))
    lo_rows, hi_rows, values, reasons = [], [], [], []
    boxes = 0
    for i, text in enumerate(dynamics.f_text):
        tree = parse_expr(text)
        unknown = [name for name in free_names(tree) if name not in box and name not in CONSTANTS]
        if unknown:
            raise ValueError(f"f[{i}] = {text!r} uses {', '.join(map(repr, unknown))}, which is not "
                             "a position, velocity or input")
        result = enclose(tree, box, budget)
        boxes += result.boxes
        values.append(result.value)
        lo_row, hi_row = [], []
        for j, name in enumerate(names):
            lo, hi = result.gradient.get(name, (0.0, 0.0))
            if result.undefined:
                lo, hi = -_INF, _INF
            lo_row.append(lo)
            hi_row.append(hi)
            if not (math.isfinite(lo) and math.isfinite(hi)):
                why = result.reasons.get(name) or result.reasons.get(None) or "unbounded"
                if result.undefined and name not in result.gradient:
                    why = f"the expression may be undefined: {result.reasons.get(None)}"
                reasons.append(((i, j), f"{dynamics.velocity[i]}' = {text}: {why}"))
        lo_rows.append(tuple(lo_row))
        hi_rows.append(tuple(hi_row))
    return Enclosure(lower, upper, tuple(lo_rows), tuple(hi_rows), boxes, tuple(values),
                     tuple(reasons))
