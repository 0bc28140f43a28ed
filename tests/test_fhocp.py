"""The FHOCP (18): known answers (LQR near an equilibrium), terminal-set modes, backends and their composition."""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tubeplan.control.backends import Fallback, FatropBackend, FhocpBackend, IpoptBackend, build_backend
from tubeplan.control.fhocp import INACTIVE, FhocpNlp, FhocpResult, OcpData, discrete_lqr, terminal_weight
from tubeplan.model.settings import SolverOptions

H = 0.1


def double_integrator(n=2):
    chi, v, u = ca.SX.sym("chi", n), ca.SX.sym("v", n), ca.SX.sym("u", n)
    return ca.Function("f", [chi, v, u], [u])


def paper_f():
    chi, v, u = ca.SX.sym("chi", 2), ca.SX.sym("v", 2), ca.SX.sym("u", 2)
    x, y = chi[0], chi[1]
    return ca.Function("f", [chi, v, u], [ca.vertcat(
        0.25 * x ** 2 + u[0], (0.1 - 0.1 * ca.exp(-x)) / (1 + ca.exp(-x)) + 0.25 * y ** 2 + u[1] + 0.1 * u[1] ** 3)])


def lqr_oracle(Q, R, h, n=2):
    """Exact zero-order-hold discretisation of chi'' = u and a plain Riccati recursion."""
    I, Z = np.eye(n), np.zeros((n, n))
    A = np.block([[I, h * I], [Z, I]])
    B = np.vstack([h * h / 2 * I, h * I])
    P = h * Q
    for _ in range(5000):
        K = np.linalg.solve(h * R + B.T @ P @ B, B.T @ P @ A)
        P_new = h * Q + A.T @ P @ (A - B @ K)
        if np.max(np.abs(P_new - P)) < 1e-13:
            break
        P = P_new
    K = np.linalg.solve(h * R + B.T @ P @ B, B.T @ P @ A)
    return P, K


def data(f, n=2, N=20, Q=None, R=None, centers=None, radii=None, epsilon=1.0, terminal="soft", box=50.0,
         ubox=50.0):
    centers = np.zeros((0, 2)) if centers is None else centers
    radii = np.zeros(0) if radii is None else radii
    return OcpData(n=n, f=f, h=H, N=N, Q=np.eye(2 * n) if Q is None else Q, R=np.eye(n) if R is None else R,
                   position_bounds=([-box] * n, [box] * n), velocity_bounds=([-box] * n, [box] * n),
                   input_bounds=([-ubox] * n, [ubox] * n), centers=centers, radii=radii, margin=0.1,
                   epsilon=epsilon, terminal=terminal)


def backend(d, solver="ipopt"):
    return build_backend(d, SolverOptions(backend=solver, compile=False))


def test_auto_terminal_weight_is_the_riccati_solution():
    Q, R = np.diag([1.0, 2.0, 0.5, 0.3]), np.diag([0.5, 0.8])
    P_oracle, _ = lqr_oracle(Q, R, H)
    P = terminal_weight(double_integrator(), 2, H, Q, R, [0.3, -0.2], [0.0, 0.0])
    assert np.allclose(P, P_oracle, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_first_input_near_equilibrium_is_the_lqr_input(solver):
    Q, R = np.diag([1.0, 2.0, 0.5, 0.3]), np.diag([0.5, 0.8])
    P, K = lqr_oracle(Q, R, H)
    target = np.array([1.0, -2.0])
    xi0 = np.array([0.04, -0.03, 0.02, 0.01])
    s = backend(data(double_integrator(), Q=Q, R=R), solver)
    res = s.solve(np.r_[target, 0, 0] + xi0, target, [0, 0], P, [])
    assert res.success, res.status
    assert res.slack == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(res.u[0], -K @ xi0, rtol=1e-4, atol=1e-7)


def test_hard_terminal_set_is_infeasible_far_away_and_soft_reports_the_slack():
    f = double_integrator()
    far = np.array([-4.0, 4.0, 0, 0])
    P = np.eye(4)
    hard = backend(data(f, N=12, epsilon=0.2, terminal="hard", ubox=1.0))
    res = hard.solve(far, [3.0, -3.0], [0, 0], P, [])
    assert not res.success
    soft = backend(data(f, N=12, epsilon=0.2, terminal="soft", ubox=1.0))
    res = soft.solve(far, [3.0, -3.0], [0, 0], P, [])
    assert res.success, res.status
    xi = res.x[-1] - np.r_[3.0, -3.0, 0, 0]
    assert res.slack > 0.1
    assert res.slack == pytest.approx(xi @ P @ xi - 0.2 ** 2, rel=1e-4)
    assert np.all(np.abs(res.u) <= 1.0 + 1e-7)


def test_plan_respects_active_obstacles_only():
    f = double_integrator()
    centers = np.array([[0.0, 0.0]])
    s = backend(data(f, N=30, centers=centers, radii=np.array([0.5]), ubox=3.0))
    start, target = np.array([-1.5, 0.05, 0, 0]), np.array([1.5, 0.0])
    blocked = s.solve(start, target, [0, 0], np.eye(4) * 10, [True])
    free = s.solve(start, target, [0, 0], np.eye(4) * 10, [False])
    assert blocked.success and free.success
    d_blocked = np.linalg.norm(blocked.x[1:, :2] - centers[0], axis=1)
    d_free = np.linalg.norm(free.x[1:, :2] - centers[0], axis=1)
    assert d_blocked.min() >= 0.5 + 0.1 - 1e-6
    assert d_free.min() < 0.5


def test_discrete_lqr_refuses_unstabilisable_pairs():
    with pytest.raises(ValueError):
        discrete_lqr(np.array([[2.0]]), np.array([[0.0]]), np.eye(1), np.eye(1))


@settings(max_examples=40, deadline=None)
@given(st.integers(min_value=0, max_value=2 ** 31 - 1))
def test_discrete_lqr_solves_the_riccati_equation(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 5)), int(rng.integers(1, 3))
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    Lq, Lr = rng.normal(size=(n, n)), rng.normal(size=(m, m))
    Q, R = Lq @ Lq.T + 0.1 * np.eye(n), Lr @ Lr.T + 0.1 * np.eye(m)
    assume(np.linalg.matrix_rank(np.hstack([np.linalg.matrix_power(A, i) @ B for i in range(n)])) == n)
    P = discrete_lqr(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    residual = Q + A.T @ P @ A - A.T @ P @ B @ K - P
    assert np.max(np.abs(residual)) <= 1e-7 * max(1.0, np.max(np.abs(P)))
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0  # the gain stabilises


# ---------------------------------------------------------------------------------------------
# backends


def test_backend_names_build_the_compositions_they_stand_for():
    d = data(double_integrator(), N=10)
    ipopt = backend(d, "ipopt")
    assert isinstance(ipopt, IpoptBackend) and ipopt.name == "ipopt" and not ipopt.compiled
    for name in ("auto", "fatrop"):
        b = backend(d, name)
        assert isinstance(b, Fallback), name
        assert isinstance(b.primary, FatropBackend) and isinstance(b.secondary, IpoptBackend)
        assert b.primary.nlp is b.secondary.nlp
        assert isinstance(b, FhocpBackend)  # the protocol the closed loop relies on
    with pytest.raises(ValueError, match="fastest"):
        build_backend(d, SolverOptions(backend="fastest"))


def test_solve_returns_a_result_with_the_duals_and_shift_carries_them():
    d = data(double_integrator(), N=10, centers=np.array([[0.0, 0.0]]), radii=np.array([0.5]))
    s = backend(d, "ipopt")
    x0 = np.array([-1.5, 0.05, 0.0, 0.0])
    res = s.solve(x0, [1.5, 0.0], [0, 0], np.eye(4), [True])
    assert isinstance(res, FhocpResult) and res.success, res.status
    nlp = s.nlp
    assert res.lam_g.shape == nlp.lbg.shape and res.lam_x.shape == nlp.lbw.shape
    assert np.any(res.lam_g != 0)  # the initial condition binds
    warm = s.shift(res, res.x[1])
    assert warm.lam_g is res.lam_g and warm.lam_x is res.lam_x
    x, u, _ = nlp.unpack(warm.w)
    np.testing.assert_array_equal(x[:-1], res.x[1:])
    np.testing.assert_array_equal(u[:-1], res.u[1:])
    np.testing.assert_array_equal(u[-1], res.u[-1])  # the last input repeated
    again = s.solve(res.x[1], [1.5, 0.0], [0, 0], np.eye(4), [True], warm)
    assert again.success and again.iterations <= res.iterations


class _Scripted:
    """A backend with ``solve_nlp`` that fails, then counts how it was called."""

    name = "scripted"
    compiled = False

    def __init__(self, nlp, success):
        self.nlp, self.success, self.starts = nlp, success, []

    def solve_nlp(self, p, start):
        self.starts.append(start)
        x, u, s = self.nlp.unpack(start.w)
        return FhocpResult(self.success, "scripted", x, u, 0.0, s, 7, 2.0, self.name, lam_g=np.ones(1))


def test_fallback_solves_again_from_the_same_start_without_duals():
    d = data(double_integrator(), N=8)
    nlp = FhocpNlp(d)
    first, second = _Scripted(nlp, False), IpoptBackend(nlp, SolverOptions())
    both = Fallback(first, second)
    x0 = np.array([0.3, -0.2, 0.0, 0.0])
    warm = nlp.cold_start(x0, [0, 0])
    warm = type(warm)(warm.w, np.zeros(len(nlp.lbg)), np.zeros(len(nlp.lbw)))
    res = both.solve(x0, [0.0, 0.0], [0, 0], np.eye(4), [], warm)
    assert res.success and res.fallback and res.solver == "ipopt"
    assert first.starts[0] is warm
    assert res.iterations >= 7 and res.solve_ms >= 2.0  # both solvers counted
    good = Fallback(_Scripted(nlp, True), second)
    res = good.solve(x0, [0.0, 0.0], [0, 0], np.eye(4), [])
    assert res.success and not res.fallback and res.solver == "scripted"
    with pytest.raises(ValueError, match="same NLP"):
        Fallback(first, IpoptBackend(FhocpNlp(d), SolverOptions()))


def test_transcription_is_stage_wise():
    d = data(double_integrator(), N=4, centers=np.zeros((2, 2)), radii=np.ones(2))
    nlp = FhocpNlp(d)
    nx = 4
    # w = (x0, u0, x1, u1, ..., x4, s): the soft slack rides on the last input and ends the vector
    assert nlp.layout.x == [0, 6, 12, 18, 25] and nlp.layout.u == [4, 10, 16, 22]
    assert nlp.layout.slack == 29 and nlp.layout.nw == 30
    # rows: x0 fixed, then per stage the RK4 gap (the last one also closes the slack) and the stage's
    # obstacles, the terminal stage's obstacles, the terminal set
    sizes = [nx] + [nx, nx + 2, nx + 2, nx + 1 + 2] + [2 + 1]
    assert len(nlp.lbg) == sum(sizes)
    assert np.all(nlp.lbg[:nx * 2] == 0) and np.all(nlp.ubg[:nx * 2] == 0)
    assert nlp.ubg[-1] == pytest.approx(d.epsilon ** 2) and nlp.lbg[-1] == -np.inf


def test_ipopt_behind_fatrop_stops_at_the_fallback_iteration_limit():
    d = data(double_integrator(), N=5)
    options = SolverOptions(compile=False)
    both = build_backend(d, options)
    assert isinstance(both, Fallback) and both.secondary.fallback
    assert both.secondary.options.ipopt_options(both.secondary.fallback)["max_iter"] == options.fallback_max_iter
    alone = build_backend(d, SolverOptions(backend="ipopt", compile=False))
    assert not alone.fallback and alone.options.ipopt_options()["max_iter"] == dict(options.ipopt)["max_iter"]
    # a limit above IPOPT's own leaves IPOPT's
    assert SolverOptions(fallback_max_iter=10_000).ipopt_options(fallback=True)["max_iter"] == 200


def test_parameters_of_the_same_obstacles_are_the_same_numbers():
    d = data(double_integrator(), N=4, centers=np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 3.0]]),
             radii=np.array([0.5, 0.25, 1.0]))
    nlp = FhocpNlp(d)
    args = ([0.1, 0.2, 0.0, 0.0], [1.0, 1.0], [0.0, 0.0], np.eye(4))
    first = nlp.params(*args, np.array([0, 2]))
    again = nlp.params(*args, np.array([True, False, True]))  # the same regions as a mask
    np.testing.assert_array_equal(first, again)
    other = nlp.params(*args, np.array([1]))
    tail = other[-3 * 3:]  # centres of 3 slots, then their squared radii
    np.testing.assert_array_equal(tail[:6], [0.0, 2.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(tail[6:], [(0.25 + d.margin) ** 2, -INACTIVE, -INACTIVE])
    first[:] = 0  # the caller owns what it gets: the cached part is not shared
    np.testing.assert_array_equal(nlp.params(*args, np.array([0, 2])), again)
    with pytest.raises(ValueError, match="constraint slots"):
        FhocpNlp(dataclasses.replace(d, slots=1)).params(*args, np.array([0, 2]))


class _StalledCompile:
    """A compile child that runs until told, then fails."""

    def __init__(self, *args):
        self.done = False

    def finish(self, wait):
        return self.done or wait

    def check(self):
        raise RuntimeError("stopped")

    def kill(self):
        pass


def test_a_compile_under_way_elsewhere_is_not_waited_for(tmp_path, monkeypatch):
    """While one backend holds the problem's lock, another solves uncompiled; both give up when it fails."""
    from tubeplan.control import backends, solvercache

    monkeypatch.setattr(solvercache, "_CompileChild", _StalledCompile)
    monkeypatch.setattr(solvercache, "COMPILE_POLL", 0.0)
    monkeypatch.setattr(backends, "have_compiler", lambda: True)
    nlp = FhocpNlp(data(double_integrator(), N=4))
    compiling = FatropBackend(nlp, SolverOptions(), cache_dir=tmp_path, background=True)
    waiting = FatropBackend(nlp, SolverOptions(), cache_dir=tmp_path)  # does not block on the lock
    x0 = np.array([0.3, -0.2, 0.0, 0.0])
    for backend in (compiling, waiting):
        assert not backend.compiled
        assert backend.solve(x0, [0.0, 0.0], [0, 0], np.eye(4), []).success
        assert backend._pending is not None  # still under way
    assert compiling.finish_compile() is False  # the compile failed: uncompiled from now on
    assert waiting.finish_compile() is False  # the lock is free and no solver came
    assert compiling._pending is None and waiting._pending is None
    assert waiting.solve(x0, [0.0, 0.0], [0, 0], np.eye(4), []).success
    assert not list(tmp_path.rglob("fhocp-fatrop-*/"))  # the failed compile left no folder


def test_a_background_compile_switches_to_the_same_solver(tmp_path):
    d = data(double_integrator(), N=4)
    nlp = FhocpNlp(d)
    plain = FatropBackend(nlp, SolverOptions(compile=False))
    backend = FatropBackend(nlp, SolverOptions(), cache_dir=tmp_path, background=True)
    x0 = np.array([0.3, -0.2, 0.1, 0.0])
    before = backend.solve(x0, [0.0, 0.0], [0, 0], np.eye(4), [])
    assert backend.finish_compile() and backend.compiled
    after = backend.solve(x0, [0.0, 0.0], [0, 0], np.eye(4), [])
    reference = plain.solve(x0, [0.0, 0.0], [0, 0], np.eye(4), [])
    np.testing.assert_array_equal(before.x, reference.x)  # the same arithmetic, compiled or not
    np.testing.assert_array_equal(after.x, reference.x)
    assert FatropBackend(nlp, SolverOptions(), cache_dir=tmp_path).compiled  # in the cache for the next one
    assert sorted(p.name for p in next(tmp_path.rglob("fhocp-fatrop-*/")).iterdir()) == ["libfhocp.so",
                                                                                          "solver.casadi"]
