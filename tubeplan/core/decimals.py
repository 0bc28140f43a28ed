"""Exact decimal numbers: the shortest decimal of a fraction, and the JSON number that prints as it.

Times, durations and bounds are exact :class:`fractions.Fraction` values throughout tubeplan; they
meet text in two places, MITL formulas and JSON files, and both write them through this module so
that a number is printed one way everywhere.
"""
from __future__ import annotations

import math
from fractions import Fraction
from typing import Optional

from tubeplan.core.errors import FormatError

__all__ = ["format_number", "decimal_number", "finite_or_none", "rounded", "format_vector"]


def format_number(x: Fraction) -> str:
    """The shortest exact decimal of ``x`` (``Fraction(3, 2)`` -> ``"1.5"``).

    Only numbers with a finite decimal expansion (denominator of the form ``2^a 5^b``) have
    one; the grammar reads only decimals, so any other bound raises :class:`ValueError`.
    """
    x = Fraction(x)
    if x.denominator == 1:
        return str(x.numerator)
    d, twos, fives = x.denominator, 0, 0
    while d % 2 == 0:
        d, twos = d // 2, twos + 1
    while d % 5 == 0:
        d, fives = d // 5, fives + 1
    if d != 1:
        raise ValueError(f"{x} has no exact decimal form, so it cannot be written in MITL text")
    digits = max(twos, fives)
    scaled = abs(x.numerator) * 10**digits // x.denominator
    whole, frac = divmod(scaled, 10**digits)
    sign = "-" if x < 0 else ""
    return f"{sign}{whole}.{str(frac).rjust(digits, '0').rstrip('0')}"


def decimal_number(x) -> float | int:
    """An exact decimal (Fraction) as the JSON number that prints as that decimal.

    Python prints a float as the shortest decimal that reads back to it, so a decimal with up to
    15 significant digits comes back unchanged; anything else is refused rather than rounded,
    with a :class:`FormatError` (exit status 2): such a number cannot be written exactly.
    """
    if isinstance(x, (int,)) and not isinstance(x, bool):
        return x
    x = Fraction(x)
    if x.denominator == 1:
        return int(x)
    try:
        f = float(x)
    except OverflowError:  # beyond the largest float
        f = math.inf
    if not math.isfinite(f) or Fraction(repr(f)) != x:
        try:
            text = format_number(x)
        except ValueError:
            text = str(x)
        raise FormatError(f"{text} cannot be written as a JSON number without rounding "
                          f"(more than 15 significant digits)")
    return f


def finite_or_none(x) -> Optional[float]:
    """A float for a JSON file: ``None`` (null) for a missing, infinite or NaN value, which JSON cannot hold."""
    return None if x is None or not math.isfinite(x) else float(x)


def rounded(x, digits: int = 4) -> Optional[float]:
    """``x`` rounded to ``digits`` decimals, as a report gives a measurement (a clearance, a deviation,
    a time of the replay): no more precision than the simulation has; None where not finite."""
    if x is None:
        return None
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def format_vector(x, digits: Optional[int] = None) -> str:
    """``(1.5, -2)`` for messages: each entry ``%g``, or to ``digits`` significant digits."""
    spec = "g" if digits is None else f".{digits}g"
    return "(" + ", ".join(f"{float(c):{spec}}" for c in x) + ")"
