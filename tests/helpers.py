"""Shared test pieces: the mission fixtures and ``tubeplan check`` as a user runs it; a naive lasso
evaluator, random WTSs and formulas, lasso enumeration, the known WTSs of the synth, automaton
and TChecker tests, and hand-built closed-loop results, replays, executions and trials for execute,
its figures and its page.

The evaluator is a second, deliberately naive oracle written from docs/mitl.md (it walks the
unrolled run); :func:`check_holds` also asks the reference evaluator and insists they agree.
"""
from __future__ import annotations

import dataclasses
import itertools
from fractions import Fraction
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from click.testing import CliRunner
from hypothesis import strategies as st

from tubeplan.cli.commands import cli
from tubeplan.control.closedloop import TransitionResult
from tubeplan.control.loopstate import Margins, SolveLog
from tubeplan.logic.evaluator import holds as reference_holds
from tubeplan.model import mitl
from tubeplan.model.formats import dumps, wts_to_dict
from tubeplan.model.run import Run, RunStep
from tubeplan.model.wts import WTS, State, Transition
from tubeplan.stages.execute import Execution
from tubeplan.stages.judge import VerdictRecord, Verdicts, judge_replay
from tubeplan.stages.margins import ReplayMargins
from tubeplan.stages.replay import Replay, Segment
from tubeplan.stages.trials import Trial, Trials

Fr = Fraction

PAPER = Path(__file__).parent.parent / "missions" / "paper.yaml"
PAPER_FEASIBLE = PAPER.with_name("paper-feasible.yaml")
FIXTURES = Path(__file__).parent / "fixtures" / "missions"
GOOD = FIXTURES / "good" / "small.yaml"

_HAND_BUILT = """\
workspace: {lower: [-5, -5], upper: [5, 5]}
robot: {radius: 0.1, initial: {position: [-3, 0]}}
dynamics:
  position: [x, y]
  velocity: [vx, vy]
  input: [ux, uy]
  f: [ux, uy]
  disturbance_bound: 0.05
constraints:
  velocity: {lower: [-4, -4], upper: [4, 4]}
  input: {lower: [-2, -2], upper: [2, 2]}
tube: {mode: given, k: 2, e_radius: 0.1, v_radius: 0.2}
nmpc: {sampling_time: 0.1, horizon: 1.0, terminal_epsilon: 0.1}
regions:
  - {id: A, center: [-3, 0], radius: 0.5, labels: []}
"""


def hand_built_mission(name: str, regions: str) -> str:
    """The text of a mission for hand-built replays: a point robot (``f = u``) on a given tube,
    region A at its start (-3, 0), then ``regions`` (further region entries and the specification)."""
    return f"tubeplan: 1\nname: {name}\n" + _HAND_BUILT + regions


def rest(ctx, region_id):
    """The state at rest at the centre of region ``region_id`` of a loop context's mission."""
    return np.r_[ctx.mission.region(region_id).center, np.zeros(ctx.mission.n)]


def run_check(*args):
    """``tubeplan check ARGS`` through click's runner; never a traceback, never an uncaught exception."""
    result = CliRunner().invoke(cli, ["check", *map(str, args)])
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


# -- a naive lasso evaluator (docs/mitl.md, pointwise, non-strict) ---------------------------


def lasso_holds(f: mitl.Formula, run: Run) -> bool:
    """Whether ``run`` satisfies ``f``, by recursion over the unrolled run (one cycle turn decides an unbounded until)."""
    P, n = len(run.prefix), len(run.cycle)

    def canon(i):
        return i if i < P + n else P + (i - P) % n

    def t(i):
        return run.position(i)[1]

    @lru_cache(maxsize=None)
    def sat(g, i):
        if isinstance(g, mitl.Const):
            return g.value
        if isinstance(g, mitl.Prop):
            return g.name in run.position(i)[2]
        if isinstance(g, mitl.Not):
            return not sat(g.arg, i)
        if isinstance(g, mitl.And):
            return sat(g.left, i) and sat(g.right, i)
        if isinstance(g, mitl.Or):
            return sat(g.left, i) or sat(g.right, i)
        if isinstance(g, mitl.Implies):
            return (not sat(g.left, i)) or sat(g.right, i)
        if isinstance(g, mitl.Iff):
            return sat(g.left, i) == sat(g.right, i)
        if isinstance(g, mitl.Next):
            return g.interval.contains(t(i + 1) - t(i)) and sat(g.arg, canon(i + 1))
        if isinstance(g, mitl.Always):
            return not sat(mitl.Eventually(g.interval, mitl.Not(g.arg)), i)
        if isinstance(g, mitl.Eventually):
            return sat(mitl.Until(g.interval, mitl.Const(True), g.arg), i)
        if isinstance(g, mitl.Until):
            iv, inside_run = g.interval, 0
            for j in itertools.count(i):
                d = t(j) - t(i)
                if iv.hi is not None and d > iv.hi:
                    return False
                if iv.contains(d):
                    if sat(g.right, canon(j)):
                        return True
                    if iv.hi is None and j >= P:
                        inside_run += 1  # the rest repeats with the cycle: one full turn decides
                        if inside_run > n:
                            return False
                if not sat(g.left, canon(j)):
                    return False
        raise TypeError(g)

    return sat(f, 0)


def check_holds(f, run):
    """:func:`lasso_holds`, asserted equal to the reference evaluator's verdict."""
    ours = lasso_holds(f, run)
    assert reference_holds(f, run) == ours
    return ours


# -- random WTSs and formulas --------------------------------------------------------------

PROPS = ["p", "q", "r"]
DURATIONS = [Fr(1, 2), Fr(1), Fr(3, 2), Fr(5, 2)]
BOUNDS = [Fr(0), Fr(1, 2), Fr(1), Fr(3, 2), Fr(2), Fr(3)]


@st.composite
def wts_strategy(draw):
    n = draw(st.integers(2, 4))
    ids = [f"s{i}" for i in range(n)]
    states = tuple(State(i, frozenset(draw(st.lists(st.sampled_from(PROPS), max_size=2)))) for i in ids)
    # most states get a way out, so that infinite runs usually exist and the formula decides
    pairs = [(i, draw(st.sampled_from(ids))) for i in ids if draw(st.integers(0, 5))]
    pairs += draw(st.lists(st.tuples(st.sampled_from(ids), st.sampled_from(ids)), max_size=5))
    pairs = list(dict.fromkeys(pairs))
    transitions = tuple(Transition(a, b, draw(st.sampled_from(DURATIONS))) for a, b in pairs)
    initial = tuple(draw(st.lists(st.sampled_from(ids), min_size=1, max_size=2, unique=True)))
    return WTS(states, initial, transitions)


@st.composite
def interval_strategy(draw):
    kind = draw(st.sampled_from(["default", "bounded", "unbounded", "punctual", "bounded", "empty"]))
    if kind == "default":
        return mitl.Interval()
    lo = draw(st.sampled_from(BOUNDS))
    if kind == "empty":  # [a,a), (a,a]: legal, and contain no delay
        closed = draw(st.booleans())
        return mitl.Interval(lo, lo, closed, not closed)
    if kind == "unbounded":
        return mitl.Interval(lo, None, draw(st.booleans()), False)
    if kind == "punctual":
        return mitl.Interval(lo, lo, True, True)
    hi = lo + draw(st.sampled_from([Fr(1, 2), Fr(1), Fr(2), Fr(3)]))
    return mitl.Interval(lo, hi, draw(st.booleans()), draw(st.booleans()))


def formula_strategy(depth=3):
    leaf = st.one_of(st.sampled_from(PROPS).map(mitl.Prop), st.booleans().map(mitl.Const))
    if depth == 0:
        return leaf
    sub = formula_strategy(depth - 1)
    return st.one_of(
        leaf,
        sub.map(mitl.Not),
        st.builds(mitl.And, sub, sub),
        st.builds(mitl.Or, sub, sub),
        st.builds(mitl.Implies, sub, sub),
        st.builds(mitl.Iff, sub, sub),
        st.builds(mitl.Next, interval_strategy(), sub),
        st.builds(mitl.Eventually, interval_strategy(), sub),
        st.builds(mitl.Always, interval_strategy(), sub),
        st.builds(mitl.Until, interval_strategy(), sub, sub),
    )


# -- brute force --------------------------------------------------------------------------


def lasso_run(wts: WTS, prefix: list, cycle: list, duration: dict) -> Run:
    labels = {s.id: s.labels for s in wts.states}
    steps, time = [], Fr(0)
    seq = prefix + cycle
    for k, sid in enumerate(seq):
        if k:
            time += duration[seq[k - 1], sid]
        steps.append(RunStep(sid, time, labels[sid]))
    period = steps[-1].time - steps[len(prefix)].time + duration[cycle[-1], cycle[0]]
    return Run(True, tuple(steps[: len(prefix)]), tuple(steps[len(prefix):]), period)


def all_lassos(wts: WTS, max_prefix=3, max_cycle=3):
    """Every lasso of the WTS with a prefix of at most ``max_prefix`` and a cycle of at most ``max_cycle`` states."""
    duration = {(t.source, t.target): t.duration for t in wts.transitions}
    succ = {s.id: [t.target for t in wts.transitions if t.source == s.id] for s in wts.states}

    def paths(start, length):
        if length == 1:
            yield [start]
            return
        for p in paths(start, length - 1):
            for nxt in succ[p[-1]]:
                yield p + [nxt]

    for init in wts.initial:
        for total in range(1, max_prefix + max_cycle + 1):
            for path in paths(init, total):
                for split in range(max(0, total - max_cycle), min(max_prefix, total - 1) + 1):
                    prefix, cycle = path[:split], path[split:]
                    if (cycle[-1], cycle[0]) in duration:
                        yield lasso_run(wts, prefix, cycle, duration)


# -- known WTSs and formulas -----------------------------------------------------------------


def wts_of(states, transitions, initial):
    return WTS(tuple(State(i, frozenset(l)) for i, l in states), tuple(initial),
               tuple(Transition(a, b, Fr(d)) for a, b, d in transitions))


def pinwheel(a):
    ids = ["p1", "p2", "p3"]
    wts = wts_of([(i, [i]) for i in ids], [(x, y, 1) for x in ids for y in ids], ["p1"])
    parts = [
        mitl.And(mitl.Eventually(mitl.Interval(), mitl.Prop(p)),
                 mitl.Always(mitl.Interval(), mitl.Implies(
                     mitl.Prop(p), mitl.Eventually(mitl.Interval(Fr(1), Fr(ai), True, True), mitl.Prop(p)))))
        for p, ai in zip(ids, a)
    ]
    return wts, parts[0] if len(parts) == 1 else mitl.And(parts[0], mitl.And(parts[1], parts[2]))


def paper_wts():
    states = [("R1", []), ("R2", ["obs"]), ("R3", []), ("R4", ["obs"]), ("R5", ["goal1"]), ("R6", ["obs"]),
              ("R9", []), ("R12", []), ("R11", ["goal2"])]
    transitions = [("R1", "R3", "5.2"), ("R3", "R5", "6.1"), ("R5", "R9", "4.5"), ("R9", "R12", "7.1"),
                   ("R12", "R11", "4.8"), ("R11", "R11", "2"),
                   # shortcuts through obstacles, and a too early goal1
                   ("R1", "R2", "1.0"), ("R2", "R5", "1.0"), ("R5", "R6", "2.0"), ("R6", "R11", "2.0"),
                   ("R1", "R5", "3.0"), ("R11", "R1", "3.0")]
    return wts_of(states, transitions, ["R1"])


def paper_formula():
    I = mitl.Interval
    return mitl.And(mitl.Always(I(), mitl.Not(mitl.Prop("obs"))),
                    mitl.And(mitl.Eventually(I(Fr(6), Fr(12), True, True), mitl.Prop("goal1")),
                             mitl.Eventually(I(Fr(20), Fr(30), True, True), mitl.Prop("goal2"))))


def paper_wts_file(folder: Path, specification: str) -> Path:
    """The paper's WTS written as ``folder/wts.json``, with ``specification`` as its mission's."""
    data = wts_to_dict(paper_wts())
    data["mission"] = {"name": "paper", "specification": specification}
    path = Path(folder) / "wts.json"
    path.write_text(dumps(data))
    return path


# -- hand-built closed-loop results (no solver) ----------------------------------------------

DT = 0.01  # the substep of a hand-built trajectory (s)


def line(start, stop):
    """The path ``s -> (1 - s) start + s stop`` of :func:`transition_result`, s in [0, 1]."""
    return lambda s: np.multiply(1 - s, start) + np.multiply(s, stop)


def transition_result(source, target, t0, duration, path, *, offset=None, wobble=0.0, driven=False,
                      margins=(0.0, 0.0, 0.0, 1.0, 1.0)) -> TransitionResult:
    """A certified-looking closed-loop result following ``path(s)``, s in [0, 1], at rest at both ends.

    ``offset(t)`` moves the nominal state along the first coordinate; ``wobble`` sways the real position
    around the nominal one by ``wobble * sin(t)``; ``driven``: the inputs are the path's accelerations (the
    nominal ones 0.9 of them), not zero; ``margins``: the :class:`~tubeplan.control.loopstate.Margins`.
    """
    t = t0 + np.arange(0, round(duration / DT) + 1) * DT
    s = (t - t0) / duration
    s = 3 * s**2 - 2 * s**3  # smooth start and stop
    pos = np.array([path(x) for x in s])
    vel = np.gradient(pos, t, axis=0)
    real = np.hstack([pos + wobble * np.sin(t)[:, None], vel])
    nominal = np.hstack([pos, vel])
    if offset is not None:
        nominal[:, 0] += offset(t)
    inputs = np.gradient(vel, t, axis=0)[:-1] if driven else np.zeros((len(t) - 1, pos.shape[1]))
    return TransitionResult(
        source=source, target=target, accepted=True, reason="accepted", duration=duration,
        steps=round(duration / 0.1), t=t, real=real, nominal=nominal, inputs=inputs, nominal_inputs=inputs * 0.9,
        solving=SolveLog(), margins=Margins(*margins), ended_inside_target=True)


def hand_replay(steps, *, repetitions: int = 1, **style) -> Replay:
    """A replay of ``steps`` one after the other from 0 s, as execute replays a run.

    Each step is ``(source, target, duration, path)`` (:func:`transition_result`'s path), or with a
    fifth entry, a dict of that step's own options: ``planned`` (its planned duration, if not the
    real one) and any of :func:`transition_result`'s, which ``style`` gives every step. The last
    step is the cycle, which ``steps`` holds ``repetitions`` times; the others are the prefix. The
    times are exact decimals, as the closed loop gives them.
    """
    segments, t, planned = [], Fraction(0), Fraction(0)
    for source, target, duration, path, *own in steps:
        options = {**style, **(own[0] if own else {})}
        d = Fraction(str(duration))
        own_plan = options.pop("planned", None)
        p = Fraction(str(duration if own_plan is None else own_plan))
        result = transition_result(source, target, float(t), float(d), path, **options)
        segments.append(Segment(source, target, planned, planned + p, float(t), dataclasses.replace(result, duration=d),
                                t))
        t, planned = t + d, planned + p
    return Replay(tuple(segments), prefix_steps=len(segments) - repetitions, cycle_len=1, repetitions=repetitions)


def hand_execution(mission, replay: Replay, formula=None) -> Execution:
    """``replay`` on ``mission`` judged on ``formula`` (a formula or its text; by default the mission's
    specification) on the mission's own tube, as execute gives it but with no guarantee, provenance
    or trials."""
    from tubeplan.control.tube import compute_tube

    tube = compute_tube(mission)
    f = mitl.parse(formula or mission.specification) if not isinstance(formula, mitl.Formula) else formula
    j = judge_replay(replay, mission, tube, f)
    return Execution(replay, SimpleNamespace(mission=mission, tube=tube), f, j.realised, j.verdicts, j.margins)


def hand_trials(rows, *, seed: int = 0, tube_measure: str = "box") -> Trials:
    """Monte Carlo trials from ``rows``, each a dict of ``trial``, ``kind``, ``satisfied``, ``tube_ratio`` and
    ``least_avoided_clearance``, and optionally ``disturbance`` and ``failure``."""
    def trial(r) -> Trial:
        verdict = VerdictRecord(r["satisfied"])
        margins = ReplayMargins(measured=True, least_avoided_clearance=r["least_avoided_clearance"],
                                tube={"max_ratio": r["tube_ratio"]})
        return Trial(r["trial"], r["kind"], r.get("disturbance", ""), Verdicts(verdict, verdict, verdict), margins,
                     r.get("failure"))

    return Trials(seed, tuple(trial(r) for r in rows), tube_measure)
