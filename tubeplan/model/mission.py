"""The mission's data types: the frozen dataclasses a mission file is read into (docs/mission.md).

A :class:`Mission` holds the workspace, the robot, its dynamics and constraints, the tube, NMPC and
abstraction settings, the regions and the specification, each as
:mod:`tubeplan.model.missionfile` read and validated it, with the key paths' line and column for
locating later findings. Whether a mission is *feasible* is decided by :mod:`tubeplan.stages.check`.

The dataclasses hold only strings, numbers and tuples so that a mission pickles to worker
processes; CasADi functions of the dynamics are built on demand and cached per process.
"""
from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Final, Optional, Union

import casadi
import numpy as np

from tubeplan.core.casadi_calls import deferred_sigint
from tubeplan.core.errors import MissionError
from tubeplan.model import mitl
from tubeplan.model.expr import compile_expr, parse_expr
from tubeplan.model.validation import parent

__all__ = [
    "Box",
    "Region",
    "Robot",
    "Dynamics",
    "NmpcSettings",
    "TubeSettings",
    "Auto",
    "AUTO",
    "Matrix",
    "Bounds",
    "Abstraction",
    "Located",
    "Mission",
    "MissionWarning",
    "DEFAULT_MAX_TRANSITION_TIME",
    "SOLVERS",
    "lambda_min",
]

DEFAULT_MAX_TRANSITION_TIME = 30.0
#: The FHOCP solvers a mission may name (``auto``: fatrop, IPOPT when it fails).
SOLVERS = ("auto", "ipopt", "fatrop")

Vector = tuple  # tuple[float, ...]
#: A matrix as a tuple of rows.
Matrix = tuple[tuple[float, ...], ...]


class Auto(str, enum.Enum):
    """The value ``auto`` of a setting the planner chooses itself (tube ``k``/``rho``, ``nmpc.P``).

    Its one member :data:`AUTO` stands in the setting's place (test it with ``is AUTO``). It is the
    string ``"auto"`` as well: it compares, hashes, prints and serialises to JSON as that string, so
    reports, hashes and outputs show ``auto`` exactly as the mission file writes it.
    """

    AUTO = "auto"

    def __str__(self) -> str:
        return str.__str__(self)

    def __format__(self, spec: str) -> str:
        return format(str.__str__(self), spec)

    def __hash__(self) -> int:
        return str.__hash__(self)


#: The setting is ``auto``: see :class:`Auto`.
AUTO: Final = Auto.AUTO


@dataclass(frozen=True)
class Box:
    """The axis-aligned box ``lower <= x <= upper``; empty when some ``lower > upper``."""

    lower: Vector
    upper: Vector

    @property
    def empty(self) -> bool:
        return any(lo > hi for lo, hi in zip(self.lower, self.upper))

    def contains(self, point, margin: float = 0.0) -> bool:
        """Whether the ball of radius ``margin`` around ``point`` lies in the box."""
        return all(lo + margin <= p <= hi - margin for p, lo, hi in zip(point, self.lower, self.upper))

    def shrink(self, amount: float) -> "Box":
        """The box with every face moved inward by ``amount`` (may come out empty)."""
        return Box(tuple(lo + amount for lo in self.lower), tuple(hi - amount for hi in self.upper))


@dataclass(frozen=True)
class Region:
    """A region of interest, the ball ``B(center, radius)``, with the propositions true in it."""

    id: str
    center: Vector
    radius: float
    labels: frozenset

    def contains_ball(self, point, radius: float = 0.0) -> bool:
        """Whether the ball ``B(point, radius)`` lies inside the region."""
        return math.dist(point, self.center) + radius <= self.radius


@dataclass(frozen=True)
class Robot:
    """The robot occupies the ball ``B(chi, radius)``; it starts at rest unless told otherwise."""

    radius: float
    initial_position: Vector
    initial_velocity: Vector


@functools.lru_cache(maxsize=64)
@deferred_sigint()
def _dynamics_functions(position, velocity, inputs, f_text, disturbance_text):
    n = len(position)
    chi = casadi.SX.sym("chi", n)
    v = casadi.SX.sym("v", n)
    u = casadi.SX.sym("u", n)
    t = casadi.SX.sym("t")
    env = {name: chi[i] for i, name in enumerate(position)}
    env.update({name: v[i] for i, name in enumerate(velocity)})
    env.update({name: u[i] for i, name in enumerate(inputs)})
    vdot = casadi.vertcat(*(compile_expr(parse_expr(text), env) for text in f_text))
    f = casadi.Function("f", [chi, v, u], [vdot], ["chi", "v", "u"], ["vdot"])
    env["t"] = t
    d_expr = casadi.vertcat(*(compile_expr(parse_expr(text), env) for text in disturbance_text))
    d = casadi.Function("d", [t, chi, v, u], [d_expr], ["t", "chi", "v", "u"], ["d"])
    return f, d


@dataclass(frozen=True)
class Dynamics:
    """``chi' = v, v' = f(chi, v, u) + d``: coordinate names and the expression texts of f and d."""

    position: tuple
    velocity: tuple
    input: tuple
    f_text: tuple
    disturbance_text: tuple
    disturbance_bound: float

    @property
    def n(self) -> int:
        return len(self.position)

    def f_function(self) -> casadi.Function:
        """``casadi.Function('f', [chi, v, u], [vdot])`` (SX; each argument an n-vector)."""
        return _dynamics_functions(self.position, self.velocity, self.input, self.f_text,
                                   self.disturbance_text)[0]

    def disturbance_function(self) -> casadi.Function:
        """``casadi.Function('d', [t, chi, v, u], [d])``: the real disturbance used by ``execute``."""
        return _dynamics_functions(self.position, self.velocity, self.input, self.f_text,
                                   self.disturbance_text)[1]


@dataclass(frozen=True)
class NmpcSettings:
    """Settings of the FHOCP (18): ``h``, ``T``, weights (tuples of rows), terminal set, solver."""

    sampling_time: float
    horizon: float
    Q: Matrix
    R: Matrix
    #: the terminal weight, or :data:`AUTO` (``P: auto``) for the LQR cost-to-go at each target
    P: Union[Matrix, Auto]
    terminal_epsilon: float
    nominal_reset: bool = False
    max_transition_time: float = DEFAULT_MAX_TRANSITION_TIME
    terminal: str = "soft"
    solver: str = "auto"

    def __post_init__(self) -> None:
        # the string "auto" (as the mission file writes it) is the sentinel
        if isinstance(self.P, str) and self.P == "auto":
            object.__setattr__(self, "P", AUTO)

    @property
    def step(self) -> Fraction:
        """The sampling time ``h`` as the exact decimal written in the mission file (``0.1`` is 1/10)."""
        return Fraction(repr(self.sampling_time))

    @property
    def steps(self) -> int:
        """The number of sampling intervals in one horizon, ``T / h`` (a whole number, checked on loading)."""
        return int(Fraction(repr(self.horizon)) / self.step)

    @property
    def lambda_min_P(self) -> float:
        """``lambda_min(P)``, 1 with ``P: auto``: the terminal ball of Theorem 1 has radius ``eps / sqrt`` of it."""
        return lambda_min(self.P)


def lambda_min(P: Union[Matrix, Auto]) -> float:
    """The smallest eigenvalue of the weight ``P``; 1 for ``P: auto``."""
    return 1.0 if P is AUTO else float(np.linalg.eigvalsh(np.array(P)).min())


@dataclass(frozen=True)
class TubeSettings:
    """How the tube is found: ``auto``, ``lmi``, ``lemma`` (Lemma 1) or ``given`` (radii as stated).

    ``k``/``rho`` are numbers or :data:`AUTO` for ``lemma``; ``given`` states ``k``, ``e_radius`` and
    ``v_radius`` (``rho`` is None); ``max_gain`` (``auto`` and ``lmi``) bounds the spectral norm of the
    LMI gain.
    """

    mode: str = "auto"
    k: Union[float, Auto] = AUTO
    rho: Union[float, Auto, None] = AUTO
    e_radius: Optional[float] = None
    v_radius: Optional[float] = None
    max_gain: Optional[float] = None

    def __post_init__(self) -> None:
        # the string "auto" (as the mission file writes it) is the sentinel
        for name in ("k", "rho"):
            if isinstance(getattr(self, name), str) and getattr(self, name) == "auto":
                object.__setattr__(self, name, AUTO)


@dataclass(frozen=True)
class Bounds:
    """The Lipschitz constant ``L`` and the bound ``J_lower`` of Assumption 3; None = estimate them."""

    lipschitz: Optional[float] = None
    J_lower: Optional[float] = None


@dataclass(frozen=True)
class Abstraction:
    """``dwell``: duration of stay self-loops (None: none); ``skip_labels``: regions not to plan to."""

    dwell: Optional[float] = None
    skip_labels: tuple = ()


@dataclass(frozen=True)
class MissionWarning:
    """Something legal but probably unintended, located like an error."""

    code: str
    message: str
    file: Optional[str] = None
    path: str = ""
    line: Optional[int] = None
    column: Optional[int] = None

    def __str__(self):
        return str(MissionError(self.message, file=self.file, path=self.path, line=self.line,
                                column=self.column))


class Located:
    """Where the keys of a mission file are: the ``locations`` and ``text_starts`` tables of a mission read from it."""

    locations: dict
    text_starts: dict

    def location(self, path: str) -> tuple:
        """``(line, column)`` of ``path`` in the file, or of its nearest located parent key."""
        while path:
            if path in self.locations:
                return self.locations[path]
            path = parent(path)
        return (None, None)  # a top-level key the file leaves out: nothing to point at

    def text_location(self, path: str, column: int) -> tuple:
        """``(line, column)`` in the file of ``column`` (1-based) of the text of the scalar at ``path``."""
        line, start = self.text_starts.get(path, (None, None))
        if line is None:
            return self.location(path)
        return line, None if start is None else start + column - 1


@dataclass(frozen=True)
class Mission(Located):
    """A whole mission: workspace, robot, dynamics, constraints, settings, regions and the task."""

    name: str
    description: str
    source: str
    sha256: str
    workspace: Box
    robot: Robot
    dynamics: Dynamics
    velocity: Box
    input: Box
    bounds: Bounds
    tube: TubeSettings
    nmpc: NmpcSettings
    abstraction: Abstraction
    regions: tuple
    initial_region: str
    specification: str
    warnings: tuple = ()
    #: ``planning.time_margin``: seconds of delay (per leg, adding up) every plan must tolerate.
    time_margin: Fraction = Fraction(0)
    #: key path -> (line, column), 1-based, of the node in the file; for locating later findings.
    locations: dict = field(default_factory=dict, compare=False, hash=False, repr=False)
    #: key path of a scalar -> (line, column) of the first character of its text (inside quotes).
    text_starts: dict = field(default_factory=dict, compare=False, hash=False, repr=False)

    @property
    def n(self) -> int:
        return self.dynamics.n

    def region(self, region_id: str) -> Region:
        """The region called ``region_id`` (``KeyError`` if there is none)."""
        for region in self.regions:
            if region.id == region_id:
                return region
        raise KeyError(region_id)

    def region_index(self, region_id: str) -> int:
        """The position of the region in ``regions`` (its key path is ``regions[i]``)."""
        for i, region in enumerate(self.regions):
            if region.id == region_id:
                return i
        raise KeyError(region_id)

    def skipped(self, region) -> bool:
        """Whether ``region`` (a Region or an id) is never a target: it carries a label of ``skip_labels``."""
        labels = (self.region(region) if isinstance(region, str) else region).labels
        return bool(labels & set(self.abstraction.skip_labels))

    def formula(self):
        """The parsed specification (:mod:`tubeplan.model.mitl` AST)."""
        return mitl.parse(self.specification)

