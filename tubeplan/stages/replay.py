"""The replay of a planned run through the closed loop on the uncertain system, and the timed runs it realises.

The run of ``synth`` (docs/formats.md) is replayed transition by transition with the same
closed loop as ``abstract`` (:func:`tubeplan.control.closedloop.simulate_transition`), each transition
starting from the real state where the previous one ended, under the mission's disturbance (or
another admissible one in the Monte Carlo trials). Without ``nominal_reset`` each transition's
nominal starts at rest at its source's centre, where the previous one was docked (the first at
the robot's initial state), exactly as ``abstract`` simulated it, and a move that docks early is
held at its target until its planned time: the nominal trajectory, and with it every arrival
time, is the same whatever the disturbance, and the real robot follows within the tube. The
prefix is replayed once, then the cycle is repeated until every finite time bound of the formula
has passed plus one period (or ``cycles`` times), and closed by one more step back to the cycle's
first state.

A replay gives two timed runs, each a lasso whose cycle is the last full repetition of the run's
cycle (the realised behaviour assumed to repeat): the **timed run** of the times at which each leg
ended (:func:`realised_run`), and the densely sampled real **trajectory** (every integration
substep, :func:`trajectory_run`), a proposition holding while the robot's ball lies inside a
region carrying it. Propositions that occur in the formula only under negation (regions to
avoid, such as ``obs``) are taken to hold there as soon as the ball *touches* such a region, so a
graze counts against the robot. A transition that the closed loop cannot certify (left the tube,
touched an obstacle, left the workspace, did not arrive) ends the replay, with its reason.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Callable, Optional

import numpy as np

from tubeplan.control.closedloop import TransitionResult, simulate_dwell, simulate_transition
from tubeplan.control.dynamics import inside_by_clearance, region_clearance
from tubeplan.control.missioncontext import MissionContext
from tubeplan.core.decimals import rounded
from tubeplan.core.errors import InputError
from tubeplan.core.limits import MAX_REPLAY_SECONDS, MAX_REPLAY_STEPS
from tubeplan.model.formats import Run, RunStep, where
from tubeplan.model.mission import Mission
from tubeplan.model.mitl import Formula, avoided_propositions, formula_horizon

__all__ = ["Segment", "Replay", "STEP_SECONDS", "refuse_long_replay", "replay_run", "realised_run", "region_contact",
           "trajectory_run"]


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

    def to_dict(self) -> dict:
        """The step as the report's ``transitions`` hold it (docs/formats.md)."""
        r = self.result
        return {"source": self.source, "target": self.target,
                "planned": [float(self.planned_start), float(self.planned_end)],
                "start": rounded(self.start), "end": rounded(self.end),
                "planned_duration": float(self.planned_end - self.planned_start),
                "duration": None if r.duration is None else float(r.duration), "accepted": r.accepted,
                "reason": r.reason,
                "max_e_deviation": rounded(r.margins.max_e_deviation),
                "max_v_deviation": rounded(r.margins.max_v_deviation),
                "min_obstacle_clearance": rounded(r.margins.min_obstacle_clearance),
                "ended_inside_target": r.ended_inside_target, "docking": self.docking()}

    def docking(self) -> Optional[dict]:
        """How a replayed move ended: docked at rest at the target's centre, then held until its planned time
        (None for a stay, or a move not docked)."""
        r = self.result
        if r.settled is None or self.source == self.target:
            return None
        step = float(Fraction(r.duration) / r.steps) if r.duration is not None and r.steps else None
        return {"began": None if step is None else rounded(self.start + r.settled * step, 6),
                "steps": r.dock_steps,
                "held": None if step is None else rounded((r.steps - r.settled - r.dock_steps) * step, 6),
                "offset": rounded(r.entry_offset, 12) if r.entry_offset is not None else None,
                "budget": rounded(r.entry_budget, 12) if r.entry_budget is not None else None}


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


def refuse_long_replay(mission: Mission, run: Run, formula: Formula, cycles: Optional[int], origin: str,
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


def region_contact(mission: Mission, chi: np.ndarray) -> tuple:
    """Per region, whether the robot's ball lies inside it and whether it touches it, at each sample,
    and its clearance to it: ``(inside, touch, clearance)``, one row per sample of ``chi``."""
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
    inside, touch, _ = region_contact(mission, real[:, :n])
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
