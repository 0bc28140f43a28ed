"""The figures in the plane of the first two position coordinates: the workspace, and a zoom on the tube.

The paper's Fig. 3 (the workspace, the regions, the tube along the whole path, the real and
nominal paths) and Fig. 7 (where the real robot strays furthest from the nominal, and the
deviation over the whole replay). A one-coordinate position has no plane: they are not drawn.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
from matplotlib.artist import Artist
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle
from matplotlib.ticker import MaxNLocator

from tubeplan.model.mitl import avoided_propositions, format_formula
from tubeplan.report.style import (
    AVOID,
    HALO,
    NOMINAL,
    REAL,
    SAFE,
    STEP_ROW,
    TUBE,
    mark_steps,
    replay_span,
    step_name,
    user_text,
)
from tubeplan.stages.execute import Execution

__all__ = ["workspace_figure", "tube_zoom_figure", "TUBE_VISIBLE_PT"]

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
        ax.text(g.center[0], g.center[1] + 0.45 * g.radius, user_text(name), ha="center", va="center", fontsize=7.5,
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
    ax.set_title(user_text(f"{m.name}: {format_formula(ex.formula)}  ({verdict})"), fontsize=9)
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


def tube_zoom_figure(ex: Execution) -> Figure:
    """Fig. 7: a zoom on the tube where the real robot strays furthest over the whole replay, and the
    deviation over time."""
    fig = Figure(figsize=(11, 5), layout="constrained")
    ax, ax2 = fig.subplots(1, 2, width_ratios=[1, 1.5])
    e = ex.context.tube.e_radius
    t, real, nominal, _ = ex.replay.trajectory()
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
        where = f"{step_name(seg)}, " if seg is not None else ""
        ax.set_title(f"largest deviation of the mission: {where}t = {t[worst]:.1f} s", fontsize=9)
        ax2.plot(t, dev, color=REAL, lw=1.1, label="$\\|\\chi - \\bar\\chi\\|$")
        ax2.axhline(e, color=AVOID, ls=":", label=f"tube radius {e:.3g} m")
        ax2.plot(t[worst], dev[worst], "o", color=REAL, ms=4, label="largest")
        ax2.set_xlabel("t [s]")
        ax2.set_xlim(*replay_span(ex))
        ax2.set_ylabel("deviation [m]")
        ax2.set_ylim(0, max(e, float(dev.max())) * 1.15)
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, frameon=False)
        rows = mark_steps([ax2], ex)
        ax2.set_title("real vs nominal position over the whole replay", fontsize=9, pad=6 + STEP_ROW * rows)
    return fig
