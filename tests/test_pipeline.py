"""`tubeplan run` and `tubeplan execute` end to end on a small example mission (real solves)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tubeplan.cli.commands import cli

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def patrol_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("patrol")
    result = invoke("run", "-q", MISSIONS / "patrol.yaml", "--out", out)
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.slow
def test_run_writes_every_file_and_satisfies(patrol_out):
    for name in ("check.json", "wts.json", "run.json", "report.json"):
        assert (patrol_out / name).is_file()
    report = json.loads((patrol_out / "report.json").read_text())
    assert report["format"] == "tubeplan-report/1"
    assert report["satisfied"] is True
    assert set(report["verdicts"]) == {"timed_run", "trajectory", "tube"}
    # the patrol visits a and b in its cycle; the realised run repeats the planned states
    run = json.loads((patrol_out / "run.json").read_text())
    realised = report["realised_run"]
    assert [s["state"] for s in realised["cycle"]] == [s["state"] for s in run["cycle"]]
    assert {"a", "b"} <= {lab for s in realised["cycle"] for lab in s["labels"]}
    assert report["margins"]["least_avoided_clearance"] > 0
    for name in ("workspace", "errors", "velocities", "inputs", "tube", "timeline"):
        png = patrol_out / "plots" / f"{name}.png"
        assert png.read_bytes()[:8] == PNG_MAGIC
    assert not (patrol_out / "plots" / "position.png").exists()  # only for a one-coordinate robot


@pytest.mark.slow
def test_second_run_after_a_label_edit_uses_the_cache(patrol_out, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(patrol_out, out)
    edited = tmp_path / "patrol.yaml"
    # labels do not decide any closed loop: every pair comes from the cache
    edited.write_text((MISSIONS / "patrol.yaml").read_text().replace("labels: [b]}", "labels: [b, dock]}"))
    result = invoke("run", edited, "--out", out)
    assert result.exit_code == 0, result.output
    wts = json.loads((out / "wts.json").read_text())
    assert wts["stats"]["simulated"] == 0 and wts["stats"]["cached"] == len(wts["transitions"]) + len(wts["rejected"])


@pytest.mark.slow
def test_execute_violates_a_formula_the_run_does_not_meet(patrol_out):
    result = invoke("execute", MISSIONS / "patrol.yaml", patrol_out / "run.json", "--formula", "F[0,1] b",
                    "-o", patrol_out / "late.json")
    assert result.exit_code == 1
    report = json.loads((patrol_out / "late.json").read_text())
    assert report["verdicts"]["timed_run"]["failing"] == "F[0,1] b"
    assert report["plots"] == []  # the key the README documents is there without --plots too


def test_execute_malformed_run_file(tmp_path):
    bad = tmp_path / "run.json"
    bad.write_text('{"format": "tubeplan-run/1", "satisfiable": true, "prefix": [}')
    result = CliRunner().invoke(cli, ["execute", str(MISSIONS / "patrol.yaml"), str(bad)])
    assert result.exit_code == 2
    assert result.output.startswith(f"error: {bad}:1:")
    assert "Traceback" not in result.output


def test_execute_run_without_a_run(tmp_path):
    none = tmp_path / "run.json"
    none.write_text(json.dumps({"format": "tubeplan-run/1", "satisfiable": False, "reason": "none"}))
    result = CliRunner().invoke(cli, ["execute", str(MISSIONS / "patrol.yaml"), str(none), "-o", str(tmp_path / "r.json")])
    assert result.exit_code == 2
    assert "nothing to execute" in result.output
    assert not (tmp_path / "r.json").exists()


def test_execute_run_of_another_mission(tmp_path):
    other = tmp_path / "run.json"
    other.write_text(json.dumps({"format": "tubeplan-run/1", "satisfiable": True,
                                 "prefix": [{"state": "R1", "time": 0, "labels": []}],
                                 "cycle": [{"state": "R3", "time": 2, "labels": []}], "period": 2}))
    result = CliRunner().invoke(cli, ["execute", str(MISSIONS / "patrol.yaml"), str(other)])
    assert result.exit_code == 2
    assert "'R1' is not a region of mission 'patrol'" in result.output


def test_run_stops_at_check_on_the_paper_mission(tmp_path):
    result = CliRunner().invoke(cli, ["run", "-q", str(MISSIONS / "paper.yaml"), "--out", str(tmp_path)])
    assert result.exit_code == 1
    assert "check:" in result.output and "infeasible" in result.output
    assert not (tmp_path / "wts.json").exists()


LINE = """
tubeplan: 1
name: line
workspace: {lower: [-5], upper: [5]}
robot: {radius: 0.1, initial: {position: [-3]}}
dynamics: {position: [x], velocity: [v], input: [u], f: [u], disturbance: [0.01*cos(t)], disturbance_bound: 0.02}
constraints: {velocity: {lower: [-3], upper: [3]}, input: {lower: [-2], upper: [2]}}
nmpc: {sampling_time: 0.1, horizon: 1.0, max_transition_time: 15}
regions:
  - {id: A, center: [-3], radius: 0.5, labels: []}
  - {id: B, center: [3], radius: 0.5, labels: [goal]}
specification: "F goal"
"""


@pytest.mark.slow
def test_run_on_a_line_writes_the_figures_that_need_no_plane(tmp_path):
    mission = tmp_path / "line.yaml"
    mission.write_text(LINE)
    result = invoke("run", "-q", mission, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["satisfied"] is True
    written = sorted(Path(p).name for p in report["plots"])
    # a line has no plane figures, and a position-over-time figure instead
    assert written == ["errors.png", "inputs.png", "position.png", "timeline.png", "velocities.png"]
    assert sorted(p.name for p in (tmp_path / "out" / "plots").iterdir()) == written


def test_run_refuses_zero_workers_as_abstract_does(tmp_path):
    for command in (["run", "--out", str(tmp_path / "out")], ["abstract", "-o", str(tmp_path / "w.json")]):
        result = CliRunner().invoke(cli, [command[0], "-q", str(MISSIONS / "patrol.yaml"), *command[1:], "--workers", "0"])
        assert result.exit_code == 2, (command, result.output)
        assert "error: --workers must be at least 1, got 0" in result.output
    assert not (tmp_path / "w.json").exists() and not (tmp_path / "out" / "wts.json").exists()


def test_run_with_an_output_folder_that_cannot_be_made(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = CliRunner().invoke(cli, ["run", "-q", str(MISSIONS / "patrol.yaml"), "--out", str(blocker / "out")])
    assert result.exit_code == 2
    assert result.output.startswith(f"error: --out: cannot create {blocker / 'out'}: ")
    assert "Traceback" not in result.output


@pytest.mark.slow
def test_commands_leave_the_working_directory_alone(tmp_path):
    # the compiled solver's sources and libraries belong in the solver cache, never where the user is
    import subprocess
    import sys

    for _ in range(2):  # the first run may compile the solver, the second loads it
        subprocess.run([sys.executable, "-m", "tubeplan", "abstract", "-q", str(MISSIONS / "patrol.yaml"),
                        "--pairs", "home:a", "--workers", "1", "-o", "wts.json"], cwd=tmp_path, check=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["wts.json"]


@pytest.mark.slow
def test_main_example_is_guaranteed_for_every_admissible_disturbance(tmp_path):
    out = tmp_path / "out"
    result = invoke("run", "-q", MISSIONS / "paper-feasible.yaml", "--out", out)
    assert result.exit_code == 0, result.output
    report = json.loads((out / "report.json").read_text())
    assert report["satisfied"] is True
    assert report["tube"]["certified"] is True and report["tube"]["certificate"] == "lmi"
    g = report["guarantee"]
    assert g["scope"] == "all admissible disturbances" and g["reasons"] == [] and g["robust"]["satisfied"]
    # the adversaries, one of each kind, cannot push the robot out of the certified tube
    result = invoke("execute", MISSIONS / "paper-feasible.yaml", out / "run.json", "--trials", "4", "--seed", "3",
                    "-o", out / "trials.json")
    assert result.exit_code == 0, result.output
    assert "guarantee: all admissible disturbances" in result.output
    trials = json.loads((out / "trials.json").read_text())["trials"]
    assert set(trials["kinds"]) == {"worst-direction", "optimised", "bang-bang", "random"}
    assert trials["satisfied"] == 4 and trials["inside_tube"] is True
    assert 0.2 < trials["worst"]["tube_ratio"] <= 1.0


def test_a_given_tube_holds_for_the_simulated_disturbance_only(tmp_path):
    mission = tmp_path / "line.yaml"
    mission.write_text(LINE.replace("nmpc:", "tube: {mode: given, k: 3, e_radius: 0.05, v_radius: 0.1}\nnmpc:"))
    result = invoke("run", "-q", mission, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    g = json.loads((tmp_path / "out" / "report.json").read_text())["guarantee"]
    assert g["scope"] == "the simulated disturbance only"
    assert any("not certified" in r for r in g["reasons"])


def test_time_series_figures_span_the_whole_replay(patrol_out):
    """The errors, velocities and inputs figures cover every replayed step, not the first transition."""
    from tubeplan.model.formats import load_run
    from tubeplan.model.missionfile import load_mission
    from tubeplan.report.series import errors_figure, inputs_figure, velocities_figure
    from tubeplan.report.workspace import tube_zoom_figure
    from tubeplan.stages.execute import execute_run

    mission = load_mission(MISSIONS / "patrol.yaml")
    ex = execute_run(mission, load_run(patrol_out / "run.json"))
    end = float(ex.replay.segments[-1].end)
    for make in (errors_figure, velocities_figure, inputs_figure):
        fig = make(ex)
        for ax in fig.axes:
            xs = np.concatenate([line.get_xdata() for line in ax.get_lines() if len(line.get_xdata()) > 2])
            assert xs.min() == pytest.approx(0.0) and xs.max() >= end - 0.11
        # every step boundary is marked (consecutive stays in one region count once)
        starts = {round(s.start, 6) for s in ex.replay.segments}
        marked = {round(float(line.get_xdata()[0]), 6) for line in fig.axes[0].get_lines()
                  if len(line.get_xdata()) == 2 and line.get_xdata()[0] == line.get_xdata()[1]}
        assert marked and marked <= starts
    # the tube zoom shows the largest deviation of the whole replay
    t, real, nominal, _ = ex.replay.trajectory()
    dev = np.linalg.norm(real[:, :2] - nominal[:, :2], axis=1)
    fig = tube_zoom_figure(ex)
    assert f"t = {t[int(np.argmax(dev))]:.1f} s" in fig.axes[0].get_title()


def test_an_execution_carries_typed_verdicts_and_margins_that_are_its_report(patrol_out):
    """``execute_run`` gives the verdicts and margins as objects; the report holds exactly their dicts."""
    from tubeplan.model.formats import load_run
    from tubeplan.model.missionfile import load_mission
    from tubeplan.model.mitl import parse
    from tubeplan.stages.execute import execute_run

    mission = load_mission(MISSIONS / "patrol.yaml")
    ex = execute_run(mission, load_run(patrol_out / "run.json"))
    assert ex.verdicts is not None and ex.margins is not None
    report = ex.to_dict()
    assert ex.verdicts.satisfied == ex.satisfied == report["satisfied"]
    assert ex.verdicts.to_dict() == report["verdicts"] and ex.margins.to_dict() == report["margins"]
    assert ex.margins.measured and ex.margins.windows == report["margins"]["windows"]
    # a formula the run violates: the typed verdict names the failing conjunct
    ex = execute_run(mission, load_run(patrol_out / "run.json"), formula=parse("G !dock & F[0,1] dock"))
    assert not ex.verdicts.timed_run.satisfied and ex.verdicts.timed_run.failing is not None
    assert ex.to_dict()["verdicts"]["timed_run"] == ex.verdicts.timed_run.to_dict()
