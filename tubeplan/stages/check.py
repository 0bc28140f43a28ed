"""The feasibility check of a mission (``tubeplan check``): every finding in turn; those on regions and deadlines.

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

The findings about the dynamics (the tube, the bounds, the disturbance, the tightened sets) are
:mod:`tubeplan.stages.checkdynamics`'s, the report that holds them :mod:`tubeplan.stages.checkreport`'s;
those about the regions, holding, the labels and the deadlines are made here.
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from tubeplan.control.dynamics import HOLD_TOLERANCE, holding_input
from tubeplan.control.enclosure import enclose
from tubeplan.control.lemma1 import estimate_bounds
from tubeplan.control.tube import Tube, compute_tube, tightened_sets, tube_advice
from tubeplan.core.errors import InputError, printable
from tubeplan.logic.timemargin import has_upper_bounded_window
from tubeplan.model import mitl
from tubeplan.model.expr import free_names, parse_expr
from tubeplan.model.mission import Box, Mission
from tubeplan.stages.checkdynamics import check_disturbance, check_sets, check_tube, domain_box, report_advice
from tubeplan.stages.checkreport import CheckReport, FindingAdder, Hold, vec

__all__ = ["check_mission", "check_file", "check_loaded", "refuse_unused", "check_brief", "check_type",
           "check_holdability", "check_task",
           "holding_input", "HOLD_TOLERANCE"]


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
    report = CheckReport(mission, tube, tightened_sets(mission, tube), sampled)
    add = FindingAdder.of(report)
    check_brief(add, mission)
    check_type(add, mission, report)
    check_holdability(add, mission, report)
    check_task(add, mission)
    return report


def check_brief(add: FindingAdder, mission: Mission) -> None:
    """What the mission is, in one finding, and the warnings of its reading."""
    add.info("mission", f"{mission.n}-dimensional robot of radius {mission.robot.radius:g} starting at "
             f"{vec(mission.robot.initial_position)} in region {mission.initial_region}; "
             f"{len(mission.regions)} regions; formula {mission.specification}")
    for w in mission.warnings:
        add.finding("warning", w.code, w.message, w.path, at=(w.line, w.column) if w.line is not None else None)


def check_type(add: FindingAdder, mission: Mission, report: CheckReport) -> None:
    """The findings every robot of one type shares: the tube, the disturbance, the tightened sets, the regions' gaps."""
    tube, sets = report.tube, report.sets
    check_tube(add, mission, tube, report.sampled)
    check_disturbance(add, mission)
    check_sets(add, mission, tube, sets)
    if tube.mode != "given" and (not tube.certified or sets.input.empty):
        report.advice = tube_advice(mission)
        report_advice(add, mission, report.advice)
    _check_geometry(add, mission, tube)


def check_task(add: FindingAdder, mission: Mission) -> None:
    """The findings about the robot's formula: its labels, its deadlines, its time margin."""
    _check_labels(add, mission)
    _check_deadlines(add, mission)
    _check_time_margin(add, mission)


def check_file(path, allow_unused_propositions: bool = True) -> CheckReport:
    """Load the mission at ``path`` (``-``: stdin) and check it; malformed input raises MissionError.

    Unless ``allow_unused_propositions``, a formula that names a proposition no region carries is
    refused (:class:`InputError`, exit status 2) as ``tubeplan run`` refuses it: almost always a
    misspelt label. A team mission is :func:`tubeplan.stages.checkteam.check_any_file`'s.
    """
    from tubeplan.model.missionfile import load_mission

    return check_loaded(load_mission(path), allow_unused_propositions)


def check_loaded(mission: Mission, allow_unused_propositions: bool = True) -> CheckReport:
    """:func:`check_file` of a mission already read."""
    refuse_unused(mission, allow_unused_propositions)
    return check_mission(mission)


def refuse_unused(mission, allow_unused_propositions: bool) -> None:
    """Unless ``allow_unused_propositions``, refuse a formula naming a proposition that no region carries."""
    unused = [w for w in mission.warnings if w.code == "unused-proposition"]
    if unused and not allow_unused_propositions:
        raise InputError(f"{unused[0]} (`allow_unused_propositions` goes on)")


def _check_geometry(add: FindingAdder, m: Mission, tube: Tube) -> None:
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
                      f"the centre {vec(region.center)} of region {printable(region.id)} is outside the tightened "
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


def check_holdability(add: FindingAdder, m: Mission, report: CheckReport, *, start: bool = True,
                      regions: bool = True) -> None:
    """Whether the robot can be held at rest at its ``start`` and at the ``regions``' centres (Algorithm 1)."""
    sets = report.sets
    if sets.input.empty:
        box, which = m.input, "full"
        add.info("holdability-full-box", "the tightened input set is empty, so holdability is checked with the "
                 "full input box (a weaker, necessary condition)", "constraints.input")
    else:
        box, which = sets.input, "tightened"
    points = [("start", m.robot.initial_position, "robot.initial.position", None)] if start else []
    points += [(f"region {printable(reg.id)}", reg.center, f"regions[{i}].center", reg)
               for i, reg in enumerate(m.regions) if regions]
    for name, point, path, region in points:
        residual, u, acc = holding_input(m, point, box)
        hold = Hold(name, tuple(point), residual < HOLD_TOLERANCE, residual, u, acc, which)
        report.holds.append(hold)
        if hold.holdable:
            continue
        what = (f"the robot cannot stay at its start {vec(point)}" if region is None else
                f"region {printable(region.id)} cannot be held: no input keeps the robot at rest at its centre "
                f"{vec(point)}")
        if math.isfinite(residual):
            explain = (f"{what}; with the best input u = {vec(u)} in the {which} input box it still accelerates "
                       f"by {vec(acc)} (||f(c, 0, u)|| = {residual:.4g})")
            drift = _drift_explanation(m, point, box, u)
            if drift:
                explain += "; " + drift
            if which == "tightened":
                full = holding_input(m, point, m.input)[0] < HOLD_TOLERANCE
                explain += ("; the full input box could hold it: the tube's input tightening takes the room" if full
                            else "; not even the full input box can hold it")
        else:
            explain = f"{what}: the dynamics are undefined there (f(c, 0, u) = {vec(acc)})"
        if region is None:
            add.error("start-not-holdable", explain, path)
        elif m.skipped(region):
            add.info("region-not-holdable", explain + " (never a target: its labels are skipped)", path)
        else:
            add.error("region-not-holdable", explain + "; a transition to it cannot end as Algorithm 1 requires",
                      path)
    held = sum(h.holdable for h in report.holds)
    what = " and ".join(["start"] * start + ["region centres"] * regions)
    add.info("holdability", f"{held} of {len(report.holds)} points ({what}) can be held at rest "
             f"with the {which} input box", "regions" if regions else "robot.initial.position")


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
            parts.append(f"the drift {name}' = {drift[i]:.4g} at u = {vec(u0)} exceeds the largest opposing "
                         f"authority {drift[i] - lo:.4g} of the inputs, so {name}' >= {lo:.4g} > 0")
        elif hi < 0:
            parts.append(f"the drift {name}' = {drift[i]:.4g} at u = {vec(u0)} exceeds the largest opposing "
                         f"authority {hi - drift[i]:.4g} of the inputs, so {name}' <= {hi:.4g} < 0")
    return "; ".join(parts)


def _check_labels(add: FindingAdder, m: Mission) -> None:
    used = mitl.propositions(m.formula())  # the loader has parsed the formula already
    carried = frozenset().union(*(r.labels for r in m.regions))
    unused = sorted(carried - used)
    if unused:
        add.info("labels-unused", f"labels carried by regions but not used by the formula: {', '.join(unused)}",
                 "regions")


def _acceleration_bound(m: Mission) -> float:
    """A bound on ``|v'| = |f(chi, v, u) + d|`` over workspace x velocity box x input box (inf: none)."""
    d = m.dynamics
    box = domain_box(m)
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


def _check_deadlines(add: FindingAdder, m: Mission) -> None:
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
            limits = f"a speed of at most {v_max:.3g}" + (f" and an acceleration of at most {a_max:.3g}"
                                                         if math.isfinite(a_max) else "")
            add.finding("error", "deadline-unreachable",
                        f"{mitl.format_formula(part)}: no run can be in {'an' if label[:1] in 'aeiou' else 'a'} "
                        f"{label} region before {earliest:.3g} s: the nearest, {region.id} (regions[{i}]), is "
                        f"{gap:.3g} away (to where the robot's ball lies inside it), and the boxes allow {limits} "
                        "(|f| + disturbance_bound); no abstraction can do better: widen the window or start nearer",
                        "specification", text_column=mitl.proposition_column(m.specification, label))


def _check_time_margin(add: FindingAdder, m: Mission) -> None:
    """A formula with a deadline and no ``planning.time_margin``: the plan may meet it with no time to spare."""
    if m.time_margin > 0 or not has_upper_bounded_window(m.formula()):
        return
    add.finding("warning", "time-margin-zero",
                "the formula has windows that close, and planning.time_margin is 0: the least plan may meet a "
                "window with no time to spare, so a robot that runs late on any leg can miss it; set "
                "planning.time_margin (seconds of delay every plan must tolerate) or see the report's "
                "time robustness", "planning" if "planning" in m.locations else "specification")
