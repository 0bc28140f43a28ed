"""The weighted transition system: states with labels, initial states and timed transitions.

This is what ``abstract`` produces and ``synth`` searches; its file format is read and written by
:mod:`tubeplan.model.formats`. Durations are exact :class:`fractions.Fraction` values.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from typing import Optional

from tubeplan.core.decimals import decimal_number

__all__ = ["WTS_FORMAT", "State", "Transition", "WTS"]

WTS_FORMAT = "tubeplan-wts/1"


@dataclass(frozen=True)
class State:
    id: str
    labels: frozenset
    center: Optional[tuple] = None
    radius: Optional[float] = None


@dataclass(frozen=True)
class Transition:
    source: str
    target: str
    duration: Fraction
    stats: dict = field(default_factory=dict, compare=False, hash=False)


@dataclass(frozen=True)
class WTS:
    """A weighted transition system: states with labels, initial states, timed transitions."""

    states: tuple
    initial: tuple
    transitions: tuple
    rejected: tuple = ()
    mission: Optional[dict] = field(default=None, compare=False, hash=False)
    tube: Optional[dict] = field(default=None, compare=False, hash=False)
    generator: Optional[dict] = field(default=None, compare=False, hash=False)
    #: how ``abstract`` made it: the FHOCP's settings, the abstraction's, and run statistics
    nmpc: Optional[dict] = field(default=None, compare=False, hash=False)
    abstraction: Optional[dict] = field(default=None, compare=False, hash=False)
    stats: Optional[dict] = field(default=None, compare=False, hash=False)
    sha256: Optional[str] = field(default=None, compare=False, hash=False)
    #: the file name and JSON text the WTS was read from, to locate later findings (see :func:`where`)
    source: Optional[str] = field(default=None, compare=False, hash=False, repr=False)
    text: Optional[str] = field(default=None, compare=False, hash=False, repr=False)

    def state(self, sid: str) -> State:
        for s in self.states:
            if s.id == sid:
                return s
        raise KeyError(sid)

    def labels(self, sid: str) -> frozenset:
        return self.state(sid).labels

    def successors(self, sid: str) -> list:
        return [t for t in self.transitions if t.source == sid]

    @property
    def specification(self) -> Optional[str]:
        return (self.mission or {}).get("specification")

    @property
    def time_margin(self) -> Fraction:
        """The mission's ``planning.time_margin`` (0 when it has none)."""
        value = (self.mission or {}).get("time_margin")
        return Fraction(str(value)) if isinstance(value, (int, float)) and not isinstance(value, bool) else Fraction(0)

    def to_dict(self) -> dict:
        """The WTS file's content (docs/formats.md), ready for :func:`tubeplan.model.formats.dumps`."""
        out = {
            "format": WTS_FORMAT,
            "states": [
                {k: v for k, v in (("id", s.id), ("labels", sorted(s.labels)),
                                   ("center", list(s.center) if s.center else None), ("radius", s.radius))
                 if v is not None}
                for s in self.states
            ],
            "initial": list(self.initial),
            "transitions": [
                {"source": t.source, "target": t.target, "duration": decimal_number(t.duration),
                 **({"stats": t.stats} if t.stats else {})}
                for t in self.transitions
            ],
            "rejected": [dict(r) for r in self.rejected],
        }
        for key in ("mission", "tube", "nmpc", "abstraction", "generator", "stats"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        return out
