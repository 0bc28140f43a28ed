"""A timed run in lasso form: a prefix, then a cycle repeated forever, each position with its time.

``synth`` produces one, ``evaluate`` and ``execute`` judge one; its file format is read and written
by :mod:`tubeplan.model.formats`. Times are exact :class:`fractions.Fraction` values.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from typing import Optional

__all__ = ["RunStep", "Run"]


@dataclass(frozen=True)
class RunStep:
    state: str
    time: Fraction
    labels: frozenset


@dataclass(frozen=True)
class Run:
    """A lasso timed run: ``prefix`` then ``cycle`` repeated, repetition m shifted by m * period."""

    satisfiable: bool
    prefix: tuple = ()
    cycle: tuple = ()
    period: Fraction = Fraction(0)  # 0 when there is no run
    formula: Optional[str] = None
    reason: Optional[str] = None
    extra: dict = field(default_factory=dict, compare=False, hash=False)
    #: the file name and JSON text the run was read from, to locate later findings (see :func:`where`)
    source: Optional[str] = field(default=None, compare=False, hash=False, repr=False)
    text: Optional[str] = field(default=None, compare=False, hash=False, repr=False)
    #: memo of computations on this run (the evaluator's tables), kept with the run and gone with it
    memo: dict = field(default_factory=dict, init=False, compare=False, hash=False, repr=False)

    def position(self, i: int) -> tuple:
        """The ``i``-th position of the infinite run as ``(state, time, labels)``."""
        step, m = self._step(i)
        return step.state, step.time + m * self.period, step.labels

    def time(self, i: int) -> Fraction:
        """The time of the ``i``-th position of the infinite run."""
        step, m = self._step(i)
        return step.time + m * self.period

    def _step(self, i: int) -> tuple:
        """The step the ``i``-th position repeats, and in which repetition of the cycle (0 in the prefix)."""
        if i < len(self.prefix):
            return self.prefix[i], 0
        m, j = divmod(i - len(self.prefix), len(self.cycle))
        return self.cycle[j], m
