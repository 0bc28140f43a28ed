"""The policy of the closed loop and of the FHOCP solvers, in one frozen object that enters the pair key.

:class:`LoopSettings` holds every choice of the control layer that is not part of the mission:
the obstacle corridor and slots of a pair's FHOCP, the integration substeps, the plan fallback
after failed solves, the tube test's slack, the soft terminal set's penalty, and
:class:`SolverOptions` (which NLP solver, its options, compilation). The closed loop reads these
from the object it is given, never from module constants, and ``abstract`` hashes the whole object
into every pair's cache key, so a changed setting never serves a stale pair.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Mapping, Optional

from tubeplan.core.errors import InputError

__all__ = ["SolverOptions", "LoopSettings", "IPOPT_OPTIONS", "FATROP_OPTIONS", "BACKENDS"]

#: The names ``nmpc.solver`` and :attr:`SolverOptions.backend` accept
#: (see :func:`tubeplan.control.backends.build_backend`).
BACKENDS = ("auto", "ipopt", "fatrop")

#: IPOPT options chosen for many small, warm-started solves of one problem structure:
#: exact Hessians (few iterations on these small problems), adaptive barrier updates, a warm start
#: from the shifted previous primal-dual solution with small push-offs, and no output.
IPOPT_OPTIONS = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-6,
    "acceptable_tol": 1e-4,
    "acceptable_iter": 5,
    "constr_viol_tol": 1e-6,
    "max_iter": 200,
    "mu_strategy": "adaptive",
    "linear_solver": "mumps",
    "hessian_approximation": "exact",
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-6,
    "warm_start_bound_frac": 1e-6,
    "warm_start_slack_bound_push": 1e-6,
    "warm_start_slack_bound_frac": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
}

#: fatrop options: quiet, the same tolerance as IPOPT, a small initial barrier (warm starts).
FATROP_OPTIONS = {"print_level": 0, "max_iter": 200, "tol": 1e-6, "mu_init": 1e-1}


def _items(options) -> tuple:
    """Options as a tuple of ``(name, value)`` pairs in their given order (hashable, JSON-able)."""
    return tuple((str(k), v) for k, v in dict(options).items())


@dataclass(frozen=True)
class SolverOptions:
    """How the FHOCP is solved (never what is solved): the backend, its options, compilation.

    ``backend`` is one of :data:`BACKENDS`, or None for the mission's ``nmpc.solver``. ``ipopt``
    and ``fatrop`` take mappings and keep them as tuples of pairs. ``jit_flags`` are the C
    compiler flags of the compiled fatrop solver: ``-O1`` compiles in half the time of ``-O2``
    (about 5 s against 9 s for the 12-region benchmark problem) and solves as fast. A solve that
    claims success with a constraint violation above ``max_violation`` counts as failed (some
    solvers report convergence with a large primal residual).

    ``fallback_max_iter`` caps IPOPT's iterations where it stands behind fatrop (``auto``,
    ``fatrop``; IPOPT alone keeps ``ipopt['max_iter']``). On the paper's missions nearly every
    solve fatrop fails is an FHOCP with no feasible point, on which IPOPT spent 55 to 200
    iterations; the solves IPOPT did rescue took at most 26 (docs/performance.md has the counts).
    """

    backend: Optional[str] = None
    compile: bool = True
    jit_flags: tuple = ("-O1",)
    ipopt: tuple = _items(IPOPT_OPTIONS)
    fatrop: tuple = _items(FATROP_OPTIONS)
    max_violation: float = 1e-5
    fallback_max_iter: int = 50

    def __post_init__(self):
        for name in ("ipopt", "fatrop"):
            value = getattr(self, name)
            if isinstance(value, Mapping):
                object.__setattr__(self, name, _items(value))
        object.__setattr__(self, "jit_flags", tuple(self.jit_flags))
        if self.backend is not None and self.backend not in BACKENDS:
            raise InputError(f"the FHOCP solver must be one of {', '.join(BACKENDS)}, got {self.backend!r}")

    def ipopt_options(self, fallback: bool = False) -> dict:
        """The IPOPT options as a fresh dict (``fallback``: for the solver behind fatrop)."""
        options = dict(self.ipopt)
        if fallback:
            options["max_iter"] = min(int(options.get("max_iter", 3000)), self.fallback_max_iter)
        return options

    def fatrop_options(self) -> dict:
        """The fatrop options as a fresh dict."""
        return dict(self.fatrop)


@dataclass(frozen=True)
class LoopSettings:
    """Every policy of the closed loop and its FHOCP, passed explicitly and hashed whole into the pair key.

    Attributes
    ----------
    corridor : float
        A region is an obstacle of the FHOCP of a pair when its grown ball comes within
        ``corridor * |c_target - c_source|`` of the segment between the two centres.
    obstacle_slots : int or None
        Obstacle constraints per stage of the FHOCP (None: one per region). At each sampling time
        the pair's obstacles nearest to the nominal position fill them (regions 2.5 apart and
        speeds of a few m/s leave at most a handful within reach of a 1-2 s horizon). Fewer rows
        make every solve cheaper; the real trajectory is still checked against every region.
    substeps : int
        RK4 steps per sampling interval for the real and nominal systems.
    max_consecutive_failures : int
        Failed FHOCP solves in a row (each replaced by the tail of the last plan) after which the
        pair is rejected.
    fill_tolerance : float
        Slack of the tube test ``ratio <= 1``: room for the rounding of the RK4 states.
    terminal_penalty : float
        Weight of the slack of the soft terminal set in the FHOCP's cost.
    dock_horizon : float
        The longest a move's docking may take, in seconds (:mod:`tubeplan.control.docking`): once the
        nominal's grown ball lies inside the target, it is brought to rest at the target's centre
        within this time, or the loop runs on and tries again at the next sampling time.
    solver : SolverOptions
        Which NLP solver and how.
    """

    corridor: float = 0.5
    obstacle_slots: Optional[int] = 6
    substeps: int = 10
    max_consecutive_failures: int = 5
    fill_tolerance: float = 1e-6
    terminal_penalty: float = 1e3
    dock_horizon: float = 3.0
    solver: SolverOptions = field(default_factory=SolverOptions)

    def with_solver(self, **changes) -> "LoopSettings":
        """These settings with some fields of :attr:`solver` changed.

        Parameters
        ----------
        **changes
            Fields of :class:`SolverOptions` and their new values.

        Returns
        -------
        LoopSettings
        """
        return dataclasses.replace(self, solver=dataclasses.replace(self.solver, **changes))

    def resolved(self, mission_solver: str) -> "LoopSettings":
        """These settings with the backend decided: ``mission_solver`` (``nmpc.solver``) where it is None.

        Parameters
        ----------
        mission_solver : str
            The mission's ``nmpc.solver``.

        Returns
        -------
        LoopSettings
        """
        if self.solver.backend is not None:
            return self
        return self.with_solver(backend=mission_solver)

    def to_dict(self) -> dict:
        """Every field, nested, as JSON-able values (what the pair key hashes)."""
        return dataclasses.asdict(self)
