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
    "position_figure",
    "timeline_figure",
    "save_figures",
    "FIGURES",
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
    groups = []
    for seg in ex.replay.segments:
        stop = seg.end if seg.end is not None else (float(seg.result.t[-1]) if len(seg.result.t) else seg.start)
        stay = seg.source == seg.target
        if groups and stay and groups[-1][3] == seg.source:
            start, _, name, region, count = groups[-1]
            groups[-1] = (start, stop, name, region, count + 1)
        else:
            groups.append((seg.start, stop, _step_name(seg), seg.source if stay else None, 1))
    return [(a, b, name + (f" ×{k}" if k > 1 else "")) for a, b, name, _, k in groups]


def _mark_steps(axes, ex: Execution) -> None:
    """A thin line where each replayed step begins, its name above the first axes where it fits."""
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
        near = np.all(np.abs(nominal[:, :2] - centre) <= half + e, axis=1)
        ax.add_collection(_tube_patches(ex, nominal[near, :2], every=1))
        ax.plot(nominal[:, 0], nominal[:, 1], "--", color=NOMINAL, lw=1, label="nominal $\\bar\\chi$", zorder=2)
        ax.plot(real[:, 0], real[:, 1], color=REAL, lw=1.4, label="real $\\chi$", zorder=3)
        ax.plot(*real[worst, :2], "o", color=REAL, ms=4, zorder=4)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(fontsize=8, handles=[Circle((0, 0), 1, fc=TUBE, label="tube"), *ax.get_lines()[:2]])
        where = f"{_step_name(seg)}, " if seg is not None else ""
        ax.set_title(f"largest deviation of the mission: {where}t = {t[worst]:.1f} s", fontsize=9)
        ax2.plot(t, dev, color=REAL, lw=1.1, label="$\\|\\chi - \\bar\\chi\\|$")
        ax2.axhline(e, color=AVOID, ls=":", label=f"tube radius {e:.3g}")
        ax2.plot(t[worst], dev[worst], "o", color=REAL, ms=4)
        ax2.set_xlabel("t [s]")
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
    "position": position_figure,
}
#: The figures drawn in the plane of the first two position coordinates.
PLANE_FIGURES = ("workspace", "tube")
#: The figures drawn only for a one-coordinate position.
LINE_FIGURES = ("position",)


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
        if (name in PLANE_FIGURES and ex.context.mission.n < 2) or (name in LINE_FIGURES and ex.context.mission.n != 1):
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
