"""The values of the closed loop: an interval's trajectories, the solve log, the margins, the state, how a loop ends.

Every value here is frozen: :meth:`tubeplan.control.closedloop.Loop.step` maps one
:class:`LoopState` to the next. :class:`Arrival` and :class:`Hold` say when a move and a dwell
end; :class:`PlanTail` what the loop does after a failed FHOCP solve.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np

from tubeplan.control.fhocp import FhocpResult, WarmStart
from tubeplan.core.tolerances import GEOMETRY_TOL

__all__ = ["Interval", "SolveLog", "Margins", "LoopState", "Arrival", "Hold", "PlanChoice", "PlanTail"]


@dataclass(frozen=True)
class Interval:
    """One sampling interval of the loop: real and nominal states at its ``substeps + 1`` substep times.

    ``real`` and ``nominal`` start at ``t_k`` (the nominal after the reset of 18b, if any);
    ``inputs`` is the input applied to the real system over each substep, ``u_bar`` the nominal one.
    """

    t_k: float
    real: np.ndarray
    nominal: np.ndarray
    inputs: np.ndarray
    u_bar: np.ndarray


@dataclass(frozen=True)
class SolveLog:
    """How the FHOCP solves of one loop went."""

    solve_ms: tuple = ()
    iterations: tuple = ()
    failures: int = 0
    fallbacks: int = 0
    tail_steps: int = 0
    max_slack: float = 0.0

    @property
    def solves(self) -> int:
        return len(self.solve_ms)

    @property
    def median_solve_ms(self) -> float:
        return float(np.median(self.solve_ms)) if self.solve_ms else 0.0

    @property
    def max_solve_ms(self) -> float:
        return float(np.max(self.solve_ms)) if self.solve_ms else 0.0

    def record(self, res: FhocpResult, tail: bool) -> "SolveLog":
        """This log with one more solve (``tail``: replaced by the tail of the last plan)."""
        return SolveLog(self.solve_ms + (res.solve_ms,), self.iterations + (res.iterations,),
                        self.failures + (not res.success), self.fallbacks + res.fallback, self.tail_steps + tail,
                        max(self.max_slack, res.slack) if res.success else self.max_slack)


@dataclass(frozen=True)
class Margins:
    """The running extremes of the certified quantities over the loop so far."""

    max_e_deviation: float = 0.0
    max_v_deviation: float = 0.0
    max_tube_ratio: float = 0.0  # 1 on the tube's boundary
    min_obstacle_clearance: float = math.inf
    min_workspace_clearance: float = math.inf
    #: the nominal's continuous path, its ball grown by the tube: least clearance to the other regions
    #: and to the workspace's boundary, and the largest excess of its velocity and input over their
    #: tightened boxes (negative: inside)
    min_nominal_clearance: float = math.inf
    min_nominal_workspace: float = math.inf
    max_velocity_excess: float = -math.inf
    max_input_excess: float = -math.inf


@dataclass(frozen=True)
class LoopState:
    """The loop at a sampling time ``t_k = t0 + k h``: a value, advanced by :meth:`Loop.step`.

    ``z`` and ``zbar`` are the real and nominal states at ``t_k`` (the nominal before any reset);
    ``plan`` is the last successful FHOCP solution, ``plan_age`` how many of its inputs have been
    used since, ``consecutive`` the failed solves in a row, ``warm`` the next solve's start.
    ``accepted`` is None while the loop runs; then ``reason`` says why it stopped.
    """

    k: int
    z: np.ndarray
    zbar: np.ndarray
    plan: Optional[FhocpResult] = None
    plan_age: int = 0
    consecutive: int = 0
    warm: Optional[WarmStart] = None
    solving: SolveLog = SolveLog()
    margins: Margins = Margins()
    intervals: tuple = ()
    accepted: Optional[bool] = None
    reason: str = ""
    #: the nominal inputs still to apply open loop (docking, then holding), None while the NMPC runs
    script: Optional[tuple] = None
    settled: Optional[int] = None  # the step at which the docking began
    dock_steps: int = 0
    dock_tries: int = 0

    @property
    def running(self) -> bool:
        return self.accepted is None

    def stop(self, accepted: bool, reason: str = "") -> "LoopState":
        return dataclasses.replace(self, accepted=accepted, reason=reason)


# ---------------------------------------------------------------------------------------------
# how a loop ends, and what it does when a solve fails


@dataclass(frozen=True)
class Arrival:
    """A move ends at the first sampling time after the start where Algorithm 1's test holds.

    ``radius`` is ``eps / sqrt(lambda_min(P))``; past ``max_steps`` sampling steps the move is
    rejected.
    """

    radius: float
    max_steps: int
    max_time: float

    def reached(self, k: int, zbar: np.ndarray, chi_d: np.ndarray, n: int) -> bool:
        return bool(k > 0 and np.linalg.norm(zbar[:n] - chi_d) <= self.radius + GEOMETRY_TOL
                    and np.linalg.norm(zbar[n:]) <= self.radius + GEOMETRY_TOL)

    def overdue(self, k: int) -> Optional[str]:
        if k < self.max_steps:
            return None
        return (f"not settled in the target after max_transition_time = {self.max_time:g} s "
                f"(Algorithm 1's test never held)")


@dataclass(frozen=True)
class Hold:
    """A dwell ends after exactly ``steps`` sampling steps; the ball must stay inside the region."""

    steps: int

    def reached(self, k: int, zbar: np.ndarray, chi_d: np.ndarray, n: int) -> bool:
        return k == self.steps

    def overdue(self, k: int) -> Optional[str]:
        return None


class PlanChoice(NamedTuple):
    """The plan to follow after a solve: ``plan.u[age]`` is the next input; ``reason`` when there is none."""

    plan: Optional[FhocpResult]
    age: int
    consecutive: int
    tail: bool  # the input comes from the tail of an earlier plan
    reason: Optional[str] = None


@dataclass(frozen=True)
class PlanTail:
    """The plan fallback: after a failed solve, apply the next input of the last successful plan.

    The loop stops when there is no such plan, when its tail has run out, or after
    ``max_consecutive`` failed solves in a row.
    """

    max_consecutive: int

    def choose(self, state: LoopState, res: FhocpResult, when: float) -> PlanChoice:
        """The plan after the solve ``res`` at ``when`` seconds into the loop of ``state``."""
        if res.success:
            return PlanChoice(res, 0, 0, False)
        plan, age, consecutive = state.plan, state.plan_age + 1, state.consecutive + 1
        at = f"{when:.10g}"
        if plan is None or age >= len(plan.u):
            return PlanChoice(plan, age, consecutive, False, f"FHOCP infeasible at t = {at} s ({res.status}) with no "
                                                             "earlier plan to fall back on")
        if consecutive >= self.max_consecutive:
            return PlanChoice(plan, age, consecutive, False, f"FHOCP failed {consecutive} times in a row (last at "
                                                             f"t = {at} s: {res.status})")
        return PlanChoice(plan, age, consecutive, True)
