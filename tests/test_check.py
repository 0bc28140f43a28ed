"""``tubeplan check``: the paper's infeasibilities in plain words, holdability, infeasible fixtures."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import FIXTURES, GOOD, PAPER, run_check

from tubeplan.model.missionfile import load_mission
from tubeplan.stages.check import check_mission, holding_input


@pytest.fixture(scope="module")
def paper():
    return load_mission(PAPER)


@pytest.fixture(scope="module")
def paper_report(paper):
    return check_mission(paper)


def test_paper_check_exits_1_and_explains_each_infeasibility():
    """The tube is certified (LMI); what remains are the physical infeasibilities of the paper's layout."""
    result = run_check(PAPER)
    assert result.exit_code == 1
    out = result.stdout
    tube = next(line for line in out.splitlines() if line.endswith("[tube]"))
    assert tube.startswith("info:") and "the LMI certifies the tube" in tube
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert {line.rsplit("[", 1)[1] for line in errors} == {"start-not-holdable]", "region-not-holdable]"}
    start = next(line for line in errors if "[start-not-holdable]" in line)
    assert line_starts_error(start)
    assert "the robot cannot stay at its start (-3.8, 3.8)" in start
    assert "v1' >= 2.003 > 0" in start  # 0.25 * 3.8^2 - 1.607: the tightened bound
    assert "not even the full input box can hold it" in start
    held = [line for line in errors if "[region-not-holdable]" in line]
    assert any("region R1 cannot be held" in line for line in held)
    assert any("region R11 cannot be held" in line for line in held)  # goal2
    assert out.rstrip().endswith("warning(s)") and "infeasible:" in out


@pytest.mark.slow
def test_paper_check_with_lemma_1_reports_its_empty_input_set(tmp_path):
    file = tmp_path / "lemma.yaml"
    file.write_text(PAPER.read_text().replace("tube: {mode: auto}", "tube: {mode: lemma}"))
    out = run_check(file).stdout
    empty = next(line for line in out.splitlines() if "[tightened-input-empty]" in line)
    assert empty.startswith("error:") and "the tightened input set is empty" in empty
    assert "the least tightening Lemma 1 allows" in empty
    assert "= 17.27, more than the input bound 2.125" in empty
    start = next(line for line in out.splitlines() if "[start-not-holdable]" in line)
    assert "exceeds the largest opposing authority 3.085" in start  # |u2 + 0.1 u2^3| at u2 = -2.125
    assert "v2' >= 0.4298 > 0" in start
    # what would help: the LMI method, whose worst relative tightening is 0.5133 / 2.125 = 0.2415, fits
    # every d~ below 0.25 / 0.2415 = 1.035 (its tube is proportional to d~)
    advice = next(line for line in out.splitlines() if "[tube-advice]" in line)
    assert "what would help" in advice and "disturbance_bound < 1.035" in advice


def line_starts_error(line):
    return line.startswith(f"error: {PAPER}:")


def test_paper_check_json(paper):
    result = run_check(PAPER, "--json")
    assert result.exit_code == 1
    data = json.loads(result.stdout)
    assert data["feasible"] is False
    codes = {f["code"] for f in data["findings"] if f["severity"] == "error"}
    assert codes == {"start-not-holdable", "region-not-holdable"}
    tube = data["tube"]
    assert tube["certified"] is True and tube["certificate"] == "lmi" and tube["mode"] == "lmi"
    assert all(t <= 0.6 for t in tube["tightening"])
    # what anyone needs to re-verify the certificate without tubeplan
    K, M = np.array(tube["gain"]), np.array(tube["M"])
    assert K.shape == (2, 4) and M.shape == (4, 4)
    # the level is 1.01 times the invariant one, d~ / lambda: room for the transitions' entry offsets
    assert tube["c"] == pytest.approx(1.01 * 0.25 / tube["lambda"])
    assert tube["enclosure"]["vertices"] == 16 and tube["enclosure"]["varying_entries"] == 4
    assert all(p["proven"] for p in tube["premises"])
    assert data["tightened"]["input"]["empty"] is False
    holds = {h["name"]: h for h in data["holdability"]}
    assert holds["start"]["holdable"] is False and holds["start"]["input_set"] == "tightened"
    # with inputs in +-1.607 only |x| <= 2.54 can be held; of the paper's centres that leaves the inner four
    held = {name.split()[1] for name, h in holds.items() if h["holdable"]}
    expected = {r.id for r in paper.regions if 0.25 * r.center[0] ** 2 <= 1.607 and abs(r.center[1]) <= 2.8}
    assert held == expected == {"R4", "R7", "R8", "R14"}


def test_holdability_against_the_analytic_equilibria(paper):
    box = paper.input
    residual, u, acc = holding_input(paper, (-3.8, 3.8), box)
    # best is u = (-2.125, -2.125): f1 = 0.25 x^2 - 2.125, f2 = 0.1 tanh(x/2) + 0.25 y^2 - 2.125 - 0.1 * 2.125^3
    f1 = 0.25 * 3.8**2 - 2.125
    f2 = 0.1 * math.tanh(-1.9) + 0.25 * 3.8**2 - 2.125 - 0.1 * 2.125**3
    assert residual == pytest.approx(math.hypot(f1, f2), rel=1e-6)
    assert u == pytest.approx((-2.125, -2.125), abs=1e-6)
    residual, u, _ = holding_input(paper, (0.0, 0.0), box)
    assert residual < 1e-6 and u == pytest.approx((0.0, 0.0), abs=1e-6)
    # |x| <= 2.915 is the limit of u1 = -0.25 x^2 in [-2.125, 2.125]
    assert holding_input(paper, (2.9, 0.0), box)[0] < 1e-6
    assert holding_input(paper, (2.95, 0.0), box)[0] > 1e-3
    # at x = 0 the limit in y solves 0.25 y^2 = 3.085..., i.e. y = 3.513
    assert holding_input(paper, (0.0, 3.5), box)[0] < 1e-6
    assert holding_input(paper, (0.0, 3.53), box)[0] > 1e-4


def test_holding_input_solves_the_equilibrium_equations(paper):
    residual, u, _ = holding_input(paper, (1.0, 2.0), paper.input)
    assert residual < 1e-8
    assert u[0] == pytest.approx(-0.25)
    # u2 + 0.1 u2^3 = -(0.25 y^2 + 0.1 tanh(x/2)): the real root of a cubic
    c = 0.25 * 4 + 0.1 * np.tanh(0.5)
    roots = np.roots([0.1, 0, 1, c])
    assert u[1] == pytest.approx(roots[np.abs(roots.imag) < 1e-12].real[0], abs=1e-7)


def test_paper_tube_is_certified_but_uses_a_hair_too_small_L(paper_report):
    codes = {(f.severity, f.code) for f in paper_report.findings}
    assert ("info", "tube") in codes
    assert ("warning", "bound-contradicted") in codes
    assert ("info", "assumption-4") in codes  # the chosen centres leave gaps of 1.1 > 0.99


def test_good_mission_exits_0():
    result = run_check(GOOD)
    assert result.exit_code == 0, result.stdout
    assert "ok: no errors" in result.stdout
    assert "error:" not in result.stdout


INFEASIBLE = [
    ("empty_tightened_input", "tightened-input-empty", "constraints.input", 19, 10),
    ("not_holdable", "region-not-holdable", "regions[1].center", 27, 24),
    ("assumption_4", "assumption-4", "regions[1]", 27, 5),
    ("region_too_small", "region-too-small", "nmpc.terminal_epsilon", 25, 21),
    ("assumption_3", "assumption-3", "dynamics.f", 13, 5),
]


@pytest.mark.parametrize("name, code, path, line, column", INFEASIBLE, ids=[i[0] for i in INFEASIBLE])
def test_infeasible_missions_exit_1_with_a_located_error(name, code, path, line, column):
    result = run_check(FIXTURES / "bad" / f"{name}.yaml", "--json")
    assert result.exit_code == 1
    errors = [f for f in json.loads(result.stdout)["findings"] if f["severity"] == "error"]
    match = [f for f in errors if f["code"] == code]
    assert match, errors
    assert (match[0]["path"], match[0]["line"], match[0]["column"]) == (path, line, column)


def test_assumption_3_failure_is_explained():
    result = run_check(FIXTURES / "bad" / "assumption_3.yaml")
    assert result.exit_code == 1
    assert "Assumption 3 fails: the symmetric part of df/du has eigenvalue -1 <= 0" in result.stdout
    # the stated J_lower = 1 is contradicted by the samples, so the tube rests on a false premise
    assert "bounds.J_lower = 1 but lambda_min(sym df/du) = -1" in result.stdout


def test_given_tube_is_a_warning_only(tmp_path):
    file = tmp_path / "given.yaml"
    file.write_text(GOOD.read_text().replace("nmpc:\n", "tube: {mode: given, k: 2, e_radius: 0.05, v_radius: 0.1}\nnmpc:\n"))
    result = run_check(file)
    assert result.exit_code == 0
    assert "nothing certifies it" in result.stdout and "[tube-not-certified]" in result.stdout


def test_assumption_3_failure_with_estimated_bounds_leaves_no_tube(tmp_path):
    file = tmp_path / "a3.yaml"
    text = (FIXTURES / "bad" / "assumption_3.yaml").read_text()
    file.write_text(text.replace("bounds: {lipschitz: 0.1, J_lower: 1}\n", ""))
    result = run_check(file)
    assert result.exit_code == 1
    assert "Lemma 1 does not certify the tube: Lemma 1 cannot be applied: J_lower = -1 is not positive" in result.stdout
    assert "[tightened-empty]" in result.stdout


def test_undefined_dynamics_are_reported_not_crashed_on():
    result = run_check(FIXTURES / "bad" / "undefined_dynamics.yaml", "--json")
    assert result.exit_code == 1
    data = json.loads(result.stdout)
    codes = {f["code"] for f in data["findings"] if f["severity"] == "error"}
    assert {"jacobian-not-finite", "start-not-holdable"} <= codes
    assert {h["name"]: h["holdable"] for h in data["holdability"]}["region shop"] is True  # log(3) is fine
