"""The Monte Carlo trials of ``execute``: the run replayed under other admissible disturbances, and their summary.

``--trials N`` replays the run ``N`` more times, each under one disturbance of norm at most the
mission's bound: the kinds of :data:`tubeplan.control.adversary.KINDS` in turn (the worst direction,
bang-bang, one optimised over a window, random). Each trial is judged as the main replay is, its
time robustness left out (every leg is held to its planned time, so its timing is the plan's);
the report holds every trial and the worst of them (docs/formats.md, ``trials``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import casadi as ca
import numpy as np

from tubeplan.control.missioncontext import MissionContext
from tubeplan.core.casadi_calls import deferred_sigint
from tubeplan.core.decimals import rounded
from tubeplan.model.mitl import Formula
from tubeplan.model.run import Run
from tubeplan.stages.judge import Verdicts, judge_replay
from tubeplan.stages.margins import ReplayMargins
from tubeplan.stages.replay import Replay, replay_run

__all__ = ["random_disturbance", "Trial", "Trials", "run_trials"]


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


@dataclass(frozen=True)
class Trial:
    """One trial: the run replayed under one disturbance (its ``kind`` and description), and what was judged."""

    index: int
    kind: str
    disturbance: str
    verdicts: Verdicts
    margins: ReplayMargins
    failure: Optional[str] = None

    @property
    def satisfied(self) -> bool:
        return self.verdicts.satisfied

    @property
    def e_ratio(self) -> Optional[float]:
        return self.margins.tube.get("e_ratio")

    @property
    def tube_ratio(self) -> Optional[float]:
        """The largest tube measure of the trial (at most 1 inside the tube)."""
        return self.margins.tube.get("max_ratio")

    @property
    def least_avoided_clearance(self) -> Optional[float]:
        return self.margins.least_avoided_clearance

    @property
    def windows(self) -> list:
        return self.margins.windows if self.margins.windows is not None else []

    def to_dict(self) -> dict:
        return {"trial": self.index, "kind": self.kind, "disturbance": self.disturbance, "satisfied": self.satisfied,
                **{k: v.satisfied for k, v in self.verdicts.items()},
                "e_ratio": self.e_ratio, "tube_ratio": self.tube_ratio,
                "least_avoided_clearance": self.least_avoided_clearance, "failure": self.failure,
                "windows": self.windows}


def tube_measure(tube) -> str:
    """What a trial's tube measure is, in the tube's terms."""
    return "delta^T M delta / c^2" if tube.metric is not None else "max(|e| / e_radius, |e_v| / v_radius)^2"


@dataclass(frozen=True)
class Trials:
    """The trials of one execution: each of them (``runs``), the seed they were drawn with, and their summary."""

    seed: int
    runs: tuple
    #: what the tube measure of a trial is (:func:`tube_measure`)
    tube_measure: str

    @property
    def count(self) -> int:
        return len(self.runs)

    @property
    def satisfied(self) -> int:
        """How many trials were satisfied."""
        return sum(r.satisfied for r in self.runs)

    @property
    def rate(self) -> Optional[float]:
        return self.satisfied / self.count if self.runs else None

    @property
    def inside_tube(self) -> Optional[bool]:
        fill = [r.tube_ratio for r in self.runs if r.tube_ratio is not None]
        return all(x <= 1.0 + 1e-6 for x in fill) if fill else None

    @property
    def worst(self) -> dict:
        """The worst over the trials: the largest tube ratios, the least clearance and window slack."""
        e = [r.e_ratio for r in self.runs if r.e_ratio is not None]
        fill = [r.tube_ratio for r in self.runs if r.tube_ratio is not None]
        c = [r.least_avoided_clearance for r in self.runs if r.least_avoided_clearance is not None]
        slack = [min(w["slack_after_start"], w["slack_before_end"] if w["slack_before_end"] is not None else math.inf)
                 for r in self.runs for w in r.windows if w["met_at"] is not None]
        return {"e_ratio": max(e) if e else None, "tube_ratio": max(fill) if fill else None,
                "least_avoided_clearance": min(c) if c else None,
                "least_window_slack": rounded(min(slack)) if slack else None}

    @property
    def kinds(self) -> dict:
        """Per kind of disturbance, in the order first drawn: its trials, how many satisfied, its largest tube ratio."""
        kinds: dict = {}
        for r in self.runs:
            k = kinds.setdefault(r.kind, {"count": 0, "satisfied": 0, "worst_tube_ratio": None})
            k["count"] += 1
            k["satisfied"] += bool(r.satisfied)
            if r.tube_ratio is not None:
                k["worst_tube_ratio"] = max(k["worst_tube_ratio"] or 0.0, r.tube_ratio)
        return kinds

    def to_dict(self) -> dict:
        return {"count": self.count, "seed": self.seed, "satisfied": self.satisfied, "rate": self.rate,
                "tube_measure": self.tube_measure, "inside_tube": self.inside_tube, "worst": self.worst,
                "kinds": self.kinds, "runs": [r.to_dict() for r in self.runs]}


def run_trials(ctx: MissionContext, run: Run, formula: Formula, rp: Replay, trials: int, seed: int,
               cycles: Optional[int]) -> Trials:
    """Replay ``run`` under ``trials`` disturbances, the kinds of :data:`tubeplan.control.adversary.KINDS` in turn
    (``rp``: the main replay, which the optimised disturbances aim along)."""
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
        rows.append(Trial(i, kind, label, tj.verdicts, tj.margins, replay.failure))
    return Trials(seed, tuple(rows), tube_measure(ctx.tube))
