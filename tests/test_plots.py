"""The figures of an execution, read back from the figure objects, on a hand-built replay (no solver)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from helpers import hand_built_mission, line, transition_result
from matplotlib.patches import Rectangle

from tubeplan import plots
from tubeplan.execute import Execution, Replay, Segment, judge_replay
from tubeplan.mission import load_mission_text
from tubeplan.mitl import parse
from tubeplan.tube import compute_tube

MISSION = hand_built_mission("hand-built $x$", """\
  - {id: D, center: [0, -3], radius: 0.5, labels: [drop]}
  - {id: H, center: [3, 0], radius: 0.5, labels: [home]}
  - {id: O, center: [0, 3], radius: 0.5, labels: [obs]}
  - {id: C, center: [-3, 3], radius: 0.5, labels: [c]}
specification: "F[0,50] (drop & F[3,15] home) & G !obs & (!c U[1,8] drop)"
""")

def hand_built_execution(formula: str | None = None) -> Execution:
    """A → D in 3 s, D → H in 4 s, then a 1 s stay at H as the cycle: arrivals at 3, 7 (and 8)."""
    mission = load_mission_text(MISSION, "hand-built")
    a, d, h = (-3.0, 0.0), (0.0, -3.0), (3.0, 0.0)
    # straight legs, the real position swaying around the nominal one, driven, with margins to draw
    leg = dict(wobble=0.01, driven=True, margins=(0.01, 0.01, 0.1, 1.0, 1.0))
    segs = (Segment("A", "D", 0, 3, 0.0, transition_result("A", "D", 0.0, 3.0, line(a, d), **leg)),
            Segment("D", "H", 3, 7, 3.0, transition_result("D", "H", 3.0, 4.0, line(d, h), **leg)),
            Segment("H", "H", 7, 8, 7.0, transition_result("H", "H", 7.0, 1.0, line(h, h), **leg)))
    replay = Replay(segs, prefix_steps=2, cycle_len=1, repetitions=1)
    tube = compute_tube(mission)
    f = parse(formula or mission.specification)
    j = judge_replay(replay, mission, tube, f)
    report = {"mission": {"name": mission.name, "sha256": mission.sha256}, "formula": formula or mission.specification,
              "satisfied": j.satisfied, "verdicts": j.verdicts.to_dict(), "margins": j.margins.to_dict(), "failure": None,
              "transitions": [], "tube": tube.to_dict(), "generator": {"tubeplan": "test"}}
    ctx = SimpleNamespace(mission=mission, tube=tube)
    return Execution(report, replay, ctx, f, j.realised, j.satisfied)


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
    fig = plots.tube_zoom_figure(ex)
    _, over_time = fig.axes[:2]
    assert over_time.get_xlim() == pytest.approx((0.0, 8.0))


def _window_bars(fig):
    return {p.get_gid(): p for ax in fig.axes for p in ax.patches if isinstance(p, Rectangle) and p.get_gid()}


def test_every_timed_operator_is_on_the_timeline_relative_to_its_opening(ex):
    fig = plots.timeline_figure(ex)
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
    fig = plots.timeline_figure(ex)
    failed = [line for line in fig.axes[0].get_lines() if (line.get_gid() or "") == "failed F[0,2] home"]
    assert len(failed) == 1 and failed[0].get_xdata()[0] == pytest.approx(2.0)


def test_workspace_draws_labels_above_the_paths_and_the_legend_outside(ex):
    fig = plots.workspace_figure(ex)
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
    names = plots.drawn_figures(ex)
    assert names == ["workspace", "errors", "velocities", "inputs", "tube", "timeline"]
    spans = {n: plots.figure_entry(ex, n, f"{n}.png") for n in names}
    assert spans["errors"]["kind"] == "time-series" and spans["errors"]["span"] == [0.0, 8.0]
    assert spans["timeline"]["kind"] == "timeline" and spans["timeline"]["span"][1] >= 50
    assert spans["workspace"]["path"] == "workspace.png"


def test_user_text_reaches_the_figures_as_written(ex):
    fig = plots.workspace_figure(ex)
    fig.canvas.draw()  # mathtext would fail on an unbalanced or odd $ in the mission's name
    assert "hand-built \\$x\\$" in fig.axes[0].get_title()


def test_an_untimed_until_is_on_the_timeline_and_met_where_the_run_says():
    ex = hand_built_execution("!c U home")
    fig = plots.timeline_figure(ex)
    bars = _window_bars(fig)
    until = bars["window !c U home opened at 0"]
    assert until.get_x() == pytest.approx(0.0) and until.get_x() + until.get_width() >= 8.0  # [0, inf)
    met = [line for line in fig.axes[0].get_lines() if line.get_gid() == "met !c U home"]
    assert len(met) == 1 and met[0].get_xdata()[0] == pytest.approx(7.0)  # arrival at H
