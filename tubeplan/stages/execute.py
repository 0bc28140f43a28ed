"""The execute stage: a planned run replayed and judged, as one Execution, whose report is the report file.

:func:`execute_run` refuses a replay longer than the limits before any simulation, checks that the
run belongs to the mission (its provenance), replays it (:mod:`tubeplan.stages.replay`), judges the
replay (:mod:`tubeplan.stages.judge`), says for which disturbances the verdict holds, and runs the
Monte Carlo trials (:mod:`tubeplan.stages.trials`). The :class:`Execution` holds each part typed;
its :meth:`~Execution.to_dict` is the report file (docs/formats.md, "report").
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from tubeplan import __version__
from tubeplan.control.missioncontext import MissionContext, build_context
from tubeplan.core.errors import InputError, SpecSyntaxError, printable
from tubeplan.core.limits import MAX_REPLAY_STEPS
from tubeplan.logic.evaluator import evaluate
from tubeplan.logic.timing import robustness_text
from tubeplan.model.formats import Run, RunStep, where
from tubeplan.model.mission import Mission
from tubeplan.model.mitl import Formula, format_formula, parse
from tubeplan.model.provenance import check_provenance
from tubeplan.stages.judge import Guarantee, Verdicts, guarantee, judge_replay
from tubeplan.stages.margins import ReplayMargins
from tubeplan.stages.replay import Replay, refuse_long_replay, replay_run
from tubeplan.stages.trials import Trials, run_trials

__all__ = ["REPORT_FORMAT", "ReportFigure", "Execution", "execute_run"]

REPORT_FORMAT = "tubeplan-report/1"


@dataclass(frozen=True)
class ReportFigure:
    """A figure of the report's list (docs/formats.md, ``figures``): its name, file, kind, time span and caption."""

    name: str
    #: the file it was written to (None: drawn for the page only)
    path: Optional[str]
    kind: str
    #: the time span ``[first, last]`` (s) it covers, None for one without time
    span: Optional[list]
    caption: str

    def to_dict(self) -> dict:
        return {"name": self.name, "path": self.path, "kind": self.kind, "span": self.span, "caption": self.caption}


@dataclass(frozen=True)
class Execution:
    """The outcome of ``execute``: the replay, its verdicts and margins, the guarantee, the trials.

    Frozen: what later stages add (the figures drawn, the HTML page, warnings, the stages' times)
    gives a new Execution (:func:`dataclasses.replace`). The report file is :meth:`to_dict`.
    """

    replay: Replay
    context: MissionContext
    formula: Formula
    #: the timed run the replay realised (None: the replay did not complete)
    realised: Optional[Run]
    verdicts: Verdicts
    margins: ReplayMargins
    guarantee: Optional[Guarantee] = None
    #: the run's provenance record (:func:`tubeplan.model.provenance.check_provenance`)
    provenance: Optional[dict] = None
    trials: Optional[Trials] = None
    #: how long the replays and their judging took
    seconds: float = 0.0
    #: the figures written (None: none drawn), the HTML page (None: not written), what was not drawn or written
    figures: Optional[tuple] = None
    html: Optional[str] = None
    plot_warnings: tuple = ()
    #: the seconds each stage of ``tubeplan run`` took (None: not run as a pipeline)
    stages_seconds: Optional[dict] = None

    @property
    def satisfied(self) -> bool:
        return self.verdicts.satisfied

    @property
    def mission(self) -> Mission:
        return self.context.mission

    @property
    def plots(self) -> list:
        """The paths of the figures written, as the report lists them."""
        return [f.path for f in self.figures or ()]

    def to_dict(self) -> dict:
        """The report file's content (docs/formats.md)."""
        rp, realised = self.replay, self.realised
        report = {
            "format": REPORT_FORMAT,
            "mission": {"name": self.mission.name, "sha256": self.mission.sha256},
            "formula": format_formula(self.formula),
            "satisfied": self.satisfied,
            "verdicts": self.verdicts.to_dict(),
            "failure": rp.failure,
            "replay": {"cycles": rp.repetitions, "segments": len(rp.segments)},
            "transitions": [s.to_dict() for s in rp.segments],
            "realised_run": None if realised is None else {
                "prefix": [_step_dict(s) for s in realised.prefix],
                "cycle": [_step_dict(s) for s in realised.cycle],
                "period": float(realised.period)},
            "margins": self.margins.to_dict(),
            "guarantee": None if self.guarantee is None else self.guarantee.to_dict(),
            "provenance": self.provenance,
            "tube": self.context.tube.to_dict(),
            "plots": self.plots,
            "generator": {"tubeplan": __version__},
        }
        if self.trials is not None:
            report["trials"] = self.trials.to_dict()
        report["stats"] = {"seconds": self.seconds}
        if self.stages_seconds is not None:
            report["stages_seconds"] = dict(self.stages_seconds)
        if self.figures is not None:
            report["figures"] = [f.to_dict() for f in self.figures]
        if self.html is not None:
            report["html"] = self.html
        if self.plot_warnings:
            report["plot_warnings"] = list(self.plot_warnings)
        return report

    def summary(self) -> str:
        """A short human summary (what the CLI prints on stderr)."""
        verdict = "SATISFIED" if self.satisfied else "VIOLATED"
        lines = [f"{self.mission.name}: {verdict}  {format_formula(self.formula)}"]
        prov = self.provenance or {}
        if prov.get("status") == "mismatch":
            lines.append("  warning: executed with `allow_mismatch`: " + "; ".join(prov["problems"]))
        for key, v in self.verdicts.items():
            note = ""
            if key == "trajectory" and not v.satisfied and self.verdicts.timed_run.satisfied:
                note = " [the sampled trajectory's reading; the verdict is the timed run's, see docs/mitl.md]"
            lines.append(f"  {key.replace('_', ' ')}: {'satisfied' if v.satisfied else 'violated'}"
                         + ("" if v.satisfied else f" ({v.explanation})") + note)
        if self.replay.failure:
            lines.append(f"  stopped: {self.replay.failure}")
        g = self.guarantee
        if g is not None:
            if g.reasons:
                lines.append(f"  guarantee: {g.scope}: " + "; ".join(g.reasons))
            else:
                bound = _shown(g.disturbance_bound, 'g')
                lines.append(f"  guarantee: {g.scope} (|d| <= {bound}; tube certified by "
                             f"{g.certificate}, nominal run robust to the tube)")
        mg = self.margins
        if self.realised is not None:  # the formula's own verdict on the timed run, which its robustness keeps
            held = evaluate(self.formula, self.realised).satisfied
            lines.append("  time robustness: " + robustness_text(held, mg.time_robustness, mg.time_robustness_per_leg))
        for w in mg.windows or []:
            lines.append("  " + _window_line(w))
        if mg.least_avoided_clearance is not None:
            lines.append(f"  least clearance to avoided regions: {_shown(mg.least_avoided_clearance, '.3f')}")
        if mg.tube:
            tb = mg.tube
            e_dev, e_rad = _shown(tb['max_e_deviation'], '.3f'), _shown(tb['e_radius'], '.3f')
            v_dev, v_rad = _shown(tb['max_v_deviation'], '.3f'), _shown(tb['v_radius'], '.3f')
            lines.append(f"  deviation from nominal: {e_dev} of tube {e_rad} (position), {v_dev} of {v_rad} (velocity)")
            lines.append(f"  largest input {_shown(mg.input['ratio'], '.0%')} of its bound, "
                         f"largest velocity {_shown(mg.velocity['ratio'], '.0%')} of its bound")
        if self.trials is not None:
            tr = self.trials
            lines.append(f"  trials: {tr.satisfied}/{tr.count} satisfied ({_shown(tr.rate, '.0%')}), "
                         + ", ".join(f"{k['count']} {kind}" for kind, k in tr.kinds.items())
                         + f"; largest {tr.tube_measure} = {tr.worst['tube_ratio']}"
                         + f", least avoided clearance {tr.worst['least_avoided_clearance']}")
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
        The replay, the verdicts, the margins, the guarantee and the trials; the report is its ``to_dict()``.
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
    refuse_long_replay(mission, run, formula, cycles, origin, trials, max_replay_steps)
    started = time.perf_counter()
    ctx = ctx or build_context(mission)
    provenance = check_provenance(mission, ctx.tube, run, allow_mismatch=allow_mismatch, run_name=run_name)
    rp = replay_run(ctx, run, formula, cycles=cycles, disturbance="mission", progress=progress)
    judged = judge_replay(rp, mission, ctx.tube, formula, ctx.criterion)
    promise = guarantee(mission, ctx.tube, judged.verdicts, judged.robust, rp)
    tried = run_trials(ctx, run, formula, rp, trials, seed, cycles) if trials else None
    return Execution(rp, ctx, formula, judged.realised, judged.verdicts, judged.margins, promise, provenance, tried,
                     seconds=round(time.perf_counter() - started, 3))


def _step_dict(s: RunStep) -> dict:
    """A position of the realised run as the report holds it."""
    return {"state": s.state, "time": float(s.time), "labels": sorted(s.labels)}
