"""The figures of an execution: the paper's Figs. 3-7 and a timeline against the formula's windows.

Every function takes an :class:`tubeplan.stages.execute.Execution` and returns a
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
from matplotlib.font_manager import FontProperties
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle
from matplotlib.textpath import text_to_path
from matplotlib.ticker import MaxNLocator

from tubeplan.core.errors import OutputError
from tubeplan.logic.evaluator import truth_at
from tubeplan.logic.timing import robustness_text
from tubeplan.logic.windows import unopened_windows, window_activations
from tubeplan.core.outputs import open_output
from tubeplan.model.mitl import avoided_propositions, format_formula
from tubeplan.stages.execute import Execution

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


def _visits(ex: Execution) -> dict:
    """Per region id, the ``(arrived, left)`` times of the plan's visits: a transition's arrival,
    lengthened by the stays that follow it (a stay at the start counts from its first time)."""
    visits: dict = {}
    here = None
    for seg in ex.replay.segments:
        if seg.end is None:  # the replay stopped in this step
            break
        if seg.source == seg.target and here == seg.source:
            arrived, _ = visits[here][-1]
            visits[here][-1] = (arrived, seg.end)
        elif seg.source == seg.target:
            here = seg.source
            visits.setdefault(here, []).append((seg.start, seg.end))
        else:
            here = seg.target
            visits.setdefault(here, []).append((seg.end, seg.end))
    return visits


def _visit_text(visits: list) -> str:
    """``t = 3.9, 10.7–31.7 s``: an arrival where the plan moves on, a span where it stays."""
    items = [f"{a:.1f}" if b - a < 0.05 else f"{a:.1f}–{b:.1f}" for a, b in visits[:3]]
    return "t = " + ", ".join(items) + (" …" if len(visits) > 3 else "") + " s"


def _draw_regions(ax, ex: Execution, label_times: bool = True) -> bool:
    """The regions (avoided ones red), each named above the paths with a white halo, and below it
    the times the plan is there (an arrival, or the span of a stay). Whether a stay was written."""
    m = ex.context.mission
    avoid = avoided_propositions(ex.formula)
    visits = _visits(ex) if label_times else {}
    for g in m.regions:
        bad = bool(g.labels & avoid)
        colour = AVOID if bad else SAFE
        ax.add_patch(Circle(g.center[:2], g.radius, facecolor=colour, alpha=0.22, edgecolor=colour, lw=1.2,
                            zorder=1))
        extra = sorted(g.labels - {g.id})
        name = g.id + (f"\n{{{','.join(extra)}}}" if extra else "")
        ax.text(g.center[0], g.center[1] + 0.45 * g.radius, _text(name), ha="center", va="center", fontsize=7.5,
                color="0.1", zorder=8, path_effects=HALO)
        if g.id in visits:
            ax.text(g.center[0], g.center[1] - g.radius - 0.08, _visit_text(visits[g.id]), ha="center", va="top",
                    fontsize=7, color="0.1", zorder=8, path_effects=HALO, gid=f"visits {g.id}")
    return any(b - a >= 0.05 for v in visits.values() for a, b in v)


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


#: The tube's radius, in points on the figure, below which its band hardly shows round the real path
#: (1.4 pt wide): the workspace figure then zooms on a piece of the path in an inset.
TUBE_VISIBLE_PT = 2.5
#: The workspace axes' width (in) for a square workspace, and the inset's side (in).
WORKSPACE_WIDTH, INSET_SIDE = 6.2, 2.6


def _zoom_point(nominal_xy: np.ndarray, ex: Execution) -> np.ndarray:
    """Where to zoom on the path: halfway along the longest transition (the whole path if none)."""
    t = ex.replay.trajectory()[0]
    best, where = -1.0, nominal_xy[len(nominal_xy) // 2]
    for seg in ex.replay.segments:
        if seg.source == seg.target or not len(seg.result.t):
            continue
        inside = (t >= seg.result.t[0] - 1e-9) & (t <= seg.result.t[-1] + 1e-9)
        piece = nominal_xy[inside]
        if len(piece) < 2:
            continue
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(piece, axis=0), axis=1))])
        if s[-1] > best:
            best = s[-1]
            where = np.array([np.interp(s[-1] / 2, s, piece[:, k]) for k in range(2)])
    return where


def _points_per_metre(fig: Figure, ax) -> float:
    """The scale of ``ax`` in points of the figure per data unit, once the figure is laid out."""
    fig.draw_without_rendering()
    x0, x1 = ax.get_xlim()
    return ax.bbox.width * 72 / fig.dpi / abs(x1 - x0)


def _tube_inset(ins, ax, ex: Execution, real: np.ndarray, nominal: np.ndarray, e: float) -> None:
    """Zoom, in ``ins``, on a piece of the path of ``ax``, at a scale where the tube shows; the piece
    is marked on ``ax`` and joined to the zoom."""
    centre = _zoom_point(nominal[:, :2], ex)
    half = 4 * e
    near = np.flatnonzero(np.all(np.abs(nominal[:, :2] - centre) <= half + e, axis=1))
    if len(near):
        band = _tube_band(nominal[near.min():near.max() + 1, :2], e, zorder=1)
        if band is not None:
            ins.add_collection(band)
    ins.plot(real[:, 0], real[:, 1], color=REAL, lw=1.4, zorder=3, solid_capstyle="round")
    ins.plot(nominal[:, 0], nominal[:, 1], color=NOMINAL, lw=0.6, zorder=4)
    ins.set_xlim(centre[0] - half, centre[0] + half)
    ins.set_ylim(centre[1] - half, centre[1] + half)
    ins.set_aspect("equal")
    ins.set_anchor("S")
    for axis in (ins.xaxis, ins.yaxis):
        axis.set_major_locator(MaxNLocator(3))
    ins.tick_params(labelsize=6.5)
    ins.set_title(f"zoom on the path: the tube,\nradius {e:.3g} m", fontsize=8)
    ax.indicate_inset_zoom(ins, edgecolor="0.4", lw=0.7)
    ax.plot(*centre, "s", ms=7, mfc="none", mec="0.2", mew=0.9, zorder=6)


def _workspace_axes(ex: Execution, inset: bool) -> tuple:
    """``(figure, axes, inset axes or None, whether a stay is written)``: the workspace with its
    regions, sized to the workspace's shape, with room for an inset at the right."""
    m = ex.context.mission
    lo, hi = m.workspace.lower, m.workspace.upper
    dx, dy = hi[0] - lo[0] + 0.4, hi[1] - lo[1] + 0.4
    width = min(WORKSPACE_WIDTH, WORKSPACE_WIDTH * dx / dy)
    fig = Figure(figsize=(width + 1.0 + (INSET_SIDE + 0.6 if inset else 0.0), width * dy / dx + 2.0),
                 layout="constrained")
    if inset:
        grid = fig.add_gridspec(1, 2, width_ratios=[width, INSET_SIDE])
        ax, ins = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1])
    else:
        ax, ins = fig.add_subplot(), None
    ax.add_patch(Rectangle(lo[:2], hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="black", lw=1.5, zorder=0))
    stays = _draw_regions(ax, ex)
    ax.set_xlim(lo[0] - 0.2, hi[0] + 0.2)
    ax.set_ylim(lo[1] - 0.2, hi[1] + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    verdict = "satisfied" if ex.satisfied else "violated"
    ax.set_title(_text(f"{m.name}: {format_formula(ex.formula)}  ({verdict})"), fontsize=9)
    return fig, ax, ins, stays


def workspace_figure(ex: Execution) -> Figure:
    """Fig. 3: workspace, regions (blue, avoided red), the tube along the whole path (grey), the real
    path (orange) and the nominal one (thin black, on top), and below each region the times the plan
    is there. When the tube is too thin to show at the workspace's scale (its radius under
    ``TUBE_VISIBLE_PT`` points), an inset at the right zooms on a piece of the path."""
    t, real, nominal, _ = ex.replay.trajectory()
    e = ex.context.tube.e_radius
    fig, ax, ins, stays = _workspace_axes(ex, inset=False)
    thin = False
    if len(t) and e > 0 and math.isfinite(e):
        # the band's radius in points, laid out with a legend of about the size of the real one
        fig.legend(handles=[Line2D([], [], label="\n\n")], loc="outside lower center", fontsize=8)
        thin = e * _points_per_metre(fig, ax) < TUBE_VISIBLE_PT
        fig, ax, ins, stays = _workspace_axes(ex, inset=thin)
    handles: list[Artist] = [Patch(fc=SAFE, ec=SAFE, alpha=0.3, label="region"),
                             Patch(fc=AVOID, ec=AVOID, alpha=0.3, label="region to avoid")]
    if len(t):
        band = _tube_band(nominal[:, :2], e)
        if band is not None:
            ax.add_collection(band)
            how = "too thin to see at this scale:\nsee the zoom at the right" if thin else "to scale"
            handles.append(Patch(fc=TUBE, label=f"tube, radius {e:.3g} m\n({how})"))
        if ins is not None:
            _tube_inset(ins, ax, ex, real, nominal, e)
        real_line, = ax.plot(real[:, 0], real[:, 1], color=REAL, lw=1.4, zorder=3,
                             solid_capstyle="round", label="real $\\chi(t)$")
        nom_line, = ax.plot(nominal[:, 0], nominal[:, 1], color=NOMINAL, lw=0.6, zorder=4,
                            label="nominal $\\bar\\chi(t)$\n(thin, on top)")
        start, = ax.plot(*real[0, :2], "o", color=REAL, mec="black", mew=0.8, ms=6, zorder=5, label="start")
        handles += [real_line, nom_line, start]
        if ex.replay.failure:
            stop, = ax.plot(*real[-1, :2], "X", color=AVOID, mec="black", ms=8, zorder=5, label="replay stopped")
            handles.append(stop)
    handles.append(Line2D([], [], ls="none", label="t = a s: the plan arrives at a, moves on"
                          + ("\nt = a–b s: it stays from a to b" if stays else "")))
    fig.legend(handles=handles, loc="outside lower center", ncol=4 if ins is not None else 3, fontsize=8,
               frameon=False)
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


#: The font size of the step names above the time axes, and the height of a row of them (points).
STEP_FONT, STEP_ROW = 6.5, 8.5


def _text_width(text: str, size: float) -> float:
    """The width of ``text`` drawn at ``size`` points, in points."""
    return text_to_path.get_text_width_height_descent(text, FontProperties(size=size), ismath=False)[0]


def _axes_width_pt(ax) -> float:
    """The width of ``ax`` in points once its figure is laid out."""
    ax.get_figure().draw_without_rendering()
    return ax.bbox.width * 72 / ax.get_figure().dpi


def _label_rows(items: list, lo: float, hi: float, width_pt: float, size: float, gap: float = 5.0) -> list:
    """Place labels over a time axis ``[lo, hi]`` drawn ``width_pt`` points wide: ``items`` are
    ``(centre, text)``; returns ``(x, row)`` for each, ``x`` the centre kept within the axis and ``row``
    the lowest row (0 nearest the axis) where the label overlaps no other one."""
    per_pt = (hi - lo) / max(width_pt, 1.0)
    rows: list[list[tuple[float, float]]] = []
    out = []
    for centre, text in items:
        half = (_text_width(text, size) + gap) / 2 * per_pt
        x = min(max(centre, lo + half), hi - half) if hi - lo > 2 * half else (lo + hi) / 2
        a, b = x - half, x + half
        for k, row in enumerate(rows):
            if all(b <= c or a >= d for c, d in row):
                row.append((a, b))
                out.append((x, k))
                break
        else:
            rows.append([(a, b)])
            out.append((x, len(rows) - 1))
    return out


def _mark_steps(axes, ex: Execution) -> int:
    """A thin line where each replayed step begins, and every step's name above the first axes
    (over the middle of the step; in a higher row where it would overlap a neighbour's); the time
    axis spans the whole replay, exactly. Returns the number of rows of names."""
    lo, hi = _span(ex)
    for ax in axes:
        ax.set_xlim(lo, hi)
    groups = _step_groups(ex)
    if not groups:
        return 0
    top = axes[0]
    for start, _stop, _name in groups:
        for ax in axes:
            ax.axvline(start, color="0.6", lw=0.6, ls="-", zorder=0)
    placed = _label_rows([((a + b) / 2, name) for a, b, name in groups], lo, hi, _axes_width_pt(top), STEP_FONT)
    for (_, _, name), (x, row) in zip(groups, placed):
        top.annotate(name, (x, 1.0), xycoords=top.get_xaxis_transform(), xytext=(0, 2 + STEP_ROW * row),
                     textcoords="offset points", ha="center", va="bottom", fontsize=STEP_FONT, color="0.25",
                     annotation_clip=False, gid="step name")
    return 1 + max(row for _, row in placed)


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
    from tubeplan.control.tube import tightened_sets

    return tightened_sets(ex.context.mission, ex.context.tube)


BOUND = Line2D([], [], color=AVOID, lw=1, ls=":", label="bound")


def _legend_below(fig, handles: list) -> None:
    """One legend for every axes of ``fig``, below them, where it hides no data."""
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)


def errors_figure(ex: Execution) -> Figure:
    """Fig. 4: position errors to the current target, real and nominal, over the whole replay."""
    fig = Figure(figsize=(9, 5), layout="constrained")
    n = ex.context.mission.n
    axes = _segment_axes(fig, "position errors to the current target", [f"$e_{i + 1}$ [m]" for i in range(n)])
    t, real, nominal, _, _, centres = _series(ex)
    if len(t):
        for i, ax in enumerate(axes):
            ax.plot(t, real[:, i] - centres[:, i], color=REAL, lw=1.2, label="real $e_i$")
            ax.plot(t, nominal[:, i] - centres[:, i], "--", color=NOMINAL, lw=1, label="nominal $\\bar e_i$")
        _legend_below(fig, axes[0].get_lines()[:2])
        _mark_steps(axes, ex)
    return fig


def velocities_figure(ex: Execution) -> Figure:
    """Fig. 5: velocities, real and nominal, with their bounds and tightened bounds, over the whole replay."""
    m = ex.context.mission
    fig = Figure(figsize=(9, 5), layout="constrained")
    axes = _segment_axes(fig, "velocities, real and nominal, against their bounds",
                         [f"$v_{i + 1}$ [m/s]" for i in range(m.n)])
    t, real, nominal, _, _, _ = _series(ex)
    if len(t):
        tight = _tight(ex)
        for i, ax in enumerate(axes):
            ax.plot(t, real[:, m.n + i], color=REAL, lw=1.2, label="real")
            ax.plot(t, nominal[:, m.n + i], "--", color=NOMINAL, lw=1, label="nominal")
            _two_bounds(ax, np.concatenate([real[:, m.n + i], nominal[:, m.n + i]]), m.velocity, tight.velocity, i,
                        "velocity")
        _legend_below(fig, [*axes[0].get_lines()[:2], BOUND,
                            Line2D([], [], color="0.4", lw=1, ls="-.", label="tightened bound (nominal velocity)")])
        _mark_steps(axes, ex)
    return fig


def inputs_figure(ex: Execution) -> Figure:
    """Fig. 6: inputs applied to the real robot and nominal inputs, with both bounds, over the whole replay."""
    m = ex.context.mission
    fig = Figure(figsize=(9, 5), layout="constrained")
    axes = _segment_axes(fig, "inputs, applied and nominal, against their bounds", [f"$u_{i + 1}$" for i in range(m.n)])
    t, _, _, inputs, nominal_inputs, _ = _series(ex)
    if len(inputs):
        tight = _tight(ex)
        tt = t[:-1]
        for i, ax in enumerate(axes):
            ax.step(tt, inputs[:, i], where="post", color=REAL, lw=1.1, label="applied $u = \\bar u + \\kappa$")
            if len(nominal_inputs) == len(tt):
                ax.step(tt, nominal_inputs[:, i], where="post", color=NOMINAL, ls="--", lw=1,
                        label="nominal $\\bar u$")
            data = np.concatenate([inputs[:, i], nominal_inputs[:, i]]) if len(nominal_inputs) else inputs[:, i]
            _two_bounds(ax, data, m.input, tight.input, i, "input")
        _legend_below(fig, [*axes[0].get_lines()[:2], BOUND,
                            Line2D([], [], color="0.4", lw=1, ls="-.", label="tightened bound (nominal input)")])
        _mark_steps(axes, ex)
    return fig


def tube_zoom_figure(ex: Execution) -> Figure:
    """Fig. 7: a zoom on the tube where the real robot strays furthest over the whole replay, and the
    deviation over time."""
    fig = Figure(figsize=(11, 5), layout="constrained")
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
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(MaxNLocator(5))
        # the legends below the axes, where they hide neither the band nor the curves
        ax.legend(fontsize=8, handles=[Patch(fc=TUBE, label=f"tube, radius {e:.3g} m"), *ax.get_lines()[:2]],
                  loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, frameon=False)
        where = f"{_step_name(seg)}, " if seg is not None else ""
        ax.set_title(f"largest deviation of the mission: {where}t = {t[worst]:.1f} s", fontsize=9)
        ax2.plot(t, dev, color=REAL, lw=1.1, label="$\\|\\chi - \\bar\\chi\\|$")
        ax2.axhline(e, color=AVOID, ls=":", label=f"tube radius {e:.3g} m")
        ax2.plot(t[worst], dev[worst], "o", color=REAL, ms=4, label="largest")
        ax2.set_xlabel("t [s]")
        ax2.set_xlim(*_span(ex))
        ax2.set_ylabel("deviation [m]")
        ax2.set_ylim(0, max(e, float(dev.max())) * 1.15)
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, frameon=False)
        rows = _mark_steps([ax2], ex)
        ax2.set_title("real vs nominal position over the whole replay", fontsize=9, pad=6 + STEP_ROW * rows)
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
        ax.text(1.005, g.center[0], _text(g.id), transform=ax.get_yaxis_transform(), va="center", ha="left",
                fontsize=7, color="0.2", clip_on=False)  # right of the axes, off the curves
    rows = 0
    ax.set_ylim(m.workspace.lower[0], m.workspace.upper[0])
    ax.set_xlabel("t [s]")
    ax.set_ylabel(_text(f"{m.dynamics.position[0]} [m]"))
    ax.grid(alpha=0.3)
    if len(t):
        e = ex.context.tube.e_radius
        ax.fill_between(t, nominal[:, 0] - e, nominal[:, 0] + e, color=TUBE, lw=0, label="tube")
        ax.plot(t, nominal[:, 0], "--", color=NOMINAL, lw=1, label="nominal $\\bar\\chi$")
        ax.plot(t, real[:, 0], color=REAL, lw=1.3, label="real $\\chi$")
        _legend_below(fig, ax.get_legend_handles_labels()[0])
        rows = _mark_steps([ax], ex)
    ax.set_title(_text(f"{m.name}: position over time (regions shaded)"), fontsize=9, pad=6 + STEP_ROW * rows)
    return fig


#: Colour of each timed operator's windows on the timeline.
OPERATOR_COLOURS = {"F": "tab:green", "G": "tab:purple", "U": "tab:olive", "X": "tab:brown"}
OPERATOR_WORDS = {"F": "eventually", "G": "always", "U": "until", "X": "next"}
MET = "darkgreen"


def timeline_occurrences(ex: Execution) -> list:
    """The timed operators of the formula with their activations on the realised run, as drawn on the
    timeline (:func:`tubeplan.logic.windows.window_activations`); without a realised run (a replay that
    stopped), the top-level ones opened at 0 with no verdict (:func:`tubeplan.logic.windows.unopened_windows`)."""
    if ex.realised is not None:
        return window_activations(ex.formula, ex.realised)
    return unopened_windows(ex.formula)


def timeline_end(ex: Execution) -> float:
    """The right end of the timeline: the replay's end or the last finite window end, whichever is later."""
    segs = ex.replay.segments
    ends = [s.end if s.end is not None else (float(s.result.t[-1]) if len(s.result.t) else s.start) for s in segs]
    for occ in timeline_occurrences(ex):
        ends += [a.window[1] for a in occ.activations if a.window[1] is not None]
    return max(ends + [1.0]) * 1.03


#: A timed operator's windows that overlap are stacked in up to this many lanes of its row;
#: beyond, they are drawn merged (their union, the tightest one on top).
MAX_LANES = 3


def _window_lanes(acts, end: float) -> list:
    """The lane of each activation's window: the first lane where it overlaps no other window."""
    stops: list[float] = []
    lanes = [0] * len(acts)
    for k in sorted(range(len(acts)), key=lambda k: acts[k].window[0]):
        lo, hi = acts[k].window
        stop = end if hi is None else hi
        lane = next((j for j, s in enumerate(stops) if lo >= s - 1e-9), None)
        if lane is None:
            lane = len(stops)
            stops.append(stop)
        stops[lane] = max(stop, lo + 0.004 * end)
        lanes[k] = lane
    return lanes


def _union(intervals: list) -> list:
    """The union of ``(lo, hi)`` intervals, as disjoint sorted intervals."""
    out: list[list[float]] = []
    for lo, hi in sorted(intervals):
        if out and lo <= out[-1][1] + 1e-9:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return [tuple(i) for i in out]


def _step_names(ax, ex: Execution, end: float) -> None:
    """The name of every replayed step on the top row of the timeline: inside its bar where it fits,
    else above the bar (in a higher row where it would overlap another name)."""
    width = _axes_width_pt(ax)
    per_pt = (end * 1.01) / max(width, 1.0)
    outside = []
    for start, stop, name, _region, _moved in _step_blocks(ex):
        if (stop - start) / per_pt >= _text_width(name, 7) + 6:
            ax.text((start + stop) / 2, 0, name, ha="center", va="center", fontsize=7, color="0.1", gid="step name")
        else:
            outside.append(((start + stop) / 2, name))
    if not outside:
        return
    placed = _label_rows(outside, -0.01 * end, end, width, STEP_FONT)
    rows = 1 + max(row for _, row in placed)
    # room above the bar for the rows of names
    lo, hi = ax.get_ylim()
    per_unit = ax.bbox.height * 72 / ax.get_figure().dpi / abs(lo - hi)
    ax.set_ylim(lo, min(hi, -0.3 - (4 + STEP_ROW * rows) / per_unit))
    for (_, name), (x, row) in zip(outside, placed):
        ax.annotate(name, (x, -0.3), xytext=(0, 2 + STEP_ROW * row), textcoords="offset points", ha="center",
                    va="bottom", fontsize=STEP_FONT, color="0.1", annotation_clip=False, gid="step name")


def timeline_figure(ex: Execution) -> Figure:
    """The run against every timed operator of the formula (``F G U X``, at any depth).

    Top row: the replayed steps (transitions dark, stays light, consecutive stays merged), each
    named. One row per timed operator, nested ones indented under the operator that opens them:
    each activation's window is drawn where it lies in time, from the position that opened it (a
    tick joined to the window by a dotted line), with the time it was met (▼) or failed (✕); the
    tightest activation is drawn darkest, and where it was met a bar shows the operator's time
    robustness (the report's ``time_robustness``, the least over its openings): how far earlier and
    later the arrival that met it, and every arrival after the opening with it, may move with the
    verdict kept, the per-leg amounts marked on it where smaller; both are written next to it.
    Windows that overlap are stacked in lanes of the row, or, beyond ``MAX_LANES``, drawn as their
    union.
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
    for start, stop, _name, region, moved in _step_blocks(ex):
        bad = region is not None and bool(m.region(region).labels & avoid)
        colour = AVOID if bad else SAFE
        ax.barh(y, stop - start, left=start, height=0.6, color=colour, alpha=0.6 if moved else 0.2,
                edgecolor="white", lw=0.8)
    for s in ex.replay.segments:
        if s.end is None:
            stop = float(s.result.t[-1]) if len(s.result.t) else s.start
            ax.barh(y, max(stop - s.start, 0.01 * end), left=s.start, height=0.6, color="white", edgecolor=AVOID,
                    hatch="//")
            ax.text(stop, y + 0.42, _text(f"{s.source}→{s.target} failed: replay stopped"), ha="right",
                    va="top", fontsize=7, color=AVOID)
    used, broken, notes = set(), False, []
    shown_shift: set = set()
    entries = _window_entries(ex, occs)
    for y, occ in enumerate(occs, start=1):
        op = occ.operator
        used.add(op)
        colour = OPERATOR_COLOURS[op]
        tight = occ.tightest()
        acts = list(occ.activations)
        lanes = _window_lanes(acts, end)
        count = 1 + max(lanes, default=0)
        merged = count > MAX_LANES
        if merged:  # the union of the windows, the tightest one drawn over it
            spans = _union([(a.window[0], end if a.window[1] is None else a.window[1]) for a in acts])
            for lo, stop in spans:
                bar = ax.barh(y, max(stop - lo, 0.004 * end), left=lo, height=0.5, color=colour, alpha=0.15, lw=0)
                bar.patches[0].set_gid(f"windows {occ.text} merged")
            shown = [tight] if tight is not None else []
        else:
            shown = acts
        height = 0.5 / (1 if merged else count)
        for k, a in enumerate(shown):
            lane = 0 if merged else lanes[k]
            yl = y - 0.25 + (lane + 0.5) * height
            lo, hi = a.window
            stop = end if hi is None else hi
            strong = a is tight
            gap = 0.86 if count > 1 and not merged else 1.0  # stacked lanes apart
            bar = ax.barh(yl, max(stop - lo, 0.004 * end), left=lo, height=height * gap, color=colour,
                          alpha=0.45 if strong else 0.2, lw=0)
            bar.patches[0].set_gid(f"window {occ.text} opened at {a.opened_at:g}")
            if lo > a.opened_at:
                ax.plot([a.opened_at, lo], [yl, yl], ls=":", color=colour, lw=0.9)
        if any(a.window[1] is None for a in acts):
            ax.text(end, y, "→∞", ha="right", va="center", fontsize=7, color=colour)
        drawn: set = set()
        for k, a in enumerate(acts):  # every opening, and where each was met or failed
            lane = 0 if merged else lanes[k]
            yl = y - 0.25 + (lane + 0.5) * height
            strong = a is tight
            small = count > 1 and not merged
            if ("opened", a.opened_at, yl) not in drawn:
                drawn.add(("opened", a.opened_at, yl))
                ax.plot(a.opened_at, yl, "|", color="0.15", ms=(9 if strong else 6) * (0.7 if small else 1), mew=1.2)
            if a.met_at is not None:
                if ("met", a.met_at, yl) not in drawn or strong:
                    drawn.add(("met", a.met_at, yl))
                    ax.plot(a.met_at, yl - 0.08 * height / 0.5, "v", color=MET,
                            ms=7 if strong else (3.5 if small else 5), zorder=5 if strong else 4, gid=f"met {occ.text}")
            elif a.violated_at is not None:
                ax.plot(a.violated_at, yl, "X", color=AVOID, ms=8, zorder=4, gid=f"failed {occ.text}")
            elif not a.satisfied and ex.realised is not None and a.window[1] is not None:
                ax.plot(a.window[1], yl, "X", color=AVOID, ms=8, zorder=4, gid=f"failed {occ.text}")
        if ex.realised is not None:  # where the run's positions meet (F U X) or break (G) the operator's argument
            for k, tau in _positions(ex.realised):
                wanted = occ.node.right if op == "U" else occ.node.arg
                if truth_at(wanted, ex.realised, k) != (op == "G"):
                    broken |= op == "G"
                    ax.plot(tau, y + 0.36, "." if op != "G" else "x", color=MET if op != "G" else AVOID,
                            ms=4, alpha=0.8)
        if tight is not None and ex.realised is not None:
            entry = entries.get(occ.path, {})
            uniform, per_leg = entry.get("time_robustness"), entry.get("time_robustness_per_leg")
            if tight.satisfied and tight.met_at is not None:
                note = f"met at {tight.met_at:.1f} s"
                x = tight.met_at
                lane = 0 if merged else lanes[acts.index(tight)]
                shown_shift |= _shift_bar(ax, tight.met_at, y - 0.25 + (lane + 0.8) * height, uniform, per_leg, end)
            elif tight.satisfied:
                note = "held throughout"
                x = tight.opened_at
            else:
                when = tight.violated_at if tight.violated_at is not None else tight.window[1]
                note = "failed" + ("" if when is None else f" at {when:.1f} s")
                x = when if when is not None else tight.opened_at
            if uniform is not None:
                note += "; " + robustness_text(entry.get("satisfied") is not False, uniform, per_leg,
                                               same_per_leg=False)
            if merged:
                note += f" ({len(acts)} overlapping windows drawn as one; the tightest, opened at " \
                        f"{tight.opened_at:.1f} s, darker)"
            elif len(acts) > 1:
                note += f" (tightest of {len(acts)}, opened at {tight.opened_at:.1f} s)"
            notes.append((note, x, y - 0.25))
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
    if shown_shift:
        handles.append(Line2D([], [], color=SHIFT, lw=1.4, marker="|", ms=6, mew=1.4,
                              label="time robustness: how far the met arrival, and every\n"
                                    "later one with it, may move with the verdict kept"))
    if "unbounded" in shown_shift:
        handles.append(Line2D([], [], color=SHIFT, lw=1.2, ls=(0, (2, 1.5)), marker=">", ms=4,
                              label="no amount changes the verdict"))
    if "per leg" in shown_shift:
        handles.append(Line2D([], [], ls="none", marker="D", color=SHIFT, mfc="white", ms=4.5, mew=1.2,
                              label="the same with each leg late (or early)\non its own, the delays added up"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5), fontsize=8, frameon=False)
    width = _axes_width_pt(ax)
    for text, at, top in notes:
        _note(ax, text, at, top, end, width)
    _step_names(ax, ex, end)
    return fig


#: The colour of the time robustness bars on the timeline.
SHIFT = "0.15"


def _window_entries(ex: Execution, occs: list) -> dict:
    """The report's ``margins.windows`` entry of each timed operator drawn, by its path in the formula
    (the entries are in the same order as :func:`timeline_occurrences`)."""
    windows = (ex.report.get("margins") or {}).get("windows") or []
    if len(windows) != len(occs):
        return {}
    return {occ.path: w for occ, w in zip(occs, windows)}


def _seconds(value) -> float:
    return math.inf if value == "inf" else float(value)


def _shift_bar(ax, x: float, y: float, uniform: Optional[dict], per_leg: Optional[dict], end: float) -> set:
    """A time robustness drawn at the arrival ``x`` that met a window: a bar from how far earlier to how
    far later it (and every arrival after the opening with it) may move, capped (an arrowhead at the
    axes' edge where it runs past them); a side that no amount changes (``inf``) as a short dashed
    arrow; the per-leg amounts, where smaller, as diamonds on it. Returns what it drew: ``"bar"``,
    ``"unbounded"``, ``"per leg"``."""
    if uniform is None:
        return set()
    drawn = {"bar"}
    lo_edge, hi_edge = -0.01 * end, end
    stub = 0.035 * end  # the length of an unbounded side's arrow
    for key, sign in (("left", -1), ("right", 1)):
        amount = _seconds(uniform[key])
        if math.isinf(amount):
            drawn.add("unbounded")
            tip = min(max(x + sign * stub, lo_edge), hi_edge)
            ax.plot([x, tip], [y, y], color=SHIFT, lw=1.2, ls=(0, (2, 1.5)), zorder=5, gid="time robustness")
            ax.plot(tip, y, "<" if sign < 0 else ">", color=SHIFT, ms=4, zorder=5)
        else:
            tip = x + sign * amount
            ax.plot([x, min(max(tip, lo_edge), hi_edge)], [y, y], color=SHIFT, lw=1.4, solid_capstyle="butt",
                    zorder=5, gid="time robustness")
            if lo_edge <= tip <= hi_edge:
                ax.plot(tip, y, "|", color=SHIFT, ms=6, mew=1.4, zorder=5)
            else:  # beyond the axes: an arrowhead at their edge, the amount is in the note
                ax.plot(hi_edge if sign > 0 else lo_edge, y, ">" if sign > 0 else "<", color=SHIFT, ms=4.5,
                        zorder=5)
        if per_leg is not None:
            leg = _seconds(per_leg[key])
            if leg < amount and lo_edge <= x + sign * leg <= hi_edge:
                drawn.add("per leg")
                ax.plot(x + sign * leg, y, "D", color=SHIFT, mfc="white", ms=4.5, mew=1.2, zorder=6,
                        gid="time robustness per leg")
    return drawn


def _note(ax, text: str, x: float, y: float, end: float, width_pt: float) -> None:
    """``text`` above a row at ``x``, ending at the axes' right end where it would run past it (the axes
    ``width_pt`` points wide)."""
    room = (end - x) / (end * 1.01) * width_pt - 6
    if _text_width(text, 7) > room:
        ax.annotate(text, (end, y), xytext=(-2, 1), textcoords="offset points", fontsize=7, color="0.1",
                    ha="right", va="bottom", path_effects=HALO, zorder=6)
    else:
        ax.annotate(text, (x, y), xytext=(4, 1), textcoords="offset points", fontsize=7, color="0.1",
                    va="bottom", path_effects=HALO, zorder=6)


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


#: The colours of the kinds of disturbance on the trials figure: no red, which crosses a violated trial.
KIND_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:cyan", "tab:olive")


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
                        color=KIND_COLOURS[k % len(KIND_COLOURS)])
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
    "timeline": ("timeline", "the replayed steps against every timed operator of the formula, with the time "
                             "robustness of each window met"),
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
    Each file is written as :func:`tubeplan.core.outputs.open_output` writes (a temporary file of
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
