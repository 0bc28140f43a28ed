"""The feasibility check of a mission: its tube, tightened sets and every finding (``tubeplan check``).

Whether a well-formed mission is feasible for the paper's method (docs/mission.md, docs/method.md).

:func:`check_mission` computes the tube (Lemma 1) and the tightened sets and reports, as findings of
severity ``error`` (the method cannot work), ``warning`` (legal but suspicious) or ``info``:

- the tube (LMI or Lemma 1, :mod:`tubeplan.control.tube`), what certifies it and the premises it rests on;
  when there is no usable tube, what would help: the largest disturbance bound the LMI method
  certifies with the stated inputs, the input bounds the stated disturbance needs, and the Jacobian
  entries that cost the most;
- the bounds ``L`` and ``J_lower`` compared with the Jacobians of ``f`` sampled over workspace x
  velocity box x input box (Assumption 3);
- the simulated disturbance ``d(t, chi, v, u)`` over that box and every time a command replays
  (``0 <= t <= MAX_REPLAY_SECONDS``): where it is not finite (an error, located at the term), and
  whether ``||d||`` stays within ``disturbance_bound`` (proven by interval arithmetic, or a sampled
  point where it does not);
- ``nmpc.nominal_reset: true``, under which the transition times depend on the disturbance;
- every tightened set, each empty one an error;
- Assumption 4 between every pair of regions, and every region centre inside the tightened workspace;
- whether each region can hold the robot at the end of a transition (Theorem 1's bound plus the
  robot's radius must fit in the region);
- holdability: whether some admissible input keeps the robot at rest at the start and at every
  region centre (``f(c, 0, u) = 0``), found by a small IPOPT least-squares problem;
- the formula's propositions against the region labels.

A region carrying a label of ``abstraction.skip_labels`` is never a target, so its holdability
and size are reported as info only.
"""
from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from tubeplan.control.autodiff import evaluate
from tubeplan.control.dynamics import HOLD_TOLERANCE, holding_input
from tubeplan.control.enclosure import enclose, entry_name
from tubeplan.control.interval import Interval
from tubeplan.control.lemma1 import JacobianBounds, estimate_bounds
from tubeplan.control.tube import TightenedSets, Tube, TubeAdvice, compute_tube, tightened_sets, tube_advice
from tubeplan.core.casadi_calls import deferred_sigint
from tubeplan.core.decimals import finite_or_none, format_vector
from tubeplan.core.errors import InputError, MissionError, printable
from tubeplan.core.limits import MAX_REPLAY_SECONDS
from tubeplan.logic.timemargin import has_upper_bounded_window
from tubeplan.model import mitl
from tubeplan.model.expr import free_names, parse_expr
from tubeplan.model.mission import AUTO, Box, Mission

__all__ = ["Finding", "Hold", "CheckReport", "check_mission", "check_file", "check_errors_summary", "holding_input",
           "HOLD_TOLERANCE"]


@dataclass(frozen=True)
class Finding:
    """One diagnostic: ``severity`` is ``error``, ``warning`` or ``info``; ``code`` is stable for scripts."""

    severity: str
    code: str
    message: str
    path: str = ""
    line: Optional[int] = None
    column: Optional[int] = None

    def to_dict(self) -> dict:
        return {"severity": self.severity, "code": self.code, "message": self.message, "path": self.path,
                "line": self.line, "column": self.column}


@dataclass(frozen=True)
class Hold:
    """The best attempt to hold the robot at rest at ``point``."""

    name: str
    point: tuple
    holdable: bool
    residual: float  # least ||f(point, 0, u)||_2 over the input set
    input: tuple  # the minimising u
    acceleration: tuple  # f(point, 0, input): what remains
    input_set: str  # "tightened" or "full"

    def to_dict(self) -> dict:
        return {"name": self.name, "point": list(self.point), "holdable": self.holdable,
                "residual": finite_or_none(self.residual), "input": [finite_or_none(x) for x in self.input],
                "acceleration": [finite_or_none(x) for x in self.acceleration], "input_set": self.input_set}


@dataclass
class CheckReport:
    """Everything ``check`` found about a mission."""

    mission: Mission
    tube: Tube
    sets: TightenedSets
    sampled: JacobianBounds
    holds: list = field(default_factory=list)
    findings: list = field(default_factory=list)
    advice: Optional[TubeAdvice] = None

    @property
    def errors(self) -> list:
        return [f for f in self.findings if f.severity == "error"]

    @property
    def warnings(self) -> list:
        return [f for f in self.findings if f.severity == "warning"]

    @property
    def feasible(self) -> bool:
        return not self.errors

    @property
    def exit_status(self) -> int:
        """0 without errors (warnings allowed), 1 with errors (README.md)."""
        return 0 if self.feasible else 1

    def to_dict(self) -> dict:
        m = self.mission
        return {
            "format": "tubeplan-check/1",
            "mission": {"name": m.name, "source": m.source, "sha256": m.sha256, "n": m.n,
                        "regions": len(m.regions), "initial_region": m.initial_region,
                        "specification": m.specification},
            "feasible": self.feasible,
            "tube": self.tube.to_dict(),
            "tightened": self.sets.to_dict(),
            "sampled_bounds": {"L_chi": finite_or_none(self.sampled.L_chi), "L_v": finite_or_none(self.sampled.L_v),
                               "L": finite_or_none(self.sampled.L), "J_lower": finite_or_none(self.sampled.J_lower),
                               "samples": self.sampled.samples},
            "holdability": [h.to_dict() for h in self.holds],
            "advice": None if self.advice is None else self.advice.to_dict(),
            "findings": [f.to_dict() for f in self.findings],
            "counts": {s: sum(f.severity == s for f in self.findings) for s in ("error", "warning", "info")},
        }

    def render(self) -> str:
        """The report for people: a brief, then one line (or paragraph) per finding, then a verdict."""
        m = self.mission
        # every entry is one line: the user text in it (names, ids, file names) is escaped
        lines = [f"mission {m.name} ({m.source or 'text'}): n = {m.n}, {len(m.regions)} regions, "
                 f"starts in {m.initial_region}",
                 f"  specification: {m.specification}", ""]
        for severity in ("error", "warning", "info"):
            for f in self.findings:
                if f.severity != severity:
                    continue
                first, *rest = f.message.split("\n")
                located = MissionError(first, file=(m.source or "mission") if f.line is not None else None,
                                       path=f.path, line=f.line, column=f.column or None)
                lines.append(f"{severity}: {located} [{f.code}]")
                lines.extend("    " + r for r in rest)
        n_err, n_warn = len(self.errors), len(self.warnings)
        lines.append("")
        if n_err:
            lines.append(f"infeasible: {n_err} error(s), {n_warn} warning(s)")
        else:
            lines.append(f"ok: no errors, {n_warn} warning(s)")
        return "\n".join(printable(line) for line in lines) + "\n"


def _vec(x) -> str:
    return format_vector(x, 4)


# ------------------------------------------------------------------------------------------------
# The checks (holdability uses tubeplan.control.dynamics.holding_input, shared with the closed loop)


def check_mission(mission: Mission) -> CheckReport:
    """Compute the tube and tightened sets of ``mission`` and every finding about its feasibility.

    Parameters
    ----------
    mission : Mission
        A mission read by :func:`tubeplan.load_mission`.

    Returns
    -------
    CheckReport
        The tube, the tightened sets and the findings (``errors``, ``warnings``); ``exit_status``
        is that of ``tubeplan check`` and ``to_dict()`` its JSON report.
    """
    sampled = estimate_bounds(mission)
    tube = compute_tube(mission, estimate=sampled)
    sets = tightened_sets(mission, tube)
    report = CheckReport(mission, tube, sets, sampled)
    add = _Adder(report)

    add.info("mission", f"{mission.n}-dimensional robot of radius {mission.robot.radius:g} starting at "
             f"{_vec(mission.robot.initial_position)} in region {mission.initial_region}; "
             f"{len(mission.regions)} regions; formula {mission.specification}")
    for w in mission.warnings:
        add.finding("warning", w.code, w.message, w.path, at=(w.line, w.column) if w.line is not None else None)
    _check_tube(add, mission, tube, sampled)
    _check_disturbance(add, mission)
    _check_sets(add, mission, tube, sets)
    if tube.mode != "given" and (not tube.certified or sets.input.empty):
        report.advice = tube_advice(mission)
        _report_advice(add, mission, report.advice)
    _check_geometry(add, mission, tube)
    _check_holdability(add, mission, sets, report)
    _check_labels(add, mission)
    _check_deadlines(add, mission)
    _check_time_margin(add, mission)
    return report


def check_file(path, allow_unused_propositions: bool = True) -> CheckReport:
    """Load the mission at ``path`` (``-``: stdin) and check it; malformed input raises MissionError.

    Unless ``allow_unused_propositions``, a formula that names a proposition no region carries is
    refused (:class:`InputError`, exit status 2) as ``tubeplan run`` refuses it: almost always a
    misspelt label.
    """
    from tubeplan.model.missionfile import load_mission

    mission = load_mission(path)
    unused = [w for w in mission.warnings if w.code == "unused-proposition"]
    if unused and not allow_unused_propositions:
        raise InputError(f"{unused[0]} (`allow_unused_propositions` goes on)")
    return check_mission(mission)


class _Adder:
    def __init__(self, report: CheckReport):
        self.report = report

    def finding(self, severity, code, message, path="", text_column=None, at=None):
        line, column = at or (self.report.mission.location(path) if path else (None, None))
        if text_column is not None:  # a column inside the text of the scalar at ``path``
            line, column = self.report.mission.text_location(path, text_column)
        self.report.findings.append(Finding(severity, code, message, path, line, column))

    def error(self, code, message, path=""):
        self.finding("error", code, message, path)

    def warning(self, code, message, path=""):
        self.finding("warning", code, message, path)

    def info(self, code, message, path=""):
        self.finding("info", code, message, path)


def _check_tube(add: _Adder, m: Mission, tube: Tube, sampled: JacobianBounds) -> None:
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
        add.error("jacobian-not-finite", f"f or its Jacobian is not finite at chi = {_vec(chi)}, v = {_vec(v)}, "
                  f"u = {_vec(u)}: f is not continuously differentiable on workspace x velocity x input "
                  "(Assumption 1), so no bounds L and J_lower hold there", "dynamics.f")
    elif not sampled.J_lower > 0:
        chi, v, u = sampled.J_argmin or ((), (), ())
        text = (f"Assumption 3 fails: the symmetric part of df/du has eigenvalue {sampled.J_lower:.4g} <= 0 at "
                f"chi = {_vec(chi)}, v = {_vec(v)}, u = {_vec(u)} (smallest over {sampled.samples} sampled points)")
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
                    f"{sampled.J_lower:.6g} at chi = {_vec(chi)}, v = {_vec(v)}, u = {_vec(u)}: the stated "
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


def _domain_box(m: Mission) -> dict:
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


def _check_disturbance(add: _Adder, m: Mission) -> None:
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
    box = {"t": (0.0, float(MAX_REPLAY_SECONDS)), **_domain_box(m)}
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


def _runs(values: np.ndarray, bad: np.ndarray) -> list:
    """The intervals ``[lo, hi]`` of sorted grid ``values`` over which ``bad`` holds, as contiguous runs."""
    runs, start = [], None
    for k, flag in enumerate(bad):
        if flag and start is None:
            start = k
        if not flag and start is not None:
            runs.append((values[start], values[k - 1]))
            start = None
    if start is not None:
        runs.append((values[start], values[-1]))
    return runs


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
    box = _domain_box(m)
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


def _check_sets(add: _Adder, m: Mission, tube: Tube, sets: TightenedSets) -> None:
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
        add.info("tightened-input", f"tightened input box {_vec(sets.input.lower)} .. {_vec(sets.input.upper)}",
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
        add.info("tightened-workspace", f"tightened workspace {_vec(sets.workspace.lower)} .. "
                 f"{_vec(sets.workspace.upper)} (shrunk by r + e_radius = {r + e:.4g}); obstacles grown by "
                 f"{sets.obstacle_margin:.4g}", "workspace")
    if not m.velocity.contains(m.robot.initial_velocity):
        add.error("initial-velocity", f"the initial velocity {_vec(m.robot.initial_velocity)} is outside the "
                  "velocity box", "robot.initial.velocity")


def _report_advice(add: _Adder, m: Mission, advice: TubeAdvice) -> None:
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
                     f"{_vec(lo)} .. {_vec(hi)}")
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


def _check_geometry(add: _Adder, m: Mission, tube: Tube) -> None:
    r, e = m.robot.radius, tube.e_radius
    if not math.isfinite(e):
        add.error("assumption-4", "Assumption 4 cannot hold without a finite tube", "regions")
        return
    # Assumption 4 as printed compares the radii p_m - p_m'; the gap the robot and its tube must
    # pass through is the distance between the centres minus both radii, which is what we check.
    need = 2 * r + 2 * e
    bad = []
    for (i, a), (j, b) in itertools.combinations(enumerate(m.regions), 2):
        gap = math.dist(a.center, b.center) - a.radius - b.radius
        if gap <= need:
            bad.append((gap, i, j, a, b))
    for gap, _, j, a, b in bad:
        add.error("assumption-4", f"regions {printable(a.id)} and {printable(b.id)} are too close for the robot "
                  f"with its tube to pass between them: gap {gap:.4g} <= 2 r + 2 e_radius = {need:.4g} "
                  "(Assumption 4, read as distance between centres minus both radii)", f"regions[{j}]")
    if not bad:
        add.info("assumption-4", f"Assumption 4 holds: every gap between two regions exceeds 2 r + 2 e_radius = "
                 f"{need:.4g}", "regions")
    shrunk = m.workspace.shrink(r + e)
    lam = m.nmpc.lambda_min_P
    terminal = m.nmpc.terminal_epsilon / math.sqrt(lam)
    reach = terminal + e + r
    too_small = []
    for i, region in enumerate(m.regions):
        if not shrunk.contains(region.center):
            add.error("region-outside-tightened-workspace",
                      f"the centre {_vec(region.center)} of region {printable(region.id)} is outside the tightened "
                      f"workspace (the workspace shrunk by r + e_radius = {r + e:.4g}), so the robot cannot be driven "
                      "there with its tube inside the workspace", f"regions[{i}]")
        if reach > region.radius and not m.skipped(region):
            too_small.append(region)
    if too_small:
        ids = ", ".join(printable(x.id) for x in too_small)
        fit = min(x.radius for x in too_small) - e - r
        advice = (f"make nmpc.terminal_epsilon at most {fit * math.sqrt(lam):.4g}" if fit > 0 else
                  "no terminal_epsilon can help: the regions are smaller than robot plus tube")
        add.error("region-too-small",
                  f"Theorem 1 only keeps the robot within eps/sqrt(lambda_min(P)) + e_radius = {terminal:.4g} + "
                  f"{e:.4g} of a target centre, so with its radius {r:g} it may stick out of regions {ids}; {advice}",
                  "nmpc.terminal_epsilon")


def _check_holdability(add: _Adder, m: Mission, sets: TightenedSets, report: CheckReport) -> None:
    if sets.input.empty:
        box, which = m.input, "full"
        add.info("holdability-full-box", "the tightened input set is empty, so holdability is checked with the "
                 "full input box (a weaker, necessary condition)", "constraints.input")
    else:
        box, which = sets.input, "tightened"
    points = [("start", m.robot.initial_position, "robot.initial.position", None)]
    points += [(f"region {printable(reg.id)}", reg.center, f"regions[{i}].center", reg)
               for i, reg in enumerate(m.regions)]
    for name, point, path, region in points:
        residual, u, acc = holding_input(m, point, box)
        hold = Hold(name, tuple(point), residual < HOLD_TOLERANCE, residual, u, acc, which)
        report.holds.append(hold)
        if hold.holdable:
            continue
        what = (f"the robot cannot stay at its start {_vec(point)}" if region is None else
                f"region {printable(region.id)} cannot be held: no input keeps the robot at rest at its centre "
                f"{_vec(point)}")
        if math.isfinite(residual):
            explain = (f"{what}; with the best input u = {_vec(u)} in the {which} input box it still accelerates "
                       f"by {_vec(acc)} (||f(c, 0, u)|| = {residual:.4g})")
            drift = _drift_explanation(m, point, box, u)
            if drift:
                explain += "; " + drift
            if which == "tightened":
                full = holding_input(m, point, m.input)[0] < HOLD_TOLERANCE
                explain += ("; the full input box could hold it: the tube's input tightening takes the room" if full
                            else "; not even the full input box can hold it")
        else:
            explain = f"{what}: the dynamics are undefined there (f(c, 0, u) = {_vec(acc)})"
        if region is None:
            add.error("start-not-holdable", explain, path)
        elif m.skipped(region):
            add.info("region-not-holdable", explain + " (never a target: its labels are skipped)", path)
        else:
            add.error("region-not-holdable", explain + "; a transition to it cannot end as Algorithm 1 requires",
                      path)
    held = sum(h.holdable for h in report.holds)
    add.info("holdability", f"{held} of {len(report.holds)} points (start and region centres) can be held at rest "
             f"with the {which} input box", "regions")


def _drift_explanation(m: Mission, point, box: Box, best_u) -> str:
    """Plain words for coordinates whose acceleration keeps one sign over the inputs tried.

    The drift is ``f_i(c, 0, u0)`` with ``u0`` the input-box point nearest zero; the authority is how
    far the inputs tried (the corners of the box and the best input) move ``f_i`` against it. Exact
    for dynamics monotone in each input, as in the paper; otherwise a summary of what was tried.
    """
    f = m.dynamics.f_function()
    zero = [0.0] * m.n
    u0 = [min(max(0.0, lo), hi) for lo, hi in zip(box.lower, box.upper)]
    tried = [list(u) for u in itertools.product(*zip(box.lower, box.upper))] + [list(best_u)]
    values = np.array([np.array(f(list(point), zero, u)).ravel() for u in tried])
    drift = np.array(f(list(point), zero, u0)).ravel()
    parts = []
    for i in range(m.n):
        lo, hi = values[:, i].min(), values[:, i].max()
        name = m.dynamics.velocity[i]
        if lo > 0:
            parts.append(f"the drift {name}' = {drift[i]:.4g} at u = {_vec(u0)} exceeds the largest opposing "
                         f"authority {drift[i] - lo:.4g} of the inputs, so {name}' >= {lo:.4g} > 0")
        elif hi < 0:
            parts.append(f"the drift {name}' = {drift[i]:.4g} at u = {_vec(u0)} exceeds the largest opposing "
                         f"authority {hi - drift[i]:.4g} of the inputs, so {name}' <= {hi:.4g} < 0")
    return "; ".join(parts)


def _check_labels(add: _Adder, m: Mission) -> None:
    used = mitl.propositions(m.formula())  # the loader has parsed the formula already
    carried = frozenset().union(*(r.labels for r in m.regions))
    unused = sorted(carried - used)
    if unused:
        add.info("labels-unused", f"labels carried by regions but not used by the formula: {', '.join(unused)}",
                 "regions")


def _acceleration_bound(m: Mission) -> float:
    """A bound on ``|v'| = |f(chi, v, u) + d|`` over workspace x velocity box x input box (inf: none)."""
    d = m.dynamics
    box = _domain_box(m)
    ends = []
    with np.errstate(all="ignore"):
        for text in d.f_text:
            used = free_names(parse_expr(text))
            ends.append(enclose(text, {k: box[k] for k in used}, budget=256).value)
    bound = math.hypot(*(max(abs(lo), abs(hi)) for lo, hi in ends)) + d.disturbance_bound
    return bound if math.isfinite(bound) else math.inf


def _least_travel_time(distance: float, v0: float, v_max: float, a_max: float) -> float:
    """The least time to move ``distance`` starting at speed ``v0``, with speed <= v_max and |v'| <= a_max."""
    if distance <= 0:
        return 0.0
    if not math.isfinite(a_max):
        return distance / v_max
    v0 = min(v0, v_max)
    ramp = (v_max ** 2 - v0 ** 2) / (2 * a_max)  # the distance covered while speeding up to v_max
    if distance >= ramp:
        return (v_max - v0) / a_max + (distance - ramp) / v_max
    return (-v0 + math.sqrt(v0 ** 2 + 2 * a_max * distance)) / a_max


def _check_deadlines(add: _Adder, m: Mission) -> None:
    """A deadline ``F[a,b] p`` of a top-level conjunct that no motion allowed by the boxes can meet.

    The robot's ball lies in a region of centre ``c`` and radius ``R`` only when its centre is within
    ``R - r`` of ``c``. Its speed is at most the norm of the velocity box's largest corner, and its
    acceleration at most the interval bound on ``|f| + d~`` over the boxes, so no run arrives before
    the least time to cover ``|c - x0| - (R - r)`` under both bounds, whatever the WTS.
    """
    x0 = np.asarray(m.robot.initial_position, float)
    v_max = float(np.linalg.norm(np.maximum(np.abs(m.velocity.lower), np.abs(m.velocity.upper))))
    if not v_max > 0:
        return
    deadlines = [part for part in mitl.conjuncts(m.formula()) if isinstance(part, mitl.Eventually)
                 and isinstance(part.arg, mitl.Prop) and part.interval.hi is not None]
    if not deadlines:
        return
    a_max = _acceleration_bound(m)
    v0 = float(np.linalg.norm(m.robot.initial_velocity))
    for part in deadlines:
        assert isinstance(part, mitl.Eventually) and isinstance(part.arg, mitl.Prop) and part.interval.hi is not None
        label, deadline = part.arg.name, float(part.interval.hi)
        reaches = []
        for i, region in enumerate(m.regions):
            if label in region.labels:
                gap = max(0.0, float(np.linalg.norm(np.asarray(region.center, float) - x0))
                          - (region.radius - m.robot.radius))
                reaches.append((_least_travel_time(gap, v0, v_max, a_max), gap, i, region))
        if not reaches:
            continue
        earliest, gap, i, region = min(reaches, key=lambda r: r[0])
        if earliest > deadline or (earliest == deadline and not part.interval.hi_closed):
            found = re.search(rf"(?<![a-z0-9_]){re.escape(label)}(?![a-z0-9_])", m.specification)
            limits = f"a speed of at most {v_max:.3g}" + (f" and an acceleration of at most {a_max:.3g}"
                                                         if math.isfinite(a_max) else "")
            add.finding("error", "deadline-unreachable",
                        f"{mitl.format_formula(part)}: no run can be in {'an' if label[:1] in 'aeiou' else 'a'} "
                        f"{label} region before {earliest:.3g} s: the nearest, {region.id} (regions[{i}]), is "
                        f"{gap:.3g} away (to where the robot's ball lies inside it), and the boxes allow {limits} "
                        "(|f| + disturbance_bound); no abstraction can do better: widen the window or start nearer",
                        "specification", text_column=1 + found.start() if found else None)


def check_errors_summary(report) -> str:
    """Why ``check`` refuses a mission, in one line: the number of errors and the first one."""
    first = report.errors[0]
    where = f"{first.path}: " if first.path else ""
    return f"{len(report.errors)} error(s) make the mission infeasible; first: {where}{first.message}"


def _check_time_margin(add: _Adder, m: Mission) -> None:
    """A formula with a deadline and no ``planning.time_margin``: the plan may meet it with no time to spare."""
    if m.time_margin > 0 or not has_upper_bounded_window(m.formula()):
        return
    add.finding("warning", "time-margin-zero",
                "the formula has windows that close, and planning.time_margin is 0: the least plan may meet a "
                "window with no time to spare, so a robot that runs late on any leg can miss it; set "
                "planning.time_margin (seconds of delay every plan must tolerate) or see the report's "
                "time robustness", "planning" if "planning" in m.locations else "specification")
