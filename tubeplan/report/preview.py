"""The mission preview: the mission as the method sees it, drawn before any NMPC is run.

It is the figure of ``tubeplan check --plot FILE``.

It shows the workspace and the tightened workspace, the regions with their labels and grown by
``r + e_radius`` (the ball that robot and tube must keep clear of, Assumption 4), the start, and
the set of positions where the robot can be held at rest with the tightened inputs: the least
``||f(chi, 0, u)||`` over the input box, computed on a grid (:func:`holdability_grid`), is shaded.
Regions that cannot be held, pairs of regions too close for Assumption 4, centres outside the
tightened workspace and regions too small for Theorem 1's bound are marked, so that a user sees at
a glance why a mission is infeasible and where regions may go.
"""
from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Optional, TypedDict

import casadi
import numpy as np
from matplotlib.artist import Artist
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.layout_engine import ConstrainedLayoutEngine
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Rectangle

from tubeplan.core.casadi_calls import deferred_sigint
from tubeplan.core.errors import InputError, OutputError, printable
from tubeplan.core.outputs import open_output
from tubeplan.model.mission import Box, Mission
from tubeplan.model.mitl import avoided_propositions
from tubeplan.report.style import HALO, user_text
from tubeplan.stages.check import HOLD_TOLERANCE
from tubeplan.stages.checkreport import CheckReport

__all__ = ["holdability_grid", "least_residuals", "preview_figure", "write_preview", "check_preview_path",
           "PREVIEW_FORMATS"]

PREVIEW_FORMATS = ("png", "svg", "pdf")
BAD = "tab:red"
SAFE = "tab:blue"
HELD = "tab:green"
#: The regions to avoid (obstacles), as the figures of ``execute`` draw them.
OBSTACLE = "tab:red"
#: The start's marker size (points), and the gap between it and a label moved off it.
START_MS, START_GAP = 15, 3


@deferred_sigint()
def least_residuals(mission: Mission, points: np.ndarray, box: Box, iterations: int = 30) -> np.ndarray:
    """The least ``||f(chi, 0, u)||_2`` over ``u`` in ``box`` at each row ``chi`` of ``points``.

    Vectorised over the points: the best of a grid of inputs, then projected Levenberg-Marquardt
    steps (each accepted only where it lowers the residual). Where the dynamics are undefined the
    residual is infinite. A cheap stand-in, for a picture, of the IPOPT solve of
    :func:`tubeplan.stages.check.holding_input`, which decides the findings.
    """
    n = mission.n
    points = np.asarray(points, float).reshape(-1, n)
    N = len(points)
    lower, upper = np.array(box.lower, float), np.array(box.upper, float)
    chi, u = casadi.SX.sym("chi", n), casadi.SX.sym("u", n)
    acc = mission.dynamics.f_function()(chi, casadi.SX.zeros(n), u)
    fun = casadi.Function("hold_grid", [chi, u], [acc, casadi.jacobian(acc, u)])
    only_acc = casadi.Function("hold_acc", [chi, u], [acc])
    per = {1: 41, 2: 9, 3: 5}.get(n, 3)
    grid = np.array(list(itertools.product(*[np.linspace(lo, hi, per) for lo, hi in zip(lower, upper)])))
    acc_map, step_fun = only_acc.map(N), fun.map(N)
    uu, r = np.tile(grid[0], (N, 1)), np.full(N, np.inf)
    for cand in grid:  # the best input of the grid, point by point
        rc = np.linalg.norm(np.array(acc_map(points.T, np.tile(cand, (N, 1)).T)).T.reshape(N, n), axis=1)
        rc[~np.isfinite(rc)] = np.inf
        better = rc < r
        uu[better], r[better] = cand, rc[better]
    lam = np.full(N, 1e-3)
    for _ in range(iterations):
        a, J = step_fun(points.T, uu.T)
        a = np.array(a).T.reshape(N, n)
        J = np.array(J).T.reshape(N, n, n).transpose(0, 2, 1)  # casadi stacks the Jacobians column-major
        JT = J.transpose(0, 2, 1)
        H = JT @ J + lam[:, None, None] * np.eye(n)
        g = (JT @ a[:, :, None])[:, :, 0]
        with np.errstate(all="ignore"):
            try:
                step = np.linalg.solve(H, -g[:, :, None])[:, :, 0]
            except np.linalg.LinAlgError:
                step = -g / np.maximum(lam, 1e-12)[:, None]
        step[~np.isfinite(step)] = 0.0
        trial = np.clip(uu + step, lower, upper)
        at, _ = step_fun(points.T, trial.T)
        rt = np.linalg.norm(np.array(at).T.reshape(N, n), axis=1)
        rt[~np.isfinite(rt)] = np.inf
        better = rt < r
        uu[better], r[better] = trial[better], rt[better]
        lam = np.where(better, lam / 3, lam * 4)
        if np.all(r < HOLD_TOLERANCE * 1e-3):
            break
    return r


def holdability_grid(mission: Mission, box: Box, size: int = 101) -> tuple:
    """``(xs, ys, residual)``: the least ``||f(chi, 0, u)||`` with ``u`` in ``box`` on a ``size`` x
    ``size`` grid over the workspace (first two coordinates; the others at the start's), as
    ``residual[iy, ix]``. For a one-coordinate robot ``ys`` is None and ``residual`` one row."""
    m = mission
    lo, hi = np.array(m.workspace.lower, float), np.array(m.workspace.upper, float)
    xs = np.linspace(lo[0], hi[0], size)
    if m.n == 1:
        return xs, None, least_residuals(m, xs[:, None], box)
    ys = np.linspace(lo[1], hi[1], size)
    X, Y = np.meshgrid(xs, ys)
    pts = np.tile(np.asarray(m.robot.initial_position, float), (X.size, 1))
    pts[:, 0], pts[:, 1] = X.ravel(), Y.ravel()
    return xs, ys, least_residuals(m, pts, box).reshape(X.shape)


class _Problems(TypedDict):
    """What is wrong, by region index (see :func:`_problems`)."""

    not_held: list[int]
    #: (i, j, gap between regions i and j, the gap the robot and its tube need)
    close_pairs: list[tuple[int, int, float, float]]
    outside: list[int]
    too_small: list[int]
    #: whether the robot can be held at rest at its start (None: not checked)
    start_held: Optional[bool]


def _problems(report: CheckReport) -> _Problems:
    """What is wrong, per region index and overall, found from the report and the geometry."""
    m, tube = report.mission, report.tube
    r, e = m.robot.radius, report.tube.e_radius
    holds = {h.name: h for h in report.holds}
    out: _Problems = {"not_held": [], "close_pairs": [], "outside": [], "too_small": [],
                      "start_held": holds["start"].holdable if "start" in holds else None}
    for i, g in enumerate(m.regions):
        h = holds.get(f"region {printable(g.id)}")
        if h is not None and not h.holdable:
            out["not_held"].append(i)
    if math.isfinite(e):
        need = 2 * r + 2 * e
        for (i, a), (j, b) in itertools.combinations(enumerate(m.regions), 2):
            gap = math.dist(a.center, b.center) - a.radius - b.radius
            if gap <= need:
                out["close_pairs"].append((i, j, gap, need))
        shrunk = m.workspace.shrink(r + e)
        reach = m.nmpc.terminal_epsilon / math.sqrt(m.nmpc.lambda_min_P) + e + r
        for i, g in enumerate(m.regions):
            if not shrunk.contains(g.center):
                out["outside"].append(i)
            if reach > g.radius and not m.skipped(g):
                out["too_small"].append(i)
    del tube
    return out


def preview_figure(report: CheckReport, grid: int = 101) -> Figure:
    """The preview of the mission that ``report`` checked (see the module docstring)."""
    m, sets, tube = report.mission, report.sets, report.tube
    r, e = m.robot.radius, tube.e_radius
    box, which = (m.input, "full") if sets.input.empty else (sets.input, "tightened")
    problems = _problems(report)
    verdict = "feasible" if report.feasible else f"infeasible: {len(report.errors)} error(s)"
    if m.n == 1:
        return _line_preview(report, box, which, problems, verdict, grid)
    lines = _summary_lines(report, problems, which)
    lo, hi = m.workspace.lower, m.workspace.upper
    # as tall as the workspace's shape needs (an axes about 6.5 in wide), and the summary below it
    tall = 6.5 * (hi[1] - lo[1] + 0.4) / (hi[0] - lo[0] + 0.4)
    height = min(max(tall + 1.4, 4.8), 7.6) + 0.16 * len(lines)
    fig = Figure(figsize=(11, height), layout="constrained")
    ax = fig.add_subplot()
    xs, ys, res = holdability_grid(m, box, grid)
    held = res < HOLD_TOLERANCE * 100
    shown = np.where(held | ~np.isfinite(res), np.nan, res)
    positive = shown[np.isfinite(shown)]
    handles: list[Artist] = []
    if positive.size:
        vmin = max(float(positive.min()), 1e-4)
        mesh = ax.pcolormesh(xs, ys, shown, cmap="Oranges", norm=LogNorm(vmin=vmin, vmax=max(float(positive.max()),
                                                                                             vmin * 10)),
                             shading="nearest", alpha=0.45, zorder=0, rasterized=True)
        bar = fig.colorbar(mesh, ax=ax, shrink=0.6, pad=0.01)
        bar.set_label(f"drift at rest: least ||f(χ, 0, u)|| over the {which} inputs [m/s²]", fontsize=8)
    if held.any():
        ax.contourf(xs, ys, held.astype(float), levels=[0.5, 1.5], colors=[HELD], alpha=0.25, zorder=0)
        ax.contour(xs, ys, held.astype(float), levels=[0.5], colors=[HELD], linewidths=1.2, zorder=1)
    handles.append(Patch(fc=HELD, alpha=0.25, ec=HELD, label=f"can be held at rest\n({which} inputs)"))
    if which == "tightened":  # where the full input box could hold it: what the tube's tightening costs
        full = holdability_grid(m, m.input, grid)[2] < HOLD_TOLERANCE * 100
        if full.any() and (full != held).any():
            ax.contour(xs, ys, full.astype(float), levels=[0.5], colors=[HELD], linewidths=1.0, linestyles="--",
                       zorder=1)
            handles.append(Line2D([], [], color=HELD, ls="--", label="held with the full inputs"))
    ax.add_patch(Rectangle(lo[:2], hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="black", lw=1.5, zorder=2))
    handles.append(Line2D([], [], color="black", lw=1.5, label="workspace"))
    tw = sets.workspace
    if not tw.empty:
        ax.add_patch(Rectangle(tw.lower[:2], tw.upper[0] - tw.lower[0], tw.upper[1] - tw.lower[1], fill=False,
                               ec="0.3", lw=1.0, ls="--", zorder=2))
        handles.append(Line2D([], [], color="0.3", ls="--",
                              label=f"tightened workspace\n(shrunk by {sets.workspace_shrink:.3g})"))
    grow = r + e if math.isfinite(e) else r
    avoid = avoided_propositions(m.formula())
    obstacles = [i for i, g in enumerate(m.regions) if g.labels & avoid]
    start = m.robot.initial_position
    for i, g in enumerate(m.regions):
        bad = i in problems["not_held"] or i in problems["outside"] or i in problems["too_small"]
        colour = OBSTACLE if i in obstacles else SAFE
        ax.add_patch(Circle(g.center[:2], g.radius, fc="white", ec="none", alpha=0.6, zorder=3))
        ax.add_patch(Circle(g.center[:2], g.radius, fc=colour, alpha=0.3, ec=colour, lw=1.0, zorder=3,
                            gid=f"region {g.id}"))
        ax.add_patch(Circle(g.center[:2], g.radius + grow, fill=False, ec=colour, lw=0.8, ls=":", zorder=3))
        if bad:
            ax.add_patch(Circle(g.center[:2], g.radius, fill=False, ec=BAD, lw=2.2, zorder=4))
        extra = sorted(g.labels - {g.id})
        name = user_text(g.id + (f"\n{{{','.join(extra)}}}" if extra else ""))
        if math.dist(start[:2], g.center[:2]) < g.radius:  # the label above the start's marker, not under it
            ax.annotate(name, (start[0], start[1]), xytext=(0, START_MS / 2 + START_GAP), textcoords="offset points",
                        ha="center", va="bottom", fontsize=7.5, color="0.05", zorder=10, path_effects=HALO,
                        gid=f"label {g.id}")
        else:
            ax.text(g.center[0], g.center[1], name, ha="center", va="center", fontsize=7.5, color="0.05",
                    zorder=8, path_effects=HALO, gid=f"label {g.id}")
        why = [w for w, failing in (("not holdable", problems["not_held"]),
                                    ("centre outside tightened ws", problems["outside"]),
                                    ("too small", problems["too_small"])) if i in failing]
        if why:
            ax.text(g.center[0], g.center[1] - g.radius - grow - 0.05, "✕ " + ", ".join(why), ha="center",
                    va="top", fontsize=6.5, color=BAD, zorder=8, path_effects=HALO)
    handles.append(Patch(fc=SAFE, alpha=0.25, ec=SAFE, label="region"))
    if obstacles:
        handles.append(Patch(fc=OBSTACLE, alpha=0.25, ec=OBSTACLE, label="region to avoid (obstacle)"))
    handles.append(Line2D([], [], color="0.3", ls=":", label=f"region grown by r + e_radius = {grow:.3g}"))
    if problems["not_held"] or problems["outside"] or problems["too_small"]:  # the legend names what is drawn
        handles.append(Line2D([], [], color=BAD, lw=2.2,
                              label="region that fails (holdability,\ntightened workspace, size)"))
    for i, j, _gap, _need in problems["close_pairs"]:
        a, b = np.asarray(m.regions[i].center[:2], float), np.asarray(m.regions[j].center[:2], float)
        d = (b - a) / (np.linalg.norm(b - a) or 1.0)
        p, q = a + d * m.regions[i].radius, b - d * m.regions[j].radius
        ax.plot([p[0], q[0]], [p[1], q[1]], color=BAD, lw=2.5, zorder=5, solid_capstyle="butt")
    if problems["close_pairs"]:
        handles.append(Line2D([], [], color=BAD, lw=2.5, label="gap too narrow for robot and tube\n(Assumption 4)"))
    held_start = problems["start_held"]
    ax.plot(start[0], start[1], "*", ms=START_MS, mec="black", mew=0.8, color="gold" if held_start else BAD, zorder=9,
            gid="start")
    handles.append(Line2D([], [], ls="none", marker="*", ms=12, mec="black", color="gold" if held_start else BAD,
                          label="start" if held_start is not False else "start (cannot be held at rest)"))
    if held_start is False:  # below the marker (a region's label may be above it)
        ax.annotate("start cannot be held", (start[0], start[1]), xytext=(0, -(START_MS / 2 + START_GAP)),
                    textcoords="offset points", ha="center", va="top", fontsize=7.5, color=BAD, zorder=10,
                    path_effects=HALO)
    ax.set_xlim(lo[0] - 0.2, hi[0] + 0.2)
    ax.set_ylim(lo[1] - 0.2, hi[1] + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    slice_note = "" if m.n == 2 else " (plane through the start)"
    ax.set_title(user_text(f"{m.name}: preview before abstract, {verdict}{slice_note}\n{m.specification}"), fontsize=9)
    fig.legend(handles=handles, loc="outside right upper", fontsize=7.5, frameon=False)
    if lines:
        fig.text(0.01, 0.005, user_text("\n".join(lines)), fontsize=7.5, va="bottom", ha="left", color="0.1")
        engine = fig.get_layout_engine()
        assert isinstance(engine, ConstrainedLayoutEngine)  # the figure is made with layout="constrained"
        below = (0.08 + 0.16 * len(lines)) / height  # the summary's share of the figure's height
        engine.set(rect=(0, below, 1, 1 - below))
    return fig


def _summary_lines(report: CheckReport, problems: _Problems, which: str) -> list:
    m = report.mission
    ids = [g.id for g in m.regions]
    lines = []
    if problems["start_held"] is False:
        lines.append(f"the start cannot be held at rest with the {which} inputs")
    if problems["not_held"]:
        lines.append("cannot be held at rest: " + ", ".join(ids[i] for i in problems["not_held"]))
    if problems["close_pairs"]:
        lines.append("Assumption 4 fails between: " + ", ".join(f"{ids[i]}-{ids[j]} (gap {gap:.3g} <= {need:.3g})"
                                                                for i, j, gap, need in problems["close_pairs"][:8])
                     + (" …" if len(problems["close_pairs"]) > 8 else ""))
    if problems["outside"]:
        lines.append("centre outside the tightened workspace: " + ", ".join(ids[i] for i in problems["outside"]))
    if problems["too_small"]:
        lines.append("too small for Theorem 1's bound: " + ", ".join(ids[i] for i in problems["too_small"]))
    empty = [k for k, v in report.sets.empty.items() if v]
    if empty:
        lines.append("empty tightened sets: " + ", ".join(empty))
    return lines


def _line_preview(report: CheckReport, box: Box, which: str, problems: _Problems, verdict: str,
                  grid: int) -> Figure:
    """The preview of a one-coordinate robot: the drift at rest along the line, regions as intervals."""
    m = report.mission
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax = fig.add_subplot()
    xs, _, res = holdability_grid(m, box, max(grid * 4, 200))
    held = res < HOLD_TOLERANCE * 100
    ax.plot(xs, np.where(np.isfinite(res), res, np.nan), color="tab:orange", lw=1.3,
            label=f"least |f(χ, 0, u)| ({which} inputs)")
    top = float(np.nanmax(np.where(np.isfinite(res), res, np.nan))) if np.isfinite(res).any() else 1.0
    ax.fill_between(xs, 0, max(top, 1e-3) * 1.1, where=held, color=HELD, alpha=0.25, label="can be held at rest")
    avoid = avoided_propositions(m.formula())
    obstacles = [i for i, g in enumerate(m.regions) if g.labels & avoid]
    for i, g in enumerate(m.regions):
        bad = i in problems["not_held"] or i in problems["outside"] or i in problems["too_small"]
        colour = OBSTACLE if i in obstacles else SAFE
        ax.axvspan(g.center[0] - g.radius, g.center[0] + g.radius, color=colour, alpha=0.2, lw=0, gid=f"region {g.id}")
        if bad:
            ax.axvspan(g.center[0] - g.radius, g.center[0] + g.radius, fill=False, ec=BAD, lw=2.2)
        ax.text(g.center[0], 1.01, user_text(("✕ " if bad else "") + g.id), transform=ax.get_xaxis_transform(),
                ha="center", va="bottom", fontsize=7, color=BAD if bad else "0.1")
    lo, hi = m.workspace.lower[0], m.workspace.upper[0]
    for b in (lo, hi):
        ax.axvline(b, color="black", lw=1.5)
    if not report.sets.workspace.empty:
        for b in (report.sets.workspace.lower[0], report.sets.workspace.upper[0]):
            ax.axvline(b, color="0.3", ls="--", lw=1)
    ax.plot(m.robot.initial_position[0], 0, "*", ms=14, mec="black",
            color="gold" if problems["start_held"] else BAD, label="start")
    ax.set_xlabel(user_text(f"{m.dynamics.position[0]} [m]"))
    ax.set_ylabel("drift at rest [m/s²]")
    ax.set_title(user_text(f"{m.name}: preview before abstract, {verdict}"), fontsize=9, pad=14)
    handles = [*ax.get_legend_handles_labels()[0], Patch(fc=SAFE, alpha=0.2, label="region")]
    if obstacles:
        handles.append(Patch(fc=OBSTACLE, alpha=0.2, label="region to avoid (obstacle)"))
    if problems["not_held"] or problems["outside"] or problems["too_small"]:
        handles.append(Patch(fill=False, ec=BAD, lw=2.2, label="✕ region that fails (holdability,\n"
                                                               "tightened workspace, size)"))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)
    return fig


def check_preview_path(path) -> str:
    """The format of a preview file, from its suffix; anything but .png, .svg or .pdf is refused."""
    fmt = Path(path).suffix.lower().lstrip(".")
    if fmt not in PREVIEW_FORMATS:
        raise InputError(f"`plot`: {path}: the file name must end in .png, .svg or .pdf")
    return fmt


def write_preview(report: CheckReport, path) -> Path:
    """Draw the preview of ``report`` and write it to ``path`` (its suffix gives the format).

    A figure that matplotlib cannot draw is an :class:`OutputError`, like a file that cannot be written.
    """
    path = Path(path)
    fmt = check_preview_path(path)
    try:
        fig = preview_figure(report)
    except Exception as exc:
        raise OutputError(f"{path}: cannot draw the preview: {type(exc).__name__}: {exc}") from None
    with open_output(path, binary=True) as fh:
        fig.savefig(fh, dpi=130, format=fmt)
    return path
