"""The figures of an execution: the paper's Figs. 3-7 and a timeline against the formula's windows.

Every function takes an :class:`tubeplan.execute.Execution` and returns a
:class:`matplotlib.figure.Figure` built without pyplot (no global state, nothing shown);
:func:`save_figures` writes them all. The plane figures (``PLANE_FIGURES``) draw the first two
position coordinates, and are left out when the position has only one.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from tubeplan.errors import OutputError
from tubeplan.execute import Execution, avoided_propositions
from tubeplan.formats import open_output
from tubeplan.mitl import Always, Eventually, conjuncts, format_formula, propositions

__all__ = [
    "workspace_figure",
    "errors_figure",
    "velocities_figure",
    "inputs_figure",
    "tube_zoom_figure",
    "timeline_figure",
    "save_figures",
    "FIGURES",
    "PLANE_FIGURES",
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


def _pair(seg) -> str:
    return _text(f"{seg.source} → {seg.target}")


def _first_transition(ex: Execution):
    for seg in ex.replay.segments:
        if seg.source != seg.target:
            return seg
    return ex.replay.segments[0] if ex.replay.segments else None


def _draw_regions(ax, ex: Execution, label_times: bool = True):
    m = ex.context.mission
    avoid = avoided_propositions(ex.formula)
    arrivals: dict = {}
    for seg in ex.replay.segments:
        if seg.end is not None and seg.source != seg.target:
            arrivals.setdefault(seg.target, []).append(seg.end)
    for g in m.regions:
        bad = bool(g.labels & avoid)
        colour = AVOID if bad else SAFE
        ax.add_patch(Circle(g.center[:2], g.radius, facecolor=colour, alpha=0.25, edgecolor=colour, lw=1.2))
        extra = sorted(g.labels - {g.id})
        name = g.id + (f"\n{{{','.join(extra)}}}" if extra else "")
        ax.text(g.center[0], g.center[1], _text(name), ha="center", va="center", fontsize=7, color="0.15")
        if label_times and g.id in arrivals:
            times = ", ".join(f"{t:.1f}" for t in arrivals[g.id][:3])
            ax.text(g.center[0], g.center[1] - g.radius - 0.12, f"t = {times} s", ha="center", va="top",
                    fontsize=7, color="0.1", bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))


def _tube_patches(ex: Execution, nominal_xy: np.ndarray, every: int = 2):
    e = ex.context.tube.e_radius
    return PatchCollection([Circle(p, e) for p in nominal_xy[::every]], facecolor=TUBE, edgecolor="none",
                           zorder=1, label="tube")


def workspace_figure(ex: Execution) -> Figure:
    """Fig. 3: workspace, regions (blue, avoided red), tube (grey), nominal (dashed) and real (orange)."""
    m = ex.context.mission
    fig = Figure(figsize=(7, 7), layout="constrained")
    ax = fig.add_subplot()
    lo, hi = m.workspace.lower, m.workspace.upper
    ax.add_patch(Rectangle(lo[:2], hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="black", lw=1.5))
    _draw_regions(ax, ex)
    t, real, nominal, _ = ex.replay.trajectory()
    if len(t):
        ax.add_collection(_tube_patches(ex, nominal[:, :2]))
        ax.plot(nominal[:, 0], nominal[:, 1], "--", color=NOMINAL, lw=1, label="nominal $\\bar\\chi(t)$")
        ax.plot(real[:, 0], real[:, 1], color=REAL, lw=1.6, label="real $\\chi(t)$")
        ax.plot(*real[0, :2], "o", color=REAL, ms=5)
    ax.set_xlim(lo[0] - 0.2, hi[0] + 0.2)
    ax.set_ylim(lo[1] - 0.2, hi[1] + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    verdict = "satisfied" if ex.satisfied else "violated"
    ax.set_title(_text(f"{m.name}: {format_formula(ex.formula)}  ({verdict})"), fontsize=9)
    handles = [Circle((0, 0), 1, fc=SAFE, alpha=0.25), Circle((0, 0), 1, fc=AVOID, alpha=0.25),
               Circle((0, 0), 1, fc=TUBE)]
    lines = ax.get_lines()[:2]
    ax.legend(handles + lines, ["region", "region to avoid", "tube"] + [ln.get_label() for ln in lines],
              loc="upper right", fontsize=8, framealpha=0.9)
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


def errors_figure(ex: Execution) -> Figure:
    """Fig. 4: position errors to the target, real and nominal, for the first transition."""
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    seg = _first_transition(ex)
    n = ex.context.mission.n
    axes = _segment_axes(fig, "position errors" + (f", {_pair(seg)}" if seg else ""),
                         [f"$e_{i + 1}$ [m]" for i in range(n)])
    if seg:
        r = seg.result
        c = np.array(ex.context.mission.region(seg.target).center)
        for i, ax in enumerate(axes):
            ax.plot(r.t, r.real[:, i] - c[i], color=REAL, label=f"real $e_{i + 1}$")
            ax.plot(r.t, r.nominal[:, i] - c[i], "--", color=NOMINAL, label=f"nominal $\\bar e_{i + 1}$")
            ax.legend(fontsize=8, loc="upper right")
    return fig


def _bounds_lines(ax, data, lo, hi, colour=AVOID, style=":"):
    """Draw the bounds ``lo``, ``hi``; when the data use under a quarter of the range, zoom on the data
    and write the bounds in a corner instead of squashing the curves."""
    dmin, dmax = float(np.min(data)), float(np.max(data))
    if dmax - dmin >= 0.25 * (hi - lo) or dmin <= lo or dmax >= hi:
        for b in (lo, hi):
            ax.axhline(b, color=colour, lw=1, ls=style)
        return
    pad = max(0.15 * (dmax - dmin), 0.02 * (hi - lo))
    ax.set_ylim(dmin - pad, dmax + pad)
    ax.text(0.01, 0.04, f"bounds [{lo:g}, {hi:g}] off scale", transform=ax.transAxes, fontsize=7, color=colour)


def velocities_figure(ex: Execution) -> Figure:
    """Fig. 5: velocities, real and nominal, with their bounds, for the first transition."""
    m = ex.context.mission
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    seg = _first_transition(ex)
    axes = _segment_axes(fig, "velocities" + (f", {_pair(seg)}" if seg else ""),
                         [f"$v_{i + 1}$ [m/s]" for i in range(m.n)])
    if seg:
        r = seg.result
        for i, ax in enumerate(axes):
            ax.plot(r.t, r.real[:, m.n + i], color=REAL, label="real")
            ax.plot(r.t, r.nominal[:, m.n + i], "--", color=NOMINAL, label="nominal")
            _bounds_lines(ax, np.concatenate([r.real[:, m.n + i], r.nominal[:, m.n + i]]),
                          m.velocity.lower[i], m.velocity.upper[i])
            ax.legend(fontsize=8, loc="upper right")
    return fig


def inputs_figure(ex: Execution) -> Figure:
    """Fig. 6: inputs applied to the real robot with their bounds, for the first transition."""
    m = ex.context.mission
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    seg = _first_transition(ex)
    axes = _segment_axes(fig, "inputs" + (f", {_pair(seg)}" if seg else ""),
                         [f"$u_{i + 1}$" for i in range(m.n)])
    if seg:
        r = seg.result
        tt = r.t[:-1]
        for i, ax in enumerate(axes):
            ax.step(tt, r.inputs[:, i], where="post", color=REAL, label="$u = \\bar u + \\kappa$")
            if len(r.nominal_inputs):
                ax.step(tt, r.nominal_inputs[:, i], where="post", color=NOMINAL, ls="--", label="$\\bar u$")
            for b in (m.input.lower[i], m.input.upper[i]):
                ax.axhline(b, color=AVOID, lw=1, ls=":")
            tight = ex.context.tube.tightening[i]
            for b in (m.input.lower[i] + tight, m.input.upper[i] - tight):
                ax.axhline(b, color="0.4", lw=1, ls="-.")
            ax.legend(fontsize=8, loc="upper right")
        axes[0].set_title("dotted: input bounds; dash-dotted: tightened bounds of the nominal input", fontsize=8)
    return fig


def tube_zoom_figure(ex: Execution) -> Figure:
    """Fig. 7: a zoom on the tube where the real robot strays furthest, and the deviation over time."""
    fig = Figure(figsize=(10, 4.5), layout="constrained")
    ax, ax2 = fig.subplots(1, 2, width_ratios=[1, 1.3])
    seg = _first_transition(ex)
    e = ex.context.tube.e_radius
    if seg:
        r = seg.result
        n = ex.context.mission.n
        dev = np.linalg.norm(r.real[:, :n] - r.nominal[:, :n], axis=1)
        worst = int(np.argmax(dev))
        centre = r.nominal[worst, :2]
        half = 3 * e
        near = np.all(np.abs(r.nominal[:, :2] - centre) <= half + e, axis=1)
        ax.add_collection(_tube_patches(ex, r.nominal[near, :2], every=1))
        ax.plot(r.nominal[:, 0], r.nominal[:, 1], "--", color=NOMINAL, lw=1, label="nominal $\\bar\\chi$", zorder=2)
        ax.plot(r.real[:, 0], r.real[:, 1], color=REAL, lw=1.4, label="real $\\chi$", zorder=3)
        ax.plot(*r.real[worst, :2], "o", color=REAL, ms=4, zorder=4)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(fontsize=8, handles=[Circle((0, 0), 1, fc=TUBE, label="tube"), *ax.get_lines()[:2]])
        ax.set_title(f"{_pair(seg)}: zoom where the deviation is largest (t = {r.t[worst]:.1f} s)",
                     fontsize=9)
        ax2.plot(r.t, dev, color=REAL, label="$\\|\\chi - \\bar\\chi\\|$")
        ax2.axhline(e, color=AVOID, ls=":", label=f"tube radius {e:.3f}")
        ax2.set_xlabel("t [s]")
        ax2.set_ylabel("deviation [m]")
        ax2.set_ylim(0, max(e, dev.max()) * 1.15)
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=8)
        ax2.set_title("real vs nominal position", fontsize=9)
    return fig


def timeline_figure(ex: Execution) -> Figure:
    """The run against the formula's time windows: regions visited over time, windows shaded."""
    m = ex.context.mission
    windows = [c for c in conjuncts(ex.formula) if isinstance(c, (Eventually, Always))]
    fig = Figure(figsize=(10, 2.2 + 0.45 * (len(windows) + 1)), layout="constrained")
    ax = fig.add_subplot()
    segs = [s for s in ex.replay.segments if s.end is not None]
    bounds = [float(c.interval.hi) for c in windows if c.interval.hi is not None]
    end = max([s.end for s in segs] + bounds + [1.0])
    avoid = avoided_propositions(ex.formula)
    rows = [_text(format_formula(c)) for c in windows] + ["regions"]
    for y, c in enumerate(windows):
        iv = c.interval
        hi = float(iv.hi) if iv.hi is not None else end
        colour = "tab:green" if isinstance(c, Eventually) else "tab:purple"
        ax.barh(y, hi - float(iv.lo), left=float(iv.lo), height=0.5, color=colour, alpha=0.3)
        props = propositions(c.arg)
        for s in segs:
            labels = m.region(s.target).labels
            if labels & props:
                moved = s.source != s.target
                ax.plot(s.end, y, "v" if moved else "|", color="black", ms=7 if moved else 5)
                if moved:
                    ax.annotate(_text(f"{s.target} {s.end:.1f} s"), (s.end, y), xytext=(0, 9),
                                textcoords="offset points", ha="center", fontsize=7)
    y = len(windows)
    for s in segs:
        labels = m.region(s.target).labels
        colour = AVOID if labels & avoid else SAFE
        ax.barh(y, s.end - s.start, left=s.start, height=0.5, color=colour, alpha=0.5, edgecolor="white")
        if s.end - s.start > 0.06 * end:
            ax.text((s.start + s.end) / 2, y, _text(f"→{s.target}"), ha="center", va="center", fontsize=7)
    failed = [s for s in ex.replay.segments if s.end is None]
    for s in failed:
        stop = float(s.result.t[-1]) if len(s.result.t) else s.start
        ax.barh(y, stop - s.start, left=s.start, height=0.5, color="white", edgecolor=AVOID, hatch="//")
        ax.text((s.start + stop) / 2, y + 0.32, _text(f"{s.source}→{s.target} failed"), ha="center", fontsize=7,
                color=AVOID)
    ax.set_yticks(range(len(rows)), rows, fontsize=8)
    ax.set_xlim(0, end * 1.03)
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.set_xlabel("t [s]")
    ax.grid(axis="x", alpha=0.3)
    ax.set_title("timeline: transitions (top row; unlabelled blocks are stays) and the formula's time windows; "
                 "▼ arrival, | still there", fontsize=9)
    return fig


FIGURES = {
    "workspace": workspace_figure,
    "errors": errors_figure,
    "velocities": velocities_figure,
    "inputs": inputs_figure,
    "tube": tube_zoom_figure,
    "timeline": timeline_figure,
}
#: The figures drawn in the plane of the first two position coordinates.
PLANE_FIGURES = ("workspace", "tube")


def save_figures(ex: Execution, folder, fmt: str = "png", on_error=None) -> list:
    """Write every figure as ``<folder>/<name>.<fmt>``; return the paths written.

    With a one-coordinate position there is no plane: the ``PLANE_FIGURES`` are not written.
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
    for name, make in FIGURES.items():
        if name in PLANE_FIGURES and ex.context.mission.n < 2:
            continue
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
