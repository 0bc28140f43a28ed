"""``tubeplan abstract``: pairs, cache, local and Dask parallelism, deterministic WTS, exit statuses."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli
from tubeplan.control.missioncontext import pair_obstacles
from tubeplan.control.tube import compute_tube
from tubeplan.model.formats import dumps, load_wts
from tubeplan.model.missionfile import load_mission, load_mission_text
from tubeplan.model.settings import LoopSettings
from tubeplan.stages.abstract import abstract_mission
from tubeplan.stages.pairs import AbstractOptions, pair_key, plan_pairs

FIXTURES = Path(__file__).parent / "fixtures"
MISSIONS = Path(__file__).parent.parent / "missions"
FAST = AbstractOptions(compile=False)


def without_stats(doc: dict) -> dict:
    doc = json.loads(dumps(doc))
    doc.pop("stats", None)
    for t in doc["transitions"]:
        t.pop("stats", None)
    return doc


def test_pairs_cover_all_ordered_pairs_dwells_and_skip_labels():
    m = load_mission(FIXTURES / "corridor.yaml")
    tube = compute_tube(m)
    tasks, refused = plan_pairs(m, tube, {r.id: True for r in m.regions})
    assert {(t.source, t.target) for t in tasks} == {(a, b) for a in "ABCD" for b in "ABCD"}
    assert not refused
    # the initial region's pairs start from the robot's initial state too only when it differs
    assert all(len(t.starts) == 1 for t in tasks)
    skip = load_mission_text((FIXTURES / "corridor.yaml").read_text().replace("skip_labels: []", "skip_labels: [obs]"))
    tasks, _ = plan_pairs(skip, tube, {r.id: r.id != "D" for r in skip.regions})
    pairs = {(t.source, t.target) for t in tasks}
    assert not any("B" in p for p in pairs)
    assert ("D", "D") not in pairs and ("A", "A") in pairs
    moved = load_mission_text((FIXTURES / "corridor.yaml").read_text().replace(
        "initial: {position: [-2.5, 0.1], velocity: [0, 0]}", "initial: {position: [-2.4, 0.1], velocity: [0.1, 0]}"))
    tasks, _ = plan_pairs(moved, compute_tube(moved), {r.id: True for r in moved.regions})
    for t in tasks:
        assert len(t.starts) == (2 if t.source == "A" else 1)


@pytest.mark.slow
def test_cache_recomputes_only_the_pairs_an_edit_affects(tmp_path):
    text = (FIXTURES / "five.yaml").read_text()
    m1 = load_mission_text(text, "five")
    tube = compute_tube(m1)
    cache = tmp_path / "cache"
    first = abstract_mission(m1, tube, workers=1, cache_dir=cache, options=FAST).to_dict()
    assert first["stats"]["simulated"] == 20 and len(list(cache.glob("*.json"))) == 20
    again = abstract_mission(m1, tube, workers=1, cache_dir=cache, options=FAST).to_dict()
    assert again["stats"]["simulated"] == 0
    assert without_stats(again) == without_stats(first)

    m2 = load_mission_text(text.replace("center: [3.0, 2.0]", "center: [3.2, 2.3]"), "five")
    assert compute_tube(m2) == tube
    ids = [r.id for r in m1.regions]
    affected = {(s, t) for s in ids for t in ids if s != t
                and ("E" in (s, t) or "E" in pair_obstacles(m1, tube, s, t) or "E" in pair_obstacles(m2, tube, s, t))}
    assert 8 <= len(affected) < 20  # a real subset: E's own 8 pairs and some whose corridor holds it
    edited = abstract_mission(m2, tube, workers=1, cache_dir=cache, options=FAST).to_dict()
    assert edited["stats"]["simulated"] == len(affected)
    assert edited["stats"]["cached"] == 20 - len(affected)
    fresh = abstract_mission(m2, tube, workers=1, options=FAST).to_dict()
    assert without_stats(edited) == without_stats(fresh)


def test_interrupted_run_keeps_finished_pairs(tmp_path):
    m = load_mission(FIXTURES / "five.yaml")
    tube = compute_tube(m)
    seen = []

    def stop_after_three(outcome):
        seen.append(outcome)
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        abstract_mission(m, tube, workers=1, cache_dir=tmp_path, options=FAST, on_outcome=stop_after_three,
                         pairs=[("A", "B"), ("B", "A"), ("A", "C"), ("C", "A"), ("B", "C")]).to_dict()
    assert len(list(tmp_path.glob("*.json"))) == 3
    rest = abstract_mission(m, tube, workers=1, cache_dir=tmp_path, options=FAST,
                            pairs=[("A", "B"), ("B", "A"), ("A", "C"), ("C", "A"), ("B", "C")]).to_dict()
    assert rest["stats"]["simulated"] == 2 and rest["stats"]["cached"] == 3


def test_cache_key_ignores_labels_and_far_regions_but_not_dynamics():
    text = (FIXTURES / "five.yaml").read_text()
    m1 = load_mission_text(text, "five")
    tube = compute_tube(m1)
    (task,) = [t for t in plan_pairs(m1, tube, {})[0] if (t.source, t.target) == ("A", "B")]
    assert "E" not in task.obstacles
    # labels (of A, the source of the pair, and of C) and the specification do not decide a closed loop
    relabel = load_mission_text(text.replace('specification: "F goal"', 'specification: "G F goal | dock"')
                                .replace("radius: 0.5, labels: []}", "radius: 0.5, labels: [dock]}", 1)
                                .replace("labels: [goal]", "labels: [goal, obs]"), "x")
    far = load_mission_text(text.replace("center: [3.0, 2.0]", "center: [3.1, 2.0]"), "x")
    dyn = load_mission_text(text.replace("f: [ux, uy]", "f: [ux, 0.9*uy]"), "x")
    key = lambda m: pair_key(m, tube, plan_pairs(m, tube, {})[0][0], FAST)  # noqa: E731
    assert plan_pairs(m1, tube, {})[0][0] == task  # the key below is A -> B's
    assert relabel.region("A").labels != m1.region("A").labels
    assert key(relabel) == key(m1) == key(far)
    assert key(dyn) != key(m1)


def _changed(value):
    """A different value of the same kind (for every kind of field the settings have)."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        return value + 1
    if value is None:
        return "ipopt"
    if isinstance(value, tuple):
        return value + value[:1]  # one more flag, or an option given twice
    raise TypeError(f"no change known for {value!r}: teach the test about this kind of setting")


def _leaves(settings, path=()):
    """``(path, value)`` of every field of ``settings``, nested settings opened."""
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if dataclasses.is_dataclass(value):
            yield from _leaves(value, path + (f.name,))
        else:
            yield path + (f.name,), value


def _with(settings, path, value):
    if len(path) == 1:
        return dataclasses.replace(settings, **{path[0]: value})
    return dataclasses.replace(settings, **{path[0]: _with(getattr(settings, path[0]), path[1:], value)})


def test_every_loop_setting_changes_the_pair_key():
    m = load_mission(FIXTURES / "five.yaml")
    tube = compute_tube(m)
    task = plan_pairs(m, tube, {})[0][0]
    base = pair_key(m, tube, task, AbstractOptions())
    leaves = list(_leaves(LoopSettings()))
    assert len(leaves) >= 12  # corridor ... and the solver's own fields
    unchanged = [".".join(path) for path, value in leaves
                 if pair_key(m, tube, task, AbstractOptions(loop=_with(LoopSettings(), path, _changed(value)))) == base]
    assert not unchanged, f"settings that do not change the pair key: {unchanged}"
    # the shorthands of AbstractOptions are settings too
    assert pair_key(m, tube, task, AbstractOptions(compile=False)) != base
    assert pair_key(m, tube, task, AbstractOptions(solver="ipopt")) != base
    # a backend left to the mission is the mission's: the same pair as naming it
    assert pair_key(m, tube, task, AbstractOptions(solver=m.nmpc.solver)) == base


def test_worker_contexts_are_per_thread_and_follow_the_mission():
    import threading

    from tubeplan.stages.simulate import WorkerContexts

    m = load_mission(FIXTURES / "corridor.yaml")
    tube = compute_tube(m)
    settings = AbstractOptions(compile=False).settings().resolved(m.nmpc.solver)
    contexts = WorkerContexts()
    first = contexts.get(m, tube, settings)
    assert contexts.get(m, tube, settings) is first  # built once per thread
    other = []
    thread = threading.Thread(target=lambda: other.append(contexts.get(m, tube, settings)))
    thread.start()
    thread.join()
    assert other[0] is not first and other[0].solver is not first.solver  # a backend has memory
    changed = dataclasses.replace(settings, corridor=0.25)
    assert contexts.get(m, tube, changed).settings.corridor == 0.25


def run_cli(*args):
    return CliRunner().invoke(cli, ["abstract", *map(str, args)], catch_exceptions=False)


@pytest.mark.slow
def test_two_runs_write_identical_files_apart_from_stats(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for out in (a, b):
        res = run_cli(FIXTURES / "corridor.yaml", "-o", out, "--workers", 2, "-q")
        assert res.exit_code == 0, res.output
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    assert without_stats(da) == without_stats(db)
    assert [(t["source"], t["target"]) for t in da["transitions"]] == sorted(
        (t["source"], t["target"]) for t in da["transitions"])
    wts = load_wts(a)  # the format reader accepts it, durations exact on the grid
    assert all((t.duration * 10).denominator == 1 for t in wts.transitions)
    assert da["nmpc"]["terminal"] == "soft" and da["nmpc"]["P"].startswith("auto")
    assert da["mission"]["name"] == "corridor" and da["initial"] == ["A"]


def test_exit_status_infeasible_and_malformed(tmp_path):
    res = run_cli(MISSIONS / "paper.yaml", "-o", tmp_path / "w.json")
    assert res.exit_code == 1
    assert "infeasible" in res.output and not (tmp_path / "w.json").exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text((FIXTURES / "five.yaml").read_text().replace("radius: 0.5, labels: []}", "radius: -0.5, labels: []}", 1))
    res = run_cli(bad, "-o", tmp_path / "w.json")
    assert res.exit_code == 2 and "regions[0].radius" in res.output
    res = run_cli(FIXTURES / "five.yaml", "--pairs", "A:Z", "-o", tmp_path / "w.json")
    assert res.exit_code == 2 and "'Z'" in res.output


def test_malformed_scheduler_address_is_an_input_error(tmp_path):
    pytest.importorskip("distributed")
    res = run_cli(FIXTURES / "five.yaml", "--pairs", "A:B", "--scheduler", "foo", "-o", tmp_path / "w.json")
    assert res.exit_code == 2
    assert "error: --scheduler: missing port number in address 'foo' (expected tcp://HOST:PORT)" in res.output
    assert not (tmp_path / "w.json").exists()


def test_rejected_pairs_carry_reasons(tmp_path):
    m = load_mission(FIXTURES / "paper_given_tube.yaml")
    doc = abstract_mission(m, compute_tube(m), workers=1, options=FAST, pairs=[("R1", "R3"), ("R14", "R12")]).to_dict()
    reasons = {(r["source"], r["target"]): r["reason"] for r in doc["rejected"]}
    # docs/method.md: from the paper's start the first FHOCP is infeasible with the paper's tube
    assert reasons[("R1", "R3")].startswith("FHOCP infeasible at t = 0 s"), reasons
    # every pair asked for is either a transition or a rejection with a reason
    decided = {(t["source"], t["target"]) for t in doc["transitions"]} | set(reasons)
    assert decided == {("R1", "R3"), ("R14", "R12")}
    assert all(reasons.values())


@pytest.mark.slow
def test_dask_cluster_and_local_processes_give_the_same_wts():
    distributed = pytest.importorskip("distributed")
    m = load_mission(FIXTURES / "corridor.yaml")
    tube = compute_tube(m)
    pairs = [("A", "C"), ("C", "D"), ("D", "A"), ("B", "B")]
    local = abstract_mission(m, tube, workers=2, pairs=pairs, options=FAST).to_dict()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as lc:
        remote = abstract_mission(m, tube, scheduler=lc.scheduler_address, pairs=pairs, options=FAST).to_dict()
    assert remote["stats"]["scheduler"] == lc.scheduler_address
    assert without_stats(remote) == without_stats(local)
    assert len(local["transitions"]) == 4


def test_unknown_solver_is_a_located_error(tmp_path):
    bad = tmp_path / "solver.yaml"
    bad.write_text((FIXTURES / "five.yaml").read_text().replace("max_transition_time: 15",
                                                                "max_transition_time: 15\n  solver: fastest"))
    res = run_cli(bad, "-o", tmp_path / "w.json")
    assert res.exit_code == 2
    assert "solver.yaml:27:11: nmpc.solver: must be one of auto, ipopt, fatrop, got 'fastest'" in res.output
    assert not (tmp_path / "w.json").exists()


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_each_solver_gives_the_same_durations(solver):
    m = load_mission(FIXTURES / "five.yaml")
    tube = compute_tube(m)
    pairs = [("A", "E"), ("E", "B"), ("C", "D")]
    ref = abstract_mission(m, tube, workers=1, pairs=pairs, options=FAST).to_dict()
    doc = abstract_mission(m, tube, workers=1, pairs=pairs, options=AbstractOptions(solver=solver, compile=False)).to_dict()
    assert doc["nmpc"]["solver"] == solver
    assert [(t["source"], t["target"], t["duration"]) for t in doc["transitions"]] == \
        [(t["source"], t["target"], t["duration"]) for t in ref["transitions"]]


def test_a_cached_pair_is_rejected_when_a_region_outside_its_corridor_now_meets_its_grown_nominal(corridor):
    """Regions outside a pair's corridor are not in its key: the cached nominal path is checked against them,
    with the tube's growth and between samples, as the acceptance criterion checks a fresh one."""
    from tubeplan.stages.paircache import recheck
    from tubeplan.stages.pairs import PairOutcome

    m = corridor.mission
    task = next(t for t in plan_pairs(m, corridor.tube, {r.id: True for r in m.regions})[0]
                if (t.source, t.target) == ("A", "C"))
    task = dataclasses.replace(task, obstacles=())  # as if B were outside the corridor
    line = [(-2.5 + 5.0 * s, 0.8) for s in np.linspace(0, 1, 501)]  # passes 0.8 above B's centre
    outcome = PairOutcome("A", "C", True, "accepted", 5, {}, task.key, (tuple(line),))
    grown = m.robot.radius + corridor.tube.e_radius
    # B (radius 0.6) clears the line by 0.2: kept; grown by 0.2 - grown + 0.01 more, it is rejected
    assert recheck(corridor, task, outcome).accepted
    assert 0.8 - 0.6 > grown
    bigger = dataclasses.replace(m, regions=tuple(dataclasses.replace(r, radius=0.8 - grown + 0.01) if r.id == "B"
                                                  else r for r in m.regions))
    ctx = dataclasses.replace(corridor, mission=bigger, criterion=type(corridor.criterion)(bigger, corridor.tube))
    again = recheck(ctx, task, outcome)
    assert not again.accepted and again.duration is None
    assert again.reason.startswith(f"the nominal path, its ball grown by the tube (r + e = {grown:.4g}), comes 0.01 "
                                   "into region B (outside the FHOCP's obstacle corridor) at t = ")
