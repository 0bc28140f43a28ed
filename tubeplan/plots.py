"""The figures of an execution: the paper's Figs. 3-7 and a timeline against the formula's windows.

Every function takes an :class:`tubeplan.execute.Execution` and returns a
:class:`matplotlib.figure.Figure` built without pyplot (no global state, nothing shown);
:func:`save_figures` writes them all. The plane figures (``PLANE_FIGURES``) draw the first two
position coordinates, and are left out when the position has only one.
"""
from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Optional

import numpy as np
from matplotlib import patheffects
from matplotlib.artist import Artist
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle
from matplotlib.ticker import MaxNLocator

from tubeplan.errors import OutputError
from tubeplan.evaluator import truth_at
from tubeplan.execute import Execution, window_activations
from tubeplan.formats import open_output
from tubeplan.mitl import avoided_propositions, conjuncts, format_formula

__all__ = [
    "workspace_figure",
    "errors_figure",
    "velocities_figure",
    "inputs_figure",
    "tube_zoom_figure",
    "position_figure",
    "timeline_figure",
    "trials_figure",
    "timeline_occurrences",
    "timeline_end",
    "drawn_figures",
    "figure_span",
    "figure_entry",
    "save_figures",
    "FIGURES",
    "FIGURE_KINDS",
    "TRIAL_FIGURES",
    "PLANE_FIGURES",
    "LINE_FIGURES",
]

REAL = "tab:orange"
NOMINAL = "black"
SAFE = "tab:blue"
AVOID = "tab:red"
TUBE = "0.8"

log = logging.getLogger(__name__)


def _text(text) -> str:
    """User text (a region id, a mission name, a formula) to draw as it is written.

    Matplotlib reads text between two ``$`` as mathtext (and fails on what it cannot parse);
    escaped, every ``$`` is drawn as itself.
    """
    return str(text).replace("$", "\\$")


HALO = [patheffects.withStroke(linewidth=2.6, foreground="white")]


def _draw_regions(ax, ex: Execution, label_times: bool = True):
    """The regions (avoided ones red), each named above the paths with a white halo, and the times
    the robot arrived there below it."""
    m = ex.context.mission
    avoid = avoided_propositions(ex.formula)
    arrivals: dict = {}
    for seg in ex.replay.segments:
        if seg.end is not None and seg.source != seg.target:
            arrivals.setdefault(seg.target, []).append(seg.end)
    for g in m.regions:
        bad = bool(g.labels & avoid)
        colour = AVOID if bad else SAFE
        ax.add_patch(Circle(g.center[:2], g.radius, facecolor=colour, alpha=0.22, edgecolor=colour, lw=1.2,
                            zorder=1))
        extra = sorted(g.labels - {g.id})
        name = g.id + (f"\n{{{','.join(extra)}}}" if extra else "")
        ax.text(g.center[0], g.center[1] + 0.45 * g.radius, _text(name), ha="center", va="center", fontsize=7.5,
                color="0.1", zorder=8, path_effects=HALO)
        if label_times and g.id in arrivals:
            times = ", ".join(f"{t:.1f}" for t in arrivals[g.id][:3]) + (" …" if len(arrivals[g.id]) > 3 else "")
            ax.text(g.center[0], g.center[1] - g.radius - 0.08, f"t = {times} s", ha="center", va="top",
                    fontsize=7, color="0.1", zorder=8, path_effects=HALO)


#: At most this many discs draw the tube along a path (beyond it the band is below a pixel anyway).
MAX_TUBE_DISCS = 6000


def _tube_band(nominal_xy: np.ndarray, e: float, zorder: int = 2) -> Optional[PatchCollection]:
    """The tube along the whole path: the union of the discs of radius ``e`` round every point of the
    nominal path, drawn as discs close enough (an eighth of a radius apart) that they make one band."""
    if e <= 0 or not math.isfinite(e) or len(nominal_xy) == 0:
        return None
    steps = np.linalg.norm(np.diff(nominal_xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(steps)])
    spacing = max(e / 8, s[-1] / MAX_TUBE_DISCS if s[-1] > 0 else e)
    at = np.arange(0.0, s[-1] + spacing, spacing) if s[-1] > 0 else np.zeros(1)
    pts = np.column_stack([np.interp(at, s, nominal_xy[:, k]) for k in range(2)])
    return PatchCollection([Circle(p, e) for p in pts], facecolor=TUBE, edgecolor="none", zorder=zorder,
                           label="tube")


def workspace_figure(ex: Execution) -> Figure:
    """Fig. 3: workspace, regions (blue, avoided red), the tube along the whole path (grey), the real
    path (orange) and the nominal one (thin black, on top)."""
    m = ex.context.mission
    fig = Figure(figsize=(9.2, 7), layout="constrained")
    ax = fig.add_subplot()
    lo, hi = m.workspace.lower, m.workspace.upper
    ax.add_patch(Rectangle(lo[:2], hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="black", lw=1.5, zorder=0))
    _draw_regions(ax, ex)
    t, real, nominal, _ = ex.replay.trajectory()
    e = ex.context.tube.e_radius
    handles: list[Artist] = [Patch(fc=SAFE, ec=SAFE, alpha=0.3, label="region"),
                             Patch(fc=AVOID, ec=AVOID, alpha=0.3, label="region to avoid")]
    if len(t):
        band = _tube_band(nominal[:, :2], e)
        if band is not None:
            ax.add_collection(band)
            handles.append(Patch(fc=TUBE, label=f"tube, radius {e:.3g} m\n(to scale)"))
        real_line, = ax.plot(real[:, 0], real[:, 1], color=REAL, lw=1.4, zorder=3,
                             solid_capstyle="round", label="real $\\chi(t)$")
        nom_line, = ax.plot(nominal[:, 0], nominal[:, 1], color=NOMINAL, lw=0.6, zorder=4,
                            label="nominal $\\bar\\chi(t)$\n(thin, on top)")
        start, = ax.plot(*real[0, :2], "o", color=REAL, mec="black", mew=0.8, ms=6, zorder=5, label="start")
        handles += [real_line, nom_line, start]
        if ex.replay.failure:
            stop, = ax.plot(*real[-1, :2], "X", color=AVOID, mec="black", ms=8, zorder=5, label="replay stopped")
            handles.append(stop)
    ax.set_xlim(lo[0] - 0.2, hi[0] + 0.2)
    ax.set_ylim(lo[1] - 0.2, hi[1] + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    verdict = "satisfied" if ex.satisfied else "violated"
    ax.set_title(_text(f"{m.name}: {format_formula(ex.formula)}  ({verdict})"), fontsize=9)
    fig.legend(handles=handles, loc="outside right upper", fontsize=8, frameon=False)
    return fig


def _segment_axes(fig, title, ylabels):
    axes = fig.subplots(len(ylabels), 1, sharex=True)
    axes = np.atleast_1d(axes)
    for ax, yl in zip(axes, ylabels):
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    return axes


def _series(ex: Execution) -> tuple:
    """The whole replay: ``(t, real, nominal, inputs, nominal_inputs, target centres)``, one row per sample.

    ``inputs`` and ``nominal_inputs`` hold the input over each substep (one row fewer than ``t``);
    the target centre of a sample is that of the step (transition or stay) it belongs to.
    """
    t, real, nominal, inputs = ex.replay.trajectory()
    n = ex.context.mission.n
    segs = ex.replay.segments
    nominal_inputs = (np.concatenate([s.result.nominal_inputs for s in segs]) if segs else np.zeros((0, n)))
    centres = np.zeros((len(t), n))
    k = 0
    for i, seg in enumerate(segs):
        count = len(seg.result.t) - (0 if i == 0 else 1)
        centres[k:k + count] = ex.context.mission.region(seg.target).center
        k += count
    return t, real, nominal, inputs, nominal_inputs, centres


def _step_name(seg) -> str:
    return _text(f"stay {seg.source}" if seg.source == seg.target else f"{seg.source}→{seg.target}")


def _step_groups(ex: Execution) -> list:
    """``(start, stop, name)`` of the replayed steps, consecutive stays in one region merged."""
    groups: list[tuple[float, float, str, Optional[str], int]] = []  # (start, stop, name, stayed in, stays)
    for seg in ex.replay.segments:
        stop = seg.end if seg.end is not None else (float(seg.result.t[-1]) if len(seg.result.t) else seg.start)
        stay = seg.source == seg.target
        if groups and stay and groups[-1][3] == seg.source:
            start, _, name, region, count = groups[-1]
            groups[-1] = (start, stop, name, region, count + 1)
        else:
            groups.append((seg.start, stop, _step_name(seg), seg.source if stay else None, 1))
    return [(a, b, name + (f" ×{k}" if k > 1 else "")) for a, b, name, _, k in groups]


def _span(ex: Execution) -> tuple:
    """``(first, last)`` time of the whole replay (``(0, 1)`` when nothing was replayed)."""
    t = ex.replay.trajectory()[0]
    if len(t) == 0 or t[-1] <= t[0]:
        return (0.0, 1.0)
    return (float(t[0]), float(t[-1]))


def _mark_steps(axes, ex: Execution) -> None:
    """A thin line where each replayed step begins, its name above the first axes where it fits;
    the time axis spans the whole replay, exactly."""
    for ax in axes:
        ax.set_xlim(*_span(ex))
    groups = _step_groups(ex)
    if not groups:
        return
    span = max(groups[-1][1] - groups[0][0], 1e-9)
    top = axes[0]
    for start, stop, name in groups:
        for ax in axes:
            ax.axvline(start, color="0.6", lw=0.6, ls="-", zorder=0)
        if (stop - start) / span >= 0.07:
            top.text((start + stop) / 2, 1.01, name, transform=top.get_xaxis_transform(), ha="center",
                     va="bottom", fontsize=6.5, color="0.25", clip_on=False)


def _bounds_lines(ax, data, lo, hi, colour=AVOID, style=":"):
    """Draw the bounds ``lo``, ``hi``; when the data use under a quarter of the range, zoom on the data
    and write the bounds in a corner instead of squashing the curves."""
    dmin, dmax = float(np.min(data)), float(np.max(data))
    if dmax - dmin >= 0.25 * (hi - lo) or dmin <= lo or dmax >= hi:
        for b in (lo, hi):
            ax.axhline(b, color=colour, lw=1, ls=style)
        return False
    pad = max(0.15 * (dmax - dmin), 0.02 * (hi - lo))
    ax.set_ylim(dmin - pad, dmax + pad)
    return True


def _two_bounds(ax, data, box, tight, i, what) -> None:
    """The real bounds (dotted) and the tightened ones (dash-dotted) of coordinate ``i``, or a note."""
    lo, hi = box.lower[i], box.upper[i]
    tlo, thi = tight.lower[i], tight.upper[i]
    zoomed = _bounds_lines(ax, data, lo, hi)
    if zoomed and float(np.min(data)) > tlo and float(np.max(data)) < thi:
        ax.text(0.01, 0.04, f"{what} bounds [{lo:g}, {hi:g}], tightened [{tlo:.4g}, {thi:.4g}]: off scale",
                transform=ax.transAxes, fontsize=7, color=AVOID)
        return
    for b in (tlo, thi):
        ax.axhline(b, color="0.4", lw=1, ls="-.")
    if zoomed:
        ax.text(0.01, 0.04, f"{what} bounds [{lo:g}, {hi:g}] off scale", transform=ax.transAxes, fontsize=7,
                color=AVOID)


def _tight(ex: Execution):
    from tubeplan.tube import tightened_sets

    return tightened_sets(ex.context.mission, ex.context.tube)


def errors_figure(ex: Execution) -> Figure:
    """Fig. 4: position errors to the current target, real and nominal, over the whole replay."""
    fig = Figure(figsize=(9, 4.8), layout="constrained")
    n = ex.context.mission.n
    axes = _segment_axes(fig, "position errors to the current target", [f"$e_{i + 1}$ [m]" for i in range(n)])
    t, real, nominal, _, _, centres = _series(ex)
    if len(t):
        for i, ax in enumerate(axes):
            ax.plot(t, real[:, i] - centres[:, i], color=REAL, lw=1.2, label=f"real $e_{i + 1}$")
            ax.plot(t, nominal[:, i] - centres[:, i], "--", color=NOMINAL, lw=1, label=f"nominal $\\bar e_{i + 1}$")
            ax.legend(fontsize=8, loc="upper right")
        _mark_steps(axes, ex)
    return fig


def velocities_figure(ex: Execution) -> Figure:
    """Fig. 5: velocities, real and nominal, with their bounds and tightened bounds, over the whole replay."""
    m = ex.context.mission
    fig = Figure(figsize=(9, 4.8), layout="constrained")
    axes = _segment_axes(fig, "velocities (dotted: bounds; dash-dotted: tightened bounds of the nominal velocity)",
                         [f"$v_{i + 1}$ [m/s]" for i in range(m.n)])
    t, real, nominal, _, _, _ = _series(ex)
    if len(t):
        tight = _tight(ex)
        for i, ax in enumerate(axes):
            ax.plot(t, real[:, m.n + i], color=REAL, lw=1.2, label="real")
            ax.plot(t, nominal[:, m.n + i], "--", color=NOMINAL, lw=1, label="nominal")
            _two_bounds(ax, np.concatenate([real[:, m.n + i], nominal[:, m.n + i]]), m.velocity, tight.velocity, i,
                        "velocity")
            ax.legend(fontsize=8, loc="upper right")
        _mark_steps(axes, ex)
    return fig


def inputs_figure(ex: Execution) -> Figure:
    """Fig. 6: inputs applied to the real robot and nominal inputs, with both bounds, over the whole replay."""
    m = ex.context.mission
    fig = Figure(figsize=(9, 4.8), layout="constrained")
    axes = _segment_axes(fig, "inputs (dotted: bounds; dash-dotted: tightened bounds of the nominal input)",
                         [f"$u_{i + 1}$" for i in range(m.n)])
    t, _, _, inputs, nominal_inputs, _ = _series(ex)
    if len(inputs):
        tight = _tight(ex)
        tt = t[:-1]
        for i, ax in enumerate(axes):
            ax.step(tt, inputs[:, i], where="post", color=REAL, lw=1.1, label="$u = \\bar u + \\kappa$")
            if len(nominal_inputs) == len(tt):
                ax.step(tt, nominal_inputs[:, i], where="post", color=NOMINAL, ls="--", lw=1, label="$\\bar u$")
            data = np.concatenate([inputs[:, i], nominal_inputs[:, i]]) if len(nominal_inputs) else inputs[:, i]
            _two_bounds(ax, data, m.input, tight.input, i, "input")
            ax.legend(fontsize=8, loc="upper right")
        _mark_steps(axes, ex)
    return fig


def tube_zoom_figure(ex: Execution) -> Figure:
    """Fig. 7: a zoom on the tube where the real robot strays furthest over the whole replay, and the
    deviation over time."""
    fig = Figure(figsize=(11, 4.6), layout="constrained")
    ax, ax2 = fig.subplots(1, 2, width_ratios=[1, 1.5])
    e = ex.context.tube.e_radius
    t, real, nominal, _, _, _ = _series(ex)
    if len(t):
        n = ex.context.mission.n
        dev = np.linalg.norm(real[:, :n] - nominal[:, :n], axis=1)
        worst = int(np.argmax(dev))
        seg = next((s for s in ex.replay.segments if s.start <= t[worst] + 1e-9
                    and (s.end is None or t[worst] <= s.end + 1e-9)), None)
        centre = nominal[worst, :2]
        half = 3 * e if e > 0 else max(3 * float(dev.max()), 1e-3)
        near = np.flatnonzero(np.all(np.abs(nominal[:, :2] - centre) <= half + e, axis=1))
        if len(near):  # the stretch of the path round the worst point, as one band
            band = _tube_band(nominal[near.min():near.max() + 1, :2], e, zorder=1)
            if band is not None:
                ax.add_collection(band)
        ax.plot(real[:, 0], real[:, 1], color=REAL, lw=1.6, label="real $\\chi$", zorder=3)
        ax.plot(nominal[:, 0], nominal[:, 1], "--", color=NOMINAL, lw=0.9, label="nominal $\\bar\\chi$", zorder=4)
        ax.plot(*real[worst, :2], "o", color=REAL, ms=4, zorder=4)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(fontsize=8, handles=[Patch(fc=TUBE, label=f"tube, radius {e:.3g} m"), *ax.get_lines()[:2]])
        where = f"{_step_name(seg)}, " if seg is not None else ""
        ax.set_title(f"largest deviation of the mission: {where}t = {t[worst]:.1f} s", fontsize=9)
        ax2.plot(t, dev, color=REAL, lw=1.1, label="$\\|\\chi - \\bar\\chi\\|$")
        ax2.axhline(e, color=AVOID, ls=":", label=f"tube radius {e:.3g}")
        ax2.plot(t[worst], dev[worst], "o", color=REAL, ms=4)
        ax2.set_xlabel("t [s]")
        ax2.set_xlim(*_span(ex))
        ax2.set_ylabel("deviation [m]")
        ax2.set_ylim(0, max(e, float(dev.max())) * 1.15)
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=8, loc="lower right")
        ax2.set_title("real vs nominal position over the whole replay", fontsize=9, pad=14)
        _mark_steps([ax2], ex)
    return fig


def position_figure(ex: Execution) -> Figure:
    """For a one-coordinate robot: chi(t), real and nominal, against the regions' intervals."""
    m = ex.context.mission
    fig = Figure(figsize=(9, 4.2), layout="constrained")
    ax = fig.add_subplot()
    avoid = avoided_propositions(ex.formula)
    t, real, nominal, _, _, _ = _series(ex)
    for g in m.regions:
        colour = AVOID if g.labels & avoid else SAFE
        ax.axhspan(g.center[0] - g.radius, g.center[0] + g.radius, color=colour, alpha=0.2, lw=0)
        ax.text(0.005, g.center[0], _text(g.id), transform=ax.get_yaxis_transform(), va="center", fontsize=7,
                color="0.2")
    if len(t):
        e = ex.context.tube.e_radius
        ax.fill_between(t, nominal[:, 0] - e, nominal[:, 0] + e, color=TUBE, lw=0, label="tube")
        ax.plot(t, nominal[:, 0], "--", color=NOMINAL, lw=1, label="nominal $\\bar\\chi$")
        ax.plot(t, real[:, 0], color=REAL, lw=1.3, label="real $\\chi$")
        _mark_steps([ax], ex)
    ax.set_ylim(m.workspace.lower[0], m.workspace.upper[0])
    ax.set_xlabel("t [s]")
    ax.set_ylabel(_text(f"{m.dynamics.position[0]} [m]"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(_text(f"{m.name}: position over time (regions shaded)"), fontsize=9, pad=14)
    return fig


#: Colour of each timed operator's windows on the timeline.
OPERATOR_COLOURS = {"F": "tab:green", "G": "tab:purple", "U": "tab:olive", "X": "tab:brown"}
OPERATOR_WORDS = {"F": "eventually", "G": "always", "U": "until", "X": "next"}
MET = "darkgreen"


def timeline_occurrences(ex: Execution) -> list:
    """The timed operators of the formula with their activations on the realised run, as drawn on the
    timeline (:func:`tubeplan.execute.window_activations`); without a realised run (a replay that
    stopped), the top-level ones opened at 0 with no verdict."""
    from tubeplan.execute import Activation, WindowOccurrence, timed_operators

    if ex.realised is not None:
        return window_activations(ex.formula, ex.realised)
    out = []
    for k, c in enumerate(conjuncts(ex.formula)):
        for path, node in timed_operators(c, ("conjunct", k)):
            top = path == ("conjunct", k)
            acts: tuple[Activation, ...] = ()
            if top:  # opened at 0; nested ones: where is not known
                iv = node.interval
                acts = (Activation(0, 0.0, (float(iv.lo), None if iv.hi is None else float(iv.hi)), False),)
            out.append(WindowOccurrence(path, node, c, 0 if top else 1, acts))
    return out


def timeline_end(ex: Execution) -> float:
    """The right end of the timeline: the replay's end or the last finite window end, whichever is later."""
    segs = ex.replay.segments
    ends = [s.end if s.end is not None else (float(s.result.t[-1]) if len(s.result.t) else s.start) for s in segs]
    for occ in timeline_occurrences(ex):
        ends += [a.window[1] for a in occ.activations if a.window[1] is not None]
    return max(ends + [1.0]) * 1.03


def timeline_figure(ex: Execution) -> Figure:
    """The run against every timed operator of the formula (``F G U X``, at any depth).

    Top row: the replayed steps (transitions dark, stays light, consecutive stays merged). One row
    per timed operator, nested ones indented under the operator that opens them: each activation's
    window is drawn where it lies in time, from the position that opened it (a tick joined to the
    window by a dotted line), with the time it was met (▼) or failed (✕); the tightest activation
    is drawn darkest and its slack written next to it.
    """
    m = ex.context.mission
    occs = timeline_occurrences(ex)
    end = timeline_end(ex)
    fig = Figure(figsize=(11, 2.6 + 0.55 * (len(occs) + 1)), layout="constrained")
    ax = fig.add_subplot()
    avoid = avoided_propositions(ex.formula)
    rows = ["replayed steps"] + [_text("    " * o.depth + o.text) for o in occs]
    # the replayed steps
    y = 0
    for start, stop, name, region, moved in _step_blocks(ex):
        bad = region is not None and bool(m.region(region).labels & avoid)
        colour = AVOID if bad else SAFE
        ax.barh(y, stop - start, left=start, height=0.6, color=colour, alpha=0.6 if moved else 0.2,
                edgecolor="white", lw=0.8)
        if (stop - start) > 0.05 * end:
            ax.text((start + stop) / 2, y, name, ha="center", va="center", fontsize=7, color="0.1")
    for s in ex.replay.segments:
        if s.end is None:
            stop = float(s.result.t[-1]) if len(s.result.t) else s.start
            ax.barh(y, max(stop - s.start, 0.01 * end), left=s.start, height=0.6, color="white", edgecolor=AVOID,
                    hatch="//")
            ax.text(stop, y - 0.42, _text(f"{s.source}→{s.target} failed: replay stopped"), ha="right",
                    fontsize=7, color=AVOID)
    used, broken = set(), False
    for y, occ in enumerate(occs, start=1):
        op = occ.operator
        used.add(op)
        colour = OPERATOR_COLOURS[op]
        tight = occ.tightest()
        many = len(occ.activations) > 6
        for a in occ.activations:
            lo, hi = a.window
            stop = end if hi is None else hi
            strong = a is tight
            bar = ax.barh(y, max(stop - lo, 0.004 * end), left=lo, height=0.5, color=colour,
                          alpha=(0.45 if strong else (0.08 if many else 0.2)), lw=0)
            bar.patches[0].set_gid(f"window {occ.text} opened at {a.opened_at:g}")
            if hi is None:
                ax.text(end, y, "→∞", ha="right", va="center", fontsize=7, color=colour)
            if lo > a.opened_at:
                ax.plot([a.opened_at, lo], [y, y], ls=":", color=colour, lw=0.9)
            ax.plot(a.opened_at, y, "|", color="0.15", ms=9 if strong else 6, mew=1.2)
            if a.met_at is not None:
                ax.plot(a.met_at, y - 0.08, "v", color=MET, ms=7 if strong else 4, zorder=4, gid=f"met {occ.text}")
            elif a.violated_at is not None:
                ax.plot(a.violated_at, y, "X", color=AVOID, ms=8, zorder=4, gid=f"failed {occ.text}")
            elif not a.satisfied and ex.realised is not None and hi is not None:
                ax.plot(hi, y, "X", color=AVOID, ms=8, zorder=4, gid=f"failed {occ.text}")
        if ex.realised is not None:  # where the run's positions meet (F U X) or break (G) the operator's argument
            for k, tau in _positions(ex.realised):
                wanted = occ.node.right if op == "U" else occ.node.arg
                if truth_at(wanted, ex.realised, k) != (op == "G"):
                    broken |= op == "G"
                    ax.plot(tau, y + 0.36, "." if op != "G" else "x", color=MET if op != "G" else AVOID,
                            ms=4, alpha=0.8)
        if tight is not None and ex.realised is not None:
            if tight.satisfied and tight.met_at is not None:
                note = f"met at {tight.met_at:.1f} s, slack {tight.slack:.2f} s"
                x = tight.met_at
            elif tight.satisfied:
                note = "held throughout" + ("" if tight.slack is None else f", slack {tight.slack:.2f} s")
                x = tight.opened_at
            else:
                when = tight.violated_at if tight.violated_at is not None else tight.window[1]
                note = "failed" + ("" if when is None else f" at {when:.1f} s")
                x = when if when is not None else tight.opened_at
            if len(occ.activations) > 1:
                note += f" (tightest of {len(occ.activations)}, opened at {tight.opened_at:.1f} s)"
            ax.annotate(note, (x, y), xytext=(4, 8), textcoords="offset points", fontsize=7, color="0.1",
                        path_effects=HALO, zorder=6)
    ax.set_yticks(range(len(rows)), rows, fontsize=8)
    ax.set_xlim(-0.01 * end, end)
    ax.set_ylim(len(rows) - 0.4, -0.6)  # the replayed steps on top
    ax.set_xlabel("t [s]")
    ax.grid(axis="x", alpha=0.3)
    verdict = "satisfied" if ex.satisfied else "violated"
    ax.set_title(_text(f"{m.name}: {format_formula(ex.formula)}  ({verdict})"), fontsize=9)
    handles: list[Artist] = [Patch(fc=SAFE, alpha=0.6, label="transition (→ target)"),
                             Patch(fc=SAFE, alpha=0.2, label="stay in a region")]
    if any(region is not None and m.region(region).labels & avoid for *_, region, _ in _step_blocks(ex)):
        handles.append(Patch(fc=AVOID, alpha=0.6, label="step into a region to avoid"))
    handles += [Patch(fc=OPERATOR_COLOURS[op], alpha=0.45, label=f"{op} window ({OPERATOR_WORDS[op]})")
                for op in "FGUX" if op in used]
    handles += [Line2D([], [], ls="none", marker="|", color="0.15", ms=8, mew=1.2, label="opened"),
                Line2D([], [], ls="none", marker="v", color=MET, ms=6, label="met"),
                Line2D([], [], ls="none", marker="X", color=AVOID, ms=7, label="failed"),
                Line2D([], [], ls="none", marker=".", color=MET, ms=5,
                       label="a position of the run meeting the goal\n(F, X: the argument; U: the right side)")]
    if broken:
        handles.append(Line2D([], [], ls="none", marker="x", color=AVOID, ms=4,
                              label="a position where a G's argument fails"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5), fontsize=8, frameon=False)
    return fig


def _positions(run) -> list:
    """``(index, time)`` of every distinct position of a lasso run: the prefix and one turn of the cycle."""
    return [(k, float(run.position(k)[1])) for k in range(len(run.prefix) + len(run.cycle))]


def _step_blocks(ex: Execution) -> list:
    """``(start, stop, name, target, moved)`` of each completed step, consecutive stays merged."""
    blocks: list[tuple[float, float, None, str, bool, int]] = []
    for s in ex.replay.segments:
        if s.end is None:
            continue
        moved = s.source != s.target
        if blocks and not moved and not blocks[-1][4] and blocks[-1][3] == s.target:
            b = blocks[-1]
            blocks[-1] = (b[0], s.end, b[2], b[3], False, b[5] + 1)
        else:
            blocks.append((s.start, s.end, None, s.target, moved, 1))
    out = []
    for start, stop, _, region, moved, count in blocks:
        name = f"→{region}" if moved else f"stay {region}" + (f" ×{count}" if count > 1 else "")
        out.append((start, stop, _text(name), region, moved))
    return out


def trials_figure(ex: Execution) -> Figure:
    """Monte Carlo: per trial, the largest tube measure (at most 1 inside the tube) and the least
    clearance to the regions to avoid, by kind of disturbance; failed trials crossed."""
    rows = ex.trials
    fig = Figure(figsize=(10, 4.4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    kinds = sorted({r["kind"] for r in rows})
    markers = "osD^v<>p"
    for k, kind in enumerate(kinds):
        mine = [r for r in rows if r["kind"] == kind]
        for ax, key in ((ax1, "tube_ratio"), (ax2, "least_avoided_clearance")):
            pts = [(r["trial"], r[key]) for r in mine if r[key] is not None]
            if pts:
                ax.plot(*zip(*pts), markers[k % len(markers)], ls="none", ms=6, label=_text(kind),
                        color=f"C{k}")
            bad = [(r["trial"], r[key]) for r in mine if r[key] is not None and not r["satisfied"]]
            if bad:
                ax.plot(*zip(*bad), "x", color=AVOID, ms=10, mew=2)
    summary = ex.report.get("trials") or {}
    ax1.axhline(1.0, color=AVOID, ls=":", lw=1, label="tube boundary")
    ax1.set_ylim(0, max([1.1] + [r["tube_ratio"] * 1.1 for r in rows if r["tube_ratio"] is not None]))
    ax1.set_ylabel(_text(summary.get("tube_measure", "tube measure")))
    ax1.set_title("largest tube measure of each trial", fontsize=9)
    ax2.axhline(0.0, color=AVOID, ls=":", lw=1, label="touching")
    ax2.set_ylabel("least clearance to regions to avoid [m]")
    ax2.set_title("least clearance of each trial", fontsize=9)
    for ax in (ax1, ax2):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("trial")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    if summary:
        fig.suptitle(f"{summary['satisfied']}/{summary['count']} trials satisfied (seed {summary['seed']}); "
                     "a cross marks a violated trial", fontsize=10)
    return fig


FIGURES = {
    "workspace": workspace_figure,
    "errors": errors_figure,
    "velocities": velocities_figure,
    "inputs": inputs_figure,
    "tube": tube_zoom_figure,
    "timeline": timeline_figure,
    "position": position_figure,
    "trials": trials_figure,
}
#: The figures drawn in the plane of the first two position coordinates.
PLANE_FIGURES = ("workspace", "tube")
#: The figures drawn only for a one-coordinate position.
LINE_FIGURES = ("position",)
#: The figures drawn only when there are Monte Carlo trials.
TRIAL_FIGURES = ("trials",)
#: What each figure shows, for the report's list of figures: ``(kind, caption)``.
FIGURE_KINDS = {
    "workspace": ("plane", "the workspace, the regions, the tube along the whole path, the real and nominal paths"),
    "errors": ("time-series", "position errors to the current target, real and nominal"),
    "velocities": ("time-series", "velocities, real and nominal, with their bounds and tightened bounds"),
    "inputs": ("time-series", "inputs applied and nominal inputs, with their bounds and tightened bounds"),
    "tube": ("plane+time-series", "a zoom on the tube where the real robot strays furthest, and the deviation "
                                  "over time"),
    "timeline": ("timeline", "the replayed steps against every timed operator of the formula"),
    "position": ("time-series", "the position over time against the regions"),
    "trials": ("monte-carlo", "the Monte Carlo trials: tube measure and clearance per trial"),
}


def drawn_figures(ex: Execution) -> list:
    """The names of the figures that apply to ``ex``, in the order they are written."""
    n = ex.context.mission.n
    return [name for name in FIGURES
            if not (name in PLANE_FIGURES and n < 2) and not (name in LINE_FIGURES and n != 1)
            and not (name in TRIAL_FIGURES and not ex.trials)]


def figure_span(ex: Execution, name: str) -> Optional[list]:
    """The time span ``[first, last]`` (s) that figure ``name`` covers, or None for one without time."""
    kind = FIGURE_KINDS[name][0]
    if kind == "monte-carlo":
        return None
    if kind == "timeline":
        return [0.0, round(timeline_end(ex), 6)]
    return [round(x, 6) for x in _span(ex)]


def figure_entry(ex: Execution, name: str, path) -> dict:
    """The report's entry for figure ``name`` written at ``path``: ``name``, ``path``, ``kind``,
    ``span`` and ``caption``."""
    kind, caption = FIGURE_KINDS[name]
    return {"name": name, "path": None if path is None else str(path), "kind": kind, "span": figure_span(ex, name),
            "caption": caption}


def save_figures(ex: Execution, folder, fmt: str = "png", on_error=None) -> list:
    """Write every figure as ``<folder>/<name>.<fmt>``; return the paths written.

    With a one-coordinate position there is no plane: the ``PLANE_FIGURES`` are not written; the
    ``TRIAL_FIGURES`` only with Monte Carlo trials (:func:`drawn_figures`).
    Each file is written as :func:`tubeplan.formats.open_output` writes (a temporary file of
    its own, then renamed; a device in place). Without ``on_error`` the first figure that cannot be
    drawn or written raises; with it, ``on_error(message)`` is called instead and the others are
    still written (a figure is a by-product: it must not cost the report).
    """
    folder = Path(folder)

    def failed(message: str, error: OutputError):
        if on_error is None:
            raise error
        log.debug(message, exc_info=True)
        on_error(message)

    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        message = f"figures not written: cannot create the folder {folder}: {exc.strerror or exc}"
        failed(message, OutputError(f"cannot create the figures folder {folder}: {exc.strerror or exc}"))
        return []
    paths = []
    for name in drawn_figures(ex):
        make = FIGURES[name]
        path = folder / f"{name}.{fmt}"
        try:
            fig = make(ex)
            with open_output(path, binary=True) as fh:
                fig.savefig(fh, dpi=130, format=fmt)
        except OutputError as exc:
            failed(f"figure {name} not written: {exc}", exc)
            continue
        except Exception as exc:  # matplotlib refusing to draw something: that figure is lost, not the rest
            failed(f"figure {name} not drawn: {type(exc).__name__}: {exc}",
                   OutputError(f"{path}: cannot draw the figure: {type(exc).__name__}: {exc}"))
            continue
        paths.append(path)
    return paths
