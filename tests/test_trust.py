"""Results that look right must be right: provenance of runs, trusted cache entries, and more."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli
from tubeplan.control.tube import compute_tube
from tubeplan.model.missionfile import load_mission_text
from tubeplan.stages.abstract import abstract_mission
from tubeplan.stages.pairs import AbstractOptions

FIXTURES = Path(__file__).parent / "fixtures"
FIVE = (FIXTURES / "five.yaml").read_text()
FAST = AbstractOptions(compile=False)


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """five.yaml abstracted on two pairs and planned: (folder, mission file, run file)."""
    folder = tmp_path_factory.mktemp("planned")
    mission = folder / "five.yaml"
    mission.write_text(FIVE)
    wts = folder / "wts.json"
    result = invoke("abstract", "-q", mission, "--pairs", "A:C,C:A", "--workers", "1", "-o", wts)
    assert result.exit_code == 0, result.output
    run = folder / "run.json"
    result = invoke("synth", "-q", wts, "-o", run)
    assert result.exit_code == 0, result.output
    return folder, mission, run


# ------------------------------------------------------------------------------------------------
# 1. execute refuses a run planned on another mission


def test_the_run_says_which_mission_decided_it(planned):
    folder, _, run = planned
    wts = json.loads((folder / "wts.json").read_text())
    record = json.loads(run.read_text())["mission"]
    assert record == {"name": "five", "decision": wts["mission"]["decision"]}
    assert len(record["decision"]) == 64


def test_execute_accepts_the_mission_it_was_planned_on(planned, tmp_path):
    _, mission, run = planned
    # a comment or the name do not decide anything
    same = tmp_path / "same.yaml"
    same.write_text("# a comment\n" + FIVE.replace("name: five", "name: renamed"))
    result = invoke("execute", "-q", same, run, "-o", tmp_path / "report.json")
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["provenance"]["status"] == "matches"


def test_execute_refuses_a_run_of_an_edited_mission(planned, tmp_path):
    _, _, run = planned
    edited = tmp_path / "edited.yaml"
    edited.write_text(FIVE.replace("{id: C, center: [0.0, 0.0], radius: 0.5", "{id: C, center: [0.0, 0.0], radius: 0.6"))
    result = invoke("execute", edited, run, "-o", tmp_path / "report.json")
    assert result.exit_code == 2
    assert "was planned on mission 'five'" in result.output and f"but {edited} is mission 'five'" in result.output
    assert "--allow-mismatch" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "report.json").exists()


def test_allow_mismatch_executes_and_says_so(planned, tmp_path):
    _, _, run = planned
    edited = tmp_path / "edited.yaml"
    edited.write_text(FIVE.replace("disturbance_bound: 0.02", "disturbance_bound: 0.021"))
    result = invoke("execute", edited, run, "--allow-mismatch", "-o", tmp_path / "report.json")
    assert result.exit_code == 0, result.output
    assert "warning: executed with --allow-mismatch" in result.output
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["provenance"]["status"] == "mismatch" and report["provenance"]["problems"]


def test_a_hand_written_run_is_checked_against_the_labels(planned, tmp_path):
    _, mission, run = planned
    data = json.loads(run.read_text())
    del data["mission"]
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps(data))
    result = invoke("execute", "-q", mission, bare, "-o", tmp_path / "report.json")
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "report.json").read_text())["provenance"]["status"] == "unknown"
    relabelled = tmp_path / "relabelled.yaml"
    relabelled.write_text(FIVE.replace("labels: [goal]", "labels: [dock]"))
    result = invoke("execute", relabelled, bare, "-o", tmp_path / "other.json")
    assert result.exit_code == 2
    assert "labels state 'C' with {goal}, but in" in result.output and "carries {dock}" in result.output


# ------------------------------------------------------------------------------------------------
# 3. cache entries are validated, not trusted


@pytest.fixture(scope="module")
def cached(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cache")
    mission = load_mission_text(FIVE, "five")
    tube = compute_tube(mission)
    doc = abstract_mission(mission, tube, workers=1, cache_dir=folder, pairs=[("A", "C")], options=FAST).to_dict()
    (entry,) = folder.glob("*.json")
    return mission, tube, folder, entry, doc


TAMPERINGS = {
    "shorter": lambda d: d.update(duration=0.1),
    "swapped": lambda d: d.update(source=d["target"], target=d["source"]),
    "negative": lambda d: d.update(duration=-d["duration"]),
    "string": lambda d: d.update(duration=str(d["duration"])),
    "null": lambda d: d.update(duration=None),
    "off-grid": lambda d: d.update(duration=d["duration"] + 0.05),
    "stats": lambda d: d["stats"].update(solves=1),
}


@pytest.mark.parametrize("name", sorted(TAMPERINGS) + ["nan", "garbage"])
def test_a_tampered_cache_entry_is_recomputed(cached, name, tmp_path, caplog):
    mission, tube, folder, entry, first = cached
    cache = tmp_path / "cache"
    cache.mkdir()
    data = json.loads(entry.read_text())
    if name in TAMPERINGS:
        TAMPERINGS[name](data)
        text = json.dumps(data)
    elif name == "nan":
        text = entry.read_text().replace(f'"duration": {data["duration"]}', '"duration": NaN')
    else:
        text = entry.read_text()[:40]
    (cache / entry.name).write_text(text)
    with caplog.at_level("WARNING"):
        doc = abstract_mission(mission, tube, workers=1, cache_dir=cache, pairs=[("A", "C")], options=FAST).to_dict()
    assert doc["stats"]["simulated"] == 1 and doc["stats"]["cache_invalid"] == 1
    assert doc["transitions"][0]["duration"] == first["transitions"][0]["duration"]
    warnings = [r.getMessage() for r in caplog.records if "could not be trusted" in r.getMessage()]
    assert len(warnings) == 1 and entry.name in warnings[0]
    # the recomputed entry replaced the bad one and is trusted next time
    again = abstract_mission(mission, tube, workers=1, cache_dir=cache, pairs=[("A", "C")], options=FAST).to_dict()
    assert again["stats"]["cached"] == 1 and again["stats"]["cache_invalid"] == 0


def test_an_intact_cache_entry_is_used(cached):
    mission, tube, folder, _, first = cached
    doc = abstract_mission(mission, tube, workers=1, cache_dir=folder, pairs=[("A", "C")], options=FAST).to_dict()
    assert doc["stats"]["cached"] == 1 and doc["stats"]["cache_invalid"] == 0
    assert doc["transitions"] == first["transitions"] or doc["transitions"][0]["duration"] == \
        first["transitions"][0]["duration"]


# ------------------------------------------------------------------------------------------------
# 5. check accepts only what abstract accepts


def test_check_refuses_an_unknown_solver_as_abstract_would(tmp_path):
    bad = tmp_path / "solver.yaml"
    bad.write_text(FIVE.replace("  max_transition_time: 15", "  max_transition_time: 15\n  solver: foo"))
    for command in ("check", "abstract"):
        result = invoke(command, bad)
        assert result.exit_code == 2, (command, result.output)
        assert "nmpc.solver: must be one of auto, ipopt, fatrop, got 'foo'" in result.output
        assert result.output.startswith(f"error: {bad}:")


def test_skip_labels_mean_the_same_in_check_and_abstract():
    from tubeplan.stages.check import check_mission
    from tubeplan.stages.pairs import plan_pairs

    # C carries goal and dock; skipping dock skips C in abstract, so check must treat C as skipped too
    text = FIVE.replace("labels: [goal]", "labels: [goal, dock]").replace("regions:", "abstraction: {skip_labels: [dock]}\nregions:")
    mission = load_mission_text(text, "five")
    tasks, _ = plan_pairs(mission, compute_tube(mission), {r.id: True for r in mission.regions})
    assert not any("C" in (t.source, t.target) for t in tasks)
    assert mission.skipped("C") and not mission.skipped("A")
    report = check_mission(dataclasses_replace_radius(mission, "C", 0.15))
    # a too-small region that is never a target is no error
    assert not any(f.code == "region-too-small" for f in report.errors)


def dataclasses_replace_radius(mission, rid, radius):
    import dataclasses

    regions = tuple(dataclasses.replace(r, radius=radius) if r.id == rid else r for r in mission.regions)
    return dataclasses.replace(mission, regions=regions)


def test_an_unused_proposition_suggests_the_label_meant(tmp_path):
    typo = tmp_path / "typo.yaml"
    typo.write_text(FIVE.replace('specification: "F goal"', 'specification: "F gaol"'))
    result = invoke("check", typo)
    assert result.exit_code == 2  # refused, as run refuses it
    assert "proposition 'gaol' of the formula is carried by no region" in result.output
    assert "did you mean 'goal'?" in result.output


# ------------------------------------------------------------------------------------------------
# 2. run --out never keeps another run's results


@pytest.mark.slow
def test_a_run_that_stops_early_removes_the_previous_runs_results(tmp_path):
    out = tmp_path / "out"
    mission = tmp_path / "five.yaml"
    mission.write_text(FIVE)
    result = invoke("run", "-q", mission, "--out", out, "--workers", "1")
    assert result.exit_code == 0, result.output
    assert {p.name for p in out.iterdir()} >= {"check.json", "wts.json", "run.json", "report.json", "plots", "cache"}
    cached = sorted(p.name for p in (out / "cache").iterdir())
    # the same mission, a formula no run meets: synth stops the run
    late = tmp_path / "late.yaml"
    late.write_text(FIVE.replace('specification: "F goal"', 'specification: "F goal & G !goal"'))
    result = invoke("run", "-q", late, "--out", out, "--workers", "1")
    assert result.exit_code == 1 and "synth: no accepting run" in result.output
    names = {p.name for p in out.iterdir() if not p.name.startswith(".")}
    assert names == {"check.json", "wts.json", "run.json", "cache"}  # no report.json, no plots/ of the last run
    assert json.loads((out / "run.json").read_text())["satisfiable"] is False
    assert sorted(p.name for p in (out / "cache").iterdir()) == cached  # the cache stays
    # a run that stops at check leaves check.json only
    broken = tmp_path / "broken.yaml"
    broken.write_text(FIVE.replace("input: {lower: [-2, -2], upper: [2, 2]}", "input: {lower: [-0.01, -0.01], upper: [0.01, 0.01]}"))
    result = invoke("run", "-q", broken, "--out", out, "--workers", "1")
    assert result.exit_code == 1
    assert {p.name for p in out.iterdir() if not p.name.startswith(".")} == {"check.json", "cache"}
    assert not any(p.name.startswith(".tubeplan-staging") for p in out.iterdir())


@pytest.mark.slow
def test_run_stops_before_abstract_on_a_proposition_no_region_carries(tmp_path):
    typo = tmp_path / "typo.yaml"
    typo.write_text(FIVE.replace('specification: "F goal"', 'specification: "F goal & G !gaol"'))
    result = invoke("run", "-q", typo, "--out", tmp_path / "out")
    assert result.exit_code == 2
    assert "proposition 'gaol' of the formula is carried by no region" in result.output
    assert "did you mean 'goal'?" in result.output and "--allow-unused-propositions" in result.output
    assert not (tmp_path / "out" / "wts.json").exists()
    result = invoke("run", "-q", typo, "--out", tmp_path / "out", "--allow-unused-propositions", "--workers", "1")
    assert result.exit_code == 0, result.output
