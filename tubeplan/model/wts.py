"""The weighted transition system: states with labels, initial states and timed transitions.

This is what ``abstract`` produces and ``synth`` searches; its file format is read and written by
:mod:`tubeplan.model.formats`. Durations are exact :class:`fractions.Fraction` values.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Optional, Union

from tubeplan.core.decimals import decimal_number

__all__ = ["WTS_FORMAT", "TRAJECTORY_DECIMALS", "State", "Trajectory", "Transition", "WTS", "earliest_arrival"]

WTS_FORMAT = "tubeplan-wts/1"

#: Decimals a trajectory's positions and velocities are written with: each within ``5e-10`` of the
#: computed value (``Trajectory.path_deviation`` allows for it).
TRAJECTORY_DECIMALS = 9


@dataclass(frozen=True)
class State:
    id: str
    labels: frozenset
    center: Optional[tuple] = None
    radius: Optional[float] = None


@dataclass(frozen=True)
class Trajectory:
    """A transition's nominal trajectory on the sampling grid, and the position tube around it.

    ``times`` run from 0 to the transition's duration (exact); ``position`` and ``velocity`` hold the
    nominal state at each. ``tube_radius`` is the radius of the position tube, one number for the
    whole transition or one per sample. ``path_deviation`` bounds how far the continuous nominal path
    lies from the segment between two consecutive samples as written (None: no bound is claimed).
    """

    times: tuple
    position: tuple
    velocity: tuple
    tube_radius: Union[float, tuple]
    path_deviation: Optional[float] = None

    def to_dict(self) -> dict:
        """The ``trajectory`` entry of a transition in the WTS file (docs/formats.md)."""
        def rows(values):
            return [[round(float(x), TRAJECTORY_DECIMALS) + 0.0 for x in p] for p in values]  # + 0.0: no -0.0

        radius = self.tube_radius
        return {"times": [decimal_number(t) for t in self.times], "position": rows(self.position),
                "velocity": rows(self.velocity),
                "tube_radius": list(radius) if isinstance(radius, tuple) else radius,
                "path_deviation": self.path_deviation}


@dataclass(frozen=True)
class Transition:
    source: str
    target: str
    duration: Fraction
    stats: dict = field(default_factory=dict, compare=False, hash=False)
    #: the nominal trajectory and its tube (``abstract --trajectories``); synth ignores it
    trajectory: Optional[Trajectory] = field(default=None, compare=False, hash=False)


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
                 **({"stats": t.stats} if t.stats else {}),
                 **({"trajectory": t.trajectory.to_dict()} if t.trajectory is not None else {})}
                for t in self.transitions
            ],
            "rejected": [dict(r) for r in self.rejected],
        }
        for key in ("mission", "tube", "nmpc", "abstraction", "generator", "stats"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        return out


def earliest_arrival(wts: WTS, label: str) -> Optional[Fraction]:
    """The earliest time at which some run of ``wts`` is at a state labelled ``label`` (None: never).

    Dijkstra from the initial states (time 0) over the transitions' durations.
    """
    succ: dict = {}
    for t in wts.transitions:
        succ.setdefault(t.source, []).append((t.target, Fraction(t.duration)))
    labelled = {s.id for s in wts.states if label in s.labels}
    best: dict = {sid: Fraction(0) for sid in wts.initial}
    heap = [(Fraction(0), sid) for sid in sorted(wts.initial)]
    while heap:
        time_, sid = heapq.heappop(heap)
        if time_ > best.get(sid, time_):
            continue
        if sid in labelled:
            return time_
        for nxt, duration in succ.get(sid, ()):
            arrival = time_ + duration
            if arrival < best.get(nxt, arrival + 1):
                best[nxt] = arrival
                heapq.heappush(heap, (arrival, nxt))
    return None
