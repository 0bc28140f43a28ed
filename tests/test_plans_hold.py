"""Plans that hold when executed: what synth plans is what execute does, for every admissible disturbance.

On every example mission and every benchmark mission (real abstraction, real solves):

- random plans (random lassos through the WTS, not only synth's) execute on schedule: every leg
  arrives at its planned time, and the robust verdict holds exactly when the exact evaluator says
  the planned timed run satisfies the formula;
- every accepted transition of every example mission, replayed as execute replays it (nominal from rest at the source's
  centre, held to the WTS duration) under another admissible disturbance, lasts what the WTS says
  and meets the acceptance criterion again: abstract and execute agree;
- synth's own plan executes SATISFIED for all admissible disturbances;
- the entry-set claim: a transition started from states sampled on the boundary of the tube's
  level set around rest at the source's centre, under adversarial disturbances, stays in the tube,
  arrives on schedule inside the target, and ends inside the same level set around the target.
"""
from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from tubeplan import load_mission
from tubeplan.control.adversary import sign_feedback, worst_direction
from tubeplan.control.closedloop import simulate_transition
from tubeplan.control.missioncontext import build_context
from tubeplan.logic.evaluator import evaluate
from tubeplan.model.mitl import parse
from tubeplan.model.run import Run, RunStep
from tubeplan.stages.abstract import abstract_mission
from tubeplan.stages.execute import execute_run
from tubeplan.stages.judge import robust_verdict, schedule
from tubeplan.stages.synth import synthesize
from tubeplan.stages.trials import random_disturbance

REPO = Path(__file__).resolve().parent.parent
MISSIONS = [REPO / "missions" / f"{name}.yaml" for name in ("paper-feasible", "patrol", "deadline", "warehouse",
                                                             "crossing")]
BENCHMARKS = sorted((REPO / "benchmarks" / "missions").glob("*.yaml"))
ALL = MISSIONS + BENCHMARKS

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def abstracted(tmp_path_factory):
    """Each mission abstracted once (a pair cache per mission, in the test's own folder)."""
    done = {}

    def get(path: Path):
        if path not in done:
            mission = load_mission(path)
            ctx = build_context(mission)
            wts = abstract_mission(mission, ctx.tube, workers=2, cache_dir=tmp_path_factory.mktemp(path.stem))
            done[path] = (mission, ctx, wts)
        return done[path]

    return get


def random_lasso(wts, rng: np.random.Generator, longest: int = 8) -> Run:
    """A random walk from an initial state until it repeats a state: a lasso of the WTS."""
    duration = {(t.source, t.target): Fraction(t.duration) for t in wts.transitions}
    succ = {s.id: sorted(t.target for t in wts.transitions if t.source == s.id) for s in wts.states}
    path = [wts.initial[int(rng.integers(len(wts.initial)))]]
    while path[-1] not in path[:-1] and len(path) <= longest:
        options = succ[path[-1]]
        if not options:
            break
        path.append(options[int(rng.integers(len(options)))])
    if path[-1] not in path[:-1]:  # no repetition within the length: close on the last state's self-loop, if any
        closing = next((k for k, s in enumerate(path) if (path[-1], s) in duration), None)
        if closing is None:
            pytest.skip("a random walk found no lasso")
        path.append(path[closing])
    start = path.index(path[-1])
    labels = {s.id: s.labels for s in wts.states}
    steps, time = [], Fraction(0)
    for k, sid in enumerate(path[:-1]):
        if k:
            time += duration[path[k - 1], sid]
        steps.append(RunStep(sid, time, labels[sid]))
    period = steps[-1].time + duration[path[-2], path[-1]] - steps[start].time
    return Run(True, tuple(steps[:start]), tuple(steps[start:]), period)


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.stem)
def test_random_plans_execute_on_schedule_and_hold_exactly_when_they_satisfy(abstracted, path):
    mission, ctx, wts = abstracted(path)
    formula = parse(mission.specification)
    rng = np.random.default_rng(20261221)
    verdicts = []
    for _ in range(3):
        run = random_lasso(wts, rng)
        execution = execute_run(mission, run, formula=formula, cycles=1, ctx=ctx)
        replay = execution.replay
        assert replay.complete, replay.failure
        assert schedule(replay) == []  # every leg arrives at its planned time
        planned = evaluate(formula, run).satisfied
        robust = robust_verdict(replay, mission, ctx.tube, formula, execution.realised)
        assert robust["satisfied"] == planned, robust
        assert execution.satisfied == planned
        scope = execution.to_dict()["guarantee"]["scope"]
        assert (scope == "all admissible disturbances") == planned, execution.to_dict()["guarantee"]["reasons"]
        verdicts.append(planned)


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.stem)
def test_abstract_and_execute_agree_on_every_accepted_transition(abstracted, path):
    mission, ctx, wts = abstracted(path)
    rng = np.random.default_rng(7)
    bound, n = mission.dynamics.disturbance_bound, mission.n
    moves = [t for t in wts.transitions if t.source != t.target]
    assert moves
    for t in moves:
        start = np.concatenate([mission.region(t.source).center, np.zeros(n)])
        planned = round(Fraction(t.duration) / mission.nmpc.step)
        d, _ = random_disturbance(n, bound, rng, float(t.duration))
        res = simulate_transition(ctx, start, t.source, t.target, disturbance=d, nominal_start=start,
                                  hold_until=planned)
        # a transition from the initial state may be the longer start: from rest it is held to the WTS duration
        assert res.accepted, (t.source, t.target, res.reason)
        assert res.duration == Fraction(t.duration), (t.source, t.target)
        measure, why = ctx.criterion.check(res.t, res.nominal, res.nominal_inputs,
                                           ctx.criterion.others(t.source, t.target))
        assert why is None and measure.clearance >= 0


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.stem)
def test_synths_plan_is_satisfied_for_every_admissible_disturbance(abstracted, path):
    mission, ctx, wts = abstracted(path)
    run = synthesize(wts, parse(mission.specification)).run
    assert run.satisfiable, run.reason
    execution = execute_run(mission, run, ctx=ctx)
    g = execution.to_dict()["guarantee"]
    assert execution.satisfied and g["scope"] == "all admissible disturbances", g["reasons"]
    assert schedule(execution.replay) == []
    compose = next(p for p in g["premises"] if p["statement"].startswith("the transitions of the plan compose"))
    assert compose["proven"] is True


def test_a_window_that_closes_on_the_plans_arrival_is_met(abstracted):
    """The warehouse's pick -> drop leg lasts exactly its window: executed, it still meets it, with 0 slack."""
    mission, ctx, wts = abstracted(REPO / "missions" / "warehouse.yaml")
    run = synthesize(wts, parse(mission.specification)).run
    execution = execute_run(mission, run, ctx=ctx)
    assert execution.satisfied
    window = next(w for w in execution.to_dict()["margins"]["windows"] if w["text"] == "F[0,9.8] drop")
    assert window["satisfied"] and window["slack"] <= 0.1 + 1e-9


def test_an_obstacle_across_the_direct_path_is_passed_for_every_disturbance(abstracted):
    mission, ctx, wts = abstracted(REPO / "missions" / "crossing.yaml")
    direct = next(t for t in wts.transitions if (t.source, t.target) == ("home", "goal"))
    assert Fraction(direct.duration) > Fraction(56, 10)  # longer than the straight 5.6 m at top speed 1 m/s
    run = synthesize(wts, parse(mission.specification)).run
    execution = execute_run(mission, run, ctx=ctx)
    assert execution.to_dict()["guarantee"]["scope"] == "all admissible disturbances"
    assert 0 < execution.to_dict()["margins"]["least_avoided_clearance"] < 0.2  # it passes close to the wall


def _boundary_states(M: np.ndarray, level: float, count: int, rng: np.random.Generator) -> np.ndarray:
    """Errors ``delta`` with ``delta^T M delta = level^2``, in random directions."""
    L = np.linalg.cholesky(M)
    u = rng.normal(size=(count, len(M)))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return level * np.linalg.solve(L.T, u.T).T


@pytest.mark.parametrize("name", ["paper-feasible", "warehouse", "patrol"])
def test_a_transition_holds_from_every_state_it_can_begin_in(abstracted, name):
    mission, ctx, wts = abstracted(REPO / "missions" / f"{name}.yaml")
    tube = ctx.tube
    M, level = np.asarray(tube.metric, float), float(tube.level)
    n, bound = mission.n, mission.dynamics.disturbance_bound
    rng = np.random.default_rng(11)
    moves = [t for t in wts.transitions if t.source != t.target and t.source != mission.initial_region]
    for t in [moves[int(i)] for i in rng.choice(len(moves), size=3, replace=False)]:
        rest = np.concatenate([mission.region(t.source).center, np.zeros(n)])
        goal = np.concatenate([mission.region(t.target).center, np.zeros(n)])
        planned = round(Fraction(t.duration) / mission.nmpc.step)
        P = tube.push_metric()
        for k, delta in enumerate(_boundary_states(M, level, 4, rng)):
            d, _ = (worst_direction(n, bound, P, 0.0, rng.normal(size=n)) if k % 2 == 0
                    else sign_feedback(n, bound, P))
            res = simulate_transition(ctx, rest + delta, t.source, t.target, disturbance=d, nominal_start=rest,
                                      hold_until=planned)
            assert res.accepted, (t.source, t.target, res.reason)
            assert res.duration == Fraction(t.duration)  # on schedule, wherever in the entry set it began
            assert res.margins.max_tube_ratio <= 1 + 1e-6
            end = res.real[-1] - goal
            assert math.sqrt(end @ M @ end) <= level * (1 + 1e-6)  # it ends where the next leg may begin
