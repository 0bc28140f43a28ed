"""The WTS's trajectories (``abstract --trajectories``): what they hold, their cache, their format, and that nothing else changes."""
from __future__ import annotations

import json
import re
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli
from tubeplan.core.errors import FormatError
from tubeplan.model.formats import dumps, load_wts, wts_from_dict
from tubeplan.model.missionfile import load_mission
from tubeplan.model.schema import schema_text
from tubeplan.stages.abstract import abstract_mission, write_wts
from tubeplan.stages.check import check_mission
from tubeplan.stages.paircache import cache_entry_problem
from tubeplan.stages.pairs import AbstractOptions, plan_pairs

MISSION = Path(__file__).parent.parent / "missions" / "crossing.yaml"
KEYS = ('"times"', '"position"', '"velocity"', '"tube_radius"', '"path_deviation"')


def without_stats(doc: dict) -> dict:
    doc = json.loads(dumps(doc))
    doc.pop("stats", None)
    for t in doc["transitions"]:
        t.pop("stats", None)
    return doc


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """The crossing mission abstracted without and then with trajectories, through one pair cache."""
    folder = tmp_path_factory.mktemp("trajectories")
    mission = load_mission(MISSION)
    tube = check_mission(mission).tube
    cache = folder / "cache"
    plain = abstract_mission(mission, tube, workers=1, cache_dir=cache, options=AbstractOptions(compile=False))
    kept = abstract_mission(mission, tube, workers=1, cache_dir=cache,
                            options=AbstractOptions(compile=False, trajectories=True))
    path = folder / "wts.json"
    write_wts(kept, path)
    return {"mission": mission, "tube": tube, "cache": cache, "plain": plain, "kept": kept, "path": path,
            "folder": folder}


def test_each_trajectory_starts_at_rest_at_the_source_ends_docked_at_the_target_and_lasts_the_duration(made):
    m, wts = made["mission"], made["kept"]
    h = m.nmpc.step
    assert wts.transitions and all(t.trajectory is not None for t in wts.transitions)
    for t in wts.transitions:
        tr = t.trajectory
        assert tr.times[0] == 0 and tr.times[-1] == t.duration
        assert list(tr.times) == [k * h for k in range(len(tr.times))]  # the sampling grid, exact
        assert len(tr.position) == len(tr.velocity) == len(tr.times)
        source, target = m.region(t.source), m.region(t.target)
        assert np.allclose(tr.position[0], source.center, atol=1e-9) and np.allclose(tr.velocity[0], 0, atol=1e-9)
        # docked: at rest at the target's centre (up to the docking's solver)
        assert np.allclose(tr.position[-1], target.center, atol=1e-6) and np.allclose(tr.velocity[-1], 0, atol=1e-6)
        # the tube radius is the certificate's position radius, one number
        assert tr.tube_radius == made["tube"].e_radius
        grown = m.robot.radius + tr.tube_radius + tr.path_deviation
        chi = np.array(tr.position)
        assert np.all(chi - grown >= np.array(m.workspace.lower)) and np.all(chi + grown <= np.array(m.workspace.upper))


def test_the_path_deviation_bounds_the_nominal_between_samples(made):
    """The nominal at every substep (the pair cache keeps it) lies within path_deviation of the
    linear interpolation of the written samples at the same time."""
    m, wts = made["mission"], made["kept"]
    tasks, _ = plan_pairs(m, made["tube"], {r.id: True for r in m.regions}, AbstractOptions(compile=False))
    keys = {(task.source, task.target): task.key for task in tasks}
    substeps = wts.nmpc["substeps"]
    for t in wts.transitions:
        entry = json.loads((made["cache"] / f"{keys[(t.source, t.target)]}.json").read_text())
        dense = np.array(entry["trajectories"][-1])
        tr = t.trajectory
        assert tr.path_deviation is not None and 0 < tr.path_deviation < 0.01
        times = np.array([float(x) for x in tr.times])
        fine = np.arange(len(dense)) * float(m.nmpc.step) / substeps
        chi = np.array(tr.position)
        between = np.column_stack([np.interp(fine, times, chi[:, j]) for j in range(m.n)])
        assert np.linalg.norm(dense - between, axis=1).max() <= tr.path_deviation


def test_without_the_option_the_wts_is_the_same_document_less_the_trajectories(made):
    plain, kept = without_stats(made["plain"].to_dict()), without_stats(made["kept"].to_dict())
    assert not any("trajectory" in t for t in plain["transitions"])
    for t in kept["transitions"]:
        del t["trajectory"]
    assert kept == plain


def test_a_cache_made_without_velocities_is_simulated_again_and_then_serves_both(made):
    m, tube, cache = made["mission"], made["tube"], made["cache"]
    n = len(made["kept"].transitions) + len(made["kept"].rejected)
    assert made["plain"].stats["simulated"] == n and made["kept"].stats["simulated"] == n
    assert made["kept"].stats["cache_invalid"] == 0
    again = abstract_mission(m, tube, workers=1, cache_dir=cache, options=AbstractOptions(compile=False, trajectories=True))
    plain = abstract_mission(m, tube, workers=1, cache_dir=cache, options=AbstractOptions(compile=False))
    assert again.stats["simulated"] == 0 and plain.stats["simulated"] == 0
    assert without_stats(again.to_dict()) == without_stats(made["kept"].to_dict())
    assert without_stats(plain.to_dict()) == without_stats(made["plain"].to_dict())


def test_the_file_round_trips_and_meets_its_schema(made, tmp_path):
    jsonschema = pytest.importorskip("jsonschema")
    text = made["path"].read_text()
    again, twice = tmp_path / "again.json", tmp_path / "twice.json"
    write_wts(load_wts(made["path"]), again)
    write_wts(load_wts(again), twice)
    assert twice.read_text() == again.read_text()

    def lines(s):
        return [line for line in s.splitlines() if line.strip().startswith(KEYS)]

    assert lines(again.read_text()) == lines(text) and len(lines(text)) == 5 * len(made["kept"].transitions)
    assert all(len(line) < 20_000 for line in text.splitlines())  # each list on one line
    errors = list(jsonschema.Draft202012Validator(json.loads(schema_text("wts"))).iter_errors(json.loads(text)))
    assert errors == []


def test_abstract_cli_writes_trajectories_only_when_asked(made, tmp_path):
    for flag, out in (([], tmp_path / "a.json"), (["--trajectories"], tmp_path / "b.json")):
        res = CliRunner().invoke(cli, ["abstract", str(MISSION), "-o", str(out), "-q", "--workers", "1",
                                       "--cache", str(made["cache"]), *flag], catch_exceptions=False)
        assert res.exit_code == 0, res.output
    a, b = json.loads((tmp_path / "a.json").read_text()), json.loads((tmp_path / "b.json").read_text())
    assert not any("trajectory" in t for t in a["transitions"]) and all("trajectory" in t for t in b["transitions"])


def _run_without_timings(path: Path) -> dict:
    run = json.loads(path.read_text())
    run["statistics"] = {k: v for k, v in run["statistics"].items() if not k.endswith("_seconds")}
    run["wts"].pop("sha256")
    return run


def test_synth_and_execute_read_a_wts_with_trajectories_and_plan_the_same(made, tmp_path):
    plain = tmp_path / "plain.json"
    write_wts(made["plain"], plain)
    runs = []
    for wts in (plain, made["path"]):
        out = tmp_path / f"run-{wts.stem}.json"
        res = CliRunner().invoke(cli, ["synth", str(wts), "-o", str(out), "-q"], catch_exceptions=False)
        assert res.exit_code == 0, res.output
        runs.append(out)
    first, second = (_run_without_timings(r) for r in runs)
    assert first == second and first["satisfiable"]
    res = CliRunner().invoke(cli, ["execute", str(MISSION), str(runs[1]), "-o", str(tmp_path / "report.json"), "-q",
                                   "--html", str(tmp_path / "page.html"), "--wts", str(made["path"])],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output


# -- malformed trajectories -----------------------------------------------------------------------


def _document() -> dict:
    return {"format": "tubeplan-wts/1", "initial": ["a"],
            "states": [{"id": "a", "labels": [], "center": [0.0, 0.0], "radius": 1.0},
                       {"id": "b", "labels": [], "center": [2.0, 0.0], "radius": 1.0}],
            "transitions": [{"source": "a", "target": "b", "duration": 0.2, "trajectory": {
                "times": [0, 0.1, 0.2], "position": [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]],
                "velocity": [[0.0, 0.0], [10.0, 0.0], [0.0, 0.0]], "tube_radius": 0.05, "path_deviation": 0.001}}]}


def test_a_good_trajectory_is_read_exactly(tmp_path):
    path = tmp_path / "w.json"
    path.write_text(dumps(_document(), inline=("trajectory",)))
    tr = load_wts(path).transitions[0].trajectory
    assert tr.times == (0, Fraction(1, 10), Fraction(2, 10)) and tr.position[1] == (1.0, 0.0)
    assert tr.tube_radius == 0.05 and tr.path_deviation == 0.001
    doc = _document()
    doc["transitions"][0]["trajectory"].update(tube_radius=[0.05, 0.04, 0.05], path_deviation=None)
    path.write_text(dumps(doc))
    tr = load_wts(path).transitions[0].trajectory
    assert tr.tube_radius == (0.05, 0.04, 0.05) and tr.path_deviation is None


BAD = [
    ("times", [0.1, 0.2], "times[0]", "must be 0 (the transition's start), got 0.1"),
    ("times", [0, 0.2, 0.2], "times[2]", "times must increase strictly, got 0.2 after 0.2"),
    ("times", [0, 0.1, 0.3], "times[2]", "the last time must be the transition's duration 0.2, got 0.3"),
    ("times", [], "times", "must be a list of times, got a list"),
    ("times", [0, "0.1", 0.2], "times[1]", "must be a number, got a string"),
    ("position", [[0.0, 0.0], [1.0, 0.0]], "position", "must have 3 entries, one per time, got 2"),
    ("position", [[0.0, 0.0], [1.0], [2.0, 0.0]], "position[1]", "must have 2 entries (one per coordinate), got 1"),
    ("velocity", [[0.0, 0.0], [1.0, None], [0.0, 0.0]], "velocity[1][1]", "must be a number, got null"),
    ("velocity", [[0.0, 0.0], ["1e400", 0.0], [0.0, 0.0]], "velocity[1][0]", "is out of range"),
    ("velocity", [[0.0, 0.0], ["NaN", 0.0], [0.0, 0.0]], "velocity[1][0]", "NaN is not a JSON number"),
    ("tube_radius", -0.1, "tube_radius", "must not be negative, got -0.1"),
    ("tube_radius", [0.1, 0.1], "tube_radius", "must be one number, or 3, one per time; got 2"),
    ("path_deviation", "small", "path_deviation", "must be a number, got a string"),
    ("speed", 1, "speed", "unknown key 'speed'"),
]


@pytest.mark.parametrize("key,value,where,message", BAD, ids=[b[2] + ":" + b[3][:20] for b in BAD])
def test_bad_trajectory_data_is_refused_with_its_location(tmp_path, key, value, where, message):
    doc = _document()
    doc["transitions"][0]["trajectory"][key] = value
    path = tmp_path / "w.json"
    path.write_text(re.sub(r'"(1e400|NaN)"', r"\1", json.dumps(doc, indent=2)))  # literals no float holds
    with pytest.raises(FormatError) as err:
        load_wts(path)
    found = re.match(rf"{re.escape(str(path))}:(\d+):(\d+): transitions\[0\]\.trajectory\.{re.escape(where)}: (.*)",
                     str(err.value))
    assert found, str(err.value)
    assert message in found.group(3)
    line, column = int(found.group(1)), int(found.group(2))
    assert line > 1 and column > 1


def test_wts_from_dict_without_text_locates_by_key_path():
    doc = _document()
    doc["transitions"][0]["trajectory"]["times"] = [0, 0.1]
    with pytest.raises(FormatError, match=r"transitions\[0\]\.trajectory\.times\[1\]: the last time"):
        wts_from_dict(json.loads(json.dumps(doc), parse_float=Fraction, parse_int=Fraction))


def test_a_cache_entry_with_malformed_velocities_is_not_trusted(made):
    m, tube = made["mission"], made["tube"]
    tasks, _ = plan_pairs(m, tube, {r.id: True for r in m.regions}, AbstractOptions(compile=False, trajectories=True))
    task = tasks[0]
    entry = json.loads((made["cache"] / f"{task.key}.json").read_text())
    h, n = float(m.nmpc.step), m.n
    assert cache_entry_problem(entry, task, h, 10_000, n) is None and "velocities" in entry
    entry["velocities"][-1] = entry["velocities"][-1][:-1]
    assert cache_entry_problem(entry, task, h, 10_000, n).startswith("velocities that are not")


def test_the_option_leaves_every_pair_key_as_it_was(made):
    m, tube = made["mission"], made["tube"]
    holdable = {r.id: True for r in m.regions}
    plain, _ = plan_pairs(m, tube, holdable, AbstractOptions(compile=False))
    kept, _ = plan_pairs(m, tube, holdable, AbstractOptions(compile=False, trajectories=True))
    assert [t.key for t in plain] == [t.key for t in kept] and all(t.velocities for t in kept)
