"""Interval arithmetic with outward rounding: the :class:`Interval` and the operations on it.

A robust tube is certified by LMIs at the vertices of a box that contains every value the
Jacobian ``df/d(chi, v, u)`` takes on the domain. Sampling cannot give such a box; interval
arithmetic can. This module is the arithmetic, vectorised over sub-boxes with numpy;
:mod:`tubeplan.control.autodiff` differentiates an expression in it and
:mod:`tubeplan.control.enclosure` encloses an expression and the Jacobian over a box.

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
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike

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


_ONE = Interval.point(1.0)
