"""The figures of an execution, read back from the figure objects, on a hand-built replay (no solver)."""
from __future__ import annotations

import numpy as np
import pytest
from helpers import hand_built_mission, hand_execution, hand_replay, hand_trials, line
from matplotlib.patches import Rectangle

from tubeplan.model.missionfile import load_mission_text
from tubeplan.report import plots
from tubeplan.report.figures import drawn_figures, figure_entry
from tubeplan.report.montecarlo import trials_figure
from tubeplan.report.timeline import timeline_end, timeline_figure, timeline_occurrences
from tubeplan.report.workspace import TUBE_VISIBLE_PT, tube_zoom_figure, workspace_figure
from tubeplan.stages.execute import Execution

MISSION = hand_built_mission("hand-built $x$", """\
  - {id: D, center: [0, -3], radius: 0.5, labels: [drop]}
  - {id: H, center: [3, 0], radius: 0.5, labels: [home]}
  - {id: O, center: [0, 3], radius: 0.5, labels: [obs]}
  - {id: C, center: [-3, 3], radius: 0.5, labels: [c]}
specification: "F[0,50] (drop & F[3,15] home) & G !obs & (!c U[1,8] drop)"
""")

CENTRES = {"A": (-3.0, 0.0), "D": (0.0, -3.0), "H": (3.0, 0.0)}


def hand_built_execution(formula: str | None = None, steps=(("A", "D", 3.0), ("D", "H", 4.0), ("H", "H", 1.0)),
                         mission_text: str = MISSION) -> Execution:
    """By default A → D in 3 s, D → H in 4 s, then a 1 s stay at H as the cycle: arrivals at 3, 7
    (and 8). ``steps``: ``(source, target, duration)``, the last one the cycle."""
    mission = load_mission_text(mission_text, "hand-built")
    # straight legs, the real position swaying around the nominal one, driven, with margins to draw
    replay = hand_replay([(source, target, duration, line(CENTRES[source], CENTRES[target]))
                          for source, target, duration in steps],
                         wobble=0.01, driven=True, margins=(0.01, 0.01, 0.1, 1.0, 1.0))
    return hand_execution(mission, replay, formula)


@pytest.fixture(scope="module")
def ex():
    return hand_built_execution()


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


@pytest.mark.parametrize("name", ["errors", "velocities", "inputs"])
def test_time_series_figures_span_the_whole_replay(ex, name):
    fig = plots.FIGURES[name](ex)
    axes = [ax for ax in fig.axes if ax.get_xlabel() or ax.get_shared_x_axes().get_siblings(ax)]
    assert len(axes) == 2  # one per coordinate
    for ax in axes:
        # the replay runs from 0 to 3 + 4 + 1 = 8 s
        assert ax.get_xlim() == pytest.approx((0.0, 8.0))
    # every step's boundary is marked, on every axes
    for ax in axes:
        marks = sorted({round(line.get_xdata()[0], 6) for line in ax.get_lines()
                        if len(set(line.get_xdata())) == 1 and line.get_color() == "0.6"})
        assert marks == [0.0, 3.0, 7.0]
    names = {t.get_text() for t in axes[0].texts}
    assert {"A→D", "D→H", "stay H"} <= names


def test_tube_figure_time_axis_spans_the_whole_replay(ex):
    fig = tube_zoom_figure(ex)
    _, over_time = fig.axes[:2]
    assert over_time.get_xlim() == pytest.approx((0.0, 8.0))


def _window_bars(fig):
    return {p.get_gid(): p for ax in fig.axes for p in ax.patches if isinstance(p, Rectangle) and p.get_gid()}


def test_every_timed_operator_is_on_the_timeline_relative_to_its_opening(ex):
    fig = timeline_figure(ex)
    ax = fig.axes[0]
    rows = [t.get_text().strip() for t in ax.get_yticklabels()]
    assert rows == ["replayed steps", "F[0,50] (drop & F[3,15] home)", "F[3,15] home", "G !obs", "!c U[1,8] drop"]
    bars = _window_bars(fig)
    # the nested F[3,15] home is opened where drop & F[3,15] home first held: on arrival at D, at 3 s
    nested = bars["window F[3,15] home opened at 3"]
    assert (nested.get_x(), nested.get_width()) == pytest.approx((3 + 3, 15 - 3))
    outer = bars["window F[0,50] (drop & F[3,15] home) opened at 0"]
    assert (outer.get_x(), outer.get_width()) == pytest.approx((0, 50))
    until = bars["window !c U[1,8] drop opened at 0"]
    assert (until.get_x(), until.get_width()) == pytest.approx((1, 7))
    assert "window G !obs opened at 0" in bars
    # each was met where the run says: arrival at D (3 s), at H (7 s)
    met = {(round(float(line.get_xdata()[0]), 6), line.get_gid()) for line in ax.get_lines() if line.get_gid()
           and line.get_gid().startswith("met ")}
    assert {(3.0, "met F[0,50] (drop & F[3,15] home)"), (7.0, "met F[3,15] home"), (3.0, "met !c U[1,8] drop")} <= met
    # nothing drawn as failed: the formula is satisfied
    assert not [line for line in ax.get_lines() if (line.get_gid() or "").startswith("failed ")]
    # the legend says what is drawn: transitions and stays apart, one entry per operator kind
    legend = {t.get_text() for t in fig.legends[0].get_texts()}
    assert {"transition (→ target)", "stay in a region", "F window (eventually)", "G window (always)",
            "U window (until)"} <= legend
    assert not any("unlabelled" in t for t in legend)


def test_a_window_that_is_missed_is_drawn_failed_at_its_end():
    ex = hand_built_execution("F[0,2] home")
    fig = timeline_figure(ex)
    failed = [line for line in fig.axes[0].get_lines() if (line.get_gid() or "") == "failed F[0,2] home"]
    assert len(failed) == 1 and failed[0].get_xdata()[0] == pytest.approx(2.0)


def test_workspace_draws_labels_above_the_paths_and_the_legend_outside(ex):
    fig = workspace_figure(ex)
    ax = fig.axes[0]
    path_z = max(line.get_zorder() for line in ax.get_lines())
    labels = [t for t in ax.texts if t.get_text() in {"A", "D", "H", "O", "C"} or t.get_text().startswith("O\n")]
    assert labels and all(t.get_zorder() > path_z for t in labels)
    assert all(t.get_path_effects() for t in labels)  # a halo
    assert not ax.get_legend() and fig.legends  # the legend lies outside the axes
    real, nominal = (next(line for line in ax.get_lines() if line.get_label().startswith(k)) for k in ("real", "nominal"))
    assert nominal.get_zorder() > real.get_zorder() and nominal.get_linewidth() < real.get_linewidth()
    # the tube: one band of discs along the whole nominal path, no gap wider than a radius
    band = next(c for c in ax.collections if c.get_label() == "tube")
    e = ex.context.tube.e_radius
    centres = np.array([(p.vertices.max(axis=0) + p.vertices.min(axis=0)) / 2 for p in band.get_paths()])
    radii = np.array([(p.vertices.max(axis=0) - p.vertices.min(axis=0))[0] / 2 for p in band.get_paths()])
    assert radii == pytest.approx(np.full(len(radii), e))
    _, _, nominal, _ = ex.replay.trajectory()
    nearest = np.min(np.linalg.norm(nominal[:, None, :2] - centres[None, :, :], axis=2), axis=1)
    assert nearest.max() <= e / 8 + 1e-9  # every point of the path has a disc centred next to it


def test_the_figures_are_listed_with_their_kind_and_span(ex):
    names = drawn_figures(ex)
    assert names == ["workspace", "errors", "velocities", "inputs", "tube", "timeline"]
    spans = {n: figure_entry(ex, n, f"{n}.png") for n in names}
    assert spans["errors"].kind == "time-series" and spans["errors"].span == [0.0, 8.0]
    assert spans["timeline"].kind == "timeline" and spans["timeline"].span[1] >= 50
    assert spans["workspace"].path == "workspace.png"


def test_user_text_reaches_the_figures_as_written(ex):
    fig = workspace_figure(ex)
    fig.canvas.draw()  # mathtext would fail on an unbalanced or odd $ in the mission's name
    assert "hand-built \\$x\\$" in fig.axes[0].get_title()


def test_an_untimed_until_is_on_the_timeline_and_met_where_the_run_says():
    ex = hand_built_execution("!c U home")
    fig = timeline_figure(ex)
    bars = _window_bars(fig)
    until = bars["window !c U home opened at 0"]
    assert until.get_x() == pytest.approx(0.0) and until.get_x() + until.get_width() >= 8.0  # [0, inf)
    met = [line for line in fig.axes[0].get_lines() if line.get_gid() == "met !c U home"]
    assert len(met) == 1 and met[0].get_xdata()[0] == pytest.approx(7.0)  # arrival at H


# -- what a reader of the figures must be able to see ------------------------------------------

#: A 1 s stay at the start, two long legs, a 1 s stay at D as the cycle: the stays are short
#: against the whole replay (32 s); the last leg ends braking with the largest inputs of the replay.
WAITS = (("A", "A", 1.0), ("A", "H", 20.0), ("H", "D", 10.0), ("D", "D", 1.0))


@pytest.fixture(scope="module")
def waits():
    return hand_built_execution("F[0,50] drop & G !obs", steps=WAITS)


def _inside(box, pts):
    return (pts[:, 0] >= box.x0) & (pts[:, 0] <= box.x1) & (pts[:, 1] >= box.y0) & (pts[:, 1] <= box.y1)


def test_workspace_marks_the_stays_as_well_as_the_arrivals(ex, waits):
    def visits(execution):
        fig = workspace_figure(execution)
        return {t.get_gid().split()[1]: t.get_text() for t in fig.axes[0].texts if (t.get_gid() or "").startswith("visits")}

    # 1 s at the start in A, arrivals at H and D, and the closing 1 s stay at D
    assert visits(waits) == {"A": "t = 0.0–1.0 s", "H": "t = 21.0 s", "D": "t = 31.0–32.0 s"}
    assert visits(ex) == {"D": "t = 3.0 s", "H": "t = 7.0–8.0 s"}


@pytest.mark.parametrize("name", ["errors", "velocities", "inputs", "tube", "timeline"])
def test_every_step_is_named_and_the_names_do_not_overlap(waits, name):
    fig = plots.FIGURES[name](waits)
    fig.draw_without_rendering()
    texts = [t for ax in fig.axes for t in ax.texts if t.get_text() in {"stay A", "A→H", "H→D", "stay D", "→H", "→D"}]
    names = {t.get_text() for t in texts}
    if name == "timeline":
        assert names == {"stay A", "→H", "→D", "stay D"}
    else:
        assert names == {"stay A", "A→H", "H→D", "stay D"}
    boxes = [t.get_window_extent() for t in texts]
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not a.overlaps(b)


@pytest.mark.parametrize("name", ["errors", "velocities", "inputs", "tube", "timeline"])
def test_no_legend_hides_data(waits, name):
    fig = plots.FIGURES[name](waits)
    fig.draw_without_rendering()
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    assert legends
    for legend in legends:
        box = legend.get_window_extent()
        for ax in fig.axes:
            for curve in ax.get_lines():
                if len(curve.get_xdata()) <= 2:
                    continue
                pts = curve.get_transform().transform(curve.get_xydata())
                shown = pts[_inside(ax.bbox, pts)]
                assert not _inside(box, shown).any(), f"the legend hides {curve.get_label()}"


def test_overlapping_windows_of_one_operator_do_not_pile_up():
    ex = hand_built_execution("G F home")
    occ = next(o for o in timeline_occurrences(ex) if o.text == "F home")
    assert len(occ.activations) >= 3  # opened at every position, each window unbounded
    fig = timeline_figure(ex)
    ax = fig.axes[0]
    row = [t.get_text().strip() for t in ax.get_yticklabels()].index("F home")
    bars = [p for p in ax.patches if isinstance(p, Rectangle) and (p.get_gid() or "").startswith("window")
            and abs(p.get_y() + p.get_height() / 2 - row) < 0.5]
    # at any point of the row, at most two layers: the union of the windows and the tightest over it
    for t in np.linspace(0, timeline_end(ex), 200):
        for y in np.linspace(row - 0.25, row + 0.25, 21):
            assert sum(p.get_x() <= t <= p.get_x() + p.get_width() and p.get_y() <= y <= p.get_y() + p.get_height()
                       for p in bars) <= 2
    # every opening is still marked
    ticks = {round(float(line.get_xdata()[0]), 6) for line in ax.get_lines() if line.get_marker() == "|"
             and abs(float(line.get_ydata()[0]) - row) < 0.5}
    assert ticks == {round(a.opened_at, 6) for a in occ.activations}


def _tube_radius_pt(ax) -> float:
    fig = ax.get_figure()
    band = next((c for c in ax.collections if c.get_label() == "tube"), None)
    if band is None:
        return 0.0
    v = band.get_paths()[0].vertices
    radius = (v[:, 0].max() - v[:, 0].min()) / 2
    x0, x1 = ax.get_xlim()
    return radius * ax.bbox.width / abs(x1 - x0) * 72 / fig.dpi


@pytest.mark.parametrize("e", [0.1, 0.005])
def test_the_tube_on_the_workspace_can_be_seen(e):
    text = MISSION.replace("e_radius: 0.1,", f"e_radius: {e},")
    assert "e_radius: 0.1," in MISSION
    ex = hand_built_execution(mission_text=text)
    fig = workspace_figure(ex)
    fig.draw_without_rendering()
    main = fig.axes[0]
    tube = next(t.get_text() for t in fig.legends[0].get_texts() if t.get_text().startswith("tube"))
    if _tube_radius_pt(main) >= TUBE_VISIBLE_PT:
        assert "to scale" in tube and len(fig.axes) == 1
    else:  # too thin at the workspace's scale: a zoom shows it, and the legend says so
        assert "too thin" in tube and "to scale)" not in tube
        assert max(_tube_radius_pt(ax) for ax in fig.axes[1:]) >= 5 * TUBE_VISIBLE_PT
    assert (e == 0.1) == ("to scale" in tube)
    # nothing drawn off the page
    page = fig.bbox
    for artist in [*fig.legends, *fig.axes]:
        box = artist.get_tightbbox() if artist in fig.axes else artist.get_window_extent()
        assert page.x0 - 1 <= box.x0 and box.x1 <= page.x1 + 1 and page.y0 - 1 <= box.y0 and box.y1 <= page.y1 + 1


def test_a_violated_trial_is_crossed_in_a_colour_no_kind_of_disturbance_uses(ex):
    from dataclasses import replace

    from matplotlib.colors import to_rgb

    kinds = ["bang-bang", "optimised", "random", "worst-direction"]
    rows = [{"trial": k, "kind": kinds[k % 4], "tube_ratio": 0.5 + 0.1 * k, "least_avoided_clearance": 0.02,
             "satisfied": k != 3} for k in range(8)]
    fig = trials_figure(replace(ex, trials=hand_trials(rows)))
    for ax in fig.axes:
        crosses = {to_rgb(line.get_color()) for line in ax.get_lines() if line.get_marker() == "x"}
        kind_colours = {to_rgb(line.get_color()) for line in ax.get_lines() if line.get_label() in kinds}
        assert crosses and len(kind_colours) == 4 and not crosses & kind_colours
