"""The findings about the dynamics: the tube and its advice, the Jacobian bounds, the disturbance, the tightened sets.

Each ``check_*`` adds to a report through a :class:`~tubeplan.stages.checkreport.FindingAdder`;
:func:`tubeplan.stages.check.check_mission` calls them in turn (its docstring lists what each
finds). Every box is workspace x velocity box x input box (:func:`domain_box`).
"""
from __future__ import annotations

import math
import re

import numpy as np

from tubeplan.control.autodiff import evaluate
from tubeplan.control.enclosure import enclose, entry_name
from tubeplan.control.interval import Interval
from tubeplan.control.lemma1 import JacobianBounds
from tubeplan.control.tube import TightenedSets, Tube, TubeAdvice
from tubeplan.core.casadi_calls import deferred_sigint
from tubeplan.core.limits import MAX_REPLAY_SECONDS
from tubeplan.model.expr import free_names, parse_expr
from tubeplan.model.mission import AUTO, Mission
from tubeplan.stages.checkreport import FindingAdder, vec

__all__ = ["check_tube", "check_disturbance", "check_sets", "report_advice", "domain_box"]


def check_tube(add: FindingAdder, m: Mission, tube: Tube, sampled: JacobianBounds) -> None:
    """The tube's certificate and premises (or why none), the Jacobian enclosure, Assumption 3, the stated bounds."""
    d = m.dynamics.disturbance_bound
    tight = ", ".join(f"{t:.4g}" for t in tube.tightening)
    premises = "\n".join(f"premise ({'proven' if p.proven else 'not proven'}): {p.statement} [{p.basis}]"
                         for p in tube.premises)
    if tube.mode == "given":
        add.warning("tube-not-certified",
                    f"the tube is given (k = {tube.k:g}, e_radius = {tube.e_radius:g}, v_radius = {tube.v_radius:g}); "
                    "nothing certifies it, execute measures whether the real trajectory stays inside",
                    "tube")
    elif tube.certified and tube.certificate == "lmi":
        add.info("tube", f"the LMI certifies the tube delta^T M delta <= c^2 with lambda = {tube.rate:.4g}, "
                 f"c = {1 + tube.entry_margin:g} d~/lambda = {tube.level:.4g} (d~ = {d:g}) and the gain K of norm "
                 f"{tube.gain_norm:.4g}: "
                 f"position error within {tube.e_radius:.4g}, velocity error within {tube.v_radius:.4g}, "
                 f"input tightening {tight}\n{premises}", "tube")
    elif tube.certified:
        where = "sampled" if tube.L_estimated or tube.J_estimated else "proven"
        add.info("tube", f"Lemma 1 certifies the tube with k = {tube.k:.4g}, rho = {tube.rho:.4g} "
                 f"(alpha1 = {tube.alpha1:.4g}, alpha2 = {tube.alpha2:.4g}, {where} L = {tube.L:.4g}, "
                 f"J_lower = {tube.J_lower:.4g}, d~ = {d:g}): position error within {tube.e_radius:.4g}, "
                 f"velocity error within {tube.v_radius:.4g}, input tightening k (e + v) = "
                 f"{tube.input_tightening:.4g}\n{premises}", "tube")
    else:
        which = {"lmi": "the LMI does not certify the tube", "lemma": "Lemma 1 does not certify the tube"}.get(
            m.tube.mode, "neither the LMI nor Lemma 1 certifies a tube")
        gains = _vanishing_gains(m, tube)
        # at the tube settings when the file has them; else at the dynamics, which decide it
        at = "tube" if m.location("tube") != (None, None) else "dynamics.f"
        add.error("tube-not-certified", f"{which}: " + "; ".join(tube.problems)
                  + "".join(f"\n{g}" for g in gains) + (f"\n{premises}" if premises else ""), at)
    if tube.enclosure is not None and tube.enclosure.finite and tube.mode != "given":
        enc = tube.enclosure
        entries = [f"{entry_name(m.dynamics, i, j)} in [{enc.lo[i][j]:.4g}, {enc.hi[i][j]:.4g}]"
                   for i in range(m.n) for j in range(3 * m.n) if enc.lo[i][j] != enc.hi[i][j]]
        add.info("jacobian-enclosure", f"interval enclosure of the Jacobians of f over workspace x velocity box x "
                 f"input box ({enc.boxes} sub-boxes): "
                 + (f"{len(entries)} varying entries, {2 ** len(entries)} vertices" if entries else
                    "every entry constant (one vertex)")
                 + ("; " + ", ".join(entries) if entries else ""), "dynamics.f")
    for note in tube.notes:
        if "estimated" in note:
            add.warning("bound-estimated", note, "bounds")
        elif "chosen" in note:
            add.info("gains-chosen", note, "tube")
        elif note.startswith("LMI tube:") and tube.certified:
            add.info("lmi", note, "tube")
    if m.nmpc.nominal_reset:
        add.warning("nominal-reset", "nmpc.nominal_reset is true (the paper's (18b)): the nominal state is reset to "
                    "the measured one at every sampling time, so the transition times depend on the disturbance "
                    "and a plan holds for the simulated disturbance only; set it false for a guarantee for every "
                    "admissible disturbance", "nmpc.nominal_reset")
    # Assumption 3 over the sampled domain
    if sampled.nonfinite_at:
        chi, v, u = sampled.nonfinite_at
        add.error("jacobian-not-finite", f"f or its Jacobian is not finite at chi = {vec(chi)}, v = {vec(v)}, "
                  f"u = {vec(u)}: f is not continuously differentiable on workspace x velocity x input "
                  "(Assumption 1), so no bounds L and J_lower hold there", "dynamics.f")
    elif not sampled.J_lower > 0:
        chi, v, u = sampled.J_argmin or ((), (), ())
        text = (f"Assumption 3 fails: the symmetric part of df/du has eigenvalue {sampled.J_lower:.4g} <= 0 at "
                f"chi = {vec(chi)}, v = {vec(v)}, u = {vec(u)} (smallest over {sampled.samples} sampled points)")
        if tube.mode == "lemma":
            add.error("assumption-3", text, "dynamics.f")
        else:  # only Lemma 1 needs it
            add.info("assumption-3", text + "; Lemma 1 needs it, the LMI tube does not", "dynamics.f")
    else:
        add.info("assumption-3", f"Assumption 3 (needed by Lemma 1) holds on the samples: lambda_min(sym df/du) >= "
                 f"{sampled.J_lower:.4g} > 0 at {sampled.samples} sampled points of workspace x velocity x input",
                 "dynamics.f")
    if sampled.nonfinite_at:
        return
    stated_L, stated_J = m.bounds.lipschitz, m.bounds.J_lower
    if stated_J is not None and stated_J > sampled.J_lower + 1e-9 * max(1.0, abs(sampled.J_lower)):
        chi, v, u = sampled.J_argmin
        add.warning("bound-contradicted", f"bounds.J_lower = {stated_J:g} but lambda_min(sym df/du) = "
                    f"{sampled.J_lower:.6g} at chi = {vec(chi)}, v = {vec(v)}, u = {vec(u)}: the stated "
                    "bound is too large, so Lemma 1's certificate would rest on a false premise", "bounds.J_lower")
    if stated_L is not None and stated_L < sampled.L - 1e-9 * max(1.0, sampled.L):
        add.warning("bound-contradicted", f"bounds.lipschitz = {stated_L:g} is below the largest sampled Jacobian "
                    f"norm of f, max(||df/dchi||, ||df/dv||) = {sampled.L:.6g} (relative excess "
                    f"{(sampled.L - stated_L) / stated_L:.2g}), so it is not a Lipschitz bound on the whole domain",
                    "bounds.lipschitz")


#: Times at which the disturbance is sampled: fine over the first 200 s, then geometric up to the
#: longest replay.
_DISTURBANCE_TIMES = np.unique(np.concatenate([np.linspace(0.0, 200.0, 4001),
                                               np.geomspace(200.0, float(MAX_REPLAY_SECONDS), 400)]))
#: States (workspace x velocity box x input box) paired with the sampled times.
_DISTURBANCE_STATES = 64
_TEXT_COLUMN = re.compile(r"\(column (\d+)\)")


def domain_box(m: Mission) -> dict:
    """Each coordinate's name -> ``(lower, upper)`` over workspace x velocity box x input box."""
    d = m.dynamics
    box = {}
    for names, b in ((d.position, m.workspace), (d.velocity, m.velocity), (d.input, m.input)):
        box.update({name: (float(lo), float(hi)) for name, lo, hi in zip(names, b.lower, b.upper)})
    return box


def _disturbance_samples(m: Mission):
    """Sampled ``(t, chi, v, u)`` points (rows t, chi, v, u) and the disturbance at each (n rows)."""
    from tubeplan.control.lemma1 import sample_points

    states = sample_points(m, random_samples=_DISTURBANCE_STATES, grid_budget=2 ** (3 * m.n))
    times = _DISTURBANCE_TIMES
    uses_state = any(set(free_names(parse_expr(text))) - {"t"} for text in m.dynamics.disturbance_text)
    if uses_state:  # every time with one state in turn, plus every state at the first and last time
        k = states.shape[1]
        cols = np.arange(times.size) % k
        t = np.concatenate([times, np.zeros(k), np.full(k, times[-1])])
        x = np.hstack([states[:, cols], states, states])
    else:
        t, x = times, np.repeat(states[:, :1], times.size, axis=1)
    n = m.n
    with deferred_sigint(), np.errstate(all="ignore"):  # a Ctrl-C inside CasADi surfaces after it
        d = m.dynamics.disturbance_function().map(t.size)
        values = np.asarray(d(t[None, :], x[:n], x[n:2 * n], x[2 * n:]), dtype=float).reshape(n, t.size)
    return np.vstack([t[None, :], x]), values


def _at(m: Mission, point, texts) -> str:
    """``t = 3 s, x = 1.5``: the values at ``point`` of the names the expressions ``texts`` use."""
    d = m.dynamics
    names = ["t", *d.position, *d.velocity, *d.input]
    used = set().union(*(free_names(parse_expr(text)) for text in texts)) | {"t"}
    return ", ".join(f"{name} = {float(x):.6g}" + (" s" if name == "t" else "")
                     for name, x in zip(names, point) if name in used)


def _term_reason(m: Mission, text: str, point) -> tuple:
    """Why ``text`` is not finite at ``point``, in a few words, and the column of the term (or None)."""
    d = m.dynamics
    names = ["t", *d.position, *d.velocity, *d.input]
    env = {name: Interval.point(float(x)) for name, x in zip(names, point)}
    with np.errstate(all="ignore"):
        why = evaluate(parse_expr(text), env).why
    if why is None:
        return "it overflows", None
    found = _TEXT_COLUMN.search(why)
    return why, int(found.group(1)) if found else None


def check_disturbance(add: FindingAdder, m: Mission) -> None:
    """The simulated disturbance: finite everywhere a command evaluates it, and within its bound."""
    d = m.dynamics
    if all(text in ("0", "0.0") for text in d.disturbance_text):
        return
    horizon = f"0 <= t <= {MAX_REPLAY_SECONDS:g} s (the longest replay) over workspace x velocity box x input box"
    points, values = _disturbance_samples(m)
    finite = np.isfinite(values)
    for i, text in enumerate(d.disturbance_text):
        if not finite[i].all():
            j = int(np.argmin(finite[i]))
            why, column = _term_reason(m, text, points[:, j])
            path = f"dynamics.disturbance[{i}]"
            add.finding("error", "disturbance-not-finite",
                        f"the disturbance {text!r} is not finite ({values[i, j]:g}) at "
                        f"{_at(m, points[:, j], [text])}: "
                        f"{_TEXT_COLUMN.sub('', why).strip()}; execute would integrate it there. Write it so "
                        f"that it is finite on {horizon}", path, text_column=column)
    if not finite.all():
        return
    bound = d.disturbance_bound
    box = {"t": (0.0, float(MAX_REPLAY_SECONDS)), **domain_box(m)}
    with np.errstate(all="ignore"):
        enclosures = [enclose(text, {k: box[k] for k in free_names(parse_expr(text))}, budget=256)
                      for text in d.disturbance_text]
    for i, (text, enc) in enumerate(zip(d.disturbance_text, enclosures)):
        if enc.undefined:  # the samples missed it: a pole between them, or the bound's own overestimate
            why, column = re.sub(r"\s*\(not finite on [^)]*\)", "", enc.reasons.get(None, "undefined")), None
            found = _TEXT_COLUMN.search(why)
            plain = " ".join(_TEXT_COLUMN.sub("", why).split())
            add.finding("warning", "disturbance-may-be-undefined",
                        f"the disturbance {text!r} is finite at every sampled point of {horizon}, but its "
                        f"interval bound there is undefined ({plain}): it may not "
                        "be finite everywhere (a pole between the samples)", f"dynamics.disturbance[{i}]",
                        text_column=int(found.group(1)) if found else column)
    ends = [enc.value for enc in enclosures]
    enclosed = math.hypot(*(max(abs(lo), abs(hi)) for lo, hi in ends))
    norms = np.hypot.reduce(values, axis=0) if values.shape[0] > 1 else np.abs(values[0])
    j = int(np.argmax(norms))
    if enclosed <= bound:
        add.info("disturbance-bound", f"||d|| <= {enclosed:.4g} <= disturbance_bound = {bound:g} on {horizon} "
                 "(proven by interval arithmetic)", "dynamics.disturbance_bound")
    elif norms[j] > bound:
        add.warning("disturbance-exceeds-bound",
                    f"the simulated disturbance has ||d|| = {norms[j]:.4g} > disturbance_bound = {bound:g} at "
                    f"{_at(m, points[:, j], d.disturbance_text)}: the tube is certified for ||d|| <= {bound:g} "
                    "only, so where the simulated disturbance exceeds it, execute's replay is outside the guarantee "
                    "(raise the bound or scale the disturbance down)", "dynamics.disturbance")
    else:
        add.info("disturbance-bound", f"||d|| stays within disturbance_bound = {bound:g} at {norms.size} sampled "
                 f"points of {horizon} (largest {norms[j]:.4g}), not proven: the interval bound is "
                 f"{enclosed:.4g}", "dynamics.disturbance_bound")


#: Slices of each coordinate in which the part of the box where an input gain reaches 0 is located.
_GAIN_SLICES = 60


def _vanishing_gains(m: Mission, tube: Tube) -> list:
    """Lines naming each input gain ``d(v_i')/d(u_i)`` that reaches 0 on the box, and where.

    A tube needs every input to keep its effect on its velocity bounded away from 0 over the whole
    workspace x velocity box x input box; where the gain is 0 the input cannot push back. The
    part of the box is located by interval arithmetic on slices of each coordinate the gain
    depends on: the slices on which its enclosure reaches 0 or the other sign (so the part is
    contained in the union of those slices).
    """
    enc = tube.enclosure
    n, d = m.n, m.dynamics
    if enc is None:
        return []
    box = domain_box(m)
    lines = []
    for i in range(n):
        lo, hi = enc.lo[i][2 * n + i], enc.hi[i][2 * n + i]
        if not (lo <= 0 <= hi):
            continue
        tree = parse_expr(d.f_text[i])
        used = list(free_names(tree))
        sign = 1.0 if hi >= -lo else -1.0
        where = []
        with np.errstate(all="ignore"):
            for name in used:
                first, last = box[name]
                if not last > first:
                    continue
                edges = np.linspace(first, last, _GAIN_SLICES + 1)
                flags = []
                for k in range(_GAIN_SLICES):
                    sub = {u: (edges[k], edges[k + 1]) if u == name else box[u] for u in used}
                    g = enclose(tree, sub, budget=64).gradient.get(d.input[i], (0.0, 0.0))
                    flags.append(not (sign * g[0] > 0 and sign * g[1] > 0))
                if any(flags) and not all(flags):
                    runs, k = [], 0
                    while k < _GAIN_SLICES:
                        if flags[k]:
                            j = k
                            while j + 1 < _GAIN_SLICES and flags[j + 1]:
                                j += 1
                            runs.append(f"[{edges[k]:.3g}, {edges[j + 1]:.3g}]")
                            k = j + 1
                        else:
                            k += 1
                    where.append(f"{name} in {' or '.join(runs)}")
        part = f", where {'; '.join(where)}" if where else ""
        lines.append(f"the input gain {entry_name(d, i, 2 * n + i)} ranges over [{lo:.4g}, {hi:.4g}] and reaches 0 "
                     f"on the box{part}: there {d.input[i]} cannot move {d.velocity[i]}, so no tube holds; what "
                     f"would help: boxes on which the gain keeps one sign, or an f in which {d.input[i]} enters "
                     "with a gain bounded away from 0")
    return lines


def check_sets(add: FindingAdder, m: Mission, tube: Tube, sets: TightenedSets) -> None:
    """The tightened sets, each empty one an error (with what took the room), and the initial velocity."""
    r, e, v = m.robot.radius, tube.e_radius, tube.v_radius
    if not math.isfinite(e):
        add.error("tightened-empty", "no finite tube, so every tightened set is empty", "tube")
        return
    if sets.input.empty:
        half = [(hi - lo) / 2 for lo, hi in zip(m.input.lower, m.input.upper)]
        if tube.certificate == "lmi" or tube.mode == "lmi":
            how = (f"the LMI tube tightens the inputs by {', '.join(f'{t:.4g}' for t in tube.tightening)}")
        elif tube.mode == "lemma" and (m.tube.mode != "lemma" or (m.tube.k is AUTO and m.tube.rho is AUTO)):
            how = (f"the least tightening Lemma 1 allows (k = {tube.k:.4g}, rho = {tube.rho:.4g}) is k (e_radius + "
                   f"v_radius) = {tube.k:.4g} x ({e:.4g} + {v:.4g}) = {tube.input_tightening:.4g}")
        else:
            how = (f"the tightening of this tube (k = {tube.k:.4g}) is k (e_radius + v_radius) = {tube.k:.4g} x "
                   f"({e:.4g} + {v:.4g}) = {tube.input_tightening:.4g}")
        add.error("tightened-input-empty",
                  f"the tightened input set is empty: {how}, more than the input bound "
                  f"{', '.join(f'{x:.4g}' for x in half)} (half the width of the input box), so no nominal input is "
                  "left for the NMPC", "constraints.input")
    else:
        add.info("tightened-input", f"tightened input box {vec(sets.input.lower)} .. {vec(sets.input.upper)}",
                 "constraints.input")
    if sets.velocity.empty:
        add.error("tightened-velocity-empty", f"the tightened velocity set is empty: the velocity tube radius "
                  f"{v:.4g} exceeds half the width of the velocity box", "constraints.velocity")
    elif not sets.velocity.contains([0.0] * m.n):
        add.error("tightened-velocity-no-rest", "the tightened velocity box does not contain zero velocity, so "
                  "the robot can never be at rest", "constraints.velocity")
    if sets.workspace.empty:
        add.error("tightened-workspace-empty", f"the tightened workspace is empty: robot radius plus tube "
                  f"radius {r + e:.4g} exceeds half the width of the workspace", "workspace")
    else:
        add.info("tightened-workspace", f"tightened workspace {vec(sets.workspace.lower)} .. "
                 f"{vec(sets.workspace.upper)} (shrunk by r + e_radius = {r + e:.4g}); obstacles grown by "
                 f"{sets.obstacle_margin:.4g}", "workspace")
    if not m.velocity.contains(m.robot.initial_velocity):
        add.error("initial-velocity", f"the initial velocity {vec(m.robot.initial_velocity)} is outside the "
                  "velocity box", "robot.initial.velocity")


def report_advice(add: FindingAdder, m: Mission, advice: TubeAdvice) -> None:
    """What would help without a usable tube: a smaller disturbance, larger inputs, the costliest Jacobian entries."""
    d = m.dynamics.disturbance_bound
    parts = []
    if advice.largest_disturbance is None:
        parts.append("the LMI conditions have no solution on this Jacobian enclosure, whatever the disturbance bound")
    else:
        parts.append(f"the LMI method certifies a tube that fits (every input's tightening below its bound, the "
                     f"radii within their room) for disturbance_bound < {advice.largest_disturbance:.4g} with the "
                     f"stated inputs (d~ = {d:g} now; the tube is proportional to d~)")
    if advice.input_scale is not None and advice.input_bounds is not None:
        lo, hi = advice.input_bounds
        parts.append(f"for d~ = {d:g} the input box would have to grow {advice.input_scale:.3g} times, to "
                     f"{vec(lo)} .. {vec(hi)}")
    elif advice.worst >= 1:
        parts.append(f"no input box up to 64 times the stated one suffices for d~ = {d:g}")
    if advice.dominant:
        now = f"now {advice.worst:.3g}" if math.isfinite(advice.worst) else "now no certificate"
        parts.append("the Jacobian entries that cost the most, each with the worst relative tightening of the "
                     f"certificate found when that entry alone is fixed at its midpoint ({now}): "
                     + ", ".join(f"{name} in [{a:.4g}, {b:.4g}]: {w:.3g}" if math.isfinite(w) else
                                 f"{name} in [{a:.4g}, {b:.4g}]: still no certificate"
                                 for name, (a, b), w in advice.dominant))
    add.info("tube-advice", "what would help: " + "; ".join(parts), "dynamics.disturbance_bound")
