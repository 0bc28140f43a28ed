"""Disturbances that try to push the real robot out of its tube.

``execute --trials N`` replays the plan under disturbances of norm at most ``d~``; besides random
ones (:func:`tubeplan.stages.trials.random_disturbance`) it uses three adversaries that aim at the
quadratic form ``delta^T P delta`` with ``P = Tube.push_metric()`` (``M / c^2`` for an LMI tube, so
that 1 is the tube's boundary):

- **worst direction**: at every instant the disturbance along which the form grows fastest,
  ``d = d~ E^T P delta / |E^T P delta|`` (a state feedback that sees the nominal state);
- **bang-bang**: full-norm disturbances that switch at random times between random directions, or
  the componentwise sign of ``E^T P delta`` (also a state feedback);
- **optimised**: a piecewise-constant disturbance over a window of sampling intervals, chosen by
  IPOPT to maximise the form at the window's end, with the closed loop of the replay itself
  (:func:`tubeplan.control.missioncontext.interval_expressions`) as the model. Outside its window it is zero.

Without ``nominal_reset`` the nominal trajectory does not depend on the disturbance, so the
optimisation sees exactly the nominal inputs the replay will use. The verdict of a trial is always
measured by replaying the plan under the disturbance, never taken from the optimiser.
"""
from __future__ import annotations

import math
from typing import Optional, Union

import casadi as ca
import numpy as np

from tubeplan.control.missioncontext import MissionContext, interval_expressions
from tubeplan.core.casadi_calls import deferred_sigint

__all__ = ["KINDS", "worst_direction", "bang_bang", "sign_feedback", "optimised"]

#: Trial kinds in the order ``execute --trials`` cycles through them.
KINDS = ("worst-direction", "optimised", "bang-bang", "random")


def _feedback_inputs(n: int) -> tuple:
    return ca.SX.sym("t"), ca.SX.sym("z", 4 * n), ca.SX.sym("u", n)


@deferred_sigint()
def worst_direction(n: int, bound: float, P: np.ndarray, start: float = 0.0,
                    kick: Optional[np.ndarray] = None) -> tuple:
    """``d(t, z, u) = d~ g / |g|`` with ``g = E^T P delta``, from time ``start`` on (zero before).

    Where ``g = 0`` (no error yet) a tiny fixed ``kick`` direction decides which way to push first.
    """
    t, z, u = _feedback_inputs(n)
    delta = z[:2 * n] - z[2 * n:]
    g = ca.mtimes(ca.DM(P[n:, :]), delta)
    kick = np.full(n, 1.0 / math.sqrt(n)) if kick is None else np.asarray(kick, float) / np.linalg.norm(kick)
    g = g + ca.DM(kick * 1e-12 * max(1.0, float(np.abs(P).max())))
    d = ca.if_else(t >= start, bound * g / ca.sqrt(ca.sumsqr(g)), ca.DM.zeros(n))
    label = "worst direction (state feedback)" + (f" from {start:.1f} s" if start > 0 else "")
    return ca.Function("d_worst", [t, z, u], [d]), label


@deferred_sigint()
def sign_feedback(n: int, bound: float, P: np.ndarray) -> tuple:
    """``d = d~ sign(E^T P delta) / sqrt(n)``: bang-bang in every component, norm ``d~``."""
    t, z, u = _feedback_inputs(n)
    delta = z[:2 * n] - z[2 * n:]
    g = ca.mtimes(ca.DM(P[n:, :]), delta) + 1e-300
    d = bound / math.sqrt(n) * ca.sign(g)
    return ca.Function("d_sign", [t, z, u], [d]), "bang-bang, sign of the tube's gradient"


@deferred_sigint()
def bang_bang(n: int, bound: float, rng: np.random.Generator, duration: float) -> tuple:
    """Full-norm disturbance that jumps between random directions at random times (0.1-1.5 s)."""
    t = ca.SX.sym("t")
    chi, v, u = ca.SX.sym("chi", n), ca.SX.sym("v", n), ca.SX.sym("u", n)
    times = [0.0]
    while times[-1] < duration + 2:
        times.append(times[-1] + float(rng.uniform(0.1, 1.5)))
    values = []
    for _ in range(len(times)):
        direction = rng.choice([-1.0, 1.0], size=n) if rng.random() < 0.5 else rng.normal(size=n)
        values.append(bound * direction / (np.linalg.norm(direction) or 1.0))
    comps = [ca.pw_const(t, ca.DM(times[1:]), ca.DM([vv[i] for vv in values])) for i in range(n)]
    return (ca.Function("d_bang", [t, chi, v, u], [ca.vertcat(*comps)]),
            f"bang-bang, {len(times)} random switches")


def optimised(ctx: MissionContext, grid_t: np.ndarray, nominal: np.ndarray, nominal_inputs: np.ndarray,
              end: int, window: int, P: np.ndarray, rng: np.random.Generator, starts: int = 2) -> tuple:
    """The disturbance over sampling intervals ``end - window .. end - 1`` that maximises the form at ``end``.

    ``grid_t``, ``nominal`` and ``nominal_inputs`` are the replay's sampling times, nominal states
    ``(chi_bar, v_bar)`` and nominal inputs per sampling interval. The real state equals the nominal
    one at the window's start (the disturbance is zero before it). Returns ``(d(t, chi, v, u), label,
    predicted ratio)``.
    """
    m = ctx.mission
    n = m.n
    bound = m.dynamics.disturbance_bound
    begin = max(0, end - window)
    count = end - begin
    with deferred_sigint():  # building the problem (CasADi calls; each solve below holds it too)
        z = ca.SX.sym("z", 4 * n)
        ub = ca.SX.sym("u_bar", n)
        dk = ca.SX.sym("d", n)
        t0 = ca.SX.sym("t0")
        Z, _ = interval_expressions(ctx, z, ub, t0, lambda t, zz, u: dk)
        step = ca.Function("adv_step", [z, ub, dk, t0], [Z[:, -1]])
        D = ca.MX.sym("D", n, count)
        state = ca.DM(np.concatenate([nominal[begin], nominal[begin]]))
        zz: Union[ca.DM, ca.MX] = state
        for k in range(count):
            zz = step(zz, ca.DM(nominal_inputs[begin + k]), D[:, k], float(grid_t[begin + k]))
        delta = zz[:2 * n] - zz[2 * n:]
        objective = -ca.bilin(ca.DM(P), delta, delta)
        norms = ca.sum1(D ** 2).T
        options: dict[str, Union[bool, int, float, str]] = {"ipopt.print_level": 0, "ipopt.sb": "yes",
                                                            "print_time": False, "ipopt.max_iter": 200,
                                                            "ipopt.tol": 1e-8}
        solver = ca.nlpsol("adversary", "ipopt", {"x": ca.vec(D), "f": objective, "g": norms}, options)
    best: Optional[tuple] = None
    for _ in range(starts):
        x0 = rng.normal(size=(n, count))
        x0 = bound * x0 / np.linalg.norm(x0, axis=0, keepdims=True)
        try:
            with deferred_sigint():  # a Ctrl-C inside IPOPT, or converting its results, surfaces after it
                sol = solver(x0=x0.ravel(order="F"), lbg=0, ubg=bound ** 2)
                value, x = -float(sol["f"]), np.array(sol["x"])
        except RuntimeError:
            continue
        if best is None or value > best[0]:
            best = (value, x.reshape((n, count), order="F"))
    if best is None:
        best = (0.0, np.zeros((n, count)))
    values, pieces = best[1], best[1].shape[1]
    # never more than d~: scale any piece the solver left a hair outside its ball
    scale = np.minimum(1.0, bound / np.maximum(np.linalg.norm(values, axis=0), 1e-300))
    values = values * scale
    breaks = [float(x) for x in grid_t[begin:end + 1]]
    label = f"optimised over {breaks[0]:.1f}-{breaks[-1]:.1f} s ({pieces} pieces)"
    with deferred_sigint():
        t = ca.SX.sym("t")
        chi, v, u = ca.SX.sym("chi", n), ca.SX.sym("v", n), ca.SX.sym("u", n)
        comps = [ca.pw_const(t, ca.DM(breaks), ca.DM([0.0] + list(values[i]) + [0.0])) for i in range(n)]
        return ca.Function("d_opt", [t, chi, v, u], [ca.vertcat(*comps)]), label, best[0]
