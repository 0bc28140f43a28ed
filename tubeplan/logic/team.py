"""The meaning of a team's plan: qualified formulas, the joint timed word of concurrent runs, the team plan.

A team is a list of robots, each with its own WTS and MITL formula, and an optional team formula
over propositions qualified by robot id (``r1.home``). The robots move concurrently on one clock.
The *joint run* (:func:`joint_run`) has a position at every time any robot arrives somewhere; at a
position, ``ri.p`` holds iff robot ``ri`` is in a region labelled ``p`` then (arriving, or staying
on a self-loop), and ``ri.@`` (:func:`arrival`) holds iff ``ri`` arrives then. Each robot's formula
is judged on its own run, the team formula on the joint run (docs/mitl.md, "Teams"). A robot's
formula read on its own run is the same as :func:`on_own_run` of it read on the joint run, so that
one formula over the joint run says everything (:mod:`tubeplan.logic.teamproduct` searches it).

:class:`TeamPlan` is what the team's synthesis returns, in either mode
(:mod:`tubeplan.logic.teamproduct`, :mod:`tubeplan.logic.teamcbs`).
"""
from __future__ import annotations

import math
from bisect import bisect_left
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Mapping, Optional, Sequence

from tubeplan.core.decimals import decimal_number
from tubeplan.logic.evaluator import Verdict, evaluate
from tubeplan.logic.product import Lasso, ProductLimitError, shortest_form, time_unit
from tubeplan.model import mitl
from tubeplan.model.formats import run_to_dict
from tubeplan.model.run import Run, RunStep
from tubeplan.model.wts import WTS

__all__ = ["TEAM_RUN_FORMAT", "TeamRobot", "TeamLimitError", "TeamPlan", "qualify", "arrival", "on_own_run",
           "fraction_lcm", "joint_run", "joint_cost", "judge", "part_id", "part_labels", "lasso_run"]

TEAM_RUN_FORMAT = "tubeplan-team-run/1"


@dataclass(frozen=True)
class TeamRobot:
    """One robot of a team: its id (the qualifier of its propositions), its WTS and its own formula."""

    id: str
    wts: WTS
    formula: mitl.Formula = mitl.Const(True)


class TeamLimitError(ProductLimitError):
    """The team's search grew beyond its size limit (exit status 2)."""


def qualify(formula: mitl.Formula, rid: str) -> mitl.Formula:
    """``formula`` with every proposition ``p`` renamed ``rid.p``."""
    if isinstance(formula, mitl.Prop):
        return mitl.Prop(f"{rid}.{formula.name}")
    if isinstance(formula, mitl.Const):
        return formula
    fields = {name: getattr(formula, name) for name in getattr(formula, "__dataclass_fields__", ())}
    for name in ("arg", "left", "right"):
        if name in fields:
            fields[name] = qualify(fields[name], rid)
    return type(formula)(**fields)


def arrival(rid: str) -> str:
    """The proposition that holds at the positions of the joint run where robot ``rid`` arrives."""
    return f"{rid}.@"


def on_own_run(formula: mitl.Formula, rid: str) -> mitl.Formula:
    """The formula over the joint run that holds exactly when robot ``rid``'s run satisfies ``formula``.

    Robot ``rid``'s positions are the joint positions carrying :func:`arrival`, where its qualified
    labels are those of its run; every subformula is read only there: ``F_I g`` becomes
    ``F_I (@ & g)``, ``G_I g`` becomes ``G_I (@ -> g)``, ``g U_I h`` becomes ``(@ -> g) U_I (@ & h)``,
    and ``X_I g`` (the robot's next arrival lies at a delay in ``I`` and satisfies ``g``) becomes
    ``G_J !@ & F_K @ & X (!@ U (@ & g))`` with ``J`` the delays in ``(0, ∞)`` below ``I`` and ``K``
    those in ``(0, ∞)`` up to its end.
    """
    here = mitl.Prop(arrival(rid))

    def own(f: mitl.Formula) -> mitl.Formula:
        if isinstance(f, mitl.Prop):
            return mitl.Prop(f"{rid}.{f.name}")
        if isinstance(f, mitl.Const):
            return f
        if isinstance(f, mitl.Eventually):
            return mitl.Eventually(f.interval, mitl.And(here, own(f.arg)))
        if isinstance(f, mitl.Always):
            return mitl.Always(f.interval, mitl.Implies(here, own(f.arg)))
        if isinstance(f, mitl.Until):
            return mitl.Until(f.interval, mitl.Implies(here, own(f.left)), mitl.And(here, own(f.right)))
        if isinstance(f, mitl.Next):
            iv = f.interval
            below = mitl.Interval(Fraction(0), iv.lo, lo_closed=False, hi_closed=not iv.lo_closed)
            upto = mitl.Interval(Fraction(0), iv.hi, lo_closed=False, hi_closed=iv.hi_closed)
            first = mitl.Until(mitl.UNBOUNDED, mitl.Not(here), mitl.And(here, own(f.arg)))
            return mitl.And(mitl.And(mitl.Always(below, mitl.Not(here)), mitl.Eventually(upto, here)),
                            mitl.Next(mitl.UNBOUNDED, first))
        fields = {name: getattr(f, name) for name in f.__dataclass_fields__}  # type: ignore[attr-defined]
        for name in ("arg", "left", "right"):
            if name in fields:
                fields[name] = own(fields[name])
        return type(f)(**fields)

    return own(formula)


def fraction_lcm(values: Sequence[Fraction]) -> Fraction:
    """The least common multiple of positive exact rationals: ``lcm(a/b, c/d) = lcm(a, c) / gcd(b, d)``."""
    out = Fraction(values[0])
    for v in values[1:]:
        v = Fraction(v)
        out = Fraction(math.lcm(out.numerator, v.numerator), math.gcd(out.denominator, v.denominator))
    return out


def _text(x: Fraction) -> str:
    return str(Fraction(x))


def part_id(rid: str, part: tuple) -> str:
    """Robot ``rid``'s share of a joint state id: ``rid:s`` when it arrives at ``s``, and
    ``rid:s>t(e of d)`` when it is ``e`` seconds into a transition of ``d`` seconds from ``s`` to ``t``."""
    if len(part) == 1:
        return f"{rid}:{part[0]}"
    s, t, d, elapsed = part
    return f"{rid}:{s}>{t}({_text(elapsed)} of {_text(d)})"


def part_labels(rid: str, part: tuple, labels: frozenset) -> frozenset:
    """The joint labels robot ``rid`` contributes: its qualified ``labels`` (those of the state it
    arrives at, or stays in) and its arrival; nothing during a move between two different states."""
    if len(part) == 1:
        return frozenset(f"{rid}.{p}" for p in labels) | {arrival(rid)}
    if part[0] == part[1]:
        return frozenset(f"{rid}.{p}" for p in labels)
    return frozenset()


def _positions(run: Run, horizon: Fraction) -> list:
    """The run's positions ``(time, step)`` before ``horizon``, and the first one at or after it."""
    out = []
    i = 0
    while True:
        step, m = run._step(i)
        t = step.time + m * run.period
        out.append((t, step))
        if t >= horizon:
            return out
        i += 1


def joint_run(runs: Mapping[str, Run], formula: Optional[str] = None) -> Run:
    """The joint run of the robots' runs on the shared clock, in shortest form (docs/mitl.md, "Teams").

    Parameters
    ----------
    runs : mapping of str to Run
        Each robot's satisfiable lasso run, keyed by robot id, each starting at time 0.
    formula : str, optional
        The team formula's text, kept in the run.

    Returns
    -------
    Run
        A position at every arrival time of any robot; its state is the joint state id, the robots'
        :func:`part_id` joined by ``|``, and its labels the robots' :func:`part_labels`. The prefix
        holds the positions before ``T``, the latest time a robot's cycle begins; the cycle those in
        ``[T, T + period)``, the period being the least common multiple of the robots' periods;
        both then shrink to the shortest form of the joint run.
    """
    if not runs:
        raise ValueError("a team has at least one robot")
    for rid, run in runs.items():
        if not run.satisfiable or not run.cycle:
            raise ValueError(f"robot {rid}: no run (satisfiable: false)")
        first = (run.prefix or run.cycle)[0]
        if first.time != 0:
            raise ValueError(f"robot {rid}: its run starts at {first.time} s, not at 0 s on the shared clock")
    start = max(Fraction(run.cycle[0].time) for run in runs.values())
    period = fraction_lcm([Fraction(run.period) for run in runs.values()])
    horizon = start + period
    tracks = {rid: _positions(run, horizon) for rid, run in runs.items()}
    times = sorted({t for track in tracks.values() for t, _ in track if t < horizon})
    keyed = {rid: [t for t, _ in track] for rid, track in tracks.items()}
    labels_of: dict = {}
    entries = []
    for t in times:
        ids: list[str] = []
        labels: frozenset = frozenset()
        for rid, track in tracks.items():
            k = bisect_left(keyed[rid], t)
            if keyed[rid][k] == t:
                part: tuple = (track[k][1].state,)
                own = track[k][1].labels
            else:
                (t0, s0), (t1, s1) = track[k - 1], track[k]
                part = (s0.state, s1.state, t1 - t0, t - t0)
                own = s0.labels
            ids.append(part_id(rid, part))
            labels |= part_labels(rid, part, own)
        sid = "|".join(ids)
        labels_of[sid] = labels
        entries.append((sid, t))
    unit = time_unit([t for _, t in entries] + [period])
    ticks = lambda t: int(t / unit)  # noqa: E731
    lasso = shortest_form(Lasso([(s, ticks(t)) for s, t in entries if t < start],
                                [(s, ticks(t)) for s, t in entries if t >= start], ticks(period)))
    return lasso_run(lasso, unit, labels_of, formula)


def lasso_run(lasso: Lasso, unit: Fraction, labels: Mapping[str, frozenset], formula: Optional[str] = None) -> Run:
    """The timed run of a lasso in ticks of ``unit``, each state with its ``labels``."""
    step = lambda s, k: RunStep(s, k * unit, labels[s])  # noqa: E731
    return Run(True, tuple(step(s, k) for s, k in lasso.prefix), tuple(step(s, k) for s, k in lasso.cycle),
               lasso.period * unit, formula=formula)


def joint_cost(run: Run) -> Fraction:
    """The measure both modes minimise: the joint run's prefix duration plus its period (shortest form)."""
    return Fraction(run.cycle[0].time) + Fraction(run.period)


def judge(robots: Sequence[TeamRobot], team: Optional[mitl.Formula], runs: Mapping[str, Run]) -> list:
    """The verdicts of a team plan: ``[(robot id or "team", Verdict)]``, each robot's formula on its own
    run and the team formula on the joint run."""
    out: list[tuple[str, Verdict]] = [(r.id, evaluate(r.formula, runs[r.id])) for r in robots]
    if team is not None:
        out.append(("team", evaluate(team, joint_run(runs))))
    return out


@dataclass(frozen=True)
class TeamPlan:
    """A team's plan: one lasso per robot on the shared clock, or the reason there is none.

    ``mode`` is ``"exact"`` or ``"decoupled"``; ``least`` is ``{"proven": True}`` when no team plan
    costs less, else ``{"proven": False, "lower_bound": seconds, "why": text}``; ``duration`` is the
    joint run's prefix duration plus its ``period`` (:func:`joint_cost`), the quantity minimised.
    """

    satisfiable: bool
    mode: str
    runs: Mapping[str, Run] = field(default_factory=dict)
    joint: Optional[Run] = None
    least: Mapping = field(default_factory=dict)
    reason: Optional[str] = None
    formulas: Mapping[str, str] = field(default_factory=dict)
    team: Optional[str] = None
    statistics: Mapping = field(default_factory=dict)

    @property
    def period(self) -> Optional[Fraction]:
        """The joint period: the least common multiple of the robots' periods."""
        return None if self.joint is None else Fraction(self.joint.period)

    @property
    def duration(self) -> Optional[Fraction]:
        return None if self.joint is None else joint_cost(self.joint)

    def to_dict(self) -> dict:
        """The team run file's content (docs/formats.md, "Team run")."""
        out: dict = {"format": TEAM_RUN_FORMAT, "mode": self.mode, "satisfiable": self.satisfiable}
        if self.team is not None:
            out["team"] = self.team
        robots = []
        for rid, formula in self.formulas.items():
            entry: dict = {"id": rid, "formula": formula}
            if rid in self.runs:
                run = self.runs[rid]
                entry.update({k: v for k, v in run_to_dict(run).items() if k in ("prefix", "cycle", "period")})
            robots.append(entry)
        out["robots"] = robots
        if self.satisfiable:
            assert self.period is not None and self.duration is not None
            out["period"] = decimal_number(self.period)
            out["duration"] = decimal_number(self.duration)
            out["least"] = dict(self.least)
        else:
            out["reason"] = self.reason or "no team plan"
        if self.statistics:
            out["statistics"] = dict(self.statistics)
        return out
