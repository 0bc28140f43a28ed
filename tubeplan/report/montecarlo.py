"""The Monte Carlo figure: per trial, the largest tube measure and the least clearance to the regions to avoid."""
from __future__ import annotations

from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from tubeplan.report.style import AVOID, user_text
from tubeplan.stages.execute import Execution

__all__ = ["trials_figure"]

#: The colours of the kinds of disturbance on the trials figure: no red, which crosses a violated trial.
KIND_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:cyan", "tab:olive")


def trials_figure(ex: Execution) -> Figure:
    """Monte Carlo: per trial, the largest tube measure (at most 1 inside the tube) and the least
    clearance to the regions to avoid, by kind of disturbance; failed trials crossed."""
    trials = ex.trials
    rows = trials.runs if trials is not None else ()
    fig = Figure(figsize=(10, 4.4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    kinds = sorted({r.kind for r in rows})
    markers = "osD^v<>p"
    for k, kind in enumerate(kinds):
        mine = [r for r in rows if r.kind == kind]
        for ax, key in ((ax1, "tube_ratio"), (ax2, "least_avoided_clearance")):
            pts = [(r.index, getattr(r, key)) for r in mine if getattr(r, key) is not None]
            if pts:
                ax.plot(*zip(*pts), markers[k % len(markers)], ls="none", ms=6, label=user_text(kind),
                        color=KIND_COLOURS[k % len(KIND_COLOURS)])
            bad = [(r.index, getattr(r, key)) for r in mine if getattr(r, key) is not None and not r.satisfied]
            if bad:
                ax.plot(*zip(*bad), "x", color=AVOID, ms=10, mew=2)
    ax1.axhline(1.0, color=AVOID, ls=":", lw=1, label="tube boundary")
    ax1.set_ylim(0, max([1.1] + [r.tube_ratio * 1.1 for r in rows if r.tube_ratio is not None]))
    ax1.set_ylabel(user_text(trials.tube_measure if trials is not None else "tube measure"))
    ax1.set_title("largest tube measure of each trial", fontsize=9)
    ax2.axhline(0.0, color=AVOID, ls=":", lw=1, label="touching")
    ax2.set_ylabel("least clearance to regions to avoid [m]")
    ax2.set_title("least clearance of each trial", fontsize=9)
    for ax in (ax1, ax2):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("trial")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    if trials is not None:
        fig.suptitle(f"{trials.satisfied}/{trials.count} trials satisfied (seed {trials.seed}); "
                     "a cross marks a violated trial", fontsize=10)
    return fig
