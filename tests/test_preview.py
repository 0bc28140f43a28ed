"""The mission preview of `tubeplan check --plot`, against the holding conditions worked out by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import PAPER
from matplotlib.patches import Circle

from tubeplan.cli.commands import cli
from tubeplan.model.missionfile import load_mission
from tubeplan.report.preview import least_residuals, preview_figure
from tubeplan.stages.check import check_mission


@pytest.fixture(scope="module")
def paper_report():
    return check_mission(load_mission(PAPER))


def _held_by_hand(x: float, y: float, b: float) -> bool:
    """The paper's robot at rest at (x, y) with |u_i| <= b: ``u1 = -x^2/4`` and ``u2 + u2^3/10 = -c`` with
    ``c = y^2/4 + (0.1 - 0.1 e^-x)/(1 + e^-x)``; ``u2 + u2^3/10`` is increasing, so it is reachable
    iff ``|c| <= b + b^3/10``."""
    c = 0.25 * y**2 + (0.1 - 0.1 * math.exp(-x)) / (1 + math.exp(-x))
    return 0.25 * x**2 <= b and abs(c) <= b + 0.1 * b**3


def test_preview_of_the_paper_marks_the_regions_that_cannot_be_held(paper_report):
    m, sets = paper_report.mission, paper_report.sets
    assert not sets.input.empty
    b = min(min(-lo, hi) for lo, hi in zip(sets.input.lower, sets.input.upper))
    expected = {g.id for g in m.regions if not _held_by_hand(*g.center, b)}
    assert expected and expected != {g.id for g in m.regions}  # some can be held, some cannot
    fig = preview_figure(paper_report, grid=41)
    ax = fig.axes[0]
    marked = set()
    for t in ax.texts:
        if "not holdable" in t.get_text():
            x, y = t.get_position()
            nearest = min(m.regions, key=lambda g: abs(g.center[0] - x) + abs(g.center[1] - g.radius - y))
            marked.add(nearest.id)
    assert marked == expected
    # the start (-3.8, 3.8) drifts upward faster than any input pulls it down
    assert not _held_by_hand(*m.robot.initial_position, b)
    assert any(t.get_text() == "start cannot be held" for t in ax.texts)
    assert "infeasible" in ax.get_title()


def test_the_holdability_shading_matches_the_hand_condition(paper_report):
    m, sets = paper_report.mission, paper_report.sets
    b = min(min(-lo, hi) for lo, hi in zip(sets.input.lower, sets.input.upper))
    rng = np.random.default_rng(3)
    pts = rng.uniform(-5, 5, size=(200, 2))
    res = least_residuals(m, pts, sets.input)
    # the least residual by hand: each coordinate's excess once the input is at its bound
    for (x, y), r in zip(pts, res):
        c = 0.25 * y**2 + (0.1 - 0.1 * math.exp(-x)) / (1 + math.exp(-x))
        by_hand = math.hypot(max(0.0, 0.25 * x**2 - b), max(0.0, abs(c) - (b + 0.1 * b**3)))
        assert r == pytest.approx(by_hand, abs=1e-5)


@pytest.mark.slow
def test_check_plot_writes_the_preview_and_keeps_the_status(tmp_path):
    out = tmp_path / "preview.png"
    result = CliRunner().invoke(cli, ["check", str(PAPER), "--plot", str(out)])
    assert result.exit_code == 1  # the paper's mission is infeasible, with or without a picture
    assert out.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")


def test_check_plot_refuses_an_unknown_format_before_checking(tmp_path):
    result = CliRunner().invoke(cli, ["check", str(PAPER), "--plot", str(tmp_path / "preview.gif")])
    assert result.exit_code == 2
    assert "the file name must end in .png, .svg or .pdf" in result.output
    assert not (tmp_path / "preview.gif").exists()


def _region_fills(ax, region):
    """The face colours of the discs drawn for ``region`` (its own radius, filled, not the white underlay)."""
    return [tuple(p.get_facecolor()[:3]) for p in ax.patches
            if isinstance(p, Circle) and p.get_fill() and p.radius == pytest.approx(region.radius)
            and tuple(p.center) == pytest.approx(tuple(region.center[:2])) and p.get_facecolor()[:3] != (1, 1, 1)]


def test_obstacles_are_drawn_apart_from_the_other_regions(paper_report):
    m = paper_report.mission
    fig = preview_figure(paper_report, grid=21)
    ax = fig.axes[0]
    obstacles = [g for g in m.regions if "obs" in g.labels]
    others = [g for g in m.regions if "obs" not in g.labels]
    assert obstacles and others
    obstacle_colours = {c for g in obstacles for c in _region_fills(ax, g)}
    other_colours = {c for g in others for c in _region_fills(ax, g)}
    assert len(obstacle_colours) == 1 and len(other_colours) == 1 and obstacle_colours != other_colours
    assert "region to avoid (obstacle)" in {t.get_text() for t in fig.legends[0].get_texts()}


def test_the_start_marker_hides_no_label(paper_report):
    m = paper_report.mission
    start = m.robot.initial_position
    home = next(g for g in m.regions if math.dist(start, g.center) < g.radius)  # the start lies in a region
    fig = preview_figure(paper_report, grid=21)
    ax = fig.axes[0]
    fig.draw_without_rendering()
    star = next(line for line in ax.get_lines() if line.get_marker() == "*")
    x, y = ax.transData.transform(start[:2])
    half = star.get_markersize() / 2 * fig.dpi / 72
    assert any(t.get_text() == home.id for t in ax.texts)  # the start's region is named ...
    for t in ax.texts:  # ... and no text lies under the marker
        box = t.get_window_extent()
        assert box.x1 < x - half or box.x0 > x + half or box.y1 < y - half or box.y0 > y + half, t.get_text()
