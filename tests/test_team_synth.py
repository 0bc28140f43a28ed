"""Team synthesis (docs/mitl.md, "Teams"): the joint run, the exact and the decoupled modes, against brute force."""
from __future__ import annotations

import itertools
from fractions import Fraction

import pytest

from tubeplan.logic.evaluator import evaluate, holds
from tubeplan.logic.team import (
    TeamLimitError,
    TeamRobot,
    fraction_lcm,
    joint_cost,
    joint_run,
    on_own_run,
    qualify,
)
from tubeplan.logic.teamcbs import Conflict, occupancies, synthesize_decoupled
from tubeplan.logic.teamproduct import synthesize_team
from tubeplan.model import mitl
from tubeplan.model.mitl import parse
from tubeplan.model.run import Run, RunStep
from tubeplan.model.wts import WTS, State, Transition

F = Fraction


def make_wts(labels: dict, initial: str, moves: list) -> WTS:
    """States named by ``labels``' keys; ``moves`` as ``(source, target, duration)``."""
    states = tuple(State(name, frozenset(ls)) for name, ls in labels.items())
    return WTS(states, (initial,), tuple(Transition(a, b, F(d)) for a, b, d in moves))


def corridor(initial: str, move=2, stay=1) -> WTS:
    """Three regions a - b - c in a row, each with a stay."""
    moves = [("a", "b", move), ("b", "a", move), ("b", "c", move), ("c", "b", move)]
    moves += [(s, s, stay) for s in "abc"]
    return make_wts({"a": {"a"}, "b": {"b"}, "c": {"c"}}, initial, moves)


def step(state, time, *labels):
    return RunStep(state, F(time), frozenset(labels or {state}))


def team(text: str) -> mitl.Formula:
    """A team formula: ``text`` over ``x.p`` written ``x_p``, renamed to ``rid.p``."""
    f = parse(text)

    def rename(g):
        if isinstance(g, mitl.Prop):
            rid, p = g.name.split("_", 1)
            return mitl.Prop(f"{rid}.{p}")
        if isinstance(g, mitl.Const):
            return g
        fields = {n: getattr(g, n) for n in g.__dataclass_fields__}
        for n in ("arg", "left", "right"):
            if n in fields:
                fields[n] = rename(fields[n])
        return type(g)(**fields)
    return rename(f)


# -- brute force over joint lassos ----------------------------------------------------------------


def lassos(wts: WTS, max_len: int) -> list:
    """Every lasso run of ``wts`` with at most ``max_len`` positions in prefix and cycle together."""
    out = []
    succ = {s.id: [t for t in wts.transitions if t.source == s.id] for s in wts.states}
    labels = {s.id: s.labels for s in wts.states}

    def grow(path):
        for j in range(len(path)):
            for t in succ[path[-1][0]]:
                if t.target == path[j][0]:
                    steps = tuple(RunStep(s, tm, labels[s]) for s, tm in path)
                    out.append(Run(True, steps[:j], steps[j:], path[-1][1] + t.duration - path[j][1]))
        if len(path) < max_len:
            for t in succ[path[-1][0]]:
                grow(path + [(t.target, path[-1][1] + t.duration)])

    for s in wts.initial:
        grow([(s, F(0))])
    return out


def brute_force(robots, team_formula, max_len: int):
    """The least joint cost of the robots' lassos (up to ``max_len`` positions) that satisfy every formula."""
    own = []
    for r in robots:
        good = [(joint_cost(joint_run({r.id: run})), run) for run in lassos(r.wts, max_len)
                if evaluate(r.formula, run).satisfied]
        own.append(sorted(good, key=lambda x: x[0]))
    best = None
    for combo in itertools.product(*own):
        if best is not None and max(c for c, _ in combo) >= best:
            continue  # the joint cost is at least every robot's own
        runs = {r.id: run for r, (_, run) in zip(robots, combo)}
        joint = joint_run(runs)
        if team_formula is not None and not evaluate(team_formula, joint).satisfied:
            continue
        cost = joint_cost(joint)
        best = cost if best is None else min(best, cost)
    return best


# -- the joint run --------------------------------------------------------------------------------


def test_lcm_of_exact_rationals():
    assert fraction_lcm([F(3, 2), F(1)]) == 3
    assert fraction_lcm([F(2, 3), F(1, 2)]) == 2
    assert fraction_lcm([F(4), F(6), F(1, 5)]) == 12


def test_qualify_renames_every_proposition():
    assert qualify(parse("G !obs & F[0,20] (east U west)"), "r1") == mitl.And(
        mitl.Always(mitl.UNBOUNDED, mitl.Not(mitl.Prop("r1.obs"))),
        mitl.Eventually(mitl.Interval(F(0), F(20), True, True),
                        mitl.Until(mitl.UNBOUNDED, mitl.Prop("r1.east"), mitl.Prop("r1.west"))))


def test_the_joint_run_of_a_hand_worked_example():
    # r1: a at 0, b at 2, then stays in b (an arrival every second); r2: c at 0, a at 3, stays in a
    # until 5, back at c at 8, and so on every 8 s
    r1 = Run(True, (step("a", 0),), (step("b", 2),), F(1))
    r2 = Run(True, (), (step("c", 0), step("a", 3), step("a", 5)), F(8))
    joint = joint_run({"r1": r1, "r2": r2})
    # the cycle begins at 2 s (r1's), the period is lcm(1, 8) = 8 s; a position every second from 2 s
    assert [s.time for s in joint.prefix] == [0]
    assert [s.time for s in joint.cycle] == list(range(2, 10))
    assert joint.period == 8
    assert joint_cost(joint) == 10
    seen = {int(s.time): s for s in joint.prefix + joint.cycle}
    assert seen[0].labels == {"r1.a", "r1.@", "r2.c", "r2.@"}
    assert seen[2].labels == {"r1.b", "r1.@"}  # r2 is on its way from c to a: in no region
    assert seen[2].state == "r1:b|r2:c>a(2 of 3)"
    assert seen[3].labels == {"r1.b", "r1.@", "r2.a", "r2.@"}
    assert seen[4].labels == {"r1.b", "r1.@", "r2.a"}  # r2 stays in a: there, but not arriving
    assert seen[5].labels == {"r1.b", "r1.@", "r2.a", "r2.@"}
    assert seen[6].labels == {"r1.b", "r1.@"}
    assert seen[8].labels == {"r1.b", "r1.@", "r2.c", "r2.@"}
    assert evaluate(team("F[4,4] (r1_b & r2_a) & G[6,7] !r2_a & G F (r1_b & r2_c)"), joint).satisfied
    assert not holds(mitl.Eventually(mitl.Interval(F(4), F(4), True, True), mitl.Prop("r2.@")), joint)


FORMULAS = ["F[3,5] b", "G (a -> F[0,4] c)", "X[2,2] b", "X[1,3] a | X (1,2] b", "a U[2,6] c", "G F c",
            "!a U (b & X[0,1] b)", "F (b & X[2,2] a)", "G[0,4] !c"]


@pytest.mark.parametrize("text", FORMULAS)
def test_a_robots_formula_on_its_own_run_is_the_qualified_one_on_the_joint_run(text):
    f = parse(text)
    mine, other = lassos(corridor("a"), 3), lassos(corridor("c", move=3, stay=2), 3)
    for run, partner in itertools.islice(itertools.product(mine, other), 0, None, 7):
        joint = joint_run({"r1": run, "r2": partner})
        assert holds(f, run) == holds(on_own_run(f, "r1"), joint)


# -- the exact mode -------------------------------------------------------------------------------

CASES = [
    # a meeting in b between 3 s and 6 s: both arrive at 2 s, so both must wait there
    ([("r1", "a", "F c"), ("r2", "c", "F a")], "F[3,6] (r1_b & r2_b)", 4),
    # different periods: the joint period is their least common multiple
    ([("r1", "a", "G F a & G F b"), ("r2", "c", "F[0,4] b")], None, 4),
    # never both in b: one waits for the other to pass
    ([("r1", "a", "F c"), ("r2", "c", "F a")], "G !(r1_b & r2_b)", 5),
    ([("r1", "a", "F (b & X[2,2] c)"), ("r2", "c", "G !a")], "F[1,3] r2_b", 4),
    ([("r1", "a", "a U[1,3] b"), ("r2", "b", "F[0,1] b")], "G (r1_b -> !r2_b)", 4),
]


def robots_of(spec):
    return [TeamRobot(rid, corridor(start), parse(f)) for rid, start, f in spec]


@pytest.mark.parametrize("spec,team_text,max_len", CASES)
def test_the_exact_mode_finds_the_least_joint_lasso_of_brute_force(spec, team_text, max_len):
    robots = robots_of(spec)
    tf = team(team_text) if team_text else None
    plan = synthesize_team(robots, tf)
    assert plan.satisfiable and plan.mode == "exact" and plan.least == {"proven": True}
    assert plan.duration == brute_force(robots, tf, max_len)
    assert plan.period == fraction_lcm([run.period for run in plan.runs.values()])
    for r in robots:
        assert evaluate(r.formula, plan.runs[r.id]).satisfied
    if tf is not None:
        assert evaluate(tf, joint_run(plan.runs)).satisfied


def test_the_meeting_needs_a_wait():
    robots = robots_of(CASES[0][0])
    plan = synthesize_team(robots, team(CASES[0][1]))
    assert plan.duration == 6
    stays = [(a.state, b.state) for run in plan.runs.values() for a, b in zip(run.prefix + run.cycle,
                                                                                (run.prefix + run.cycle)[1:])]
    assert ("b", "b") in stays or ("a", "a") in stays or ("c", "c") in stays


def test_an_infeasible_team_window_is_refused_with_its_reason():
    robots = robots_of([("r1", "a", "F c"), ("r2", "c", "F a")])
    plan = synthesize_team(robots, team("F[0,1] (r1_b & r2_b)"))
    assert not plan.satisfiable
    assert plan.reason == "team: F[0,1] (r1.b & r2.b): r1 reaches a b state at 2 s at the earliest, after the " \
                          "window [0,1]"
    assert plan.to_dict()["reason"] == plan.reason
    decoupled = synthesize_decoupled(robots, team("F[0,1] (r1_b & r2_b)"))
    assert not decoupled.satisfiable and decoupled.reason == plan.reason


def test_an_infeasible_robot_formula_is_named():
    plan = synthesize_team(robots_of([("r1", "a", "F[0,1] c"), ("r2", "c", "F a")]))
    assert not plan.satisfiable and plan.reason.startswith("r1: F[0,1] c: ")


def test_the_node_limit_is_a_clear_refusal():
    robots = robots_of(CASES[0][0])
    with pytest.raises(TeamLimitError, match=r"joint WTS of 2 robots grew beyond 10 states"):
        synthesize_team(robots, team(CASES[0][1]), max_nodes=10)
    with pytest.raises(TeamLimitError, match=r"grew beyond 40 nodes"):
        synthesize_team(robots, team(CASES[0][1]), max_nodes=40)


def test_the_team_run_file():
    plan = synthesize_team(robots_of(CASES[0][0]), team(CASES[0][1]))
    out = plan.to_dict()
    assert out["format"] == "tubeplan-team-run/1" and out["mode"] == "exact" and out["satisfiable"]
    assert out["team"] == "F[3,6] (r1.b & r2.b)"
    assert [r["id"] for r in out["robots"]] == ["r1", "r2"]
    assert out["robots"][0]["formula"] == "F c" and out["robots"][0]["prefix"][0] == {
        "state": "a", "time": 0, "labels": ["a"]}
    assert out["duration"] == 6 and out["period"] == 1 and out["least"] == {"proven": True}


# -- the decoupled mode ---------------------------------------------------------------------------


def shared(runs, edges=True):
    """The first conflict: two robots in one region, or (with ``edges``) on one edge in opposite
    directions, at overlapping times, over the joint run's first two periods."""
    joint = joint_run(runs)
    horizon = joint.cycle[0].time + 2 * joint.period
    occ = {rid: occupancies(run, horizon) for rid, run in runs.items()}
    found = []
    for (i, a), (j, b) in itertools.combinations(occ.items(), 2):
        for ra, lo1, hi1 in a:
            for rb, lo2, hi2 in b:
                lo, hi = max(lo1, lo2), min(hi1, hi2)
                same = ra == rb and ra[0] == "region"
                swap = edges and ra[0] == rb[0] == "edge" and ra[1:] == rb[1:][::-1]
                if (same and lo <= hi) or (swap and lo < hi):
                    found.append((lo, hi, (i, j), (ra, rb)))
    if not found:
        return None
    lo, hi, who, what = min(found)
    return Conflict(who, lo, hi, what)


AGREE = [
    ([("r1", "a", "F c"), ("r2", "c", "F a")], "F[3,6] (r1_b & r2_b)"),
    ([("r1", "a", "G F a & G F b"), ("r2", "c", "G F b & G F c")], None),
    ([("r1", "a", "F[0,6] c"), ("r2", "c", "G c")], None),
]


@pytest.mark.parametrize("spec,team_text", AGREE)
def test_the_decoupled_mode_agrees_with_the_exact_mode(spec, team_text):
    robots = robots_of(spec)
    tf = team(team_text) if team_text else None
    exact = synthesize_team(robots, tf)
    decoupled = synthesize_decoupled(robots, tf)
    assert decoupled.mode == "decoupled" and decoupled.duration == exact.duration


def test_the_decoupled_mode_gives_a_bound_where_the_periods_do_not_fit():
    # each robot's own least plan has its own period; the least joint period needs r2 to take r1's
    robots = robots_of([("r1", "a", "G F a & G F b"), ("r2", "c", "F[0,4] b")])
    exact, decoupled = synthesize_team(robots), synthesize_decoupled(robots)
    assert (exact.duration, decoupled.duration) == (4, 6)
    assert decoupled.least["proven"] is False and decoupled.least["lower_bound"] <= exact.duration


def test_conflicts_are_resolved_as_the_exact_mode_avoids_them():
    # the same region at once is a conflict: the exact mode says it as a team formula
    spec = [("r1", "a", "F[0,6] b & F c"), ("r2", "c", "F a")]
    robots = robots_of(spec)
    exact = synthesize_team(robots, team("G !(r1_a & r2_a) & G !(r1_b & r2_b) & G !(r1_c & r2_c)"))
    decoupled = synthesize_decoupled(robots, None, lambda runs: shared(runs, edges=False))
    assert decoupled.satisfiable and shared(decoupled.runs, edges=False) is None
    assert decoupled.duration == exact.duration
    assert decoupled.statistics["cbs_nodes"] > 1


def test_a_corridor_swap_waits_in_a_bay():
    # a - b - c with a bay d beside b: one robot steps into the bay and waits for the other to pass
    moves = [(x, y, 2) for x, y in [("a", "b"), ("b", "a"), ("b", "c"), ("c", "b"), ("b", "d"), ("d", "b")]]
    moves += [(s, s, 1) for s in "abcd"]
    bay = lambda start: make_wts({s: {s} for s in "abcd"}, start, moves)  # noqa: E731
    robots = [TeamRobot("r1", bay("a"), parse("F c")), TeamRobot("r2", bay("c"), parse("F a"))]
    free = synthesize_decoupled(robots)
    assert shared(free.runs) is not None  # planned alone, the robots meet in b
    plan = synthesize_decoupled(robots, None, shared)
    assert plan.satisfiable and shared(plan.runs) is None
    visited = {s.state for run in plan.runs.values() for s in run.prefix + run.cycle}
    assert "d" in visited and plan.duration > free.duration


def test_the_decoupled_mode_refuses_other_team_formulas():
    from tubeplan.core.errors import InputError
    with pytest.raises(InputError, match="exact mode"):
        synthesize_decoupled(robots_of(CASES[0][0]), team("G !(r1_b & r2_b)"))
