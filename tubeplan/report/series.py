"""The figures of a replay over time: position errors, velocities and inputs against their bounds, a 1-D position.

The paper's Figs. 4-6 over the whole replay, each time axis marked where every replayed step
begins; for a one-coordinate robot, its position over time against the regions.
"""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from tubeplan.model.mitl import avoided_propositions
from tubeplan.report.style import AVOID, NOMINAL, REAL, SAFE, STEP_ROW, TUBE, legend_below, mark_steps, user_text
from tubeplan.stages.execute import Execution

__all__ = ["errors_figure", "velocities_figure", "inputs_figure", "position_figure"]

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
        legend_below(fig, axes[0].get_lines()[:2])
        mark_steps(axes, ex)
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
        legend_below(fig, [*axes[0].get_lines()[:2], BOUND,
                            Line2D([], [], color="0.4", lw=1, ls="-.", label="tightened bound (nominal velocity)")])
        mark_steps(axes, ex)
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
        legend_below(fig, [*axes[0].get_lines()[:2], BOUND,
                            Line2D([], [], color="0.4", lw=1, ls="-.", label="tightened bound (nominal input)")])
        mark_steps(axes, ex)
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
        ax.text(1.005, g.center[0], user_text(g.id), transform=ax.get_yaxis_transform(), va="center", ha="left",
                fontsize=7, color="0.2", clip_on=False)  # right of the axes, off the curves
    rows = 0
    ax.set_ylim(m.workspace.lower[0], m.workspace.upper[0])
    ax.set_xlabel("t [s]")
    ax.set_ylabel(user_text(f"{m.dynamics.position[0]} [m]"))
    ax.grid(alpha=0.3)
    if len(t):
        e = ex.context.tube.e_radius
        ax.fill_between(t, nominal[:, 0] - e, nominal[:, 0] + e, color=TUBE, lw=0, label="tube")
        ax.plot(t, nominal[:, 0], "--", color=NOMINAL, lw=1, label="nominal $\\bar\\chi$")
        ax.plot(t, real[:, 0], color=REAL, lw=1.3, label="real $\\chi$")
        legend_below(fig, ax.get_legend_handles_labels()[0])
        rows = mark_steps([ax], ex)
    ax.set_title(user_text(f"{m.name}: position over time (regions shaded)"), fontsize=9, pad=6 + STEP_ROW * rows)
    return fig
