"""What the figures of an execution share: colours, user text as written, the replay's time axis with its steps.

Every figure is built without pyplot (no global state, nothing shown). User text (region ids,
the mission's name, formulas) is drawn as written; the time axes of a replay span it exactly, and
name each replayed step above them.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Optional

from matplotlib import patheffects
from matplotlib.font_manager import FontProperties
from matplotlib.textpath import text_to_path

if TYPE_CHECKING:  # the check preview draws with these styles and never needs the execute stage
    from tubeplan.stages.execute import Execution

__all__ = ["REAL", "NOMINAL", "SAFE", "AVOID", "TUBE", "HALO", "STEP_FONT", "STEP_ROW", "user_text", "text_width",
           "axes_width_pt", "label_rows", "step_name", "replay_span", "mark_steps", "legend_below"]

REAL = "tab:orange"
NOMINAL = "black"
SAFE = "tab:blue"
AVOID = "tab:red"
TUBE = "0.8"


def user_text(text) -> str:
    """User text (a region id, a mission name, a formula) to draw as it is written.

    Matplotlib reads text between two ``$`` as mathtext (and fails on what it cannot parse);
    escaped, every ``$`` is drawn as itself.
    """
    return str(text).replace("$", "\\$")


HALO = [patheffects.withStroke(linewidth=2.6, foreground="white")]


def step_name(seg) -> str:
    return user_text(f"stay {seg.source}" if seg.source == seg.target else f"{seg.source}→{seg.target}")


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
            groups.append((seg.start, stop, step_name(seg), seg.source if stay else None, 1))
    return [(a, b, name + (f" ×{k}" if k > 1 else "")) for a, b, name, _, k in groups]


def replay_span(ex: Execution) -> tuple:
    """``(first, last)`` time of the whole replay (``(0, 1)`` when nothing was replayed)."""
    t = ex.replay.trajectory()[0]
    if len(t) == 0 or t[-1] <= t[0]:
        return (0.0, 1.0)
    return (float(t[0]), float(t[-1]))


#: The font size of the step names above the time axes, and the height of a row of them (points).
STEP_FONT, STEP_ROW = 6.5, 8.5


def text_width(text: str, size: float) -> float:
    """The width of ``text`` drawn at ``size`` points, in points."""
    return text_to_path.get_text_width_height_descent(text, FontProperties(size=size), ismath=False)[0]


def axes_width_pt(ax) -> float:
    """The width of ``ax`` in points once its figure is laid out."""
    ax.get_figure().draw_without_rendering()
    return ax.bbox.width * 72 / ax.get_figure().dpi


def label_rows(items: list, lo: float, hi: float, width_pt: float, size: float, gap: float = 5.0) -> list:
    """Place labels over a time axis ``[lo, hi]`` drawn ``width_pt`` points wide: ``items`` are
    ``(centre, text)``; returns ``(x, row)`` for each, ``x`` the centre kept within the axis and ``row``
    the lowest row (0 nearest the axis) where the label overlaps no other one."""
    per_pt = (hi - lo) / max(width_pt, 1.0)
    rows: list[list[tuple[float, float]]] = []
    out = []
    for centre, text in items:
        half = (text_width(text, size) + gap) / 2 * per_pt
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


def mark_steps(axes, ex: Execution) -> int:
    """A thin line where each replayed step begins, and every step's name above the first axes
    (over the middle of the step; in a higher row where it would overlap a neighbour's); the time
    axis spans the whole replay, exactly. Returns the number of rows of names."""
    lo, hi = replay_span(ex)
    for ax in axes:
        ax.set_xlim(lo, hi)
    groups = _step_groups(ex)
    if not groups:
        return 0
    top = axes[0]
    for start, _stop, _name in groups:
        for ax in axes:
            ax.axvline(start, color="0.6", lw=0.6, ls="-", zorder=0)
    placed = label_rows([((a + b) / 2, name) for a, b, name in groups], lo, hi, axes_width_pt(top), STEP_FONT)
    for (_, _, name), (x, row) in zip(groups, placed):
        top.annotate(name, (x, 1.0), xycoords=top.get_xaxis_transform(), xytext=(0, 2 + STEP_ROW * row),
                     textcoords="offset points", ha="center", va="bottom", fontsize=STEP_FONT, color="0.25",
                     annotation_clip=False, gid="step name")
    return 1 + max(row for _, row in placed)


def legend_below(fig, handles: list) -> None:
    """One legend for every axes of ``fig``, below them, where it hides no data."""
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)
