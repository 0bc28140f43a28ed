"""`tubeplan execute` options on a hand-written run of the patrol mission (real closed loops)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli

MISSIONS = Path(__file__).resolve().parent.parent / "missions"


@pytest.fixture()
def patrol_run(tmp_path):
    run = tmp_path / "run.json"
    run.write_text(json.dumps({
        "format": "tubeplan-run/1", "satisfiable": True, "formula": "G !obs & G F a & G F b",
        "prefix": [{"state": "home", "time": 0, "labels": []}],
        "cycle": [{"state": "b", "time": 5, "labels": ["b"]}, {"state": "a", "time": 11, "labels": ["a"]}],
        "period": 12}))
    return run


def _execute(*args):
    return CliRunner().invoke(cli, ["execute", "-q", str(MISSIONS / "patrol.yaml"), *map(str, args)])


@pytest.mark.slow
def test_cycles_sets_how_often_the_cycle_is_replayed(patrol_run, tmp_path):
    result = _execute(patrol_run, "--cycles", "2", "-o", tmp_path / "r.json")
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["replay"]["cycles"] == 2
    steps = [(t["source"], t["target"]) for t in report["transitions"]]
    # the prefix step, two turns of the two-step cycle (the last closes back to its first state)
    assert steps == [("home", "b"), ("b", "a"), ("a", "b"), ("b", "a"), ("a", "b")]
    realised = report["realised_run"]
    assert [s["state"] for s in realised["prefix"]] == ["home", "b", "a"]
    assert [s["state"] for s in realised["cycle"]] == ["b", "a"]


@pytest.mark.slow
def test_monte_carlo_trials_are_reproducible_by_seed(patrol_run, tmp_path):
    reports = []
    for name in ("one.json", "two.json"):
        result = _execute(patrol_run, "--cycles", "1", "--trials", "2", "--seed", "7", "-o", tmp_path / name)
        assert result.exit_code == 0, result.output
        reports.append(json.loads((tmp_path / name).read_text())["trials"])
    first, second = reports
    assert first["count"] == 2 and first["seed"] == 7
    assert first["satisfied"] == sum(r["satisfied"] for r in first["runs"])
    assert first["rate"] == first["satisfied"] / 2
    assert first["runs"] == second["runs"]
    assert all(r["e_ratio"] is not None and 0 <= r["e_ratio"] <= 1 for r in first["runs"])


def test_bad_option_values_exit_2(patrol_run):
    for args in (["--cycles", "0"], ["--trials", "-1"], ["--plots", "x", "--plot-format", "gif"]):
        result = _execute(patrol_run, *args)
        assert result.exit_code == 2, (args, result.output)
        assert result.output.startswith("error: ")
        assert "Traceback" not in result.output


def test_an_unwritable_output_is_refused_before_any_simulation(patrol_run, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for command in (["execute", str(MISSIONS / "patrol.yaml"), str(patrol_run)],
                    ["abstract", str(MISSIONS / "patrol.yaml")]):
        result = CliRunner().invoke(cli, [*command, "-o", str(blocker / "out.json")])
        assert result.exit_code == 2, result.output
        assert result.output == f"error: {blocker / 'out.json'}: {blocker} is a file, not a folder\n"
    result = CliRunner().invoke(cli, ["execute", str(MISSIONS / "patrol.yaml"), str(patrol_run), "-o", str(tmp_path)])
    assert result.exit_code == 2
    assert "is a folder, not a file to write" in result.output
