"""The timeline figure: the replayed steps against the windows of every timed operator of the formula.

One row per timed operator (``F G U X``, at any depth; nested ones indented under the operator
that opens them): each opening's window drawn where it lies in time, where it was met or failed,
and the operator's time robustness (:func:`timeline_figure`). The windows come from
:mod:`tubeplan.logic.windows`.
"""
from __future__ import annotations

import math
from typing import Optional

from matplotlib.artist import Artist
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from tubeplan.logic.evaluator import truth_at
from tubeplan.logic.timing import robustness_text
from tubeplan.logic.windows import unopened_windows, window_activations
from tubeplan.model.mitl import avoided_propositions, format_formula
from tubeplan.report.style import (
    AVOID,
    HALO,
    SAFE,
    STEP_FONT,
    STEP_ROW,
    axes_width_pt,
    label_rows,
    text_width,
    user_text,
)
from tubeplan.stages.execute import Execution

__all__ = ["timeline_figure", "timeline_occurrences", "timeline_end", "MAX_LANES"]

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
    width = axes_width_pt(ax)
    per_pt = (end * 1.01) / max(width, 1.0)
    outside = []
    for start, stop, name, _region, _moved in _step_blocks(ex):
        if (stop - start) / per_pt >= text_width(name, 7) + 6:
            ax.text((start + stop) / 2, 0, name, ha="center", va="center", fontsize=7, color="0.1", gid="step name")
        else:
            outside.append(((start + stop) / 2, name))
    if not outside:
        return
    placed = label_rows(outside, -0.01 * end, end, width, STEP_FONT)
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
    rows = ["replayed steps"] + [user_text("    " * o.depth + o.text) for o in occs]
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
            ax.text(stop, y + 0.42, user_text(f"{s.source}→{s.target} failed: replay stopped"), ha="right",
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
    ax.set_title(user_text(f"{m.name}: {format_formula(ex.formula)}  ({verdict})"), fontsize=9)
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
    width = axes_width_pt(ax)
    for text, at, top in notes:
        _note(ax, text, at, top, end, width)
    _step_names(ax, ex, end)
    return fig


#: The colour of the time robustness bars on the timeline.
SHIFT = "0.15"


def _window_entries(ex: Execution, occs: list) -> dict:
    """The report's ``margins.windows`` entry of each timed operator drawn, by its path in the formula
    (the entries are in the same order as :func:`timeline_occurrences`)."""
    windows = ex.margins.windows or []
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
    if text_width(text, 7) > room:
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
        out.append((start, stop, user_text(name), region, moved))
    return out
