"""Lemma 1 by hand, the least-tightening gains against brute force, proven and estimated bounds,
the choice of mode auto, tightened sets."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from helpers import GOOD, PAPER
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeplan.control.lemma1 import best_rho_for_k, enclosure_bounds, estimate_bounds, lemma1_alphas, optimal_gains
from tubeplan.control.tube import compute_tube, mission_enclosure, tightened_sets
from tubeplan.model.mission import AUTO, Bounds, TubeSettings
from tubeplan.model.missionfile import load_mission


@pytest.fixture(scope="module")
def paper():
    return load_mission(PAPER)


def with_tube(mission, **kw):
    return dataclasses.replace(mission, tube=TubeSettings(**kw))


def lemma_premise_problems(tube):
    """The paper states L = 2.5, a hair below the true 2.50066: Lemma 1's tube then has its
    certificate but is not certified, and says which premise fails."""
    return [p for p in tube.problems if "is not proven" in p]


def tightening(L, J, d, k, rho):
    a = min(1 - L / (2 * rho), k * J - (1 + 2 * rho) * L - 1.25)
    return 3 * d * k / math.sqrt(a) if a > 0 else math.inf


def test_lemma1_by_hand_for_the_papers_constants(paper):
    tube = compute_tube(with_tube(paper, mode="lemma", k=12.0, rho=1.5))
    # rho > L/2 = 1.25 and k > (1 + 3) 2.5 + 1.25 = 11.25: Lemma 1's conditions hold
    assert tube.certificate == "lemma1"
    # ... but the stated L = 2.5 is not a Lipschitz bound (the enclosure gives 2.525), so not certified
    assert not tube.certified
    [problem] = lemma_premise_problems(tube)
    assert "L = 2.5" in problem and "2.52519" in problem
    assert tube.gain == ((-12.0, 0.0, -12.0, 0.0), (0.0, -12.0, 0.0, -12.0))
    assert tube.alpha1 == pytest.approx(1 / 6, rel=1e-12)  # 1 - 2.5 / 3
    assert tube.alpha2 == pytest.approx(0.75, rel=1e-12)  # 12 - 4 * 2.5 - 1.25
    assert tube.e_radius == pytest.approx(0.25 / math.sqrt(1 / 6), rel=1e-12)
    assert tube.e_radius == pytest.approx(0.612, abs=5e-4)
    assert tube.v_radius == pytest.approx(2 * tube.e_radius, rel=1e-12)


def test_auto_gains_match_the_spec_figures(paper):
    """docs/method.md: the least tightening is about 17.3 (rho about 2.10, k about 14.7, radii about
    0.39 and 0.79). The minimum is flat in (k, rho): the rounded gains give 17.33, the exact
    minimiser k = 14.53, rho = 2.077 gives 17.27; so the gains are compared by the tightening they give.
    """
    tube = compute_tube(with_tube(paper, mode="lemma"))
    assert tube.certificate == "lemma1" and tube.mode == "lemma"
    assert (tube.L, tube.J_lower, tube.disturbance_bound) == (2.5, 1.0, 0.25)
    assert tube.input_tightening == pytest.approx(17.3, abs=0.05)
    spec_gains = tightening(2.5, 1.0, 0.25, 14.7, 2.10)
    assert tube.input_tightening < spec_gains < tube.input_tightening + 0.06
    assert tube.alpha1 == pytest.approx(tube.alpha2, rel=1e-9)  # the best k for its rho balances the alphas
    assert tube.e_radius == pytest.approx(0.39, abs=0.01)  # 0.396
    assert tube.v_radius == pytest.approx(0.79, abs=0.005)  # 0.792
    assert any("chosen to minimise" in n for n in tube.notes)


def test_auto_gains_beat_a_brute_force_grid():
    L, J, d = 2.5, 1.0, 0.25
    k, rho = optimal_gains(L, J)
    ours = tightening(L, J, d, k, rho)
    rhos = np.linspace(1.2501, 4.0, 600)
    ks = np.linspace(11.0, 25.0, 1400)
    R, K = np.meshgrid(rhos, ks)
    a = np.minimum(1 - L / (2 * R), K * J - (1 + 2 * R) * L - 1.25)
    grid = np.where(a > 0, 3 * d * K / np.sqrt(np.where(a > 0, a, 1)), np.inf)
    best = grid.min()
    assert ours <= best + 1e-12
    assert ours == pytest.approx(best, rel=1e-3)


@settings(max_examples=50, deadline=None)
@given(L=st.floats(0.01, 20), J=st.floats(0.05, 10), rho_factor=st.floats(1.0001, 50), k_extra=st.floats(1e-6, 100))
def test_auto_gains_are_no_worse_than_any_admissible_pair(L, J, rho_factor, k_extra):
    k_opt, rho_opt = optimal_gains(L, J)
    a1, a2 = lemma1_alphas(L, J, k_opt, rho_opt)
    assert a1 > 0 and a2 > 0
    rho = rho_factor * L / 2
    k = ((1 + 2 * rho) * L + 1.25) / J + k_extra
    assert tightening(L, J, 1.0, k_opt, rho_opt) <= tightening(L, J, 1.0, k, rho) * (1 + 1e-9)


def test_the_papers_commented_out_gains_are_not_certified(paper):
    tube = compute_tube(with_tube(paper, mode="lemma", k=3.5, rho=1.0))
    assert not tube.certified and tube.certificate is None
    assert math.isinf(tube.e_radius)
    assert any("violates rho > L/2 = 1.25" in n for n in tube.notes)
    assert any("violates k >" in n for n in tube.notes)


def test_given_tube_is_taken_as_stated_and_not_certified(paper):
    tube = compute_tube(with_tube(paper, mode="given", k=3.5, rho=None, e_radius=0.1, v_radius=0.2))
    assert (tube.k, tube.e_radius, tube.v_radius, tube.certified) == (3.5, 0.1, 0.2, False)
    assert tube.certificate is None and tube.premises == ()
    assert tube.input_tightening == pytest.approx(3.5 * 0.3)


def test_rho_auto_for_a_given_k_balances_the_alphas(paper):
    tube = compute_tube(with_tube(paper, mode="lemma", k=20.0, rho=AUTO))
    assert tube.certificate == "lemma1" and tube.k == 20.0
    assert tube.alpha1 == pytest.approx(tube.alpha2, abs=1e-9)
    # no other admissible rho does better for this k
    for rho in np.linspace(1.26, (20 - 1.25 - 2.5) / 5 - 1e-6, 200):
        a = min(lemma1_alphas(2.5, 1.0, 20.0, rho))
        assert a <= min(tube.alpha1, tube.alpha2) + 1e-9
    # rho > 1.25 needs k > (1 + 2 rho) 2.5 + 1.25 > 10 (not 11.25: that is the bound at rho = 1.5)
    assert best_rho_for_k(2.5, 1.0, 10.0) is None
    assert best_rho_for_k(2.5, 1.0, 10.1) is not None


def test_k_auto_for_a_given_rho(paper):
    tube = compute_tube(with_tube(paper, mode="lemma", k=AUTO, rho=1.5))
    assert tube.certificate == "lemma1" and tube.rho == 1.5
    assert tube.alpha2 == pytest.approx(tube.alpha1)
    assert tube.k == pytest.approx(4 * 2.5 + 1.25 + 1 / 6)


def test_estimated_bounds_of_the_paper_dynamics(paper):
    est = estimate_bounds(paper)
    # df/dchi = [[x/2, 0], [0.05 sech^2(x/2), y/2]], df/dv = 0, df/du = diag(1, 1 + 0.3 u2^2)
    xs = np.linspace(-5, 5, 201)
    X, Y = np.meshgrid(xs, xs)
    mats = np.zeros(X.shape + (2, 2))
    mats[..., 0, 0], mats[..., 1, 0], mats[..., 1, 1] = X / 2, 0.05 / np.cosh(X / 2) ** 2, Y / 2
    analytic_L = np.linalg.norm(mats, ord=2, axis=(-2, -1)).max()
    assert est.L == pytest.approx(analytic_L, rel=1e-6)
    assert 2.5 < est.L < 2.501  # the paper's L = 2.5 is a hair too small
    assert est.L_v == 0.0
    assert est.J_lower == pytest.approx(1.0, abs=1e-12)
    assert est.samples > 10000
    # unstated bounds come from the interval enclosure: proven, and no looser than the true ones here
    unstated = with_tube(dataclasses.replace(paper, bounds=Bounds()), mode="lemma")
    tube = compute_tube(unstated)
    assert not tube.L_estimated and not tube.J_estimated and tube.samples == 0
    assert est.L <= tube.L <= 2.53 and tube.J_lower == 1.0
    assert tube.certified and all(p.proven and p.basis == "interval enclosure" for p in tube.premises)


def test_enclosure_bounds_are_exact_where_the_jacobian_is_constant(paper):
    five = load_mission(GOOD.parent.parent.parent / "five.yaml")  # f = u: df/dchi = df/dv = 0, df/du = I
    assert enclosure_bounds(mission_enclosure(five)) == (0.0, 1.0)
    L, J = enclosure_bounds(mission_enclosure(paper))
    # |[[2.5, 0], [0.05, 2.5]]|_2 = 2.52519: entrywise largest magnitudes, a little above the true 2.50066
    assert L == pytest.approx(2.52519, abs=1e-5) and J == 1.0


def test_estimated_bounds_when_the_enclosure_is_unbounded():
    m = load_mission(GOOD)
    m = dataclasses.replace(m, bounds=Bounds(), tube=TubeSettings(mode="lemma"),
                            dynamics=dataclasses.replace(m.dynamics, f_text=("ux + 0.1*log(2 + x)", "uy")))
    # log(2 + x) for x in the workspace reaches log of 0 or less: unbounded derivative
    if m.workspace.lower[0] > -2:
        pytest.skip("fixture workspace does not reach x = -2")
    tube = compute_tube(m)
    assert tube.L_estimated and not tube.certified
    assert any("sampled points" in n for n in tube.notes)


def test_no_tube_when_assumption_3_fails(paper):
    tube = compute_tube(with_tube(dataclasses.replace(paper, bounds=Bounds(2.5, -0.5)), mode="lemma"))
    assert not tube.certified and math.isinf(tube.e_radius)
    assert any("Assumption 3" in n for n in tube.notes)


def test_mode_auto_takes_the_certified_lmi_tube_of_the_paper(paper):
    tube = compute_tube(paper)
    assert tube.mode == "lmi" and tube.certified and tube.certificate == "lmi"
    assert max(tube.tightening) <= 0.6 and tube.input_tightening < 17.27 / 30
    assert any("mode auto" in n for n in tube.notes)
    # the gain is the matrix of kappa = K delta, M its metric, the level 1.01 c with c = d~ / lambda
    K, M = np.array(tube.gain), np.array(tube.metric)
    assert K.shape == (2, 4) and M.shape == (4, 4) and np.all(np.linalg.eigvalsh(M) > 0)
    assert tube.entry_margin == 0.01 and tube.level == pytest.approx(1.01 * 0.25 / tube.rate)
    # the radii are the ellipsoid's projections
    W = np.linalg.inv(M) * tube.level ** 2
    assert tube.e_radius == pytest.approx(np.sqrt(np.linalg.eigvalsh(W[:2, :2]).max()), rel=1e-9)
    assert tube.v_radius == pytest.approx(np.sqrt(np.linalg.eigvalsh(W[2:, 2:]).max()), rel=1e-9)


def test_mode_auto_falls_back_to_lemma_1_and_explains(paper):
    # the gain bound 1e-3 leaves no LMI certificate; Lemma 1 with proven bounds certifies one
    m = with_tube(dataclasses.replace(paper, bounds=Bounds()), mode="auto", max_gain=1e-3)
    tube = compute_tube(m)
    assert tube.mode == "lemma" and tube.certified
    assert any("since the LMI tube is not certified" in n for n in tube.notes)


def test_tightened_sets_of_the_paper(paper):
    tube = compute_tube(with_tube(paper, mode="lemma"))
    sets = tightened_sets(paper, tube)
    assert sets.empty == {"workspace": False, "velocity": False, "input": True}
    assert sets.workspace.upper[0] == pytest.approx(5 - 0.1 - tube.e_radius)
    assert sets.obstacle_margin == pytest.approx(0.1 + tube.e_radius)
    assert sets.velocity.upper[1] == pytest.approx(5 - tube.v_radius)
    assert sets.input.lower[0] == pytest.approx(-2.125 + tube.input_tightening)
    assert sets.to_dict()["input"]["empty"] is True


def test_tightened_sets_of_a_feasible_mission():
    m = load_mission(GOOD)
    tube = compute_tube(m)
    sets = tightened_sets(m, tube)
    assert not any(sets.empty.values())
    assert sets.input.upper == pytest.approx((3 - tube.input_tightening,) * 2)


def test_the_tube_written_into_a_wts_is_the_same_from_one_process_to_the_next(paper):
    """Nothing that varies between runs (such as how long the LMIs took) enters the tube's record."""
    from tubeplan.control import tube as tube_module

    first = compute_tube(paper).to_dict()
    tube_module._synthesize.cache_clear()  # as a fresh process would: solve the LMIs again
    assert compute_tube(paper).to_dict() == first


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4), min_size=1, max_size=12),
       st.sampled_from([(0.1, 0.2), (0.05, 0.05), (0.0, 0.2)]))
def test_the_ratio_of_the_largest_deviations_is_the_largest_ratio(paper, rows, radii):
    """The loop checks an interval by ``box_ratio`` of its largest deviations; that is the largest
    ratio of its substeps, to the last bit (also with a zero radius, where 0/0 reads as 0)."""
    tube = dataclasses.replace(compute_tube(with_tube(paper, mode="given", k=3.5, rho=None, e_radius=0.1,
                                                      v_radius=0.2)), e_radius=radii[0], v_radius=radii[1])
    delta = np.array(rows)
    square = delta * delta
    e, v = np.sqrt(square[:, :2].sum(axis=1).max()), np.sqrt(square[:, 2:].sum(axis=1).max())
    assert float(tube.box_ratio(e, v)) == float(np.max(tube.ratio(delta)))
