"""Replay a planned run through the controller on the uncertain system, and judge what happened.

The run of ``synth`` (docs/formats.md) is replayed transition by transition with the same
closed loop as ``abstract`` (:func:`tubeplan.control.closedloop.simulate_transition`), each transition
starting from the real state where the previous one ended, under the mission's disturbance (or
a random admissible one in Monte Carlo trials). Without ``nominal_reset`` each transition's
nominal starts at rest at its source's centre, where the previous one was docked (the first at
the robot's initial state), exactly as ``abstract`` simulated it, and a move that docks early is
held at its target until its planned time: the nominal trajectory, and with it every arrival
time, is the same whatever the disturbance, and the real robot follows within the tube. The
prefix is replayed once, then the cycle is repeated until every finite time bound of the formula
has passed plus one period (or ``cycles`` times), and closed by one more step back to the cycle's
first state.

Two verdicts are given:

* **timed run**: the times at which each leg ended during the real execution make a
  timed run; its last full repetition of the cycle is taken as the cycle of a lasso (the
  realised behaviour assumed to repeat) and the formula is checked with the reference
  evaluator (:mod:`tubeplan.logic.evaluator`).
* **trajectory**: the densely sampled real trajectory (every integration substep) as a timed
  word, the same lasso construction, a proposition holding while the robot's ball lies inside
  a region carrying it. Propositions that occur in the formula only under negation (regions to
  avoid, such as ``obs``) are taken to hold as soon as the ball *touches* such a region, so a
  graze counts against the robot.

A transition that the closed loop cannot certify (left the tube, touched an obstacle, left the
workspace, did not arrive) ends the replay with a violated verdict and its reason.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Callable, Optional

import casadi as ca
import numpy as np

from tubeplan import __version__
from tubeplan.control.closedloop import TransitionResult, simulate_dwell, simulate_transition
from tubeplan.control.criterion import NominalCriterion
from tubeplan.control.dynamics import inside_by_clearance, region_clearance, workspace_clearance
from tubeplan.control.missioncontext import MissionContext, build_context
from tubeplan.core.casadi_calls import deferred_sigint
from tubeplan.core.decimals import format_number
from tubeplan.core.errors import InputError, SpecSyntaxError, printable
from tubeplan.core.limits import MAX_REPLAY_SECONDS, MAX_REPLAY_STEPS
from tubeplan.core.rounding import rounded
from tubeplan.core.tolerances import GEOMETRY_TOL
from tubeplan.logic.evaluator import evaluate
from tubeplan.logic.timing import robustness_dict, robustness_text, time_robustness
from tubeplan.logic.windows import window_slacks
from tubeplan.model.formats import Run, RunStep, where
from tubeplan.model.mission import Mission
from tubeplan.model.mitl import (
    Formula,
    avoided_propositions,
    format_formula,
    formula_horizon,
    parse,
)
from tubeplan.model.provenance import check_provenance

__all__ = [
    "REPORT_FORMAT",
    "Segment",
    "Replay",
    "Execution",
    "Verdicts",
    "VerdictRecord",
    "ReplayMargins",
    "robust_verdict",
    "guarantee",
    "random_disturbance",
    "replay_run",
    "trajectory_run",
    "Judgement",
    "judge_replay",
    "execute_run",
]

REPORT_FORMAT = "tubeplan-report/1"


# ---------------------------------------------------------------------------------------------
# what the formula asks of the replay


# ---------------------------------------------------------------------------------------------
# disturbances


@deferred_sigint()
def random_disturbance(n: int, bound: float, rng: np.random.Generator, duration: float) -> tuple:
    """A random admissible disturbance ``d(t)`` with ``|d(t)| <= bound``, and its description.

    Half the draws are piecewise constant (a random vector of norm at most ``bound`` held for a
    random 0.5-3 s), half a rotating sinusoid ``bound * s * (cos(w t + phi) a + sin(w t + phi) b)``
    with orthonormal ``a, b``, ``s`` in [0.5, 1] and ``w`` in [0.2, 3] rad/s.
    """
    t = ca.SX.sym("t")
    chi, v, u = ca.SX.sym("chi", n), ca.SX.sym("v", n), ca.SX.sym("u", n)
    if rng.random() < 0.5:
        times = [0.0]
        while times[-1] < duration + 5:
            times.append(times[-1] + float(rng.uniform(0.5, 3.0)))
        values = []
        for _ in range(len(times) + 1):
            direction = rng.normal(size=n)
            direction /= np.linalg.norm(direction) or 1.0
            values.append(direction * bound * float(rng.uniform(0.0, 1.0)))
        comps = [ca.pw_const(t, ca.DM(times[1:]), ca.DM([vv[i] for vv in values[: len(times)]])) for i in range(n)]
        label = f"piecewise constant, {len(times)} pieces"
    else:
        w, phi, s = float(rng.uniform(0.2, 3.0)), float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0.5, 1.0))
        if n == 1:
            comps = [bound * s * ca.cos(w * t + phi)]
        else:
            basis, _ = np.linalg.qr(rng.normal(size=(n, 2)))
            a, b = basis[:, 0], basis[:, 1]
            comps = [bound * s * (a[i] * ca.cos(w * t + phi) + b[i] * ca.sin(w * t + phi)) for i in range(n)]
        label = f"sinusoid, w = {w:.2f} rad/s, amplitude {s * bound:.3f}"
    return ca.Function("d_trial", [t, chi, v, u], [ca.vertcat(*comps)]), label


# ---------------------------------------------------------------------------------------------
# the replay


@dataclass(frozen=True)
class Segment:
    """One replayed step of the run: a transition (or a dwell) with its planned and real times."""

    source: str
    target: str
    planned_start: Fraction
    planned_end: Fraction
    start: float
    result: TransitionResult
    #: the start as the exact decimal it is on the sampling grid (None: ``start`` read as its shortest decimal)
    exact_start: Optional[Fraction] = None

    @property
    def end(self) -> Optional[float]:
        return None if self.result.duration is None else self.start + float(self.result.duration)

    @property
    def exact_end(self) -> Optional[Fraction]:
        """The end as an exact decimal: the start plus the transition's whole number of sampling times."""
        if self.result.duration is None:
            return None
        start = self.exact_start if self.exact_start is not None else Fraction(repr(float(self.start)))
        return start + Fraction(self.result.duration)


@dataclass(frozen=True)
class Replay:
    """A whole replay: its segments, where the cycle repetitions start, and why it stopped early."""

    segments: tuple
    prefix_steps: int  # number of segments replaying the prefix (incl. the step into the cycle)
    cycle_len: int
    repetitions: int
    failure: Optional[str] = None

    @property
    def complete(self) -> bool:
        return self.failure is None

    def trajectory(self) -> tuple:
        """``(t, real, nominal, inputs)`` of the whole replay, segments concatenated (once per replay)."""
        return self._trajectory

    @functools.cached_property
    def _trajectory(self) -> tuple:
        ts, reals, noms, ins = [], [], [], []
        for i, seg in enumerate(self.segments):
            r = seg.result
            skip = 0 if i == 0 else 1  # a segment starts where the previous one ended
            ts.append(r.t[skip:])
            reals.append(r.real[skip:])
            noms.append(r.nominal[skip:])
            ins.append(r.inputs)
        if not ts:
            return np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0))
        out = np.concatenate(ts), np.concatenate(reals), np.concatenate(noms), np.concatenate(ins)
        for a in out:
            a.setflags(write=False)  # shared by every caller
        return out

    def exact_times(self) -> list:
        """The times of :meth:`trajectory`'s samples as exact decimals (segments that ended, each on its grid)."""
        out: list[Fraction] = []
        for i, seg in enumerate(self.segments):
            count = len(seg.result.t)
            if seg.result.duration is None or count < 2:
                return out
            start = seg.exact_end - Fraction(seg.result.duration)
            every = Fraction(seg.result.duration) / (count - 1)
            out.extend(start + j * every for j in range(0 if i == 0 else 1, count))
        return out


def _planned_steps(run: Run, repetitions: int) -> list:
    """``(state, planned time)`` of the prefix, ``repetitions`` cycles and the closing first cycle state."""
    count = len(run.prefix) + repetitions * len(run.cycle) + 1
    return [run.position(i)[:2] for i in range(count)]


def _repetitions_needed(run: Run, formula: Formula, cycles: Optional[int]) -> int:
    if cycles is not None:
        return max(1, int(cycles))
    reach = formula_horizon(formula) + run.period
    start = run.cycle[0].time
    return max(1, math.ceil((reach - start) / run.period) if reach > start else 1)


#: What one sampling step of a replay typically costs (a warm FHOCP solve and the interval's checks):
#: for the estimate in a refusal.
STEP_SECONDS = 0.004


def _refuse_long_replay(mission: Mission, run: Run, formula: Formula, cycles: Optional[int], origin: str,
                        trials: int = 0, max_steps: int = MAX_REPLAY_STEPS) -> None:
    """Refuse, before any simulation, a replay longer than the limits of :mod:`tubeplan.core.limits`.

    ``origin`` locates what asked for it: the formula (its time bounds) or ``--cycles``. The steps
    of every trial count: ``trials`` more replays of the same length.
    """
    def short(x) -> str:  # bounds may have hundreds of digits, beyond any float
        if abs(x) >= 10**15:
            return f"about 1e{len(str(int(abs(x)))) - 1}"
        return str(x) if isinstance(x, int) else f"{float(x):g}"

    reps = _repetitions_needed(run, formula, cycles)
    end = run.position(len(run.prefix) + reps * len(run.cycle))[1]
    h = mission.nmpc.sampling_time
    steps = end / Fraction(repr(h))
    total = steps * (1 + trials)
    if end > MAX_REPLAY_SECONDS or total > max_steps:
        why = f"{short(reps)} repetitions" if cycles is not None else \
            f"its time bounds (up to {short(formula_horizon(formula))} s) ask for {short(reps)} repetitions"
        replays = f" in each of {1 + trials} replays (the run and {trials} trials)" if trials else ""
        minutes = total * Fraction(repr(STEP_SECONDS)) / 60  # exact: a bound may have hundreds of digits
        cost = f"about {short(round(minutes))} min" if minutes >= 1 else "under a minute"
        raise InputError(f"{origin}: {why} of the run's cycle, {short(end)} s of mission time, "
                         f"{short(steps)} sampling steps of {h:g} s{replays}; that is {cost} at a typical "
                         f"{1000 * STEP_SECONDS:g} ms per step. execute replays at most {MAX_REPLAY_SECONDS} s "
                         f"of mission time and {max_steps} steps in all (raise the steps with `max_replay_steps`)")


def replay_run(ctx: MissionContext, run: Run, formula: Formula, *, cycles: Optional[int] = None,
               disturbance="mission", progress: Optional[Callable[[int, int], None]] = None) -> Replay:
    """Replay ``run`` through the closed loop from the mission's initial state."""
    m = ctx.mission
    reps = _repetitions_needed(run, formula, cycles)
    steps = _planned_steps(run, reps)
    ids = {r.id for r in m.regions}
    for key, part in (("prefix", run.prefix), ("cycle", run.cycle)):
        for i, step in enumerate(part):
            if step.state not in ids:
                raise InputError(f"{where(run, f'{key}[{i}].state')}: run state {step.state!r} is not a region "
                                 f"of mission {m.name!r}")
    z = np.array(list(m.robot.initial_position) + list(m.robot.initial_velocity), float)
    zbar: Optional[np.ndarray] = None  # with nominal_reset: the nominal runs on across transitions
    docked = ctx.docking is not None
    t = Fraction(0)  # exact: a sum of whole numbers of sampling times
    segments = []
    failure = None
    total = len(steps) - 1
    for i in range(total):
        (src, p0), (dst, p1) = steps[i], steps[i + 1]
        planned = _planned_steps_of(p1 - p0, ctx.step)
        if docked:
            # every move of the plan starts its nominal at rest at the source's centre, where every
            # docked move ends; only the first starts where the robot really is (docs/method.md)
            nominal: Optional[np.ndarray] = z.copy() if i == 0 else _rest(m, src)
        else:
            nominal = zbar
        if src == dst:
            result = simulate_dwell(ctx, z, src, float(p1 - p0), t0=float(t), disturbance=disturbance,
                                    nominal_start=nominal)
        else:
            result = simulate_transition(ctx, z, src, dst, t0=float(t), disturbance=disturbance,
                                         nominal_start=nominal, hold_until=planned if docked else None)
        segments.append(Segment(src, dst, p0, p1, float(t), result, t))
        if progress:
            progress(i + 1, total)
        if not result.accepted:
            failure = f"{src} -> {dst} starting at {float(t):.1f} s: {result.reason}"
            break
        duration = result.duration
        assert duration is not None  # an accepted step has its duration
        t = t + duration
        z = result.real[-1].copy()
        zbar = result.nominal[-1].copy()
    prefix_steps = len(run.prefix)
    return Replay(tuple(segments), prefix_steps, len(run.cycle), reps, failure)


def _rest(mission: Mission, region_id: str) -> np.ndarray:
    """Rest at the centre of a region: where every docked move ends and the next one's nominal starts."""
    return np.concatenate([np.asarray(mission.region(region_id).center, float), np.zeros(mission.n)])


def _planned_steps_of(duration: Fraction, step: Fraction) -> int:
    """The sampling steps a planned leg lasts (rounded up: a leg off the grid is held to the next step)."""
    return max(1, math.ceil(Fraction(duration) / step))


def _exact(x) -> Fraction:
    """A time as an exact decimal: exact times stay as they are, a float is read as its shortest decimal."""
    return x if isinstance(x, Fraction) else Fraction(repr(float(x)))


def _lasso(positions: list, cycle_start: int) -> Run:
    """A run from ``(state, time, labels)`` positions whose last entry closes the cycle at ``cycle_start``."""
    steps = [RunStep(s, _exact(tau), frozenset(lab)) for s, tau, lab in positions]
    closing = steps[-1]
    body = steps[:-1]
    prefix, cycle = tuple(body[:cycle_start]), tuple(body[cycle_start:])
    period = closing.time - cycle[0].time
    return Run(True, prefix, cycle, period)


def _no_run(replay: Replay) -> Run:
    return Run(False, reason=replay.failure or "nothing was replayed")


def realised_run(replay: Replay, mission: Mission) -> Run:
    """The timed run of the real execution: the legs' end times, last cycle repetition as cycle.

    A replay that stopped early gives no run (``satisfiable`` false, with the reason).
    """
    if not replay.complete or not replay.segments:
        return _no_run(replay)
    labels = {r.id: r.labels for r in mission.regions}
    positions = [(replay.segments[0].source, Fraction(0), labels[replay.segments[0].source])]
    for seg in replay.segments:
        positions.append((seg.target, seg.exact_end, labels[seg.target]))
    cycle_start = replay.prefix_steps + (replay.repetitions - 1) * replay.cycle_len
    return _lasso(positions, cycle_start)


def _inside_and_touch(mission: Mission, chi: np.ndarray) -> tuple:
    """Per region, whether the robot's ball lies inside it and whether it touches it, at each sample."""
    r = mission.robot.radius
    centers = np.array([g.center for g in mission.regions], float)
    radii = np.array([g.radius for g in mission.regions], float)
    clearance = region_clearance(chi, centers, radii, r)
    return inside_by_clearance(clearance, r), clearance < 0, clearance


def trajectory_run(replay: Replay, mission: Mission, formula: Formula) -> Run:
    """The densely sampled real trajectory as a lasso timed run (see the module docstring).

    A replay that stopped early gives no run (``satisfiable`` false, with the reason).
    """
    if not replay.complete or not replay.segments:
        return _no_run(replay)
    t, real, _, _ = replay.trajectory()
    n = mission.n
    inside, touch, _ = _inside_and_touch(mission, real[:, :n])
    avoid = avoided_propositions(formula)
    props = sorted({p for g in mission.regions for p in g.labels})
    holds = np.zeros((len(t), len(props)), bool)  # holds[i, k]: props[k] at sample i
    for k, p in enumerate(props):
        carriers = [j for j, g in enumerate(mission.regions) if p in g.labels]
        holds[:, k] = (touch if p in avoid else inside)[:, carriers].any(axis=1)
    cycle_start_seg = replay.prefix_steps + (replay.repetitions - 1) * replay.cycle_len
    seg = replay.segments[cycle_start_seg]
    cycle_t0 = seg.exact_end - Fraction(seg.result.duration)
    times = replay.exact_times()
    cycle_index = next(i for i, x in enumerate(times) if x >= cycle_t0)  # the first sample at or after it
    positions = [("x", times[i], {props[k] for k in np.flatnonzero(holds[i])}) for i in range(len(t))]
    return _lasso(positions, cycle_index)


# ---------------------------------------------------------------------------------------------
# margins


def _deviations(replay: Replay, n: int) -> tuple:
    """Largest real-vs-nominal deviation in position and velocity, measured on the trajectories."""
    t, real, nominal, _ = replay.trajectory()
    if len(t) == 0:
        return 0.0, 0.0
    return (float(np.linalg.norm(real[:, :n] - nominal[:, :n], axis=1).max()),
            float(np.linalg.norm(real[:, n:] - nominal[:, n:], axis=1).max()))


def _margins(replay: Replay, mission: Mission, tube, formula: Formula, deviations: tuple) -> dict:
    """The measured margins as keyword arguments of :class:`ReplayMargins` (none for an empty replay)."""
    t, real, nominal, inputs = replay.trajectory()
    n = mission.n
    if len(t) == 0:
        return {}
    _, _, clearance = _inside_and_touch(mission, real[:, :n])
    avoid = avoided_propositions(formula)
    avoided: dict = {}
    for j, g in enumerate(mission.regions):
        if g.labels & avoid:
            avoided[g.id] = rounded(clearance[:, j].min())
    dev_e, dev_v = deviations
    u_hi = np.maximum(np.abs(mission.input.lower), np.abs(mission.input.upper))
    v_hi = np.maximum(np.abs(mission.velocity.lower), np.abs(mission.velocity.upper))
    u_max = np.abs(inputs).max(axis=0) if len(inputs) else np.zeros(n)
    v_max = np.abs(real[:, n:]).max(axis=0)
    ws_clear = float(workspace_clearance(real[:, :n], np.array(mission.workspace.lower),
                                         np.array(mission.workspace.upper), mission.robot.radius).min())
    return {
        "avoided_region_clearance": avoided,
        "least_avoided_clearance": rounded(min(avoided.values())) if avoided else None,
        "workspace_clearance": rounded(ws_clear),
        "tube": {"max_e_deviation": rounded(dev_e, 6), "e_radius": rounded(tube.e_radius),
                 "max_v_deviation": rounded(dev_v, 6), "v_radius": rounded(tube.v_radius),
                 "e_ratio": rounded(dev_e / tube.e_radius) if tube.e_radius > 0 else None,
                 "v_ratio": rounded(dev_v / tube.v_radius) if tube.v_radius > 0 else None},
        "input": {"max_abs": [rounded(x) for x in u_max], "bound": [rounded(x) for x in u_hi],
                  "ratio": rounded(float(np.max(u_max / u_hi)))},
        "velocity": {"max_abs": [rounded(x) for x in v_max], "bound": [rounded(x) for x in v_hi],
                     "ratio": rounded(float(np.max(v_max / v_hi)))},
    }


@dataclass(frozen=True)
class VerdictRecord:
    """One verdict of an execution: whether it holds, and if not the failing conjunct and why."""

    satisfied: bool
    failing: Optional[str] = None
    explanation: Optional[str] = None

    def to_dict(self) -> dict:
        out: dict = {"satisfied": self.satisfied}
        if self.failing is not None:
            out["failing"] = self.failing
        if self.explanation is not None:
            out["explanation"] = self.explanation
        return out


@dataclass(frozen=True)
class Verdicts:
    """The three verdicts on a replay: the formula on the timed run and on the sampled trajectory, the tube."""

    timed_run: VerdictRecord
    trajectory: VerdictRecord
    tube: VerdictRecord

    @property
    def satisfied(self) -> bool:
        """The formula on the timed run (its semantics, docs/mitl.md) and the tube; the sampled
        trajectory's reading is reported beside them, and does not decide."""
        return self.timed_run.satisfied and self.tube.satisfied

    def items(self) -> list:
        return [("timed_run", self.timed_run), ("trajectory", self.trajectory), ("tube", self.tube)]

    def to_dict(self) -> dict:
        return {key: v.to_dict() for key, v in self.items()}


@dataclass(frozen=True)
class ReplayMargins:
    """How far a replay stayed from every limit (docs/formats.md, ``margins``).

    ``measured`` is false for a replay with no sample (it stopped at once); the tube's largest
    measure and the windows' slacks (None: the replay did not complete) are there regardless, and
    the formula's time robustness at position 0 (None: the replay did not complete, or for
    ``time_robustness_per_leg`` its search went past its limit).
    """

    measured: bool
    avoided_region_clearance: dict = field(default_factory=dict)
    least_avoided_clearance: Optional[float] = None
    workspace_clearance: Optional[float] = None
    tube: dict = field(default_factory=dict)
    input: dict = field(default_factory=dict)
    velocity: dict = field(default_factory=dict)
    windows: Optional[list] = None
    time_robustness: Optional[dict] = None
    time_robustness_per_leg: Optional[dict] = None

    def to_dict(self) -> dict:
        out: dict = {}
        if self.measured:
            out.update(avoided_region_clearance=self.avoided_region_clearance,
                       least_avoided_clearance=self.least_avoided_clearance,
                       workspace_clearance=self.workspace_clearance, input=self.input, velocity=self.velocity)
        out["tube"] = self.tube
        if self.windows is not None:
            out["windows"] = self.windows
        out["time_robustness"] = self.time_robustness
        out["time_robustness_per_leg"] = self.time_robustness_per_leg
        return out


def _tube_verdict(deviations: tuple, tube) -> VerdictRecord:
    """Whether the real trajectory stayed inside the tube around the nominal one, everywhere."""
    dev_e, dev_v = deviations
    tol = GEOMETRY_TOL
    if dev_e <= tube.e_radius + tol and dev_v <= tube.v_radius + tol:
        return VerdictRecord(True)
    which = []
    if dev_e > tube.e_radius + tol:
        which.append(f"position deviation {dev_e:.4g} > e_radius {tube.e_radius:.4g}")
    if dev_v > tube.v_radius + tol:
        which.append(f"velocity deviation {dev_v:.4g} > v_radius {tube.v_radius:.4g}")
    return VerdictRecord(False, explanation="left the tube: " + "; ".join(which))


def schedule(replay: Replay) -> list:
    """The legs whose real arrival differs from the plan's: ``(segment, planned end, real end)``."""
    late = []
    for seg in replay.segments:
        end = seg.exact_end
        if end is not None and end != seg.planned_end:
            late.append((seg, seg.planned_end, end))
    return late


def robust_verdict(replay: Replay, mission: Mission, tube, formula: Formula, realised: Optional[Run] = None,
                   criterion: Optional[NominalCriterion] = None) -> dict:
    """Whether the planned timed word is what the robot does for every admissible disturbance.

    The argument of docs/method.md ("Plans that hold"): every leg meets the acceptance criterion
    of :mod:`tubeplan.control.criterion` on its nominal, the one ``abstract`` accepts transitions by (its
    ball grown by the tube clear of every other region and inside the workspace along the
    continuous path, its velocity and input inside their tightened boxes, its end inside the
    target; the closed loop also checked that each docked move ends at rest at the target's
    centre within the tube's entry margin), which does not depend on the disturbance; so for every
    admissible disturbance the real robot stays in the tube, touches no other region, and its ball
    lies inside each target when the leg ends. Each leg ends at its planned time (the executor
    holds the robot at the target until then), so the timed run is the planned one, whatever the
    disturbance, and the verdict is the formula's on it. Needed as well: ``nominal_reset`` off
    (otherwise the nominal, and the times, depend on the disturbance).
    """
    if not replay.complete or not replay.segments:
        return {"satisfied": False, "explanation": replay.failure or "the replay did not complete"}
    problems = []
    criterion = criterion if criterion is not None else NominalCriterion(mission, tube)
    for seg in replay.segments if not mission.nmpc.nominal_reset else ():
        r = seg.result
        _, why = criterion.check(r.t, r.nominal, r.nominal_inputs, criterion.others(seg.source, seg.target))
        end = seg.exact_end
        why = why or criterion.end(r.nominal[-1], seg.target, format_number(end) if end is not None else "?")
        if why:
            problems.append(f"{seg.source} -> {seg.target}: {why}")
            break
    for seg, planned, real in schedule(replay):
        problems.append(f"{seg.source} -> {seg.target} arrives at {format_number(real)} s, planned at "
                        f"{format_number(planned)} s: the plan was made for other transitions (run abstract "
                        "and synth again)")
        break
    run = realised if realised is not None else realised_run(replay, mission)
    if run.satisfiable:
        v = evaluate(formula, run)
        if not v.satisfied:
            why = f": {v.explanation}" if v.explanation else ""
            problems.append(f"the timed run does not satisfy the formula{why}")
    if problems:
        return {"satisfied": False, "explanation": "; ".join(problems)}
    return {"satisfied": True}


def guarantee(mission: Mission, tube, verdicts: Verdicts, robust: dict, replay: Optional[Replay] = None) -> dict:
    """For which disturbances the verdict holds: every admissible one, or the simulated one only.

    Every admissible disturbance when the tube is certified, ``nominal_reset`` is off (so the
    nominal trajectory and the arrival times do not depend on the disturbance) and
    :func:`robust_verdict` holds. Otherwise the simulated disturbance only, with each reason.
    """
    d = mission.dynamics.disturbance_bound
    reasons = []
    if not tube.certified:
        why = "; ".join(tube.problems) or "no certificate"
        reasons.append(f"the tube is not certified ({why})")
    if mission.nmpc.nominal_reset:
        reasons.append("nmpc.nominal_reset is true: the nominal trajectory, and with it every arrival time, depends "
                       "on the disturbance (set nmpc.nominal_reset: false)")
    if not robust["satisfied"]:
        reasons.append(robust["explanation"])
    premises = [p.to_dict() for p in tube.premises] + _plan_premises(mission, tube, replay) + [
        {"statement": f"the real disturbance has norm at most d~ = {d:g} at all times", "proven": False,
         "basis": "an assumption about the robot's environment (dynamics.disturbance_bound)"},
    ]
    scope = "all admissible disturbances" if not reasons else "the simulated disturbance only"
    return {"scope": scope, "disturbance_bound": d, "certificate": tube.certificate, "robust": robust,
            "premises": premises, "reasons": reasons}


def _plan_premises(mission: Mission, tube, replay: Optional[Replay]) -> list:
    """The premises of the plan's guarantee beyond the tube's own (docs/method.md, "Plans that hold")."""
    out = []
    segments = replay.segments if replay is not None else ()
    offsets = [(s.result.entry_offset, s.result.entry_budget) for s in segments
               if s.result.entry_offset is not None and s.result.entry_budget is not None]
    if mission.nmpc.nominal_reset:
        out.append({"statement": "the transitions of the plan compose", "proven": False,
                    "basis": "nmpc.nominal_reset: the nominal is reset to the measured state, no docking"})
    elif tube.metric is None or not tube.entry_margin:
        out.append({"statement": "the transitions of the plan compose: each starts inside the tube around its "
                                 "nominal, which starts at rest at the source's centre", "proven": False,
                    "basis": "the tube has no certified decay rate to absorb the docking's residual "
                             "(only the LMI tube has one)"})
    else:
        worst = max(offsets, key=lambda ob: ob[0] / ob[1] if ob[1] else math.inf, default=None)
        figure = "" if worst is None else f"; largest residual {worst[0]:.3g} of its budget {worst[1]:.3g}"
        out.append({"statement": "the transitions of the plan compose: each starts inside the tube around its "
                                 "nominal, which starts at rest at the source's centre", "proven": True,
                    "basis": "every transition's nominal is docked at rest at its target's centre, within "
                             f"(c_in - c)(1 - exp(-lambda D)) in the tube's metric, c_in = {1 + tube.entry_margin:g} c"
                             + figure})
    out.append({"statement": "the nominal's path between its samples keeps the clearances measured at them, up to "
                             "the bound on its motion", "proven": True,
                "basis": "interval enclosures of f and its derivatives over workspace x velocity box x input box "
                         "bound |chi''| and |v''|; the path then lies within sup|chi''| dt^2 / 8 of its chords"})
    out.append({"statement": "the ancillary feedback u = u_bar + K delta acts continuously in time", "proven": False,
                "basis": "an assumption about the controller's implementation: the certificate is for continuous "
                         "feedback, and the simulation applies it at every RK4 stage "
                         f"({mission.nmpc.sampling_time:g} s / substeps)"})
    out.append({"statement": "the nominal trajectory is the RK4 solution of the nominal dynamics", "proven": False,
                "basis": "the nominal is defined by the integrator both planning and execution use; its distance "
                         "from the exact solution (RK4's error) is not bounded"})
    return out


@dataclass(frozen=True)
class Judgement:
    """The verdicts on one replay and its margins."""

    realised: Optional[Run]
    verdicts: Verdicts
    margins: ReplayMargins
    robust: dict = field(default_factory=dict)

    @property
    def satisfied(self) -> bool:
        return self.verdicts.satisfied


def _touched_between_arrivals(replay: Replay, mission: Mission) -> Optional[str]:
    """Where the real robot's ball touched a region other than a leg's source and target, or None.

    A timed run records the regions a robot arrives at; one it touched on the way is a visit the
    run does not record (the WTS's transitions touch no other region, so the closed loop rejects
    such a leg; a replay built by hand may hold one).
    """
    n, r = mission.n, mission.robot.radius
    centers = np.array([g.center for g in mission.regions], float).reshape(-1, n)
    radii = np.array([g.radius for g in mission.regions], float)
    for seg in replay.segments:
        others = [j for j, g in enumerate(mission.regions) if g.id not in (seg.source, seg.target)]
        if not others:
            continue
        gaps = region_clearance(seg.result.real[:, :n], centers[others], radii[others], r)
        if gaps.min() < -GEOMETRY_TOL:
            i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
            hit = mission.regions[others[int(j)]].id
            return (f"{seg.source} -> {seg.target}: the robot touched region {hit} on the way, at "
                    f"t = {float(seg.result.t[int(i)]):.2f} s (by {-float(gaps.min()):.3g}), a visit the timed run "
                    "does not record")
    return None


def judge_replay(replay: Replay, mission: Mission, tube, formula: Formula,
                 criterion: Optional[NominalCriterion] = None, *, robustness: bool = True) -> Judgement:
    """Judge a replay: the formula on the realised timed run and on the sampled trajectory, the tube.

    Works on the trajectories alone, so it applies as well to a trajectory built by hand; ``criterion``
    is the context's acceptance criterion, built here when not given. ``robustness``: compute the
    time robustness of the formula and its windows (else they are None).
    """
    timed = realised_run(replay, mission)
    dense = trajectory_run(replay, mission, formula)
    realised = timed if timed.satisfiable else None
    deviations = _deviations(replay, mission.n)
    touched = _touched_between_arrivals(replay, mission)
    timed_verdict = _verdict(formula, realised, replay.failure)
    if touched is not None and timed_verdict.satisfied:  # the run would not record a region the robot was in
        timed_verdict = VerdictRecord(False, explanation=touched)
    verdicts = Verdicts(timed_verdict, _verdict(formula, dense, replay.failure), _tube_verdict(deviations, tube))
    measured = _margins(replay, mission, tube, formula, deviations)
    largest = max((s.result.margins.max_tube_ratio for s in replay.segments), default=0.0)
    uniform, per_leg = time_robustness(formula, realised) if realised is not None and robustness else (None, None)
    margins = ReplayMargins(
        measured=bool(measured), **{k: v for k, v in measured.items() if k != "tube"},
        tube={**measured.get("tube", {}), "max_ratio": rounded(largest, 6)},
        windows=window_slacks(formula, realised, robustness=robustness) if realised is not None else None,
        time_robustness=robustness_dict(uniform), time_robustness_per_leg=robustness_dict(per_leg))
    robust = robust_verdict(replay, mission, tube, formula, realised, criterion)
    return Judgement(realised, verdicts, margins, robust)


# ---------------------------------------------------------------------------------------------
# the whole execute stage


@dataclass(frozen=True)
class Execution:
    """The outcome of ``execute``: the report (a JSON-ready dict), the replay, whether satisfied.

    Frozen: what later stages add to the report (the figures drawn, the HTML page, the stages'
    times) gives a new Execution (:meth:`with_report`).
    """

    report: dict
    replay: Replay
    context: MissionContext
    formula: Formula
    realised: Optional[Run]
    satisfied: bool
    trials: list = field(default_factory=list)
    #: the verdicts and margins of the replay, typed (the report holds them as ``to_dict()``)
    verdicts: Optional[Verdicts] = None
    margins: Optional[ReplayMargins] = None

    def with_report(self, **entries) -> "Execution":
        """The same execution with ``entries`` added to (or replacing keys of) its report."""
        return dataclasses.replace(self, report={**self.report, **entries})

    def to_dict(self) -> dict:
        """The report file's content (docs/formats.md)."""
        return dict(self.report)

    def summary(self) -> str:
        """A short human summary (what the CLI prints on stderr)."""
        r = self.report
        lines = [f"{r['mission']['name']}: {'SATISFIED' if self.satisfied else 'VIOLATED'}  {r['formula']}"]
        prov = r.get("provenance") or {}
        if prov.get("status") == "mismatch":
            lines.append("  warning: executed with `allow_mismatch`: " + "; ".join(prov["problems"]))
        for key, v in r["verdicts"].items():
            note = ""
            if key == "trajectory" and not v["satisfied"] and r["verdicts"]["timed_run"]["satisfied"]:
                note = " [the sampled trajectory's reading; the verdict is the timed run's, see docs/mitl.md]"
            lines.append(f"  {key.replace('_', ' ')}: {'satisfied' if v['satisfied'] else 'violated'}"
                         + ("" if v["satisfied"] else f" ({v['explanation']})") + note)
        if r.get("failure"):
            lines.append(f"  stopped: {r['failure']}")
        g = r.get("guarantee")
        if g:
            if g["reasons"]:
                lines.append(f"  guarantee: {g['scope']}: " + "; ".join(g["reasons"]))
            else:
                bound = _shown(g['disturbance_bound'], 'g')
                lines.append(f"  guarantee: {g['scope']} (|d| <= {bound}; tube certified by "
                             f"{g['certificate']}, nominal run robust to the tube)")
        mg = r["margins"]
        if self.realised is not None:  # the formula's own verdict on the timed run, which its robustness keeps
            held = evaluate(self.formula, self.realised).satisfied
            lines.append("  time robustness: " + robustness_text(held, mg.get("time_robustness"),
                                                                  mg.get("time_robustness_per_leg")))
        for w in mg.get("windows", []):
            lines.append("  " + _window_line(w))
        if mg.get("least_avoided_clearance") is not None:
            lines.append(f"  least clearance to avoided regions: {_shown(mg['least_avoided_clearance'], '.3f')}")
        if mg.get("tube"):
            tb = mg["tube"]
            e_dev, e_rad = _shown(tb['max_e_deviation'], '.3f'), _shown(tb['e_radius'], '.3f')
            v_dev, v_rad = _shown(tb['max_v_deviation'], '.3f'), _shown(tb['v_radius'], '.3f')
            lines.append(f"  deviation from nominal: {e_dev} of tube {e_rad} (position), {v_dev} of {v_rad} (velocity)")
            lines.append(f"  largest input {_shown(mg['input']['ratio'], '.0%')} of its bound, "
                         f"largest velocity {_shown(mg['velocity']['ratio'], '.0%')} of its bound")
        if r.get("trials"):
            tr = r["trials"]
            lines.append(f"  trials: {tr['satisfied']}/{tr['count']} satisfied ({_shown(tr['rate'], '.0%')}), "
                         + ", ".join(f"{k['count']} {kind}" for kind, k in tr["kinds"].items())
                         + f"; largest {tr['tube_measure']} = {tr['worst']['tube_ratio']}"
                         + f", least avoided clearance {tr['worst']['least_avoided_clearance']}")
        return "\n".join(printable(line) for line in lines)  # one line each: names and ids escaped


def _shown(value, spec: str) -> str:
    """``value`` formatted with ``spec``, or "n/a" where the report holds null (a value not finite)."""
    if value is None:
        return "n/a"
    if spec.endswith("%") and abs(value) >= 100:  # a ratio of a diverged replay: 3 digits, not 300
        return f"{100 * value:.3g}%"
    return format(value, spec)


def _window_line(w: dict) -> str:
    """One line of the summary for an entry of ``margins.windows``: what happened in its window, and
    how far the arrivals may move before that changes."""
    name = w.get("text", w["conjunct"])
    opened = w.get("opened_at")
    where_ = ""
    if w.get("nested") and opened is not None:
        where_ = (f" (opened at {opened:.1f} s)" if w.get("activations") == 1 else
                  f" (tightest of {w['activations']} openings: opened at {opened:.1f} s)")
    if w.get("nested") and not w.get("activations"):
        return f"{name}: never opened"
    if w["operator"] == "G":
        event = "held throughout its window" if w.get("satisfied") else f"fails at {_shown(w['violated_at'], '.1f')} s"
    elif w["met_at"] is None:
        event = "never met"
    else:
        event = f"met at {_shown(w['met_at'], '.1f')} s"
    if w.get("time_robustness") is None:
        return f"{name}: {event}{where_}"
    ok = bool(w.get("satisfied", w["met_at"] is not None))
    timing = robustness_text(ok, w["time_robustness"], w.get("time_robustness_per_leg"))
    return f"{name}: {event}{where_}; {timing}"


def _verdict(formula: Formula, run: Optional[Run], failure: Optional[str]) -> VerdictRecord:
    if run is None or not run.satisfiable:
        return VerdictRecord(False, explanation=failure or "the replay did not complete")
    v = evaluate(formula, run)
    if v.satisfied:
        return VerdictRecord(True)
    return VerdictRecord(False, format_formula(v.failing) if v.failing is not None else None, v.explanation)


@np.errstate(over="ignore", invalid="ignore")  # a replay that overflows diverged: judged, not warned of
def execute_run(mission: Mission, run: Run, *, formula: Optional[Formula] = None, cycles: Optional[int] = None,
                trials: int = 0, seed: int = 0, ctx: Optional[MissionContext] = None, allow_mismatch: bool = False,
                run_name: str = "the run", max_replay_steps: int = MAX_REPLAY_STEPS,
                progress: Optional[Callable[[int, int], None]] = None) -> Execution:
    """Replay ``run`` on ``mission`` under its disturbance (and ``trials`` others) and judge it.

    Parameters
    ----------
    mission : Mission
        The mission the run was planned on (:func:`tubeplan.load_mission`).
    run : Run
        A satisfiable run, as :func:`tubeplan.synthesize` gives it or a run file holds.
    formula : Formula, optional
        The formula to judge; by default the run's own, else the mission's specification.
    cycles : int, optional
        How often the cycle is replayed; by default until every finite time bound has passed.
    trials : int
        Further replays under other admissible disturbances (worst direction, adversarial, random).
    seed : int
        Seed of the random trials.
    ctx : MissionContext, optional
        A closed loop already built for ``mission`` (saves building the solver again).
    allow_mismatch : bool
        Execute a run planned on another mission, or on this one before an edit; the report's
        ``provenance`` says so. Otherwise such a run is refused with :class:`InputError`.
    run_name : str
        How messages name the run (a file name).
    max_replay_steps : int
        Sampling steps the replays may take in all, the trials' included; a longer replay is refused
        before it starts, with its estimated cost (:data:`~tubeplan.core.limits.MAX_REPLAY_STEPS`).
    progress : callable, optional
        Called with ``(steps done, steps in all)`` as the replay goes.

    Returns
    -------
    Execution
        The replay, the verdicts, the margins and the report (``to_dict()``).
    """
    if not run.satisfiable:
        raise InputError(f"{where(run, 'satisfiable')}: the run file holds no run (satisfiable: false): "
                         "nothing to execute")
    given = formula is not None
    if formula is None:
        if run.formula:
            try:
                formula = parse(run.formula)
            except SpecSyntaxError as exc:
                raise InputError(f"{where(run, 'formula')}: {exc}") from None
        else:
            formula = parse(mission.specification)  # parsed on loading already: cannot fail here
    if cycles is not None:
        origin = "`cycles`"
    elif given:
        origin = "`formula`"
    elif run.formula:
        origin = where(run, "formula")
    else:
        line, column = mission.location("specification")
        origin = ":".join(str(x) for x in (mission.source, line, column) if x) + ": specification"
    _refuse_long_replay(mission, run, formula, cycles, origin, trials, max_replay_steps)
    started = time.perf_counter()
    ctx = ctx or build_context(mission)
    provenance = check_provenance(mission, ctx.tube, run, allow_mismatch=allow_mismatch, run_name=run_name)
    rp = replay_run(ctx, run, formula, cycles=cycles, disturbance="mission", progress=progress)
    judged = judge_replay(rp, mission, ctx.tube, formula, ctx.criterion)
    realised, margins, satisfied = judged.realised, judged.margins.to_dict(), judged.satisfied
    report = {
        "format": REPORT_FORMAT,
        "mission": {"name": mission.name, "sha256": mission.sha256},
        "formula": format_formula(formula),
        "satisfied": satisfied,
        "verdicts": judged.verdicts.to_dict(),
        "failure": rp.failure,
        "replay": {"cycles": rp.repetitions, "segments": len(rp.segments)},
        "transitions": [_segment_dict(s) for s in rp.segments],
        "realised_run": None if realised is None else {
            "prefix": [_step_dict(s) for s in realised.prefix],
            "cycle": [_step_dict(s) for s in realised.cycle],
            "period": float(realised.period)},
        "margins": margins,
        "guarantee": guarantee(mission, ctx.tube, judged.verdicts, judged.robust, rp),
        "provenance": provenance,
        "tube": ctx.tube.to_dict(),
        "plots": [],  # the figures written (filled in by the caller that writes them)
        "generator": {"tubeplan": __version__},
    }
    trial_rows = []
    if trials:
        trial_rows = _trials(ctx, run, formula, rp, trials, seed, cycles)
        report["trials"] = _trial_summary(trial_rows, seed, ctx.tube)
    report["stats"] = {"seconds": round(time.perf_counter() - started, 3)}
    return Execution(report, rp, ctx, formula, realised, satisfied, trial_rows, judged.verdicts, judged.margins)


def _trial_disturbance(ctx: MissionContext, kind: str, index: int, count: int, rng: np.random.Generator,
                       rp: Replay, span: float):
    """The disturbance of one trial of ``kind`` (see :mod:`tubeplan.control.adversary`)."""
    from tubeplan.control import adversary

    m = ctx.mission
    n, bound = m.n, m.dynamics.disturbance_bound
    P = ctx.tube.push_metric()
    if kind == "worst-direction":  # the first from the start, the others switched on at a random time
        start = 0.0 if index == 0 else float(rng.uniform(0.0, span / 2))
        return adversary.worst_direction(n, bound, P, start, rng.normal(size=n))
    if kind == "bang-bang":
        return adversary.sign_feedback(n, bound, P) if index % 2 == 0 else adversary.bang_bang(n, bound, rng, span)
    if kind == "optimised":
        t, _, nominal, _ = rp.trajectory()
        S = ctx.substeps
        u_bar = np.concatenate([seg.result.nominal_inputs for seg in rp.segments])[::S]
        steps = len(u_bar)
        rate = ctx.tube.rate
        window = int(min(40, max(5, math.ceil(4.0 / (rate * ctx.h))))) if rate else 20
        end = min(steps, max(window, round((index + 1) / (count + 1) * steps)))
        d, label, _ = adversary.optimised(ctx, t[::S], nominal[::S], u_bar, end, window, P, rng)
        return d, label
    return random_disturbance(n, bound, rng, span)


def _trials(ctx: MissionContext, run: Run, formula: Formula, rp: Replay, trials: int, seed: int,
            cycles: Optional[int]) -> list:
    """Replay ``run`` under ``trials`` disturbances, the kinds of :data:`tubeplan.control.adversary.KINDS` in turn."""
    from tubeplan.control.adversary import KINDS

    mission = ctx.mission
    rng = np.random.default_rng(seed)
    span = float(run.position(len(run.prefix) + (rp.repetitions + 1) * len(run.cycle))[1])
    rows = []
    for i in range(trials):
        kind = KINDS[i % len(KINDS)]
        count = len(range(i % len(KINDS), trials, len(KINDS)))
        d, label = _trial_disturbance(ctx, kind, i // len(KINDS), count, rng, rp, span)
        replay = replay_run(ctx, run, formula, cycles=cycles, disturbance=d)
        # the timing is the plan's in every trial (each leg is held to its planned time): its
        # robustness is the main replay's
        tj = judge_replay(replay, mission, ctx.tube, formula, ctx.criterion, robustness=False)
        mg = tj.margins.to_dict()
        rows.append({"trial": i, "kind": kind, "disturbance": label, "satisfied": tj.satisfied,
                     **{k: v.satisfied for k, v in tj.verdicts.items()},
                     "e_ratio": mg.get("tube", {}).get("e_ratio"),
                     "tube_ratio": mg.get("tube", {}).get("max_ratio"),
                     "least_avoided_clearance": mg.get("least_avoided_clearance"),
                     "failure": replay.failure,
                     "windows": mg.get("windows", [])})
    return rows


def _trial_summary(rows: list, seed: int, tube) -> dict:
    ok = sum(r["satisfied"] for r in rows)
    e = [r["e_ratio"] for r in rows if r["e_ratio"] is not None]
    fill = [r["tube_ratio"] for r in rows if r["tube_ratio"] is not None]
    c = [r["least_avoided_clearance"] for r in rows if r["least_avoided_clearance"] is not None]
    slack = [min(w["slack_after_start"], w["slack_before_end"] if w["slack_before_end"] is not None else math.inf)
             for r in rows for w in r["windows"] if w["met_at"] is not None]
    kinds: dict = {}
    for r in rows:
        k = kinds.setdefault(r["kind"], {"count": 0, "satisfied": 0, "worst_tube_ratio": None})
        k["count"] += 1
        k["satisfied"] += bool(r["satisfied"])
        if r["tube_ratio"] is not None:
            k["worst_tube_ratio"] = max(k["worst_tube_ratio"] or 0.0, r["tube_ratio"])
    return {"count": len(rows), "seed": seed, "satisfied": ok, "rate": ok / len(rows) if rows else None,
            "tube_measure": ("delta^T M delta / c^2" if tube.metric is not None else
                             "max(|e| / e_radius, |e_v| / v_radius)^2"),
            "inside_tube": all(x <= 1.0 + 1e-6 for x in fill) if fill else None,
            "worst": {"e_ratio": max(e) if e else None, "tube_ratio": max(fill) if fill else None,
                      "least_avoided_clearance": min(c) if c else None,
                      "least_window_slack": rounded(min(slack)) if slack else None},
            "kinds": kinds, "runs": rows}


def _step_dict(s: RunStep) -> dict:
    return {"state": s.state, "time": float(s.time), "labels": sorted(s.labels)}


def _segment_dict(s: Segment) -> dict:
    r = s.result
    return {"source": s.source, "target": s.target,
            "planned": [float(s.planned_start), float(s.planned_end)],
            "start": rounded(s.start), "end": rounded(s.end),
            "planned_duration": float(s.planned_end - s.planned_start),
            "duration": None if r.duration is None else float(r.duration), "accepted": r.accepted, "reason": r.reason,
            "max_e_deviation": rounded(r.margins.max_e_deviation),
            "max_v_deviation": rounded(r.margins.max_v_deviation),
            "min_obstacle_clearance": rounded(r.margins.min_obstacle_clearance),
            "ended_inside_target": r.ended_inside_target, "docking": _docking_dict(s)}


def _docking_dict(s: Segment) -> Optional[dict]:
    """How a replayed move ended: docked at rest at the target's centre, then held until its planned time."""
    r = s.result
    if r.settled is None or s.source == s.target:
        return None
    step = float(Fraction(r.duration) / r.steps) if r.duration is not None and r.steps else None
    return {"began": None if step is None else rounded(s.start + r.settled * step, 6),
            "steps": r.dock_steps,
            "held": None if step is None else rounded((r.steps - r.settled - r.dock_steps) * step, 6),
            "offset": rounded(r.entry_offset, 12) if r.entry_offset is not None else None,
            "budget": rounded(r.entry_budget, 12) if r.entry_budget is not None else None}
