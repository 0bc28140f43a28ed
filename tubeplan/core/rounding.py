"""Measured numbers as a report holds them: rounded to a number of decimals, null where not finite.

A report gives each measurement (a clearance, a deviation, a slack, a time of the replay) to a
fixed number of decimals, so that reading it does not suggest more precision than the
simulation has; JSON holds no infinity or NaN, so a value that is not finite becomes null.
"""
from __future__ import annotations

import math
from typing import Optional

__all__ = ["rounded"]


def rounded(x, digits: int = 4) -> Optional[float]:
    """``x`` rounded to ``digits`` decimals; None for a missing, infinite or NaN value."""
    if x is None:
        return None
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None
