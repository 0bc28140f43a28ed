"""The LMI tube: known answers, soundness on sampled Jacobians, adversaries that cannot leave it."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from helpers import PAPER, PAPER_FEASIBLE, run_check
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tubeplan.control import lmi, tube
from tubeplan.control.adversary import worst_direction
from tubeplan.control.lmi import closed_loop_matrices, restore, synthesize, synthesize_cached, vertex_residual
from tubeplan.control.missioncontext import build_context
from tubeplan.control.tube import compute_tube, mission_enclosure, tube_room
from tubeplan.model.mission import TubeSettings
from tubeplan.model.missionfile import load_mission, load_mission_text


def double_integrator(n=1):
    """f = u: every Jacobian is the point [0 0 I]."""
    lo = np.zeros((n, 3 * n))
    lo[:, 2 * n:] = np.eye(n)
    return lo, lo.copy()


def lmi_matrix(J, K, M, rate):
    A, B = closed_loop_matrices(J, J.shape[0])
    Acl = A + B @ K
    return Acl.T @ M + M @ Acl + 2 * rate * M


def tightening_of(K, M, level):
    W = np.linalg.inv(M)
    return np.array([level * math.sqrt(K[j] @ W @ K[j]) for j in range(K.shape[0])])


def feasible(J_list, K, M, rate, E):
    if np.linalg.eigvalsh(M).min() <= 0 or np.linalg.eigvalsh(E.T @ M @ E).max() > 1:
        return False
    return all(np.linalg.eigvalsh(lmi_matrix(J, K, M, rate)).max() <= 0 for J in J_list)


def test_double_integrator_against_an_independent_search():
    """At the rate it chose, no certificate found by a direct search over (K, M) beats the SDP.

    The search knows nothing of cvxpy: it perturbs gains and metrics at random and keeps what
    passes the conditions checked by eigenvalues, so a suboptimal SDP answer would be beaten.
    """
    lo, hi = double_integrator()
    d, b = 0.1, 1.0
    result = synthesize(lo, hi, [b], d)
    assert result.success
    cert = result.certificate
    K, M, rate = np.array(cert.K), np.array(cert.M), cert.rate
    E = np.array([[0.0], [1.0]])
    J = lo
    assert feasible([J], K, M, rate, E)
    ours = cert.tightening[0]
    # a constant disturbance d~ drives the error to K delta = -d~: no tube tightens by less than d~
    assert ours >= d
    rng = np.random.default_rng(7)
    best = math.inf
    for _ in range(4000):
        K2 = K * np.exp(rng.normal(0, 0.3, K.shape))
        R = rng.normal(0, 0.3, (2, 2))
        L = np.linalg.cholesky(M) @ (np.eye(2) + 0.5 * R)
        M2 = L @ L.T
        M2 = M2 / np.linalg.eigvalsh(E.T @ M2 @ E).max()
        if feasible([J], K2, M2, rate, E):
            best = min(best, tightening_of(K2, M2, d / rate)[0])
    assert math.isfinite(best)  # the search finds certificates...
    assert ours <= best * (1 + 1e-6)  # ...but none better than the SDP's


def test_double_integrator_tube_scales_with_the_disturbance():
    lo, hi = double_integrator(2)
    ra = synthesize(lo, hi, [1.0, 1.0], 0.1, e_bound=0.5, v_bound=2.0)
    rb = synthesize(lo, hi, [1.0, 1.0], 0.2, e_bound=0.5, v_bound=2.0)
    # the LMIs do not involve d~: the same rate is chosen and the worst relative size doubles (the
    # sizes that do not bind may differ within the solver's tolerance)
    assert ra.certificate.rate == rb.certificate.rate
    assert rb.worst == pytest.approx(2 * ra.worst, rel=1e-6)


def test_gain_bound_is_respected_on_the_paper():
    paper = load_mission(PAPER)
    free = compute_tube(dataclasses.replace(paper, tube=TubeSettings("lmi")))
    bounded = compute_tube(dataclasses.replace(paper, tube=TubeSettings("lmi", max_gain=20.0)))
    assert free.certified and bounded.certified
    assert free.gain_norm > 20 >= bounded.gain_norm
    assert bounded.input_tightening > free.input_tightening  # lower gains cost input room


def test_the_papers_figures():
    tube = compute_tube(load_mission(PAPER))
    assert tube.certificate == "lmi" and tube.certified
    assert tube.enclosure is not None
    assert all(0.5 <= t <= 0.53 for t in tube.tightening)
    assert 0.004 <= tube.e_radius <= 0.007 and 0.044 <= tube.v_radius <= 0.058
    assert 6 <= tube.rate <= 8 and 80 <= tube.gain_norm <= 135


def test_norm_bounded_form_certifies_what_the_vertices_do_with_little_loss():
    enc = mission_enclosure(load_mission(PAPER))
    by_vertices = synthesize(enc.lo, enc.hi, [2.125, 2.125], 0.25)
    by_norm = synthesize(enc.lo, enc.hi, [2.125, 2.125], 0.25, max_vertices=4)
    assert by_vertices.certificate.method == "vertices" and by_norm.certificate.method == "norm-bounded"
    # the S-procedure form is sufficient, so never better; here it is close
    assert by_norm.worst >= by_vertices.worst * (1 - 1e-4)
    assert by_norm.worst <= by_vertices.worst * 1.05
    lo, hi = np.array(enc.lo), np.array(enc.hi)
    c = by_norm.certificate
    assert vertex_residual(lo, hi, np.array(c.K), np.array(c.M), c.rate) <= 0


def test_an_input_whose_sign_is_unknown_cannot_be_certified():
    lo, hi = double_integrator()
    lo[0, 2], hi[0, 2] = -1.0, 1.0  # df/du may be zero: no feedback can act there
    result = synthesize(lo, hi, [1.0], 0.1)
    assert not result.success and "no solution" in result.reason


# ------------------------------------------------------------------------------------------------
# soundness, by Hypothesis


@st.composite
def interval_boxes(draw):
    n = draw(st.sampled_from([1, 2]))
    mid = np.array(draw(st.lists(st.floats(-1.5, 1.5), min_size=3 * n * n, max_size=3 * n * n))).reshape(n, 3 * n)
    half = np.array(draw(st.lists(st.floats(0, 0.6), min_size=3 * n * n, max_size=3 * n * n))).reshape(n, 3 * n)
    keep = np.array(draw(st.lists(st.booleans(), min_size=3 * n * n, max_size=3 * n * n))).reshape(n, 3 * n)
    half = np.where(keep, half, 0.0)  # some entries are constants
    Fu = np.eye(n) * draw(st.floats(0.8, 2.0))  # inputs with authority
    mid[:, 2 * n:] = Fu
    half[:, 2 * n:] = np.minimum(half[:, 2 * n:], 0.3) * np.eye(n)
    return mid - half, mid + half


@pytest.mark.slow
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(box=interval_boxes(), seed=st.integers(0, 2**31 - 1))
def test_the_lmi_holds_at_random_jacobians_of_the_box_not_only_at_vertices(box, seed):
    lo, hi = box
    n = lo.shape[0]
    result = synthesize(lo, hi, [1.0] * n, 0.05)
    if not result.success:
        return
    c = result.certificate
    K, M = np.array(c.K), np.array(c.M)
    E = np.vstack([np.zeros((n, n)), np.eye(n)])
    assert np.linalg.eigvalsh(E.T @ M @ E).max() <= 1 + 1e-12
    rng = np.random.default_rng(seed)
    for _ in range(200):
        J = lo + (hi - lo) * rng.random(lo.shape)
        L = lmi_matrix(J, K, M, c.rate)
        assert np.linalg.eigvalsh(L).max() <= 1e-9 * np.abs(L).max()


RANDOM_MISSION = """
tubeplan: 1
name: random
workspace: {{lower: [-2], upper: [2]}}
robot: {{radius: 0.05, initial: {{position: [0]}}}}
dynamics:
  position: [x]
  velocity: [v]
  input: [u]
  f: ["{f}"]
  disturbance_bound: {d}
constraints:
  velocity: {{lower: [-2], upper: [2]}}
  input: {{lower: [-2], upper: [2]}}
nmpc: {{sampling_time: 0.1, horizon: 0.5}}
regions:
  - {{id: A, center: [0], radius: 0.5, labels: []}}
specification: "G true"
"""


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(a=st.floats(-1, 1), b=st.floats(-1, 0.5), c=st.floats(0.7, 1.5), s=st.floats(0, 0.5),
       d=st.floats(0.02, 0.1))
def test_worst_direction_never_leaves_the_certified_ellipsoid_of_a_random_system(a, b, c, s, d):
    f = f"{a:.3f}*x + {b:.3f}*v + {c:.3f}*u + {s:.3f}*sin(2*x)*v"
    mission = load_mission_text(RANDOM_MISSION.format(f=f, d=d), "random")
    tube = compute_tube(mission)
    if not tube.certified or tube.certificate != "lmi" or tube.input_tightening >= 2:
        return
    ctx = build_context(mission, tube, compile=False)
    u_hold = ctx.hold["A"][0]
    P = tube.push_metric()
    dist, _ = worst_direction(1, d, P)
    step = ctx.step_function(dist)
    z = np.zeros(4)  # real and nominal at rest at the centre of A, held there by u_hold
    worst = 0.0
    for k in range(60):
        out = step(z=z, u_bar=u_hold, t0=k * ctx.h)
        Z = np.asarray(out["Z"]).reshape(-1, 4)
        worst = max(worst, float(np.max(tube.ratio(Z[:, :2] - Z[:, 2:]))))
        z = Z[-1]
    assert 0 < worst <= 1.0


# -- the certificates kept on disk --------------------------------------------------------------


def paper_inputs():
    """The inputs of the paper's LMI synthesis, as ``compute_tube`` passes them."""
    mission = load_mission(PAPER)
    enc = mission_enclosure(mission)
    half = (np.array(mission.input.upper, float) - np.array(mission.input.lower, float)) / 2
    e_room, v_room = tube_room(mission)
    return (enc.lo, enc.hi, half, mission.dynamics.disturbance_bound), {"e_bound": e_room, "v_bound": v_room}


def timeless(result):
    return dataclasses.replace(result, seconds=0.0)


@pytest.fixture(scope="module")
def paper_scan():
    args, kw = paper_inputs()
    return args, kw, synthesize(*args, **kw)


def counting_scans(monkeypatch):
    calls = []
    scan = lmi.synthesize

    def counted(*args, **kw):
        calls.append(1)
        return scan(*args, **kw)

    monkeypatch.setattr(lmi, "synthesize", counted)
    return calls


def test_a_cached_certificate_is_the_scans_to_the_last_bit_without_the_scan(paper_scan, tmp_path, monkeypatch):
    args, kw, fresh = paper_scan
    assert fresh.success and fresh.solves > 20
    calls = counting_scans(monkeypatch)
    first = synthesize_cached(*args, **kw, folder=tmp_path)
    second = synthesize_cached(*args, **kw, folder=tmp_path)
    assert len(calls) == 1  # the second call solved no SDP
    assert timeless(first) == timeless(fresh) == timeless(second)  # K, M, radii, scan: exact equality
    assert len(list(tmp_path.glob("*.json"))) == 1


@pytest.mark.slow
def test_other_inputs_are_another_entry(paper_scan, tmp_path, monkeypatch):
    args, kw, _ = paper_scan
    calls = counting_scans(monkeypatch)
    lo, hi, half, d = args
    a = synthesize_cached(lo, hi, half, d, **kw, folder=tmp_path)
    b = synthesize_cached(lo, hi, half, 2 * d, **kw, folder=tmp_path)
    assert len(calls) == 2 and len(list(tmp_path.glob("*.json"))) == 2
    assert b.certificate.level == pytest.approx(2 * a.certificate.level, rel=0.05)  # the tube scales with d


def _tamper(entry):
    entry["rate"] *= 10  # the vertex conditions do not hold at ten times the rate
    entry["checksum"] = lmi._checksum(entry)
    return json.dumps(entry)


@pytest.mark.parametrize("damage", [
    pytest.param(_tamper, id="a certificate that fails its check, with a consistent checksum"),
    pytest.param(lambda e: json.dumps(dict(e, rate=e["rate"] * 10)), id="a changed number, old checksum"),
    pytest.param(lambda e: json.dumps(e)[:200], id="a truncated file", marks=pytest.mark.slow),
    pytest.param(lambda e: json.dumps(dict(e, key="0" * 32)), id="another key", marks=pytest.mark.slow),
    pytest.param(lambda e: json.dumps(dict(e, format=99)), id="another format", marks=pytest.mark.slow),
    pytest.param(lambda e: json.dumps([e]), id="not an object", marks=pytest.mark.slow),
    pytest.param(lambda e: "\udcff", id="not UTF-8", marks=pytest.mark.slow),
])
def test_a_bad_entry_is_computed_again_and_replaced(paper_scan, tmp_path, monkeypatch, damage):
    args, kw, fresh = paper_scan
    synthesize_cached(*args, **kw, folder=tmp_path)
    path = next(tmp_path.glob("*.json"))
    text = damage(json.loads(path.read_text()))
    path.write_bytes(text.encode("utf-8", "surrogateescape"))
    calls = counting_scans(monkeypatch)
    again = synthesize_cached(*args, **kw, folder=tmp_path)
    assert len(calls) == 1
    assert timeless(again) == timeless(fresh)
    assert json.loads(path.read_text())["rate"] == fresh.certificate.rate  # replaced by a good entry


def test_restore_checks_every_condition_again(paper_scan):
    args, kw, fresh = paper_scan
    cert = fresh.certificate
    K, M = np.array(cert.K), np.array(cert.M)
    assert timeless(restore(*args, K, M, cert.rate, **kw, scan=fresh.scan, solves=fresh.solves)) == timeless(fresh)
    assert restore(*args, K, M, 10 * cert.rate, **kw) is None  # the vertex conditions fail
    assert restore(*args, K, 2 * M, cert.rate, **kw) is None  # E^T M E <= I fails
    assert restore(*args, K, -M, cert.rate, **kw) is None  # not positive definite
    assert restore(*args, K, M, cert.rate, **kw, max_gain=cert.gain_norm / 2) is None  # the gain bound
    assert restore(*args, K[:, :1], M, cert.rate, **kw) is None  # the wrong shape


def test_an_unwritable_cache_is_left_alone(paper_scan, tmp_path):
    args, kw, fresh = paper_scan
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = synthesize_cached(*args, **kw, folder=blocker / "lmi")
    assert timeless(result) == timeless(fresh)
    assert blocker.read_text() == "not a folder"


@pytest.mark.slow
def test_the_cache_keeps_at_most_its_number_of_entries(paper_scan, tmp_path, monkeypatch):
    args, kw, _ = paper_scan
    monkeypatch.setattr(lmi, "CACHE_ENTRIES", 2)
    lo, hi, half, d = args
    for scale in (1.0, 1.5, 2.0):
        synthesize_cached(lo, hi, half, scale * d, **kw, folder=tmp_path)
    assert len(list(tmp_path.glob("*.json"))) == 2


@pytest.mark.slow
def test_check_says_the_same_from_the_cache(tmp_path, monkeypatch):
    """``tubeplan check --json`` reads the same from a fresh scan and from the cached certificate."""
    monkeypatch.setenv("TUBEPLAN_CACHE", str(tmp_path))
    calls = counting_scans(monkeypatch)
    outputs = []
    for _ in range(2):
        tube._synthesize.cache_clear()  # this process's own memory of the tube
        result = run_check(PAPER_FEASIBLE, "--json")
        assert result.exit_code == 0, result.output
        outputs.append(result.output)
    assert len(calls) == 1
    assert outputs[0] == outputs[1]
    assert len(list((tmp_path / "tubeplan" / "lmi").glob("*.json"))) == 1
