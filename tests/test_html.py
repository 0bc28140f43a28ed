"""report.html: valid HTML, self-contained (every figure a data: URI, no script, no network), read by a
real headless browser (Chromium) with no broken image, laid out for a phone's width and printed whole."""
from __future__ import annotations

import base64
import dataclasses
import html
import json
import os
import re
import shutil
import subprocess
import tempfile
import unicodedata
import urllib.parse
from fractions import Fraction
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

import pytest
from click.testing import CliRunner
from helpers import hand_trials
from test_plots import hand_built_execution

from tubeplan.cli.commands import cli
from tubeplan.control.tube import Premise
from tubeplan.model.mitl import parse
from tubeplan.report import plots
from tubeplan.report.figures import drawn_figures, figure_entry
from tubeplan.report.htmlreport import figure_images, render_html, write_html
from tubeplan.stages.judge import Guarantee, VerdictRecord

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
ARTIFACTS = Path(os.environ.get("TUBEPLAN_TEST_ARTIFACTS", Path(__file__).parent / "artifacts"))
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}


class _Tags(HTMLParser):
    """Every start tag with its attributes, and whether the non-void tags are balanced."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack, self.tags, self.errors = [], [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.stack[-1] if self.stack else None}>")
        else:
            self.stack.pop()


def check_page(text: str, figures: int, page: Path | None = None) -> list:
    """Assert ``text`` is a valid, self-contained page with ``figures`` embedded images; return its tags.

    Its links go to anchors of the page, or, for a page read from ``page``, to files that exist
    relative to the page's folder.
    """
    html5lib = pytest.importorskip("html5lib", reason="html5lib (test extra) validates the page")
    html5lib.HTMLParser(strict=True).parse(text)  # raises on any parse error
    parser = _Tags()
    parser.feed(text)
    parser.close()
    assert not parser.errors and not parser.stack, (parser.errors, parser.stack)
    tags = parser.tags
    images = [a for t, a in tags if t == "img"]
    assert len(images) == figures
    for a in images:
        m = re.fullmatch(r"data:(image/png|image/svg\+xml);base64,([A-Za-z0-9+/=]+)", a["src"])
        assert m, a["src"][:60]
        data = base64.b64decode(m.group(2), validate=True)
        assert data.startswith(b"\x89PNG\r\n\x1a\n") or b"<svg" in data[:2000]
        assert a.get("alt")
    assert not [t for t, _ in tags if t in ("script", "iframe", "object", "embed", "link")]
    ids = {a["id"] for _, a in tags if "id" in a}
    for t, a in tags:  # nothing to fetch: images embedded, links to anchors of the page or to files beside it
        assert a.get("src", "data:").startswith("data:"), (t, a)
        href = a.get("href")
        if href is None:
            continue
        if href.startswith("#"):
            assert href[1:] in ids, href
        else:
            assert page is not None and "://" not in href and not href.startswith("/"), href
            assert (page.parent / urllib.parse.unquote(href)).is_file(), href
    return tags


class _Tables(HTMLParser):
    """Every table of a page: its header cells' text and its rows, each a list of its cells' text."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.tables, self.cell = [], None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append({"headers": [], "rows": []})
        elif tag == "tr" and self.tables:
            self.row = []
        elif tag in ("th", "td"):
            self.cell = []

    def handle_endtag(self, tag):
        if tag in ("th", "td") and self.cell is not None:
            text = " ".join("".join(self.cell).split())
            (self.tables[-1]["headers"] if tag == "th" else self.row).append(text)
            self.cell = None
        elif tag == "tr" and self.row:
            self.tables[-1]["rows"].append(self.row)
            self.row = []

    def handle_data(self, data):
        if self.cell is not None:
            self.cell.append(data)


def tables(text: str) -> list:
    parser = _Tables()
    parser.row = []
    parser.feed(text)
    return parser.tables


def table(text: str, first_header: str, header: str) -> dict:
    """The table of the page whose headers start with ``first_header`` and hold ``header``."""
    found = [t for t in tables(text) if t["headers"][:1] == [first_header] and header in t["headers"]]
    assert len(found) == 1, [t["headers"] for t in tables(text)]
    return found[0]


@pytest.fixture(scope="module")
def ex():
    return hand_built_execution()


@pytest.fixture(scope="module")
def images(ex):
    """The figures of ``ex``, drawn once for the tests that only show them."""
    return figure_images(ex)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def test_the_page_is_valid_html_with_every_figure_embedded(ex, tmp_path):
    path = write_html(ex, tmp_path / "report.html")
    text = path.read_text(encoding="utf-8")
    check_page(text, figures=len(drawn_figures(ex)))
    # what the page must hold
    for needed in ("Verdicts and guarantee", "Plan", "Formula and windows", "Tube certificate", "Transitions replayed",
                   "F[3,15] home", "!c U[1,8] drop", "G !obs"):
        assert needed in text, needed
    # the plan: the states reached, with their arrival times
    plan = table(text, "#", "planned arrival [s]")["rows"]
    assert ["1", "→ D", "3", "3", "drop", "prefix"] in plan
    assert ["2", "→ H", "7", "7", "home", "prefix"] in plan


def test_user_text_is_escaped(ex):
    mission = dataclasses.replace(ex.mission, name="<script>alert(1)</script> & co", sha256="0")
    ex2 = dataclasses.replace(ex, context=SimpleNamespace(mission=mission, tube=ex.context.tube),
                              formula=parse("a <-> b"))
    text = render_html(ex2, [])
    assert "<script>" not in text and "&lt;script&gt;alert(1)&lt;/script&gt; &amp; co" in text
    assert "a &lt;-&gt; b" in text


@pytest.mark.slow
def test_figures_written_as_files_are_embedded_as_written(ex, tmp_path):
    kept: dict = {}
    paths = plots.save_figures(ex, tmp_path / "plots", "svg", images=kept)
    entries = [figure_entry(ex, p.stem, p) for p in paths]
    for p in paths:
        p.write_bytes(b"not read back")  # the page embeds the bytes it was given, not the files' content
    images = figure_images(dataclasses.replace(ex, figures=tuple(entries)), kept)
    assert [e.name for e, _ in images] == [p.stem for p in paths]
    prefix = "data:image/svg+xml;base64,"
    assert all(uri.startswith(prefix) for _, uri in images)
    assert [base64.b64decode(uri[len(prefix):]) for _, uri in images] == [kept[p.stem] for p in paths]
    assert all(kept[p.stem].lstrip().startswith(b"<?xml") for p in paths)
    assert [e.path for e, _ in images] == [str(p) for p in paths]


def _chromium(*args, timeout=90):
    profile = tempfile.mkdtemp(prefix="tubeplan-chromium-")
    try:
        return subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", *args], capture_output=True, text=True, timeout=timeout)
    finally:
        shutil.rmtree(profile, ignore_errors=True)


# Injected into a copy of the page (the page itself has no script): after loading, count the images
# that did not decode and every resource fetched.
PROBE = """<script>
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var broken = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); }).length;
  var fetched = performance.getEntriesByType("resource").map(function (r) { return r.name; });
  var out = document.createElement("pre");
  out.id = "probe";
  out.textContent = JSON.stringify({images: imgs.length, broken: broken, fetched: fetched});
  document.body.appendChild(out);
});
</script>"""


def browser_check(page: Path, name: str, widths=(1400,)) -> dict:
    """Load ``page`` in headless Chromium: the probe's findings; a screenshot at each of ``widths``
    in the artefacts folder."""
    probe = page.with_name(page.stem + ".probe.html")
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"), encoding="utf-8")
    done = _chromium("--virtual-time-budget=10000", "--dump-dom", probe.as_uri())
    m = re.search(r'<pre id="probe">(.*?)</pre>', done.stdout, re.S)
    assert m, done.stderr[-2000:]
    found = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    for width in widths:
        shot = ARTIFACTS / f"{name}-{width}.png"
        _chromium(f"--screenshot={shot}", f"--window-size={width},2000", "--hide-scrollbars", page.as_uri())
        assert shot.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    return found


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium browser installed (Debian: apt-get install chromium)")
def test_a_browser_loads_the_page_with_no_broken_image(ex, tmp_path):
    page = write_html(ex, tmp_path / "report.html")
    found = browser_check(page, "report-hand-built")
    assert found["images"] == len(drawn_figures(ex))
    assert found["broken"] == 0
    assert found["fetched"] == []  # nothing from the network, nothing from disk


@pytest.mark.slow
def test_run_writes_report_html_with_every_figure_and_every_deadline(tmp_path):
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["run", "-q", str(MISSIONS / "deadline.yaml"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "report.json").read_text())
    page = out / "report.html"
    assert report["html"] == str(page)
    text = page.read_text(encoding="utf-8")
    check_page(text, figures=len(report["plots"]), page=page)  # the links to the figures' files resolve
    # the figure list: each with its kind and span; the time series cover the whole replay
    end = max(t["end"] for t in report["transitions"])
    kinds = {f["name"]: f for f in report["figures"]}
    assert [f["path"] for f in report["figures"]] == report["plots"]
    for name in ("errors", "velocities", "inputs"):
        assert kinds[name]["kind"] == "time-series" and kinds[name]["span"] == pytest.approx([0.0, end])
    # the until's deadline is on the page and in the margins
    (until,) = [w for w in report["margins"]["windows"] if w["operator"] == "U"]
    assert until["text"] == "!mud U[4,10] goal" and until["deadline"] == 10
    assert "!mud U[4,10] goal" in text
    if CHROMIUM is not None:
        found = browser_check(page, "report-deadline", widths=(1400, 420))
        assert (found["broken"], found["fetched"]) == (0, [])
    # execute --html, with the WTS for the abstraction's tables; no --plots: the figures are drawn for the page
    page2 = tmp_path / "execute.html"
    result = CliRunner().invoke(cli, ["execute", "-q", str(MISSIONS / "deadline.yaml"), str(out / "run.json"),
                                      "-o", str(tmp_path / "r.json"), "--html", str(page2), "--wts",
                                      str(out / "wts.json")])
    assert result.exit_code == 0, result.output
    text = page2.read_text(encoding="utf-8")
    check_page(text, figures=len(report["plots"]), page=page2)
    assert "Transitions with their durations" in text and "Rejected pairs" in text
    assert json.loads((tmp_path / "r.json").read_text())["html"] == str(page2)


ROWS = 40  # rows of each long table: far more than a screen (or a fixed-height box) shows


def long_page(ex) -> tuple:
    """``(execution, WTS document)`` with long tables: ROWS replayed steps, ROWS transitions and ROWS
    rejected pairs of the abstraction, ROWS Monte Carlo trials, and a guarantee with proven and
    assumed premises; every row's text is its own (``p007``, ``q007``, ...)."""
    base = ex.replay.segments[0]
    steps = [dataclasses.replace(base, source=f"p{k:03d}", target=f"q{k:03d}", planned_start=Fraction(3 * k),
                                 planned_end=Fraction(3 * k + 3), start=3.0 * k, exact_start=Fraction(3 * k),
                                 result=dataclasses.replace(base.result, margins=dataclasses.replace(
                                     base.result.margins, min_obstacle_clearance=0.5 + k / 1000)))
             for k in range(ROWS)]
    guarantee = Guarantee("all admissible disturbances", 0.05, "lmi", {"satisfied": True},
                          (Premise("every Jacobian lies in the box", True, "interval arithmetic"),
                           Premise("the real disturbance has norm at most 0.05", False,
                                   "an assumption about the robot's environment")))
    trials = hand_trials([{"trial": k, "kind": "constant", "disturbance": f"push t{k:03d}", "satisfied": True,
                           "tube_ratio": 0.5, "least_avoided_clearance": 0.3, "failure": None} for k in range(ROWS)])
    wts = {"transitions": [{"source": f"a{k:03d}", "target": f"b{k:03d}", "duration": 2.5,
                            "stats": {"solves": 10, "max_e_deviation": 0.01, "max_tube_ratio": 0.4,
                                      "min_obstacle_clearance": 0.2, "median_solve_ms": 3.0, "solver_fallbacks": 0}}
                           for k in range(ROWS)],
           "rejected": [{"source": f"r{k:03d}", "target": f"s{k:03d}", "reason": f"no move {k:03d}"}
                        for k in range(ROWS)]}
    replay = dataclasses.replace(ex.replay, segments=tuple(steps))
    return dataclasses.replace(ex, replay=replay, guarantee=guarantee, trials=trials), wts


def every_row_token(tokens: str) -> list:
    """Each long table's rows by the text that is theirs: (token, how often the page shows it)."""
    return ([(f"q{k:03d}", 2) for k in range(ROWS)]  # the plan's state reached, and the replayed transition's target
            + [(f"p{k:03d}", 1) for k in range(ROWS)]  # the replayed transition's source
            + [(f"a{k:03d}", 1) for k in range(ROWS)] + [(f"b{k:03d}", 1) for k in range(ROWS)]
            + [(f"r{k:03d}", 1) for k in range(ROWS)] + [(f"no move {k:03d}", 1) for k in range(ROWS)]
            + [(f"push t{k:03d}", 1) for k in range(ROWS)])


def test_every_header_cell_says_what_its_column_is(ex, images):
    long_ex, wts = long_page(ex)
    text = render_html(long_ex, images, wts)
    found = tables(text)
    assert len(found) >= 10  # verdicts, premises, plan, windows, margins, tube, transitions, abstraction (2), trials, figures
    for t in found:
        assert t["headers"] and all(t["headers"]), t["headers"]
        assert all(len(row) == len(t["headers"]) for row in t["rows"]), t["headers"]


def test_an_assumed_premise_is_not_shown_as_a_failure(ex):
    long_ex, wts = long_page(ex)
    text = render_html(long_ex, [], wts)
    badges = re.findall(r'<span class="badge ([a-z ]+)">([^<]*)</span>', text)
    assert ("ok", "proven") in badges
    assumed = [style for style, word in badges if word == "assumed"]
    assert assumed == ["assumed"]  # a style of its own, neither red nor green
    assert ".assumed { background: #fff; color: #3d4852;" in text  # dark grey on white, outlined
    # a failure is still red
    failed = dataclasses.replace(long_ex.verdicts, tube=VerdictRecord(False, explanation="left the tube"))
    text = render_html(dataclasses.replace(long_ex, verdicts=failed), [], wts)
    assert ("bad", "violated") in re.findall(r'<span class="badge ([a-z ]+)">([^<]*)</span>', text)


def test_the_clearances_are_named_for_what_they_measure(ex):
    text = render_html(ex, [])
    transitions = table(text, "from", "least gap to the other regions [m]")
    assert transitions["rows"][0][-1] == "1"  # the leg's least gap to any region other than its source and target
    margins = dict(table(text, "margin", "value")["rows"])
    # the margins: the regions the formula avoids (!c and !obs: regions C and O), and those alone
    assert margins["least gap to the regions to avoid [m]"] == "2.4"
    assert margins["least gap to C (to avoid) [m]"] == "2.4" and margins["least gap to O (to avoid) [m]"] == "3.64"
    assert "here c, obs: C, O" in text
    assert "obstacle clearance" not in text


def test_the_summary_comes_first_with_a_link_to_every_section(ex):
    long_ex, wts = long_page(ex)
    text = render_html(long_ex, [], wts)
    summary = re.search(r'<section class="summary"[^>]*>(.*?)</section>', text, re.S).group(1)
    assert text.index("<section") < text.index("<h2")  # before every section
    facts = dict(zip([html.unescape(x) for x in re.findall(r"<dt>(.*?)</dt>", summary)],
                     [re.sub(r"<[^>]+>", "", html.unescape(x)) for x in re.findall(r"<dd>(.*?)</dd>", summary)]))
    assert facts["Verdict"].startswith("satisfied")
    assert facts["Guarantee"].startswith("all admissible disturbances (|d| ≤ 0.05, certificate lmi); "
                                         "1 of 2 premises proven, 1 assumed")
    assert facts["Plan duration"] == (f"{3 * ROWS} s planned, {3 * ROWS} s replayed ({ROWS} steps, the cycle of 1 step "
                                      "replayed once)")
    # the window with an end of least slack: F[3,15] home, met at 7 s, 1 s after its opening at 6 s
    assert facts["Tightest window"] == "F[3,15] home: slack 1 s after its start (window [6, 18] s, met at 7 s)"
    links = re.findall(r'<a href="#([^"]+)">', summary)
    assert links == ["verdicts", "plan", "formula", "margins", "tube", "transitions", "abstraction", "trials",
                     "figures"]
    for anchor in links:
        assert re.search(rf'<h2 id="{anchor}">', text), anchor


@pytest.mark.slow
def test_links_to_figure_files_are_relative_to_the_page(ex, tmp_path, monkeypatch):
    work, out = tmp_path / "work", tmp_path / "out"
    work.mkdir()
    monkeypatch.chdir(work)  # the paths the report names are relative to the working directory
    paths = plots.save_figures(ex, Path("..") / "out" / "plots", "png")
    entries = [figure_entry(ex, p.stem, p) for p in paths]
    page = write_html(dataclasses.replace(ex, figures=tuple(entries)), Path("..") / "out" / "report.html")
    text = (out / "report.html").read_text(encoding="utf-8")
    tags = check_page(text, figures=len(paths), page=out / "report.html")  # every link resolves from the page
    files = {a["href"] for t, a in tags if t == "a" and not a["href"].startswith("#")}
    assert files == {f"plots/{p.name}" for p in paths}
    # each figure is a link to its file
    for p in paths:
        assert re.search(rf'<figure id="figure-{p.stem}"><a class="frame" href="plots/{p.name}"', text), p.stem
    assert page == Path("..") / "out" / "report.html"


def _pdf_text(pdf: Path) -> str:
    pypdf = pytest.importorskip("pypdf", reason="pypdf (test extra) reads the printed page")
    text = "\n".join(p.extract_text() or "" for p in pypdf.PdfReader(pdf).pages)
    return " ".join(unicodedata.normalize("NFKC", text).split())  # ligatures (ﬁ) as letters; one space


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium browser installed (Debian: apt-get install chromium)")
def test_the_printed_page_holds_every_row_of_every_table(ex, tmp_path):
    pytest.importorskip("pypdf", reason="pypdf (test extra) reads the printed page")
    long_ex, wts = long_page(ex)
    page = tmp_path / "report.html"
    page.write_text(render_html(long_ex, [], wts), encoding="utf-8")
    pdf = tmp_path / "report.pdf"
    done = _chromium(f"--print-to-pdf={pdf}", "--no-pdf-header-footer", page.as_uri())
    assert pdf.is_file(), done.stderr[-2000:]
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(pdf, ARTIFACTS / "report-long-tables.pdf")
    text = _pdf_text(pdf)
    missing = [(token, n) for token, n in every_row_token(text) if text.count(token) < n]
    assert not missing, missing[:10]


# Injected into a page of its own that shows the report in frames of the given widths (a headless
# window is at least 500 px wide): what overflows at each width, the badges cut, the figures' widths.
LAYOUT = """<script>
window.addEventListener("load", function () {
  var out = {};
  Array.prototype.forEach.call(document.querySelectorAll("iframe"), function (f) {
    var w = f.contentWindow, d = f.contentDocument, W = d.documentElement.clientWidth;
    var all = Array.prototype.slice.call(d.querySelectorAll("main *"));
    var main = d.querySelector("main"), pad = parseFloat(w.getComputedStyle(main).paddingLeft) * 2;
    out[f.width] = {
      width: W, scrollWidth: d.documentElement.scrollWidth,
      overflowing: all.filter(function (e) { var r = e.getBoundingClientRect(); return r.width && r.right > W + 0.5; })
                      .map(function (e) { return e.tagName + "." + e.className; }).slice(0, 5),
      cut: Array.prototype.filter.call(d.querySelectorAll(".badge"), function (b) {
             return b.scrollWidth > b.clientWidth + 0.5 || b.getBoundingClientRect().right > W + 0.5; })
           .map(function (b) { return b.textContent; }),
      column: main.clientWidth - pad,
      figures: Array.prototype.map.call(d.querySelectorAll("figure img"), function (i) {
                 return {width: i.getBoundingClientRect().width, link: i.parentNode.tagName === "A"
                         ? i.parentNode.getAttribute("href") : null}; })};
  });
  var zoom = document.querySelector("iframe").contentWindow;  // an embedded figure enlarged by its link
  var img = zoom.document.querySelector("figure a img");
  if (img) {
    zoom.location.hash = img.parentNode.getAttribute("href").slice(1);
    out.zoom = {width: img.getBoundingClientRect().width, natural: img.naturalWidth,
                position: zoom.getComputedStyle(img.parentNode).position};
  }
  var pre = document.createElement("pre");
  pre.id = "probe";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""


def layout(page_text: str, folder: Path, widths=(420, 1400)) -> dict:
    """The page laid out by Chromium at each of ``widths`` (CSS px): :data:`LAYOUT`'s findings."""
    frames = "".join(f'<iframe width="{w}" height="1200" style="border:0" srcdoc="{html.escape(page_text)}"></iframe>'
                     for w in widths)
    probe = folder / "layout.html"
    probe.write_text(f"<!DOCTYPE html><html><body>{frames}{LAYOUT}</body></html>", encoding="utf-8")
    done = _chromium("--virtual-time-budget=10000", "--dump-dom", probe.as_uri())
    m = re.search(r'<pre id="probe">(.*?)</pre>', done.stdout, re.S)
    assert m, done.stderr[-2000:]
    return json.loads(html.unescape(m.group(1)))


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium browser installed (Debian: apt-get install chromium)")
def test_at_a_phone_width_the_page_reflows_with_figures_full_width(ex, images, tmp_path):
    long_ex, wts = long_page(ex)
    found = layout(render_html(long_ex, images, wts), tmp_path)
    for width in ("420", "1400"):
        at = found[width]
        assert at["scrollWidth"] <= at["width"] and not at["overflowing"], (width, at)  # nothing scrolls sideways
        assert not at["cut"], (width, at["cut"])  # every badge whole ("proven", "assumed", ...)
        assert len(at["figures"]) == len(images)
        for fig in at["figures"]:
            assert fig["link"], fig  # tappable
    # at 420 px each figure takes the whole column; at 1400 px they share rows of a grid, none a thumbnail
    assert all(f["width"] >= found["420"]["column"] - 1 for f in found["420"]["figures"])
    assert all(f["width"] >= 450 for f in found["1400"]["figures"])
    # tapping an embedded figure shows it at its own size over the page
    assert found["zoom"]["position"] == "fixed" and found["zoom"]["width"] >= found["zoom"]["natural"] > 420


def test_the_summary_names_a_window_that_failed_in_red():
    failed = hand_built_execution("F[0,2] drop & G !obs")  # drop is reached at 3 s
    text = render_html(failed, [])
    summary = re.search(r'<section class="summary"[^>]*>(.*?)</section>', text, re.S).group(1)
    assert re.search(r'<dt>Verdict</dt><dd><span class="badge bad">violated</span>', summary)
    assert ('<dt>Tightest window</dt><dd><span class="badge bad">failed</span> <code>F[0,2] drop</code>: never met '
            "(window [0, 2] s)</dd>") in summary
